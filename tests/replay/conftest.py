"""Shared helpers of the replay tests: an independent eq. 21–26 reference and small buffers.

The reference is written from the paper (§4.3) with ``scipy.stats.rankdata`` and float64 numpy,
sharing no code with :mod:`uavswarm.replay`, so the tests compare two implementations.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.stats import rankdata
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from uavswarm.replay import RewardTDPrioritizedSampler


def reference_probabilities(td_abs, reward, *, rho=0.4, eta=1.0, eps=1e-4, counts=None, psi=np.inf):
    """Eq. 21–26 over all items: competition ranks (rank 1 = largest, ties share the smallest)."""
    td_priority = np.abs(np.asarray(td_abs, np.float64)) + eps  # eq. 21
    reward_priority = np.asarray(reward, np.float64) + eps  # eq. 22
    # float32 like the sampler stores them: ties must be ties in both
    td_priority = td_priority.astype(np.float32).astype(np.float64)
    reward_priority = reward_priority.astype(np.float32).astype(np.float64)
    rank_td = rankdata(-td_priority, method="min")
    rank_reward = rankdata(-reward_priority, method="min")
    rank_c = rho * rank_reward + (1 - rho) * rank_td  # eq. 23
    p_c = (1.0 / rank_c) ** eta  # eq. 24
    p = p_c / p_c.sum()  # eq. 25
    if counts is not None:
        p = np.where(np.asarray(counts) > psi, 0.0, p)  # eq. 26
        p = p / p.sum() if p.sum() > 0 else p
    return p


def make_data(reward, **extra) -> TensorDict:
    reward = torch.as_tensor(reward, dtype=torch.float32)
    n = reward.shape[0]
    fields = {"observation": torch.arange(n, dtype=torch.float32).unsqueeze(-1), "reward": reward}
    fields.update(extra)
    return TensorDict(fields, [n])


def filled_buffer(reward, td_abs=None, *, seed=0, batch_size=16, **sampler_kwargs):
    """A full ``ReplayBuffer`` (capacity = len(reward)) with our sampler and the given |δ|."""
    reward = torch.as_tensor(reward, dtype=torch.float32)
    n = reward.shape[0]
    sampler = RewardTDPrioritizedSampler(n, **sampler_kwargs)
    rb = ReplayBuffer(
        storage=LazyTensorStorage(n),
        sampler=sampler,
        batch_size=batch_size,
        generator=torch.Generator().manual_seed(seed),
    )
    rb.extend(make_data(reward))
    if td_abs is not None:
        rb.update_priority(torch.arange(n), torch.as_tensor(td_abs, dtype=torch.float32))
    return rb, sampler


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# Test modules get the helpers as fixtures (importing ``conftest`` by name is ambiguous when
# several test folders have one).
@pytest.fixture
def eq25():
    return reference_probabilities


@pytest.fixture
def make_td():
    return make_data


@pytest.fixture
def buffer_factory():
    return filled_buffer
