"""The incremental rank engine equals a full re-sort after any sequence of updates (property test,
seeded random sequences with fills, overwrites, duplicates, heavy ties and several fold rates)."""

import numpy as np
import pytest
import torch
from scipy.stats import rankdata
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler
from uavswarm.replay._ranks import IncrementalRanks, descending_key, exact_ranks


def test_exact_ranks_is_scipy_min_rank_of_the_negated_values():
    """Rank 1 = largest, ties share the smallest rank (scipy's "min" method on -v)."""
    v = torch.tensor([0.5, 2.0, 0.5, -1.0, 2.0, 2.0])
    assert exact_ranks(v).tolist() == rankdata(-v.numpy(), method="min").tolist() == [4, 1, 4, 6, 1, 1]


@pytest.mark.parametrize("fold_every", [1, 2, 5])
@pytest.mark.parametrize("values", ["continuous", "ties"])
def test_incremental_ranks_equal_full_resort(fold_every, values):
    """After every replace() on random (partly empty, partly overwritten) slot sets, the ranks of
    the occupied slots equal scipy's ranks of their values."""
    g = torch.Generator().manual_seed(fold_every * 7 + (values == "ties"))
    for trial in range(25):
        capacity = int(torch.randint(1, 80, (1,), generator=g))
        ranks = IncrementalRanks(capacity, fold_every=fold_every)
        occupied = torch.zeros(capacity, dtype=torch.bool)
        stored = torch.zeros(capacity)
        for step in range(25):
            k = int(torch.randint(1, capacity + 1, (1,), generator=g))
            slots = torch.randperm(capacity, generator=g)[:k]
            if values == "ties":
                new = torch.randint(0, 4, (k,), generator=g).float() / 4
            else:
                new = torch.randn(k, generator=g)
            ranks.replace(slots, new)
            occupied[slots] = True
            stored[slots] = new
            expected = rankdata(-stored[occupied].numpy(), method="min")
            assert ranks.rank[occupied].tolist() == expected.tolist(), (trial, step)
            assert ranks.n == int(occupied.sum())


def test_sampler_ranks_equal_full_resort_through_a_buffer_history():
    """Through a real buffer (writes with evictions, draws, TD updates with duplicate indices),
    the sampler's TD and reward ranks always equal a re-sort of its stored priorities."""
    n = 60
    sampler = RewardTDPrioritizedSampler(n, psi=3)
    rb = ReplayBuffer(storage=LazyTensorStorage(n), sampler=sampler, writer=ForgettingWriter(sampler),
                      batch_size=16, generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(1)
    for step in range(60):
        if step % 4 == 0:
            reward = torch.randint(-2, 3, (11,), generator=g).float()  # many reward ties
            rb.extend(TensorDict({"reward": reward}, [11]))
        _, info = rb.sample(return_info=True)
        rb.update_priority(info["index"], torch.rand(16, generator=g).round(decimals=1))
        p = sampler.priorities()
        r = sampler.ranks()
        assert r["rank_td"].tolist() == rankdata(-p["td"].numpy(), method="min").tolist()
        assert r["rank_reward"].tolist() == rankdata(-p["reward"].numpy(), method="min").tolist()
        total = sampler.probabilities().sum().item()
        all_forgotten = bool((sampler.ranks()["count"] > 3).all())
        assert np.isclose(total, 0.0 if all_forgotten else 1.0)  # reset happens at the next draw


@pytest.mark.parametrize("values", ["continuous", "ties", "signed_zeros"])
def test_descending_key_orders_like_the_values(values):
    """Ascending int32 keys = descending floats; equal floats (also -0.0 vs 0.0) = equal keys."""
    g = torch.Generator().manual_seed(3)
    if values == "continuous":
        v = torch.randn(500, generator=g) * torch.logspace(-20, 20, 500)
    elif values == "ties":
        v = torch.randint(-3, 4, (500,), generator=g).float() / 2
    else:
        v = torch.tensor([0.0, -0.0, 1e-45, -1e-45, 2.0, -2.0, 0.0, -0.0])
    key = descending_key(v)
    i, j = torch.triu_indices(v.numel(), v.numel(), 1)
    assert torch.equal(key[i] < key[j], v[i] > v[j])
    assert torch.equal(key[i] == key[j], v[i] == v[j])
    positive = v.abs() + 1e-30
    assert torch.equal(descending_key(positive, positive=True).argsort(stable=True),
                       descending_key(positive).argsort(stable=True))


@pytest.mark.parametrize("values", ["continuous", "ties"])
def test_rerank_equals_full_resort_and_keeps_replace_exact(values):
    """rerank() after direct writes to .values (the refresh_every > 1 path) gives scipy's ranks,
    also with empty slots, and a later incremental replace() is still exact."""
    g = torch.Generator().manual_seed(11 + (values == "ties"))
    for trial in range(30):
        capacity = int(torch.randint(1, 120, (1,), generator=g))
        ranks = IncrementalRanks(capacity)
        k = int(torch.randint(1, capacity + 1, (1,), generator=g))
        ranks.replace(torch.randperm(capacity, generator=g)[:k], torch.randn(k, generator=g))
        occupied = ranks.occupied.clone()
        if values == "ties":
            new = torch.randint(0, 3, (capacity,), generator=g).float()
        else:
            new = torch.rand(capacity, generator=g) + 0.01
        ranks.values[occupied] = new[occupied]
        ranks.rerank(positive=True)
        assert ranks.rank[occupied].tolist() == rankdata(-ranks.values[occupied].numpy(), method="min").tolist()
        k2 = int(torch.randint(1, capacity + 1, (1,), generator=g))
        ranks.replace(torch.randperm(capacity, generator=g)[:k2], torch.randn(k2, generator=g))
        occupied = ranks.occupied
        assert ranks.rank[occupied].tolist() == rankdata(-ranks.values[occupied].numpy(), method="min").tolist()
