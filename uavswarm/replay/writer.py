"""Eviction by lowest sampling priority when the buffer is full (paper §4.3.2, end).

The paper removes experiences "in order of sampling replay priority from smallest to
largest" once the replay buffer is at capacity, instead of first-in-first-out. This
:class:`~torchrl.data.replay_buffers.Writer` does exactly that for any TorchRL buffer whose
sampler can rank its items (:class:`~uavswarm.replay.RewardTDPrioritizedSampler`): while the
storage has room it fills slots in order like ``RoundRobinWriter``; once full, each write
goes to the slot whose item currently has the lowest sampling probability ``p'`` (forgotten
items first, the oldest first among equals). The FIFO ablation is TorchRL's own
``RoundRobinWriter``/``TensorDictRoundRobinWriter``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import is_tensor_collection
from torch.utils._pytree import tree_leaves, tree_map
from torchrl.data.replay_buffers.writers import RoundRobinWriter

__all__ = ["ForgettingWriter"]


class ForgettingWriter(RoundRobinWriter):
    """Writer that, when the storage is full, overwrites the lowest-priority items first.

    Args:
        sampler: the sampler that ranks the stored items (anything with an
            ``eviction_order(k, storage)`` method, i.e.
            :class:`~uavswarm.replay.RewardTDPrioritizedSampler`). May be left ``None`` and
            bound later with :meth:`bind`; :class:`~uavswarm.replay.RewardTDReplayBuffer`
            binds its own sampler automatically.

    Keyword Args:
        compilable: as for ``RoundRobinWriter``.
        track_generations: as for ``RoundRobinWriter`` (stamp each slot on every write).

    A batch larger than the capacity keeps its last ``capacity`` items (as round-robin
    writing does). Slots are written in this order: free slots first (ascending), then the
    victims, lowest priority first. A slot is free until this writer has written it (a
    ``TensorStorage`` built on preallocated data counts as empty), which its ``state_dict`` and
    ``dumps`` keep.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler
        >>> sampler = RewardTDPrioritizedSampler(4, rho=1.0)  # rank by reward only
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(4), sampler=sampler, writer=ForgettingWriter(sampler))
        >>> rb.extend(TensorDict({"reward": torch.tensor([3.0, 1.0, 4.0, 2.0])}, [4]))
        tensor([0, 1, 2, 3])
        >>> rb.extend(TensorDict({"reward": torch.tensor([9.0])}, [1]))  # evicts reward 1.0
        tensor([1])
    """

    def __init__(self, sampler: Any = None, *, compilable: bool = False, track_generations: bool = False) -> None:
        super().__init__(compilable=compilable, track_generations=track_generations)
        self._sampler = None
        self._filled = 0  # slots 0.._filled-1 have been written since the storage was empty
        if sampler is not None:
            self.bind(sampler)

    def bind(self, sampler: Any) -> None:
        """Use ``sampler``'s priorities to choose victims."""
        if not callable(getattr(sampler, "eviction_order", None)):
            raise TypeError(
                f"ForgettingWriter needs a sampler with eviction_order(k, storage) "
                f"(e.g. RewardTDPrioritizedSampler), got {type(sampler).__name__}"
            )
        self._sampler = sampler

    @property
    def sampler(self) -> Any:
        return self._sampler

    def _slots_for(self, batch_size: int) -> torch.Tensor:
        """Free slots in order, then the lowest-priority victims, for ``batch_size`` writes."""
        storage = self._storage
        capacity = storage.max_size
        filled = self._filled
        n_free = min(batch_size, capacity - filled)
        free = torch.arange(filled, filled + n_free, dtype=torch.long)
        self._filled = filled + n_free
        n_evict = batch_size - n_free
        if n_evict == 0:
            return free
        if self._sampler is None:
            raise RuntimeError(
                "ForgettingWriter has no sampler to rank the items: pass ForgettingWriter(sampler) "
                "or use RewardTDReplayBuffer"
            )
        victims = self._sampler.eviction_order(n_evict, storage).to(torch.long).cpu()
        return torch.cat([free, victims])

    def add(self, data: Any) -> int:
        index = int(self._slots_for(1)[0])
        self._write_count += 1
        self._storage.set(index, data)
        self._bump_generation(index, data)
        self._cursor = self._filled % self._storage.max_size
        self._mark_update_entities(index)
        return index

    def extend(self, data: Sequence) -> torch.Tensor:
        if is_tensor_collection(data) or isinstance(data, torch.Tensor) or isinstance(data, list):
            batch_size = len(data)
        else:
            batch_size = len(tree_leaves(data)[0])
        if batch_size == 0:
            raise RuntimeError(f"Expected at least one element in extend. Got {data=}")
        capacity = self._storage.max_size
        if batch_size > capacity:
            data = data[-capacity:] if not isinstance(data, tuple) else tree_map(lambda x: x[-capacity:], data)
            batch_size = capacity
        index = self._slots_for(batch_size)
        device = getattr(data, "device", None)
        if device is not None:
            index = index.to(device)
        self._write_count += batch_size
        self._storage.set(index, data)
        self._bump_generation(index, data)
        self._cursor = self._filled % capacity
        self._mark_update_entities(index)
        return index

    def _empty(self, empty_write_count: bool = True) -> None:
        super()._empty(empty_write_count=empty_write_count)
        self._filled = 0

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "_filled": self._filled}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        super().load_state_dict(state_dict)
        filled = state_dict.get("_filled")  # older checkpoints: as many as the storage holds
        self._filled = int(filled) if filled is not None else (len(self._storage) if self._storage is not None else 0)

    def dumps(self, path) -> None:
        super().dumps(path)
        (Path(path).absolute() / "forgetting_writer.json").write_text(json.dumps({"filled": self._filled}))

    def loads(self, path) -> None:
        super().loads(path)
        extra = Path(path).absolute() / "forgetting_writer.json"
        self._filled = json.loads(extra.read_text())["filled"] if extra.exists() else len(self._storage)

    def __repr__(self) -> str:
        sampler = type(self._sampler).__name__ if self._sampler else None
        return f"{type(self).__name__}(sampler={sampler}, filled={self._filled})"
