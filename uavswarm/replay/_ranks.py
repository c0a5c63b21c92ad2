"""Exact, incrementally maintained descending ranks of a multiset of per-slot priorities.

This is the engine under :class:`uavswarm.replay.RewardTDPrioritizedSampler`: eq. 23 needs the
rank of every stored item by TD priority and by reward priority after every priority update,
and a full re-sort per training step costs about 11x TorchRL's segment-tree PER. Here a batch
of ``K`` changed slots costs ``O(N)`` cheap sequential tensor passes (a bincount/cumsum over
ranks and one gather) plus ``O(K log N)`` searches, with no sort of the ``N`` items.

Ranks are "competition" (min) ranks: ``rank(i) = 1 + #{j : v_j > v_i}``. The largest value has
rank 1, equal values share a rank, and the rank of an item does not depend on slot order or
insertion history (it is a pure function of the stored multiset), which keeps checkpoints
exact and makes the ranks easy to verify against ``scipy.stats.rankdata(-v, method="min")``.

The update rule. When the removed multiset ``O`` (old values of changed slots) is replaced by
the inserted multiset ``W``, an untouched item of old rank ``k`` gets the new rank
``k - #{o in O: rank(o) < k} + #{w in W: e(w) < k}`` with ``e(w) = #{old j: v_j >= w}``; both
counts depend on ``k`` alone, so one cumulative sum over ``k = 1..n`` gives a monotone map
``M`` and the new ranks are ``M[rank]``. A changed slot gets
``1 + (g(w) - #{o > w}) + #{w' in W: w' > w}`` with ``g(w) = #{old j: v_j > w}``. ``g`` and
``e`` come from a sorted snapshot of the multiset plus small sorted chunks of the values
added and removed since, folded back into the snapshot every few updates.
"""

from __future__ import annotations

import torch

__all__ = ["IncrementalRanks", "exact_ranks"]


def exact_ranks(values: torch.Tensor) -> torch.Tensor:
    """Competition ranks (rank 1 = largest, ties share the smallest rank) by one full sort.

    The ``O(n log n)`` reference used to (re)initialize :class:`IncrementalRanks`.

    Args:
        values: ``(n,)`` float tensor.

    Returns:
        ``(n,)`` int32 tensor of ranks in ``[1, n]``.

    Examples:
        >>> exact_ranks(torch.tensor([0.5, 2.0, 0.5, -1.0]))
        tensor([2, 1, 2, 4], dtype=torch.int32)
    """
    ascending = values.sort().values
    n_greater = values.numel() - torch.searchsorted(ascending, values, right=True)
    return (n_greater + 1).to(torch.int32)


