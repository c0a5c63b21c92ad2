"""A ``TensorDictReplayBuffer`` for the Reward-TD sampler: several priority keys, |·| first.

TorchRL's own ``TensorDictReplayBuffer`` hands ``update_tensordict_priority(batch)`` to the
sampler (ours registers as a ``PrioritizedSampler``) with one priority key, reduced by the mean
over trailing dimensions. This subclass keeps TorchRL's call path and adds what multi-agent
recipes need: several priority keys (one per agent group, e.g.
``[("detect", "td_error"), ("attack", "td_error")]``), ``|·|`` before the mean, a batch without
any priority key left as it is (instead of TorchRL's reset to the default priority), and a
:class:`~uavswarm.replay.ForgettingWriter` bound to the sampler. With any other sampler it
behaves exactly like its parent, so PER and uniform baselines use the same class.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data.replay_buffers import TensorDictReplayBuffer

from uavswarm.replay.sampler import NestedKey, RewardTDPrioritizedSampler, _as_key_list
from uavswarm.replay.writer import ForgettingWriter

__all__ = ["RewardTDReplayBuffer"]


class RewardTDReplayBuffer(TensorDictReplayBuffer):
    """``TensorDictReplayBuffer`` that hands :class:`RewardTDPrioritizedSampler` several TD keys, ``|·|`` first.

    Keyword Args:
        priority_key: nested key of the TD error a loss writes (default ``"td_error"``), or a
            list of keys (e.g. one per agent group). Each key's tensor is reduced to one value
            per transition by ``|·|`` and the mean over its trailing (agent) dimensions; several
            keys are averaged.
        **kwargs: as for ``TensorDictReplayBuffer`` (``storage``, ``sampler``, ``writer``,
            ``batch_size``, ``generator``, ...).

    With :class:`RewardTDPrioritizedSampler`, :meth:`extend` gives written items that carry a
    priority key that TD priority (others get the sampler's default), and
    :meth:`update_tensordict_priority` reads ``"index"`` and the priority key(s) of a sampled
    batch after a loss wrote them; a batch without any priority key is ignored.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage
        >>> from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler, RewardTDReplayBuffer
        >>> rb = RewardTDReplayBuffer(
        ...     storage=LazyTensorStorage(1000),
        ...     sampler=RewardTDPrioritizedSampler(1000, reward_key=("next", "reward")),
        ...     writer=ForgettingWriter(),  # bound to the sampler by the buffer
        ...     batch_size=32,
        ... )
        >>> data = TensorDict({"obs": torch.randn(64, 4), ("next", "reward"): torch.randn(64, 1)}, [64])
        >>> _ = rb.extend(data)
        >>> batch = rb.sample()
        >>> batch["td_error"] = torch.rand(32)  # what DQNLoss/DDPGLoss write in place
        >>> rb.update_tensordict_priority(batch)
    """

    def __init__(self, *, priority_key: NestedKey | Sequence[NestedKey] = "td_error", **kwargs) -> None:
        self._priority_keys = _as_key_list(priority_key)
        super().__init__(priority_key=priority_key, **kwargs)
        if self._initialized:
            self._bind_writer()

    def _init(self) -> None:
        super()._init()
        self._bind_writer()

    def _bind_writer(self) -> None:
        writer = getattr(self, "_writer", None)
        if isinstance(writer, ForgettingWriter) and writer.sampler is None:
            writer.bind(self._sampler)

    def _reward_td(self) -> bool:
        return isinstance(self._sampler, RewardTDPrioritizedSampler)

    def _td_priority(self, data: TensorDictBase) -> torch.Tensor | None:
        """One TD priority per transition from the priority key(s), or None if absent."""
        batch = data.shape[0] if data.ndim else 1
        per_key = []
        for key in self._priority_keys:
            value = data.get(key, None)
            if value is not None:
                per_key.append(value.detach().reshape(batch, -1).abs().to(torch.float32).mean(1))
        if not per_key:
            return None
        return torch.stack(per_key).mean(0)

    def update_tensordict_priority(self, data: TensorDictBase) -> None:
        """Read the TD error(s) and ``"index"`` from ``data`` and update the sampler.

        With a sampler other than :class:`RewardTDPrioritizedSampler` this is TorchRL's method.
        """
        if not self._reward_td():
            return super().update_tensordict_priority(data)
        if not self._initialized:
            self._init()
        priority = self._td_priority(data)
        if priority is None:
            return None  # no TD information yet: new items keep the default TD priority
        index = data.get("index")
        index = index.reshape(data.shape[0] if data.ndim else 1, -1)[:, 0]
        return self.update_priority(index, priority)

    def extend(self, tensordicts: TensorDictBase, *, update_priority: bool | None = None) -> torch.Tensor:
        if not self._reward_td():
            return super().extend(tensordicts, update_priority=update_priority)
        index = super().extend(tensordicts, update_priority=False)
        if update_priority is not False:
            # Written data that carry a TD error enter with it (as with TorchRL's PER). The
            # returned indices are used: the parent sets "index" on a transformed copy.
            priority = self._td_priority(tensordicts)
            if priority is not None:
                self.update_priority(index, priority)
        return index
