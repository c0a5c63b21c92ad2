"""Bad arguments and bad use raise clear one-line errors naming the value, before any work."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ListStorage, ReplayBuffer

from uavswarm.config import ConfigError
from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"psi": -1}, r"psi=-1\.0 is out of range: must be >= 0"),
        ({"rho": 1.5}, r"rho=1\.5 is out of range: must be <= 1"),
        ({"rho": -0.1}, r"rho=-0\.1 is out of range: must be >= 0"),
        ({"rho": "0.4"}, r"rho='0\.4' must be a real number"),
        ({"rho": float("nan")}, r"rho=nan must be a real number"),
        ({"eta": -1}, r"eta=-1\.0 is out of range"),
        ({"eta": math.inf}, r"eta=inf must be finite"),
        ({"eps": 0}, r"eps=0\.0 is out of range: must be > 0"),
        ({"beta": -0.5}, r"beta=-0\.5 is out of range"),
        ({"when_all_forgotten": "ignore"}, r"when_all_forgotten='ignore' is not one of 'reset', 'raise'"),
        ({"refresh_every": 0}, r"refresh_every=0 is out of range: must be >= 1"),
        ({"refresh_every": 2.0}, r"refresh_every=2\.0 must be an int"),
        ({"reward_key": 3}, r"reward_key=3 must be a key"),
        ({"reward_key": []}, r"reward_key=\[\] must be a key"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    """Each bad keyword raises ConfigError (a ValueError) with one line naming it."""
    with pytest.raises(ConfigError, match=match) as err:
        RewardTDPrioritizedSampler(10, **kwargs)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("capacity,match", [(0, "max_capacity=0 is out of range"), (2.5, "max_capacity=2.5 must be an int"),
                                            (True, "max_capacity=True must be an int"), (2**25, "max_capacity=33554432")])
def test_bad_capacity(capacity, match):
    with pytest.raises(ConfigError, match=match):
        RewardTDPrioritizedSampler(capacity)


@pytest.fixture
def rb():
    sampler = RewardTDPrioritizedSampler(8)
    buffer = ReplayBuffer(storage=LazyTensorStorage(8), sampler=sampler, batch_size=2)
    buffer.extend(TensorDict({"reward": torch.zeros(4)}, [4]))
    return buffer


def test_bad_update_priority_calls(rb):
    """Shape mismatch, NaN, slots out of range or holding no data: clear errors; -1 is skipped."""
    with pytest.raises(ValueError, match=r"priority of shape \(3,\) does not match 2 indices"):
        rb.update_priority(torch.tensor([0, 1]), torch.ones(3))
    with pytest.raises(ValueError, match="NaN or inf"):
        rb.update_priority(torch.tensor([0, 1]), torch.tensor([1.0, float("nan")]))
    with pytest.raises(IndexError, match=r"slot 9 is out of range \[0, 8\)"):
        rb.update_priority(torch.tensor([9]), torch.ones(1))
    with pytest.raises(IndexError, match=r"slots \[5\] hold no data"):
        rb.update_priority(torch.tensor([0, 5]), torch.ones(2))
    with pytest.raises(TypeError, match="integer slot indices"):
        rb.update_priority(torch.tensor([0.0]), torch.ones(1))
    before = rb.sampler.priorities()["td"].clone()
    rb.update_priority(torch.tensor([-1, 2]), torch.tensor([7.0, 3.0]))  # MaxValueWriter's -1
    after = rb.sampler.priorities()["td"]
    assert after[2].item() == pytest.approx(3.0001) and torch.equal(after[:2], before[:2])


def test_empty_buffer_and_wrong_storage():
    """Sampling an empty buffer says so; a non-tensordict storage and a capacity smaller than
    the storage are refused with a message naming the cause."""
    sampler = RewardTDPrioritizedSampler(4)
    with pytest.raises(RuntimeError, match="empty storage"):
        sampler.sample(LazyTensorStorage(4), 2)
    list_rb = ReplayBuffer(storage=ListStorage(4), sampler=RewardTDPrioritizedSampler(4), batch_size=2)
    list_rb.extend([1, 2, 3])
    with pytest.raises(TypeError, match="reads rewards from stored TensorDicts"):
        list_rb.sample()
    small = ReplayBuffer(storage=LazyTensorStorage(8), sampler=RewardTDPrioritizedSampler(4), batch_size=2)
    small.extend(TensorDict({"reward": torch.zeros(6)}, [6]))
    with pytest.raises(IndexError, match="max_capacity must match the storage"):
        small.sample()


def test_nan_reward_and_multidimensional_storage_are_refused():
    rb = ReplayBuffer(storage=LazyTensorStorage(4), sampler=RewardTDPrioritizedSampler(4), batch_size=2)
    rb.extend(TensorDict({"reward": torch.tensor([0.0, float("nan")])}, [2]))
    with pytest.raises(ValueError, match="contain NaN or inf"):
        rb.sample()
    with pytest.raises(ValueError, match="1-D storages only"):
        RewardTDPrioritizedSampler(4).update_priority((torch.tensor([0]), torch.tensor([0])), 1.0)


def test_forgetting_writer_needs_a_ranking_sampler():
    from torchrl.data import RandomSampler

    with pytest.raises(TypeError, match="needs a sampler with eviction_order"):
        ForgettingWriter(RandomSampler())
    rb = ReplayBuffer(storage=LazyTensorStorage(2), writer=ForgettingWriter(), batch_size=1)
    rb.extend(TensorDict({"reward": torch.zeros(2)}, [2]))
    with pytest.raises(RuntimeError, match="no sampler to rank the items"):
        rb.extend(TensorDict({"reward": torch.zeros(1)}, [1]))


def test_eviction_order_bounds():
    sampler = RewardTDPrioritizedSampler(4)
    with pytest.raises(ValueError, match="cannot evict k=1 of 0 stored items"):
        sampler.eviction_order(1)
