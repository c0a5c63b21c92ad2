"""Reward-TD prioritized replay with forgetting (paper §4.3), as TorchRL replay-buffer plugins.

The layer between the collectors and the losses: :class:`RewardTDPrioritizedSampler` (eq.
21–26) is a TorchRL ``Sampler`` (taken by TorchRL's buffers as a ``PrioritizedSampler``; its rank
engine, :mod:`uavswarm.replay._order`, runs in C on CPU), :class:`ForgettingWriter` a TorchRL
``Writer`` that evicts the lowest-priority items of a full buffer, and
:class:`RewardTDReplayBuffer` a ``TensorDictReplayBuffer`` that hands the sampler several TD
keys. They work with TorchRL's storages, writers and buffers in any TorchRL project (see
``examples/reward_td_dqn.py`` and ``docs/replay.md``); the paper's baselines are TorchRL's
``PrioritizedSampler`` (α = 0.6) and ``RandomSampler``.
"""

from uavswarm.replay.buffer import RewardTDReplayBuffer
from uavswarm.replay.sampler import RewardTDPrioritizedSampler
from uavswarm.replay.writer import ForgettingWriter

__all__ = ["RewardTDPrioritizedSampler", "ForgettingWriter", "RewardTDReplayBuffer"]
