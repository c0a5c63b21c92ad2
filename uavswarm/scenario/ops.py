"""Tensor primitives the battle step uses where the obvious PyTorch call is slow on CPU.

At 4096 battles most tensors of :mod:`uavswarm.scenario` are ``(B, 3)`` or ``(B, 7)``: a few
tens of thousands of elements, where the kernel PyTorch picks matters more than the arithmetic.
Each function here gives exactly the result of the obvious call (bit for bit, so seeded
rollouts do not change) through a kernel that is several times faster on CPU, measured at
``B = 4096`` on one thread. They work on any device. :func:`mask_zero` is the one mask of the
observations: a select, never a product (a product by a 0/1 mask turns a masked NaN or
infinity into NaN, and would let one bad value reach every observation).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = ["float_mask", "mask_zero", "stack_last", "amin_short"]


def float_mask(mask: torch.Tensor) -> torch.Tensor:
    """A bool ``mask`` as float32 ones and zeros (same shape).

    Cast through a ``uint8`` view of the same bytes: on CPU PyTorch's bool-to-float cast is not
    vectorized and takes about five times as long as the ``uint8`` one, with the same result.
    Tensors of another dtype are cast as they are.

    Examples:
        >>> float_mask(torch.tensor([True, False])).tolist()
        [1.0, 0.0]
    """
    if mask.dtype == torch.bool:
        mask = mask.view(torch.uint8)
    return mask.to(torch.float32)


def mask_zero(mask: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``x`` where ``mask`` holds, else a zero with the sign of ``x``: a select, never a product.

    For finite ``x`` this is bit for bit ``x * float_mask(mask)`` (a product by zero is a zero
    with the factor's sign), so switching to it changes no finite output; where the mask is
    false a NaN or an infinity becomes ``±0.0`` (the product would give NaN).

    Args:
        mask: bool, broadcastable to ``x``.
        x: float tensor.

    Returns:
        a new tensor of ``x``'s shape.

    Examples:
        >>> x = torch.tensor([float("nan"), -2.0, 3.0])
        >>> mask_zero(torch.tensor([False, False, True]), x).tolist()
        [0.0, -0.0, 3.0]
    """
    return torch.where(mask, x, torch.copysign(torch.zeros((), dtype=x.dtype, device=x.device), x))


def stack_last(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
    """``torch.stack(tensors, -1)``, written column by column into one new tensor.

    A stack along a new last dimension interleaves its inputs element by element, which on
    CPU is two to four times slower than copying each input into its column.

    Args:
        tensors: tensors of one shape, dtype and device.

    Returns:
        a new contiguous tensor of shape ``(*shape, len(tensors))``.

    Examples:
        >>> stack_last([torch.zeros(2), torch.ones(2)]).tolist()
        [[0.0, 1.0], [0.0, 1.0]]
    """
    first = tensors[0]
    out = torch.empty((*first.shape, len(tensors)), dtype=first.dtype, device=first.device)
    for k, t in enumerate(tensors):  # a handful of columns, not a loop over battles or UAVs
        out.select(-1, k).copy_(t)
    return out


def amin_short(x: torch.Tensor, dim: int) -> torch.Tensor:
    """``x.amin(dim)`` over a short dimension, as a few elementwise ``torch.minimum`` calls.

    Where ``dim`` is not the innermost dimension in memory, PyTorch's CPU reduction over a few
    elements is about three times slower than taking the elementwise minimum of two
    overlapping halves of ``dim``, then of two halves of that, down to one: ⌈log₂ n⌉ calls
    (two for the 3 fire units of a battle). The result is the same (a minimum does no
    arithmetic, and overlapping halves only compare an element with itself). Over the
    innermost dimension ``x.amin(dim)`` is as fast; use that.

    Args:
        x: any tensor with at least one element along ``dim``.
        dim: the dimension to reduce (removed from the result).

    Returns:
        a tensor of ``x``'s shape without ``dim``.

    Examples:
        >>> amin_short(torch.tensor([[3.0, 1.0], [2.0, 5.0], [4.0, 0.0]]), 0).tolist()
        [2.0, 0.0]
    """
    n = x.shape[dim]
    while n > 1:  # ⌈log₂ n⌉ halvings of the short dimension
        half = (n + 1) // 2
        x = torch.minimum(x.narrow(dim, 0, half), x.narrow(dim, n - half, half))
        n = half
    return x.squeeze(dim)