class IncrementalRanks:
    """Per-slot float32 values with exact descending competition ranks, updated in place.

    Slots are ``0..capacity-1``; a slot is either empty or holds one value. Empty slots carry
    a dummy rank that stays inside ``[1, n]`` and must be masked out by the caller.

    Args:
        capacity: number of slots.
        device: where the tensors live.
        fold_every: fold the added/removed chunks into the sorted snapshot after this many
            updates (a speed knob; results are exact for any value).

    Examples:
        >>> ranks = IncrementalRanks(4)
        >>> ranks.replace(torch.tensor([0, 1, 2]), torch.tensor([0.1, 0.7, 0.3]))
        >>> ranks.rank[:3]
        tensor([3, 1, 2], dtype=torch.int32)
        >>> ranks.replace(torch.tensor([1]), torch.tensor([0.0]))
        >>> ranks.rank[:3]
        tensor([1, 3, 2], dtype=torch.int32)
    """

    def __init__(self, capacity: int, device: torch.device | str | None = None, fold_every: int = 4):
        self.capacity = int(capacity)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.fold_every = int(fold_every)
        self.values = torch.zeros(self.capacity, dtype=torch.float32, device=self.device)
        self.rank = torch.ones(self.capacity, dtype=torch.int32, device=self.device)
        self.occupied = torch.zeros(self.capacity, dtype=torch.bool, device=self.device)
        self.n = 0  # number of occupied slots
        self.hi = 0  # 1 + highest slot ever written: every tensor pass runs on [:hi]
        # Scratch for the rank map M over old ranks 0..n+1 (int32, reused to avoid allocations).
        self._diff = torch.empty(self.capacity + 2, dtype=torch.int32, device=self.device)
        self._snapshot = torch.empty(0, dtype=torch.float32, device=self.device)
        self._added: list[torch.Tensor] = []
        self._removed: list[torch.Tensor] = []

    # -- multiset counts -------------------------------------------------------------------
    def _count_greater(self, w: torch.Tensor, *, strict: bool) -> torch.Tensor:
        """``#{stored v > w}`` (strict) or ``#{stored v >= w}``, exact, for a batch ``w``."""
        right = strict  # searchsorted(right=True) counts v <= w, right=False counts v < w
        count = self._snapshot.numel() - torch.searchsorted(self._snapshot, w, right=right)
        for chunk in self._added:
            count += chunk.numel() - torch.searchsorted(chunk, w, right=right)
        for chunk in self._removed:
            count -= chunk.numel() - torch.searchsorted(chunk, w, right=right)
        return count

    def _fold(self) -> None:
        """Rebuild the sorted snapshot from the (exact) ranks; drop the chunks."""
        hi = self.hi
        occupied = self.occupied[:hi]
        # An item of rank k sits at descending position k-1; ties leave +inf holes after it,
        # which a running minimum fills with the tied value (the multiset, sorted descending).
        descending = torch.full((self.n,), float("inf"), dtype=torch.float32, device=self.device)
        if self.n:
            pos = (self.rank[:hi][occupied] - 1).long()
            descending.index_put_((pos,), self.values[:hi][occupied])
            descending = descending.cummin(0).values
        self._snapshot = descending.flip(0)
        self._added.clear()
        self._removed.clear()

    # -- updates -----------------------------------------------------------------------------
    @torch.no_grad()
    def replace(self, slots: torch.Tensor, new_values: torch.Tensor) -> None:
        """Set ``values[slots] = new_values`` (filling empty slots) and update every rank.

        Args:
            slots: ``(K,)`` int64, **unique** slot indices.
            new_values: ``(K,)`` float32 finite values.
        """
        if slots.numel() == 0:
            return
        was_occupied = self.occupied[slots]
        removed_slots = slots[was_occupied]
        old_values = self.values[removed_slots]
        old_ranks = self.rank[removed_slots]
        n_old = self.n
        n_new = n_old - removed_slots.numel() + slots.numel()
        self.hi = max(self.hi, int(slots.max()) + 1)
        hi = self.hi

        new_sorted = new_values.sort().values
        old_sorted = old_values.sort().values
        if n_old:
            n_greater_old = self._count_greater(new_values, strict=True)  # g(w)
            n_greater_eq_old = self._count_greater(new_values, strict=False)  # e(w)
            # Rank map over old ranks k = 1..n_old: M[k] = k - #{rank(o) < k} + #{e(w) < k}.
            diff = self._diff[: n_old + 2]
            diff.fill_(1)
            diff[0] = 0
            ones = torch.ones(1, dtype=torch.int32, device=self.device)
            diff.index_add_(0, (old_ranks + 1).long(), ones.expand(old_ranks.numel()), alpha=-1)
            diff.index_add_(0, n_greater_eq_old + 1, ones.expand(new_values.numel()))
            rank_map = diff.cumsum(0, dtype=torch.int32)
            self.rank[:hi] = rank_map.index_select(0, self.rank[:hi])
            if self.n < hi:
                # Empty slots below hi (rare: writers fill slots in order) keep a dummy rank 1
                # so that it always indexes inside the next rank map.
                self.rank[:hi].masked_fill_(~self.occupied[:hi], 1)
            n_old_above = old_sorted.numel() - torch.searchsorted(old_sorted, new_values, right=True)
        else:
            n_greater_old = torch.zeros_like(slots)
            n_old_above = torch.zeros_like(slots)
        n_new_above = new_sorted.numel() - torch.searchsorted(new_sorted, new_values, right=True)
        self.rank[slots] = (1 + n_greater_old - n_old_above + n_new_above).to(torch.int32)
        self.values[slots] = new_values
        self.occupied[slots] = True
        self.n = n_new

        self._added.append(new_sorted)
        if old_sorted.numel():
            self._removed.append(old_sorted)
        if len(self._added) >= self.fold_every:
            self._fold()

    def reset_from_values(self, values: torch.Tensor, occupied: torch.Tensor) -> None:
        """Load a full state (e.g. from a checkpoint) and recompute all ranks by one sort."""
        self.values.copy_(values.to(self.device, torch.float32))
        self.occupied.copy_(occupied.to(self.device, torch.bool))
        self.n = int(self.occupied.sum())
        nonzero = self.occupied.nonzero()
        self.hi = int(nonzero.max()) + 1 if self.n else 0
        self.rank.fill_(1)
        if self.n:
            self.rank[self.occupied] = exact_ranks(self.values[self.occupied])
        self._fold()

    def clear(self) -> None:
        """Empty every slot."""
        self.values.zero_()
        self.rank.fill_(1)
        self.occupied.zero_()
        self.n = 0
        self.hi = 0
        self._fold()

    def max_value(self) -> float | None:
        """The largest stored value, or ``None`` when empty."""
        if not self.n:
            return None
        hi = self.hi
        return float(torch.where(self.occupied[:hi], self.values[:hi], float("-inf")).max())

    def nbytes(self) -> int:
        """Bytes held by the per-slot tensors and the snapshot/chunks (for the memory report)."""
        tensors = [self.values, self.rank, self.occupied, self._diff, self._snapshot, *self._added, *self._removed]
        return sum(t.numel() * t.element_size() for t in tensors)
