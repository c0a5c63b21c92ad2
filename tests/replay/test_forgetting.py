"""Eq. 26 (forgetting): counts, exclusion after ψ draws, and the all-forgotten rule."""

import numpy as np
import pytest
import torch

from uavswarm.replay import RewardTDPrioritizedSampler


@pytest.mark.parametrize("psi", [0, 2, 10])
def test_no_item_is_drawn_after_its_count_passes_psi(psi, rng, buffer_factory):
    """An item whose draw count m_i exceeds ψ before a batch never appears in that batch, and
    the sampler's counts equal the counts of the drawn indices."""
    n = 64
    rb, sampler = buffer_factory(rng.normal(size=n), rng.exponential(size=n), psi=psi, batch_size=16)
    counts = np.zeros(n, dtype=int)
    for _ in range(40):
        forgotten_before = counts > psi
        if forgotten_before.all():
            break
        _, info = rb.sample(return_info=True)
        drawn = info["index"].numpy()
        assert not forgotten_before[drawn].any()
        np.add.at(counts, drawn, 1)
        assert sampler.ranks()["count"].tolist() == counts.tolist()
        rb.update_priority(info["index"], torch.as_tensor(rng.exponential(size=16), dtype=torch.float32))


def test_forgotten_items_get_probability_zero_and_the_rest_is_renormalized(rng, eq25, buffer_factory):
    """After some draws, probabilities() equals eq. 25 with p = 0 where m_i > ψ, renormalized."""
    n = 50
    reward, td_abs = rng.normal(size=n), rng.exponential(size=n)
    rb, sampler = buffer_factory(reward, td_abs, psi=1, batch_size=20)
    for _ in range(3):
        rb.sample()
    counts = sampler.ranks()["count"].numpy()
    assert (counts > 1).any()
    expected = eq25(td_abs, reward, counts=counts, psi=1)
    np.testing.assert_allclose(sampler.probabilities().numpy(), expected, rtol=1e-5, atol=1e-12)


def test_all_forgotten_reset_starts_a_new_round(make_td):
    """when_all_forgotten="reset": once every item is past ψ, counts go back to 0 and sampling goes on."""
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    sampler = RewardTDPrioritizedSampler(4, psi=0)
    rb = ReplayBuffer(storage=LazyTensorStorage(4), sampler=sampler, batch_size=1,
                      generator=torch.Generator().manual_seed(0))
    rb.extend(make_td(torch.arange(4.0)))
    seen = [int(rb.sample(return_info=True)[1]["index"]) for _ in range(4)]
    assert sorted(seen) == [0, 1, 2, 3]  # ψ=0: each item once, then it is forgotten
    assert torch.all(sampler.probabilities() == 0)
    assert rb.can_sample()
    index = int(rb.sample(return_info=True)[1]["index"])  # a new round
    assert 0 <= index < 4
    assert sampler.ranks()["count"].tolist() == [1 if i == index else 0 for i in range(4)]


def test_all_forgotten_raise_is_clear_and_new_data_revive_sampling(make_td):
    """when_all_forgotten="raise": a RuntimeError naming ψ, can_sample() is False; writing new
    items makes the buffer sampleable again (only the new items)."""
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    sampler = RewardTDPrioritizedSampler(8, psi=0, when_all_forgotten="raise")
    rb = ReplayBuffer(storage=LazyTensorStorage(8), sampler=sampler, batch_size=1)
    rb.extend(make_td(torch.arange(2.0)))
    rb.sample()
    rb.sample()
    assert not rb.can_sample()
    with pytest.raises(RuntimeError, match="forgotten .*psi=0"):
        rb.sample()
    rb.extend(make_td(torch.arange(2.0)))
    assert rb.can_sample()
    indices = {int(rb.sample(return_info=True)[1]["index"]) for _ in range(2)}
    assert indices == {2, 3}


def test_rewritten_slot_starts_with_count_zero(make_td):
    """An overwritten slot is a new item: its count is reset."""
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    sampler = RewardTDPrioritizedSampler(2, psi=100)
    rb = ReplayBuffer(storage=LazyTensorStorage(2), sampler=sampler, batch_size=50)
    rb.extend(make_td(torch.zeros(2)))
    rb.sample()
    assert sampler.ranks()["count"].sum() == 50
    rb.extend(make_td(torch.zeros(1)))  # round robin: overwrites slot 0
    sampler.probabilities(rb.storage)
    assert sampler.ranks()["count"][0] == 0 and sampler.ranks()["count"][1] > 0


def test_weights_stay_normalized_when_the_least_likely_item_is_forgotten(make_td):
    """If the reference item of the importance weights (lowest p) is forgotten, the weights are
    re-referenced to the new lowest-p sampleable item: max weight is 1 again."""
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    n = 5
    sampler = RewardTDPrioritizedSampler(n, psi=0, beta=1.0, rho=1.0)
    rb = ReplayBuffer(storage=LazyTensorStorage(n), sampler=sampler, batch_size=1,
                      generator=torch.Generator().manual_seed(2))
    rb.extend(make_td(torch.arange(n, dtype=torch.float32)))  # slot 0: lowest reward, lowest p
    drawn = [int(rb.sample(return_info=True)[1]["index"]) for _ in range(2)]
    assert drawn == [4, 0]  # with this seed the reference item is forgotten second
    p = sampler.probabilities()
    live = p > 0
    for _ in range(3):
        _, info = rb.sample(return_info=True)
        i = int(info["index"])
        expected = (p[i] / p[live].min()) ** -1.0
        assert info["priority_weight"].item() == pytest.approx(expected.item(), rel=1e-5)
        p = sampler.probabilities()
        live = p > 0
