"""Functional inner-loop adaptation and the weighted meta-objective (paper §4.2, eq. 19, Alg. 1).

MAML-style meta-learning needs the adapted parameters ``ξ'_k = ξ − α ∇L_k(ξ)`` of each task as
*functions of* ξ, without ever writing them into the network. Here parameters are a
:class:`~tensordict.TensorDict` (``TensorDict.from_module(module)``; a dict of modules becomes a
nested TensorDict, one entry per module) and a loss is any callable of such a TensorDict, which
evaluates the network with ``params.to_module(module)`` (see :func:`functional_call`), the
mechanism TorchRL's own losses use. :func:`adapt` runs the inner gradient steps, second-order
(``create_graph=True``) or first-order (FOMAML, the inner gradients treated as constants);
:func:`weighted_meta_loss` forms eq. 19. The meta-trainer (:mod:`uavswarm.meta.trainer`) is
built from these pieces, and a user recipe can use them directly.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Union

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

__all__ = ["total_loss", "functional_call", "params_of", "inner_step", "adapt", "weighted_meta_loss"]

LossOutput = Union[torch.Tensor, Mapping[str, Any], TensorDictBase]
LossFn = Callable[[TensorDictBase], LossOutput]


def total_loss(output: LossOutput) -> torch.Tensor:
    """A scalar loss from a tensor or from TorchRL-style loss terms.

    Args:
        output: a scalar tensor, or a mapping / TensorDict (e.g. the output of a TorchRL
            ``LossModule``) whose entries named ``loss*`` are summed; other entries (diagnostics
            such as ``pred_value``) are ignored, as TorchRL's trainers do.

    Examples:
        >>> total_loss(TensorDict({"loss_actor": torch.tensor(1.0), "loss_value": torch.tensor(2.0),
        ...                        "pred_value": torch.tensor(9.0)}))
        tensor(3.)
    """
    if isinstance(output, torch.Tensor):
        if output.numel() != 1:
            raise ValueError(f"a loss must be a scalar, got a tensor of shape {tuple(output.shape)}")
        return output.reshape(())
    if isinstance(output, (Mapping, TensorDictBase)):
        terms = [output[k] for k in output.keys() if isinstance(k, str) and k.startswith("loss")]
        if not terms:
            raise ValueError(f"no 'loss*' entry among the loss outputs {sorted(map(str, output.keys()))}")
        return sum(total_loss(t) for t in terms)
    raise TypeError(f"a loss must be a scalar tensor or a mapping of loss terms, got {type(output).__name__}")


def params_of(module: nn.Module | Mapping[str, nn.Module]) -> TensorDictBase:
    """The parameters (and buffers) of a module, or a dict of modules, as a TensorDict.

    The leaves are the module's own ``nn.Parameter`` objects, so gradients of a loss computed
    with them reach ``module.parameters()``.

    Args:
        module: an ``nn.Module``, or a mapping ``{name: nn.Module}`` (one nested entry each).

    Examples:
        >>> p = params_of({"actor": nn.Linear(2, 1)})
        >>> sorted(p.keys(include_nested=True, leaves_only=True))
        [('actor', 'bias'), ('actor', 'weight')]
    """
    if isinstance(module, nn.Module):
        return TensorDict.from_module(module)
    if isinstance(module, Mapping):
        return TensorDict({name: TensorDict.from_module(m) for name, m in module.items()}, batch_size=[])
    raise TypeError(f"expected an nn.Module or a mapping of them, got {type(module).__name__}")


def functional_call(module: nn.Module, params: TensorDictBase, *args: Any, **kwargs: Any) -> Any:
    """Call ``module(*args, **kwargs)`` with ``params`` in place of its own parameters.

    The module's parameters are swapped back on exit, so ``module`` is unchanged afterwards.

    Args:
        module: the network; ``params`` must have its structure (``TensorDict.from_module``).
        params: the parameters to use (e.g. adapted ones, with a graph back to the originals).

    Examples:
        >>> net = nn.Linear(1, 1)
        >>> zero = params_of(net).detach().clone().zero_()
        >>> functional_call(net, zero, torch.ones(1, 1)).item()
        0.0
        >>> bool(net.weight.abs().sum() > 0)      # the module's own weights are untouched
        True
    """
    with params.to_module(module):
        return module(*args, **kwargs)


def _grad_keys(params: TensorDictBase) -> list:
    return [k for k, v in params.items(include_nested=True, leaves_only=True) if v.requires_grad]


def _lr_of(key: tuple | str, lr: float | Mapping[str, float]) -> float:
    if not isinstance(lr, Mapping):
        return float(lr)
    top = key[0] if isinstance(key, tuple) else key
    if top not in lr:
        raise KeyError(f"inner lr has no entry for module {top!r} (given: {', '.join(map(repr, lr))})")
    return float(lr[top])


def inner_step(
    params: TensorDictBase,
    loss_fn: LossFn,
    lr: float | Mapping[str, float],
    *,
    first_order: bool = False,
) -> tuple[TensorDictBase, torch.Tensor]:
    """One inner gradient step ``ξ' = ξ − α ∇L(ξ)`` on functional parameters.

    Second order: the gradient is taken with ``create_graph=True`` so ``ξ'`` depends on ξ through
    it (the meta-gradient then contains the ``−α H`` term). First order: the loss is evaluated
    at a detached copy, so the gradient is a constant and ``∂ξ'/∂ξ = I``. Either way, leaves
    that do not require grad (buffers, frozen parts) pass through unchanged.

    Args:
        params: the current parameters (TensorDict, possibly with a graph back to ξ).
        loss_fn: ``loss_fn(params)`` → scalar tensor or TorchRL loss terms (:func:`total_loss`).
        lr: step size, or ``{top-level key: step size}`` for per-module rates.
        first_order: drop the second-order term.

    Returns:
        ``(new_params, loss)`` with ``loss`` the detached support loss before the step.
    """
    keys = _grad_keys(params)
    if first_order:
        at = params.detach()
        for k in keys:
            at.set(k, at.get(k).requires_grad_(True))
    else:
        at = params
    loss = total_loss(loss_fn(at))
    leaves = [at.get(k) for k in keys]
    grads = torch.autograd.grad(loss, leaves, create_graph=not first_order, allow_unused=True)
    new = params.copy()
    for k, g in zip(keys, grads):
        if g is not None:
            # Out of place: `params.get(k)` may be the module's own Parameter (ξ), never touched.
            new.set(k, params.get(k) - _lr_of(k, lr) * g)
    return new, loss.detach()


def adapt(
    params: TensorDictBase | nn.Module | Mapping[str, nn.Module],
    loss_fn: LossFn,
    *,
    lr: float | Mapping[str, float],
    steps: int = 1,
    first_order: bool = False,
    return_losses: bool = False,
) -> TensorDictBase | tuple[TensorDictBase, list[torch.Tensor]]:
    """Adapt ξ to one task by ``steps`` inner gradient steps (Algorithm 1, lines 6–7).

    ξ itself is never modified: the result is a new TensorDict whose leaves are functions of
    ξ's leaves (second order) or ξ plus constants (first order), ready for
    ``params.to_module(module)`` / :func:`functional_call` and for backpropagation to ξ.

    Args:
        params: ξ as a TensorDict (``params_of(module)``), or the module(s) themselves.
        loss_fn: the task's support loss, ``loss_fn(params)`` → scalar or loss terms.
        lr: inner step size α, or a ``{module name: α}`` table.
        steps: the number of inner steps (0 returns ξ itself).
        first_order: FOMAML (see :func:`inner_step`).
        return_losses: also return the detached support loss before each step.

    Examples:
        >>> net = nn.Linear(1, 1)
        >>> x, y = torch.randn(8, 1), torch.randn(8, 1)
        >>> loss = lambda p: (functional_call(net, p, x) - y).pow(2).mean()
        >>> adapted = adapt(net, loss, lr=0.1, steps=3)
        >>> bool(loss(adapted) < loss(params_of(net)))   # better on the task ...
        True
        >>> adapted["weight"].grad_fn is not None         # ... and differentiable w.r.t. ξ
        True
    """
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"steps={steps!r} must be an int >= 0")
    if not isinstance(params, TensorDictBase):
        params = params_of(params)
    losses = []
    for _ in range(steps):
        params, loss = inner_step(params, loss_fn, lr, first_order=first_order)
        losses.append(loss)
    return (params, losses) if return_losses else params


def weighted_meta_loss(losses: torch.Tensor | list[torch.Tensor], weights: torch.Tensor) -> torch.Tensor:
    """Eq. 19: ``Σ_k W_k L_k`` with normalized weights ``W`` (treated as constants).

    Args:
        losses: the K query losses (a ``(K,)`` tensor or a list of scalars, with graphs to ξ).
        weights: ``W``, shape ``(K,)``, summing to one (:meth:`MetaWeights.normalized`).

    Examples:
        >>> weighted_meta_loss([torch.tensor(2.0), torch.tensor(4.0)], torch.tensor([0.75, 0.25]))
        tensor(2.5000)
    """
    if not isinstance(losses, torch.Tensor):
        losses = torch.stack([total_loss(l) for l in losses])
    if losses.shape != weights.shape:
        raise ValueError(f"{losses.shape[0] if losses.ndim else 1} losses for {weights.numel()} weights")
    return (weights.detach().to(losses) * losses).sum()
