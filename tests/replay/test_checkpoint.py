"""state_dict / load_state_dict / dumps / loads restore a buffer exactly: same next samples."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler, RewardTDReplayBuffer


def _buffer(seed=0, refresh_every=1, writer=True):
    sampler = RewardTDPrioritizedSampler(50, psi=2, beta=0.5, refresh_every=refresh_every)
    return RewardTDReplayBuffer(
        storage=LazyTensorStorage(50),
        sampler=sampler,
        writer=ForgettingWriter() if writer else None,
        batch_size=8,
        generator=torch.Generator().manual_seed(seed),
    )


def _history(rb, steps, seed):
    """A mixed history: writes (evictions once full), draws, TD updates."""
    g = torch.Generator().manual_seed(seed)
    for step in range(steps):
        if step % 3 == 0:
            rb.extend(TensorDict({"reward": torch.randn(13, generator=g), "obs": torch.randn(13, 2, generator=g)}, [13]))
        batch = rb.sample()
        batch["td_error"] = torch.rand(8, generator=g)
        rb.update_tensordict_priority(batch)


def _next_draws(rb, k=6):
    out = []
    for _ in range(k):
        batch = rb.sample()
        out.append((batch["index"].clone(), batch["priority_weight"].clone()))
        batch["td_error"] = batch["index"].float() / 10
        rb.update_tensordict_priority(batch)
    return out


def _assert_same(a, b):
    assert len(a) == len(b)
    for (ia, wa), (ib, wb) in zip(a, b):
        assert torch.equal(ia, ib)
        assert torch.equal(wa, wb)


@pytest.mark.parametrize("refresh_every", [1, 3])
def test_state_dict_round_trip_gives_the_same_next_samples(refresh_every):
    """A fresh buffer loaded from state_dict() (storage, sampler, writer, generator) continues
    with exactly the samples and weights of the original, pending TD updates included."""
    rb = _buffer(refresh_every=refresh_every)
    _history(rb, 20, seed=1)
    rb.update_priority(torch.arange(4), torch.rand(4))  # leave a TD update pending
    state = rb.state_dict()
    restored = _buffer(seed=99, refresh_every=refresh_every)  # other seed: the state must win
    restored.load_state_dict(state)
    _assert_same(_next_draws(rb), _next_draws(restored))


def test_dumps_loads_round_trip(tmp_path):
    """ReplayBuffer.dumps(dir) / loads(dir) (the sampler writes its own file) restore exactly."""
    rb = _buffer()
    _history(rb, 15, seed=2)
    rb.dumps(tmp_path / "rb")
    assert (tmp_path / "rb" / "sampler" / "reward_td_sampler.pt").exists()
    restored = _buffer(seed=5)
    restored.loads(tmp_path / "rb")
    _assert_same(_next_draws(rb), _next_draws(restored))


def test_round_trip_with_writes_pending_in_the_sampler():
    """Items written but not yet folded into the ranks survive the round trip."""
    sampler = RewardTDPrioritizedSampler(10)
    rb = ReplayBuffer(storage=LazyTensorStorage(10), sampler=sampler, batch_size=4,
                      generator=torch.Generator().manual_seed(0))
    rb.extend(TensorDict({"reward": torch.arange(6.0)}, [6]))
    state = sampler.state_dict()
    assert state["pending"].numel() == 6
    other = RewardTDPrioritizedSampler(10)
    other.load_state_dict(state)
    other._rng = torch.Generator().manual_seed(0)
    index, _ = other.sample(rb.storage, 4)
    assert torch.equal(index, rb.sample(return_info=True)[1]["index"])


def test_sampler_state_is_code_free_and_checks_capacity():
    """The state is plain tensors and numbers (torch.load(weights_only=True) works); loading
    into a sampler of another capacity is refused with a clear error."""
    sampler = RewardTDPrioritizedSampler(8)
    state = sampler.state_dict()
    assert all(isinstance(v, (torch.Tensor, int, float, str, type(None))) for v in state.values())
    with pytest.raises(ValueError, match="max_capacity=8 != sampler max_capacity=9"):
        RewardTDPrioritizedSampler(9).load_state_dict(state)


def test_restored_probabilities_equal_original(rng):
    """After a mixed history with forgetting, the restored sampler's distribution is bitwise the
    original's (the cache patched by forgetting equals a full recomputation)."""
    rb = _buffer()
    _history(rb, 25, seed=3)
    restored = _buffer()
    restored.load_state_dict(rb.state_dict())
    assert torch.equal(rb.sampler.probabilities(), restored.sampler.probabilities())
    assert np.isclose(rb.sampler.probabilities().sum().item(), 1.0)
