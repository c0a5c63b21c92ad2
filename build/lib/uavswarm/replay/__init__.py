"""Reward-TD prioritized replay with forgetting (paper §4.3), as TorchRL replay-buffer plugins.

The layer between the collectors and the losses: :class:`RewardTDPrioritizedSampler` (eq.
21–26) is a TorchRL ``Sampler``, :class:`ForgettingWriter` a TorchRL ``Writer`` that evicts the
lowest-priority items of a full buffer, and :class:`RewardTDReplayBuffer` a
``TensorDictReplayBuffer`` under which ``update_tensordict_priority`` reaches the sampler. They
work in any TorchRL project (see ``examples/reward_td_dqn.py`` and ``docs/replay.md``); the
paper's baselines are TorchRL's ``PrioritizedSampler`` (α = 0.6) and ``RandomSampler``.
"""

from uavswarm.replay.buffer import RewardTDReplayBuffer
from uavswarm.replay.sampler import RewardTDPrioritizedSampler
from uavswarm.replay.writer import ForgettingWriter

__all__ = ["RewardTDPrioritizedSampler", "ForgettingWriter", "RewardTDReplayBuffer"]
