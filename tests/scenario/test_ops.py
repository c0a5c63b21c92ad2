"""The CPU-fast primitives of uavswarm.scenario.ops give exactly what the obvious PyTorch call gives."""

import pytest
import torch

from uavswarm.scenario.ops import amin_short, float_mask, mask_zero, stack_last


def test_float_mask_equals_cast():
    g = torch.Generator().manual_seed(0)
    mask = torch.rand(64, 7, 3, generator=g) > 0.5
    for m in (mask, mask.transpose(1, 2), mask[:, ::2], mask[0, 0, 0]):
        got = float_mask(m)
        assert got.dtype == torch.float32 and got.shape == m.shape
        assert torch.equal(got, m.to(torch.float32))


def test_float_mask_casts_other_dtypes_as_they_are():
    counts = torch.tensor([0, 2, 7])
    assert torch.equal(float_mask(counts), torch.tensor([0.0, 2.0, 7.0]))


@pytest.mark.parametrize("dtype", [torch.float32, torch.int64, torch.bool])
def test_stack_last_equals_stack(dtype):
    g = torch.Generator().manual_seed(1)
    cols = [(torch.rand(32, 5, generator=g) * 10).to(dtype) for _ in range(4)]
    cols[1] = cols[1].t().contiguous().t()  # a non-contiguous input
    got = stack_last(cols)
    assert got.is_contiguous()
    assert torch.equal(got, torch.stack(cols, -1))


@pytest.mark.parametrize("shape", [(5, 7, 3), (4, 3, 14), (2, 1), (6, 5, 2), (3, 8)])
def test_amin_short_equals_amin(shape):
    g = torch.Generator().manual_seed(2)
    x = torch.randn(*shape, generator=g)
    x.view(-1)[0] = float("inf")
    for dim in range(len(shape)):
        assert torch.equal(amin_short(x, dim), x.amin(dim)), dim
        assert torch.equal(amin_short(x.transpose(0, -1), dim), x.transpose(0, -1).amin(dim)), dim


def test_amin_short_propagates_nan_like_amin():
    x = torch.tensor([[1.0, float("nan"), 3.0], [0.0, 2.0, -1.0]])
    assert torch.equal(amin_short(x, 1).isnan(), x.amin(1).isnan())
    assert amin_short(x, 1)[1].item() == -1.0


def test_mask_zero_is_the_product_for_finite_values_and_stops_nan():
    """For finite x, mask_zero(m, x) has the bits of x * m (signed zeros included); where m is
    false a NaN or an infinity becomes a zero, where the product would give NaN."""
    g = torch.Generator().manual_seed(3)
    x = torch.randn(64, 7, 9, generator=g)
    mask = torch.rand(64, 7, 1, generator=g) > 0.5
    got = mask_zero(mask, x)
    assert torch.equal(got.view(torch.int32), (x * float_mask(mask)).view(torch.int32))
    bad = torch.tensor([float("nan"), float("inf"), -float("inf"), -1.0])
    hidden = mask_zero(torch.zeros(4, dtype=torch.bool), bad)
    assert torch.equal(hidden, torch.zeros(4)) and torch.signbit(hidden).tolist() == [False, False, True, True]
    assert (bad * 0.0).isnan().tolist()[:3] == [True, True, True]  # what a product would have given
    shown = mask_zero(torch.ones(4, dtype=torch.bool), bad)
    assert shown.isnan()[0] and torch.equal(shown[1:], bad[1:])
