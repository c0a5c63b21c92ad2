"""Eviction when full (paper §4.3.2, end): lowest sampling priority first; FIFO selectable."""

import numpy as np
import torch
from torchrl.data import LazyTensorStorage, ReplayBuffer, RoundRobinWriter

from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler, RewardTDReplayBuffer


def _forgetting_buffer(n, **kwargs):
    sampler = RewardTDPrioritizedSampler(n, **kwargs)
    rb = ReplayBuffer(storage=LazyTensorStorage(n), sampler=sampler, writer=ForgettingWriter(sampler), batch_size=4,
                      generator=torch.Generator().manual_seed(0))
    return rb, sampler


def test_full_buffer_evicts_in_order_of_lowest_probability(rng, eq25, make_td):
    """Writing k new items into a full buffer overwrites the k items of lowest eq. 25 probability,
    lowest first, and the new items take those slots."""
    n = 40
    reward, td_abs = rng.normal(size=n), rng.exponential(size=n)
    rb, sampler = _forgetting_buffer(n, psi=np.inf)
    rb.extend(make_td(reward))
    rb.update_priority(torch.arange(n), torch.as_tensor(td_abs, dtype=torch.float32))
    p = eq25(td_abs, reward)
    lowest_first = np.argsort(p, kind="stable")[:5]
    index = rb.extend(make_td(np.full(5, 9.0)))
    assert index.tolist() == lowest_first.tolist()
    assert torch.all(rb.storage[index]["reward"] == 9.0)
    assert len(rb) == n


def test_forgotten_items_go_first_then_oldest_among_equals(make_td):
    """Items with p' = 0 (forgotten) are evicted before any sampleable item (oldest first among
    them); then the lowest probability; equal probabilities leave oldest-written first."""
    rb, sampler = _forgetting_buffer(6, psi=0, rho=1.0)
    rb.extend(make_td(torch.tensor([5.0, 5.0, 5.0, 5.0, 5.0, 0.0])))  # reward-only ranking
    _, info = rb.sample(return_info=True)
    forgotten = sorted(set(info["index"].tolist()))
    assert 0 < len(forgotten) < 6
    sampleable = [s for s in range(6) if s not in forgotten]
    low = [5] if 5 in sampleable else []  # lowest reward -> lowest p among the sampleable
    expected = forgotten + low + [s for s in sampleable if s != 5]
    assert sampler.eviction_order(6, rb.storage).tolist() == expected


def test_fifo_is_selectable_with_a_round_robin_writer(rng, make_td):
    """With TorchRL's RoundRobinWriter the same sampler evicts the oldest items (ablation arm)."""
    n = 10
    sampler = RewardTDPrioritizedSampler(n, psi=np.inf)
    rb = ReplayBuffer(storage=LazyTensorStorage(n), sampler=sampler, writer=RoundRobinWriter(), batch_size=4)
    rb.extend(make_td(rng.normal(size=n)))
    rb.update_priority(torch.arange(n), torch.as_tensor(rng.exponential(size=n), dtype=torch.float32))
    assert rb.extend(make_td(np.zeros(3))).tolist() == [0, 1, 2]
    sampler.probabilities(rb.storage)
    assert sampler.ranks()["count"][:3].tolist() == [0, 0, 0]


def test_partially_full_buffer_fills_free_slots_before_evicting(make_td):
    """Free slots are used first (ascending), then the victims; a batch larger than the
    capacity keeps its last items, like round-robin writing."""
    rb, sampler = _forgetting_buffer(5, rho=1.0, psi=np.inf)
    assert rb.extend(make_td(torch.tensor([3.0, 1.0, 4.0]))).tolist() == [0, 1, 2]
    index = rb.extend(make_td(torch.tensor([7.0, 8.0, 9.0])))
    assert index.tolist() == [3, 4, 1]  # two free slots, then the lowest reward (slot 1)
    index = rb.extend(make_td(torch.arange(7.0)))
    assert sorted(index.tolist()) == [0, 1, 2, 3, 4]
    assert sorted(rb.storage[torch.arange(5)]["reward"].tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]


def test_single_add_evicts_lowest(make_td):
    """ReplayBuffer.add goes through the same rule."""
    rb, sampler = _forgetting_buffer(3, rho=1.0, psi=np.inf)
    rb.extend(make_td(torch.tensor([2.0, 0.0, 1.0])))
    assert rb.add(make_td(torch.tensor([5.0]))[0]) == 1


def test_forgetting_writer_without_sampler_is_bound_by_our_buffer(make_td):
    """RewardTDReplayBuffer binds a bare ForgettingWriter to its sampler; eviction then works."""
    sampler = RewardTDPrioritizedSampler(3, rho=1.0)
    rb = RewardTDReplayBuffer(storage=LazyTensorStorage(3), sampler=sampler, writer=ForgettingWriter(), batch_size=2)
    rb.extend(make_td(torch.tensor([2.0, 0.0, 1.0])))
    assert rb.extend(make_td(torch.tensor([5.0]))).tolist() == [1]
