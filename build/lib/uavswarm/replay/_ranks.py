"""Exact, incrementally maintained descending ranks of a multiset of per-slot priorities.

This is the engine under :class:`uavswarm.replay.RewardTDPrioritizedSampler`: eq. 23 needs the
rank of every stored item by TD priority and by reward priority after every priority update,
and a full re-sort per training step costs about 25x TorchRL's segment-tree PER. Here a batch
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

__all__ = ["IncrementalRanks", "exact_ranks", "descending_key"]


def descending_key(values: torch.Tensor, positive: bool = False) -> torch.Tensor:
    """An ``int32`` key whose ascending order is the descending order of finite float32 ``values``.

    Equal values get equal keys (``-0.0`` and ``0.0`` included), so ties stay ties. Sorting the
    key uses torch's integer radix sort (about 9x faster than a float sort of 100k items on CPU).

    Args:
        values: ``(n,)`` float32 tensor of finite values.
        positive: the caller guarantees ``values > 0`` (one pass instead of four).

    Returns:
        ``(n,)`` int32 tensor.

    Examples:
        >>> v = torch.tensor([0.5, -2.0, 3.0, 0.5, -0.0, 0.0])
        >>> torch.argsort(descending_key(v), stable=True).tolist()
        [2, 0, 3, 4, 5, 1]
    """
    if positive:  # positive floats order like their bit patterns
        return values.view(torch.int32).bitwise_not()
    bits = (values + 0.0).view(torch.int32)  # + 0.0 turns -0.0 into 0.0
    # IEEE-754: non-negative floats order like their bit patterns; negative ones in reverse.
    ascending = torch.where(bits < 0, bits ^ 0x7FFFFFFF, bits)
    return ascending.bitwise_not_()  # ~x = -x - 1: strictly decreasing, no overflow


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
        scratch: optional ``int32`` tensor of at least ``capacity + 2`` elements used as
            working memory (two engines of one sampler share one).

    Examples:
        >>> ranks = IncrementalRanks(4)
        >>> ranks.replace(torch.tensor([0, 1, 2]), torch.tensor([0.1, 0.7, 0.3]))
        >>> ranks.rank[:3]
        tensor([3, 1, 2], dtype=torch.int32)
        >>> ranks.replace(torch.tensor([1]), torch.tensor([0.0]))
        >>> ranks.rank[:3]
        tensor([2, 3, 1], dtype=torch.int32)
    """

    def __init__(
        self,
        capacity: int,
        device: torch.device | str | None = None,
        fold_every: int = 2,
        scratch: torch.Tensor | None = None,
    ):
        self.capacity = int(capacity)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.fold_every = int(fold_every)
        self.values = torch.zeros(self.capacity, dtype=torch.float32, device=self.device)
        self.rank = torch.ones(self.capacity, dtype=torch.int32, device=self.device)
        # Same shape; slots at or beyond hi hold 1 in both (the gather output of replace()).
        self._rank_spare = torch.ones(self.capacity, dtype=torch.int32, device=self.device)
        self.occupied = torch.zeros(self.capacity, dtype=torch.bool, device=self.device)
        self.n = 0  # number of occupied slots
        self.hi = 0  # 1 + highest slot ever written: every tensor pass runs on [:hi]
        if scratch is None:
            scratch = torch.empty(self.capacity + 2, dtype=torch.int32, device=self.device)
        if scratch.dtype != torch.int32 or scratch.numel() < self.capacity + 2:
            raise ValueError("scratch must be an int32 tensor of at least capacity + 2 elements")
        self._diff = scratch  # the rank map M over old ranks 0..n+1
        self._snapshot = torch.empty(0, dtype=torch.float32, device=self.device)
        self._snapshot_stale = False  # set by rerank(): the snapshot is rebuilt before the next replace()
        self._added: list[torch.Tensor] = []
        self._removed: list[torch.Tensor] = []
        self._neg_inf = torch.tensor(float("-inf"), device=self.device)
        self._one = torch.ones(1, dtype=torch.int32, device=self.device)

    # -- multiset counts -------------------------------------------------------------------
    def _count_greater(self, w_sorted: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(#{v > w}, #{v >= w})`` over the stored multiset for an ascending batch ``w``.

        ``#{v >= w} = #{v > prev(w)}`` with ``prev`` the next float below ``w`` (values are
        finite), so one ``searchsorted`` per sorted piece answers both counts.
        """
        k = w_sorted.numel()
        queries = torch.cat([w_sorted, torch.nextafter(w_sorted, self._neg_inf)])
        count = self._snapshot.numel() - torch.searchsorted(self._snapshot, queries, right=True)
        for chunk in self._added:
            count += chunk.numel() - torch.searchsorted(chunk, queries, right=True)
        for chunk in self._removed:
            count -= chunk.numel() - torch.searchsorted(chunk, queries, right=True)
        return count[:k], count[k:]

    def _fold(self) -> None:
        """Rebuild the sorted snapshot from the (exact) ranks; drop the chunks."""
        hi, n = self.hi, self.n
        # An item of rank k sits at descending position k-1; ties leave +inf holes after it,
        # which a running minimum fills with the tied value (the multiset, sorted descending).
        descending = torch.full((n,), float("inf"), dtype=torch.float32, device=self.device)
        if n:
            if n == hi:  # every slot below hi is occupied: no masking pass (the usual case)
                pos, values = (self.rank[:hi] - 1).long(), self.values[:hi]
            else:
                occupied = self.occupied[:hi]
                pos, values = (self.rank[:hi][occupied] - 1).long(), self.values[:hi][occupied]
            descending.scatter_(0, pos, values)
            descending = descending.cummin(0).values
        self._snapshot = descending.flip(0)
        self._snapshot_stale = False
        self._added.clear()
        self._removed.clear()

    @torch.no_grad()
    def rerank(self, positive: bool = False) -> None:
        """Recompute every rank from :attr:`values` by one integer radix sort.

        For callers that wrote :attr:`values` directly (the sampler's ``refresh_every > 1``
        mode): ``O(n)`` passes plus one sort, cheaper than :meth:`replace` once more than a few
        thousand slots changed. The sorted snapshot is rebuilt lazily, at the next
        :meth:`replace`.

        Args:
            positive: the caller guarantees that every stored value is ``> 0`` (a faster key).
        """
        hi, n = self.hi, self.n
        self._added.clear()
        self._removed.clear()
        self._snapshot_stale = True
        if n == 0:
            return
        if n == hi:  # every slot below hi is occupied (the usual case)
            slots, values = None, self.values[:hi]
        else:
            slots = self.occupied[:hi].nonzero().squeeze(1)
            values = self.values.index_select(0, slots)
        key, order = descending_key(values, positive).sort()
        # Competition rank = 1 + position of the first item of the item's tie group.
        first = torch.empty(n, dtype=torch.bool, device=self.device)
        first[:1] = True
        torch.ne(key[1:], key[:-1], out=first[1:])
        position = torch.arange(1, n + 1, dtype=torch.int32, device=self.device)
        rank = position.masked_fill_(~first, 0).cummax(0).values
        if slots is None:
            self.rank[:hi].scatter_(0, order, rank)
        else:
            self.rank[:hi].fill_(1)  # dummy rank of the empty slots
            self.rank.scatter_(0, slots.index_select(0, order), rank)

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
        if self._snapshot_stale:
            self._fold()
        new_sorted, order = new_values.sort()
        slots = slots[order]
        was_occupied = self.occupied[slots]
        all_occupied = bool(was_occupied.all())
        removed_slots = slots if all_occupied else slots[was_occupied]
        old_values = self.values[removed_slots]
        old_ranks = self.rank[removed_slots]
        n_old = self.n
        n_new = n_old - removed_slots.numel() + slots.numel()
        self.hi = max(self.hi, int(slots.max()) + 1)
        hi = self.hi

        old_sorted = old_values.sort().values
        k = new_sorted.numel()
        # Among the new values, #{w' > w} for each (ascending, so ties resolved by searchsorted).
        n_new_above = k - torch.searchsorted(new_sorted, new_sorted, right=True)
        if n_old:
            n_greater_old, n_greater_eq_old = self._count_greater(new_sorted)  # g(w), e(w)
            # Rank map over old ranks k = 1..n_old: M[k] = k - #{rank(o) < k} + #{e(w) < k}.
            diff = self._diff[: n_old + 2]
            diff.fill_(1)
            diff[0] = 0
            one = self._one.expand(max(old_ranks.numel(), k))
            diff.index_add_(0, old_ranks + 1, one[: old_ranks.numel()], alpha=-1)
            diff.index_add_(0, n_greater_eq_old + 1, one[:k])
            rank_map = diff.cumsum_(0)
            # Gather into the spare buffer and swap (no copy, no allocation of n items).
            torch.index_select(rank_map, 0, self.rank[:hi], out=self._rank_spare[:hi])
            self.rank, self._rank_spare = self._rank_spare, self.rank
            if n_old < hi:
                # Empty slots below hi (rare: writers fill slots in order) keep a dummy rank 1
                # so that it always indexes inside the next rank map.
                self.rank[:hi].masked_fill_(~self.occupied[:hi], 1)
            n_old_above = old_sorted.numel() - torch.searchsorted(old_sorted, new_sorted, right=True)
            new_rank = 1 + n_greater_old - n_old_above + n_new_above
        else:
            new_rank = 1 + n_new_above
        self.rank[slots] = new_rank.to(torch.int32)
        self.values[slots] = new_sorted
        if not all_occupied:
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
        self._rank_spare.fill_(1)
        if self.n:
            self.rank[self.occupied] = exact_ranks(self.values[self.occupied])
        self._fold()

    def clear(self) -> None:
        """Empty every slot."""
        self.values.zero_()
        self.rank.fill_(1)
        self._rank_spare.fill_(1)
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
        """Bytes held by the per-slot tensors and the snapshot/chunks (scratch excluded)."""
        tensors = [self.values, self.rank, self._rank_spare, self.occupied, self._snapshot, *self._added, *self._removed]
        return sum(t.numel() * t.element_size() for t in tensors)
