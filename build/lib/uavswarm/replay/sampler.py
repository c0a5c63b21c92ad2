"""The Reward-TD prioritized sampler with forgetting (paper §4.3, eq. 21–26, Algorithm 2).

This is the replay layer's core: a :class:`torchrl.data.replay_buffers.Sampler` that any
TorchRL buffer (``ReplayBuffer``, ``TensorDictReplayBuffer``, our
:class:`~uavswarm.replay.RewardTDReplayBuffer`) can use in place of ``PrioritizedSampler``.
It ranks every stored transition twice — by TD priority ``|δ| + ε`` (eq. 21) and by reward
priority ``r + ε`` (eq. 22) — combines the ranks (eq. 23), turns them into priorities
``(1/rank_C)^η`` (eq. 24) and probabilities (eq. 25), and zeroes the probability of any item
sampled more than ``ψ`` times (eq. 26). Rewards are read from the stored data when items are
written; TD errors arrive through ``update_priority`` exactly as for TorchRL's PER. The ranks
are exact after every update and maintained incrementally (see :mod:`uavswarm.replay._ranks`):
a sample + update cycle costs ``O(n)`` vectorized passes plus ``O(B log n)`` instead of a full
sort (measured figures against TorchRL's C++ PER: ``docs/replay.md``); ``refresh_every=k``
trades a delay of the TD updates by at most ``k - 1`` calls for ``O(B log n)`` cycles between
refreshes (one radix-sort re-rank every ``k`` calls), with forgetting still exact.
"""

from __future__ import annotations

import math
import numbers
import weakref
from pathlib import Path
from typing import Any, Literal, Sequence

import torch
from tensordict import is_tensor_collection
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.data.replay_buffers.storages import Storage

from uavswarm.config import ConfigError, check_choice, check_range
from uavswarm.replay._ranks import IncrementalRanks

__all__ = ["RewardTDPrioritizedSampler"]

NestedKey = str | tuple[str, ...]

# float32 represents every integer rank exactly up to 2**24.
_MAX_CAPACITY = 2**24
_STATE_FILE = "reward_td_sampler.pt"
# Items per block of the two-level inverse-CDF draw (block sums, then a scan inside one block).
_BLOCK = 32


def _check_real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or math.isnan(value):
        raise ConfigError(f"{name}={value!r} must be a real number")
    return float(value)


def _as_key_list(reward_key: NestedKey | Sequence[NestedKey]) -> list[NestedKey]:
    """One nested key (``"reward"``, ``("next", "reward")``) or a list of them."""
    if isinstance(reward_key, str):
        return [reward_key]
    if isinstance(reward_key, tuple) and reward_key and all(isinstance(k, str) for k in reward_key):
        return [reward_key]
    if isinstance(reward_key, list) and reward_key:
        keys = []
        for key in reward_key:
            keys.extend(_as_key_list(key) if not isinstance(key, list) else [None])
        if all(k is not None for k in keys):
            return keys
    raise ConfigError(
        f"reward_key={reward_key!r} must be a key (str or tuple of str) or a non-empty list of keys"
    )


class RewardTDPrioritizedSampler(Sampler):
    r"""Reward-TD prioritized sampling with a forgetting threshold (paper eq. 21–26).

    For the ``n`` items in storage:

    * ``P_T(i) = |δ_i| + ε`` (eq. 21) and ``P_r(i) = r_i + ε`` (eq. 22);
    * ``rank_T``, ``rank_r``: descending competition ranks, ``rank(i) = 1 + #{j: P(j) > P(i)}``
      — rank 1 is the largest, equal priorities share the smallest rank, slot order and
      insertion history never matter (deterministic tie-breaking by construction);
    * ``rank_C = ρ·rank_r + (1−ρ)·rank_T`` (eq. 23), ``P_C = (1/rank_C)^η`` (eq. 24);
    * ``p_i ∝ P_C(i)`` if ``m_i ≤ ψ`` else ``0`` (eq. 25–26), ``m_i`` = times item ``i`` was
      drawn since it was written. Ranks are taken over all stored items, forgotten ones
      included (as in the paper, eq. 26 zeroes ``p_i`` after eq. 25); the remaining mass is
      renormalized for drawing. A batch is drawn i.i.d. (with replacement, like TorchRL's
      PER) from the distribution as it stands when :meth:`sample` is called; the counts of
      the drawn items are then increased, so an item is eligible in a batch iff ``m_i ≤ ψ``
      before that batch.

    Rewards are read from the stored data the first time the sampler touches newly written
    items (``sample``, ``update_priority``, eviction); a list of reward keys, or rewards with
    extra (agent) dimensions, are averaged: mean over each key's trailing dimensions, then mean
    over keys. New items enter with ``P_T`` equal to the current maximum stored ``P_T``
    (``1 + ε`` in an empty buffer), as in PER, so each is drawn soon. TD priorities given to
    :meth:`update_priority` are aggregated the same way (``|·|`` first, then the mean over
    trailing dimensions). TorchRL's DQN/DDPG losses write ``δ²`` as ``"td_error"``; ranks are
    invariant under that monotone map for one value per transition.

    When every stored item is forgotten, ``when_all_forgotten="reset"`` (default) starts a new
    round: all counts ``m_i`` are set to 0 and sampling goes on; ``"raise"`` raises a
    ``RuntimeError`` instead (and :meth:`can_sample` turns ``False``) until new data arrive.

    Importance weights (``beta`` not ``None``) follow TorchRL's ``PrioritizedSampler``:
    ``w_i = (p_i / min_j p_j)^{-β}`` over the sampleable items, i.e.
    ``(rank_C(i) / max_j rank_C(j))^{η·β}``, returned as ``info["priority_weight"]`` so that
    ``DQNLoss``/``DDPGLoss`` weight their losses.

    Staleness. With ``refresh_every=1`` (default) every TD update is reflected in the very
    next draw: the distribution is exactly eq. 25–26 of the current priorities. With
    ``refresh_every=k > 1`` only the TD ranks lag: the TD updates of up to ``k - 1``
    :meth:`update_priority` calls may wait (they are applied together, at the first
    :meth:`sample` after the ``k``-th call, and at once on any write, eviction or
    :meth:`refresh`; a checkpoint keeps them pending), so a TD update is missing from at most
    ``k - 1`` draws. Draws in between follow eq. 25 of the ranks as of the last refresh.
    Forgetting (eq. 26) stays exact (an item forgotten since the refresh is rejected and
    redrawn), as do new writes (a refresh at once), the importance weights (of the same
    distribution) and the all-forgotten rule. The refresh re-ranks all items by one radix
    sort; between refreshes a cycle costs one binary search per draw and no ``O(n)`` pass.

    Args:
        max_capacity: number of storage slots (the storage's ``max_size``), at most ``2**24``.

    Keyword Args:
        rho: ρ in ``[0, 1]``, weight of the reward rank (Table 3: 0.4). ``0`` = TD only.
        eta: η ≥ 0, priority exponent (Table 3: 1). ``0`` = uniform over unforgotten items.
        eps: ε > 0 added to both priorities (Table 3: 1e-4).
        psi: ψ ≥ 0, forgetting threshold on the sample count (Table 3: 10); ``math.inf``
            disables forgetting.
        beta: importance-sampling exponent ≥ 0, or ``None`` (default) for no weights.
        reward_key: nested key of the reward in the stored data, e.g. ``"reward"``,
            ``("next", "reward")``, ``("next", "attack", "reward")``, or a list of such keys.
        when_all_forgotten: ``"reset"`` or ``"raise"`` (see above).
        refresh_every: apply TD updates every this many :meth:`update_priority` calls
            (see Staleness; ``1`` = exact; ``docs/replay.md`` has the speed of each ``k``).
        device: device of the sampler's tensors (default CPU; use the storage's device).
        fold_every: speed knob of the rank engine; results do not depend on it.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from uavswarm.replay import RewardTDPrioritizedSampler
        >>> sampler = RewardTDPrioritizedSampler(100, psi=5, beta=0.4)
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(100), sampler=sampler, batch_size=8)
        >>> rb.extend(TensorDict({"obs": torch.randn(10, 3), "reward": torch.arange(10.)}, [10]))
        tensor([0, 1, 2, 3, 4, 5, 6, 7, 8, 9])
        >>> batch, info = rb.sample(return_info=True)
        >>> sorted(info)
        ['index', 'priority_weight']
        >>> rb.update_priority(info["index"], torch.rand(8))  # |δ| of the sampled items
        >>> round(sampler.probabilities().sum().item(), 6)
        1.0
    """

    reduction = "mean"  # read by TensorDictReplayBuffer when it reduces priorities itself

    def __init__(
        self,
        max_capacity: int,
        *,
        rho: float = 0.4,
        eta: float = 1.0,
        eps: float = 1e-4,
        psi: float = 10,
        beta: float | None = None,
        reward_key: NestedKey | Sequence[NestedKey] = "reward",
        when_all_forgotten: Literal["reset", "raise"] = "reset",
        refresh_every: int = 1,
        device: torch.device | str | None = None,
        fold_every: int = 2,
    ) -> None:
        if isinstance(max_capacity, bool) or not isinstance(max_capacity, numbers.Integral):
            raise ConfigError(f"max_capacity={max_capacity!r} must be an int")
        check_range("max_capacity", int(max_capacity), 1, _MAX_CAPACITY)
        rho, eta, eps, psi = (_check_real(n, v) for n, v in (("rho", rho), ("eta", eta), ("eps", eps), ("psi", psi)))
        check_range("rho", rho, 0.0, 1.0)
        check_range("eta", eta, 0.0)
        if math.isinf(eta):
            raise ConfigError(f"eta={eta!r} must be finite")
        check_range("eps", eps, 0.0, low_open=True)
        if math.isinf(eps):
            raise ConfigError(f"eps={eps!r} must be finite")
        check_range("psi", psi, 0.0)
        if beta is not None:
            beta = _check_real("beta", beta)
            check_range("beta", beta, 0.0)
        check_choice("when_all_forgotten", when_all_forgotten, ("reset", "raise"))
        for name, value in (("refresh_every", refresh_every), ("fold_every", fold_every)):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{name}={value!r} must be an int")
            check_range(name, value, 1)
        self._max_capacity = int(max_capacity)
        self.rho, self.eta, self.eps, self.psi, self.beta = rho, eta, eps, psi, beta
        self.reward_keys = _as_key_list(reward_key)
        self.when_all_forgotten = when_all_forgotten
        self.refresh_every = refresh_every
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        cap, dev = self._max_capacity, self.device
        self._scratch = torch.empty(cap + 2, dtype=torch.int32, device=dev)  # shared rank-map memory
        self._td = IncrementalRanks(cap, dev, fold_every, self._scratch)
        self._reward = IncrementalRanks(cap, dev, fold_every, self._scratch)
        self._count = torch.zeros(cap, dtype=torch.int32, device=dev)
        self._stamp = torch.zeros(cap, dtype=torch.int64, device=dev)
        self._next_stamp = 0
        self._pending: list[torch.Tensor] = []  # slots written since the last flush
        self._pending_td: list[tuple[torch.Tensor, torch.Tensor]] = []  # (slots, P_T) not applied
        self._td_calls = 0  # update_priority calls since the last refresh
        self._positions = torch.zeros(0, dtype=torch.int32, device=dev)
        # The cached distribution P_C·[m ≤ ψ] per slot (float32), padded to whole blocks plus one
        # all-zero sentinel block; the rest depends on the mode (_allocate_distribution).
        n_blocks = -(-cap // _BLOCK)
        self._p = torch.zeros((n_blocks + 1) * _BLOCK, dtype=torch.float32, device=dev)
        self._n_blocks = 0  # blocks covering slots 0..hi-1 in the cached distribution
        self._total = 0.0
        self._last_pos = 0  # refresh_every > 1: the last slot with positive mass
        self._restore_live: torch.Tensor | None = None  # checkpoint: live mask of the last refresh
        self._restore_rank_c_max: float | None = None
        self._rank_c_max = math.inf
        self._p_min_inv = math.inf
        self._dist_valid = False
        self._one = torch.ones(1, dtype=torch.int32, device=dev)
        self._storage_ref: weakref.ref | None = None
        self._allocate_distribution()

    def _allocate_distribution(self) -> None:
        """The mode's draw structure (only one is held, to stay within 64 bytes per slot).

        ``refresh_every = 1``: ``_base`` = ρ·rank_r for sampleable slots and -inf otherwise
        (rank_C = -inf gives P_C = 0 and lets max(rank_C) find the least likely sampleable item),
        kept up to date by forgetting; block sums of ``_p`` (float64) and their CDF: a draw picks
        a block by its CDF, then an item in the block. ``refresh_every > 1``: ``_cdf``, the
        float64 running sum of ``_p`` over all slots as of the last refresh (one binary search
        per draw; items forgotten since are rejected and redrawn).
        """
        cap, dev = self._max_capacity, self.device
        n_blocks = -(-cap // _BLOCK)
        if self.refresh_every == 1:
            self._base = torch.full((cap,), -math.inf, device=dev)
            self._block_sum = torch.zeros(n_blocks, dtype=torch.float64, device=dev)
            # Mass before each block: _cum[b] (a leading 0); the block CDF is _cum[1 : n_blocks + 1].
            self._cum = torch.zeros(n_blocks + 1, dtype=torch.float64, device=dev)
            self._cdf = None
        else:
            self._base = self._block_sum = self._cum = None
            self._cdf = torch.zeros(cap + 1, dtype=torch.float64, device=dev)  # a leading 0
        self._dist_valid = False

    # -- TorchRL Sampler API -------------------------------------------------------------------
    @property
    def max_size(self) -> int:
        return self._max_capacity

    @property
    def default_priority(self) -> float:
        """The ``|δ|`` a newly written item gets: the current maximum, or 1 when empty."""
        self._apply_td()
        top = self._td.max_value()
        return 1.0 if top is None else top - self.eps

    def add(self, index: int | torch.Tensor) -> None:
        self._mark_written(index)

    def extend(self, index: torch.Tensor) -> None:
        self._mark_written(index)

    def mark_update(self, index: int | torch.Tensor, *, storage: Storage | None = None) -> None:
        """Slots whose content changed are treated as new items (count 0, default TD priority)."""
        if storage is not None:
            # TorchRL's buffers pass their storage on every write: remember it (weakly) so that
            # introspection (probabilities(), ranks(), ...) can fold the new items in by itself.
            self._storage_ref = weakref.ref(storage)
        self._mark_written(index)

    def _sampleable_count(self, storage: Storage, batch_size: int) -> int:
        self._flush(storage)
        if self.when_all_forgotten == "reset":
            return self._td.n
        return int(self._live_mask().sum())

    @torch.no_grad()
    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        self._flush(storage)
        if self._td.n == 0:
            raise RuntimeError("Cannot sample from an empty storage.")
        self._apply_due_td()
        if not self._dist_valid:
            self._refresh_distribution()
        if self._total <= 0:  # every stored item is forgotten
            self._all_forgotten()
        stale = self.refresh_every > 1
        index = self._draw_stale(batch_size) if stale else self._draw(batch_size)
        if stale and math.isfinite(self.psi):
            index = self._reject_forgotten(index)
        info: dict[str, torch.Tensor] = {}
        if self.beta is not None:
            # (p_i / p_min)^-β with p_min = (max rank_C)^-η, the least likely sampleable item.
            weight = self._p.index_select(0, index).mul_(self._p_min_inv)
            info["priority_weight"] = weight.pow_(-self.beta)
        self._count.index_add_(0, index, self._one.expand(index.numel()))
        if stale:
            # Forgetting needs no bookkeeping here (later draws of forgotten items are rejected),
            # except when the weights' reference item (weight 1) may just have been forgotten.
            if self.beta is not None and math.isfinite(self.psi) and float(weight.max()) >= self._min_weight_bound:
                self._check_min_forgotten(index)
        elif math.isfinite(self.psi):
            count = self._count.index_select(0, index)
            if int(count.max()) > self.psi:  # one reduction, one sync: did any cross ψ?
                # The least likely sampleable item has weight 1 (all others less): only if one of
                # the drawn items is near that can the weights' reference item be forgotten now.
                maybe_min = self.beta is not None and float(weight.max()) >= self._min_weight_bound
                self._forget(index.masked_select(count > self.psi), maybe_min)
        return index, info

    @torch.no_grad()
    def update_priority(
        self,
        index: int | torch.Tensor,
        priority: float | torch.Tensor,
        *,
        storage: Storage | None = None,
    ) -> None:
        """Set the TD priority ``P_T = |priority| + ε`` of the items at ``index``.

        Args:
            index: slot indices, ``(B,)`` (``-1`` entries are ignored, as in TorchRL).
            priority: ``|δ|`` per item: a scalar, ``(B,)``, or ``(B, ...)`` per-agent values
                (absolute value, then mean over the trailing dimensions). Duplicate indices
                keep the last value.

        Keyword Args:
            storage: the buffer's storage; needed when newly written items are pending
                (``ReplayBuffer.update_priority`` always passes it).
        """
        if self._pending:
            if storage is None and (self._storage_ref is None or self._storage_ref() is None):
                raise RuntimeError(
                    "update_priority needs storage= while newly written items are pending "
                    "(their rewards are read from it)"
                )
            self._flush(storage)
        if isinstance(index, tuple):
            raise ValueError("RewardTDPrioritizedSampler supports 1-D storages only (got a tuple index)")
        index = torch.as_tensor(index, device=self.device)
        if index.dtype.is_floating_point or index.dtype == torch.bool:
            raise TypeError(f"index must hold integer slot indices, got dtype {index.dtype}")
        if index.ndim > 1:
            raise ValueError(f"index must be 1-D slot indices, got shape {tuple(index.shape)}")
        index = index.reshape(-1).long()
        priority = torch.as_tensor(priority, device=self.device).detach()
        if priority.numel() == 1 and index.numel() != 1 or priority.ndim == 0:
            priority = priority.reshape(1).to(torch.float32).abs().expand(index.numel())
        else:
            if priority.shape[0] != index.numel():
                raise ValueError(
                    f"priority of shape {tuple(priority.shape)} does not match {index.numel()} indices"
                )
            if priority.ndim > 1:
                priority = priority.reshape(index.numel(), -1).to(torch.float32).abs().mean(1)
            else:
                priority = priority.to(torch.float32).abs()
        if index.numel() == 0:
            return
        low, high = (int(v) for v in torch.aminmax(index))
        if low < 0:
            keep = index >= 0  # -1 marks "do not update" (TorchRL's MaxValueWriter convention)
            index, priority = index[keep], priority[keep]
            if index.numel() == 0:
                return
        if high >= self._max_capacity:
            raise IndexError(f"update_priority: slot {high} is out of range [0, {self._max_capacity})")
        # One reduction checks every value for NaN/inf (a non-finite sum triggers the exact check).
        if not math.isfinite(float(priority.sum())) and not bool(torch.isfinite(priority).all()):
            raise ValueError("update_priority: priority contains NaN or inf")
        if self._td.n < self._max_capacity and not bool(self._td.occupied.index_select(0, index).all()):
            empty = index[~self._td.occupied[index]]
            raise IndexError(f"update_priority: slots {empty.tolist()[:8]} hold no data")
        # Held until the next draw (exact mode) or the refresh (refresh_every > 1).
        self._pending_td.append((index, priority + self.eps))
        self._td_calls += 1

    def refresh(self) -> None:
        """Apply every pending TD update now (the next draw is exact eq. 25–26)."""
        self._apply_td()

    # -- introspection -------------------------------------------------------------------------
    @torch.no_grad()
    def probabilities(self, storage: Storage | None = None) -> torch.Tensor:
        """Sampling probabilities ``p'_i`` (eq. 25–26) the next :meth:`sample` uses, slots ``0..hi-1``.

        Args:
            storage: pass it to fold in items written since the last sample/update.

        Returns:
            float64 tensor summing to 1 (all zeros if every item is forgotten).
        """
        self._flush_if_possible(storage)
        self._apply_due_td()
        hi = self._td.hi
        if hi == 0:
            return torch.zeros(0, dtype=torch.float64, device=self.device)
        if not self._dist_valid:
            self._refresh_distribution()
        p = self._p[:hi].to(torch.float64).abs_()  # every entry is >= 0 or -0.0: -0.0 -> 0.0
        if self.refresh_every > 1:  # items forgotten since the refresh are rejected: mass 0
            p.masked_fill_(~self._live_mask(), 0.0)
            total = float(p.sum())
            return p / total if total > 0 else p
        return p / self._total if self._total > 0 else p

    def ranks(self) -> dict[str, torch.Tensor]:
        """``rank_T``, ``rank_r`` (int32) and sample counts ``m`` of slots ``0..hi-1``.

        As the next :meth:`sample` sees them: TD updates that ``refresh_every`` still holds
        back are not included.
        """
        self._flush_if_possible(None)
        self._apply_due_td()
        hi = self._td.hi
        return {
            "rank_td": self._td.rank[:hi].clone(),
            "rank_reward": self._reward.rank[:hi].clone(),
            "count": self._count[:hi].clone(),
        }

    def priorities(self) -> dict[str, torch.Tensor]:
        """``P_T = |δ|+ε`` and ``P_r = r+ε`` (float32) of slots ``0..hi-1``.

        As :meth:`ranks`: TD updates that ``refresh_every`` still holds back are not included.
        """
        self._flush_if_possible(None)
        self._apply_due_td()
        hi = self._td.hi
        return {"td": self._td.values[:hi].clone(), "reward": self._reward.values[:hi].clone()}

    @torch.no_grad()
    def eviction_order(self, k: int, storage: Storage | None = None) -> torch.Tensor:
        """The ``k`` slots with the lowest sampling priority ``p'``, lowest first.

        Forgotten items (``p' = 0``) come first; ties are broken oldest-written first (FIFO).
        Pending TD updates are applied first. Used by :class:`~uavswarm.replay.ForgettingWriter`.
        """
        self._flush_if_possible(storage)
        self._apply_td()
        n, hi = self._td.n, self._td.hi
        if not 0 <= k <= n:
            raise ValueError(f"cannot evict k={k} of {n} stored items")
        if k == 0:
            return torch.zeros(0, dtype=torch.long, device=self.device)
        if not self._dist_valid:
            self._refresh_distribution()
        p = self._p[:hi].clamp_min(0.0)
        if self.refresh_every > 1:  # items forgotten since the refresh have p' = 0
            p.masked_fill_(~self._live_mask(), 0.0)
        if n < hi:
            p = torch.where(self._td.occupied[:hi], p, math.inf)  # empty slots are never victims
        order = self._stamp[:hi]
        # Lexicographic (p ascending, stamp ascending) over n items without a full sort: take
        # everything strictly below the k-th smallest p, then the oldest among the ties.
        kth = p.kthvalue(k).values
        below = (p < kth).nonzero().squeeze(1)
        tied = (p == kth).nonzero().squeeze(1)
        oldest = tied[order[tied].argsort()[: k - below.numel()]]
        victims = torch.cat([below, oldest])
        # Lowest priority first, FIFO among equals.
        victims = victims[torch.argsort(order[victims])]
        return victims[torch.argsort(p[victims], stable=True)]

    def nbytes_per_slot(self) -> float:
        """Bytes of sampler state per storage slot (excluding transient per-call buffers)."""
        total = self._td.nbytes() + self._reward.nbytes()
        held = (self._base, self._block_sum, self._cum, self._cdf)
        for t in (self._scratch, self._count, self._stamp, self._p, *(t for t in held if t is not None)):
            total += t.numel() * t.element_size()
        return total / self._max_capacity

    # -- internals -------------------------------------------------------------------------------
    def _flush_if_possible(self, storage: Storage | None) -> None:
        if storage is None and self._storage_ref is not None:
            storage = self._storage_ref()
        if storage is not None:
            self._flush(storage)

    def _apply_due_td(self) -> None:
        if self._td_calls >= self.refresh_every:
            self._apply_td()

    def _apply_td(self) -> None:
        """Fold the pending TD updates into the ranks (last value wins for repeated slots)."""
        self._td_calls = 0
        if not self._pending_td:
            return
        if len(self._pending_td) == 1:
            index, value = self._pending_td[0]
        else:
            index = torch.cat([i for i, _ in self._pending_td])
            value = torch.cat([v for _, v in self._pending_td])
        self._pending_td = []
        self._dist_valid = False
        if self.refresh_every == 1:
            slots, last = _unique_last(index)
            self._td.replace(slots, value[last])
            return
        # refresh_every > 1: up to k·B changed slots; writing the values and re-ranking all of
        # them by one radix sort is cheaper than the incremental update of that many.
        b = index.numel()
        if self._positions.numel() < b:
            self._positions = torch.arange(b, dtype=torch.int32, device=self.device)
        last = self._scratch[: self._max_capacity]
        last.scatter_reduce_(0, index, self._positions[:b], reduce="amax", include_self=False)
        winner = last.index_select(0, index)  # position of each slot's last occurrence
        self._td.values.index_put_((index,), value.index_select(0, winner))
        self._td.rerank(positive=True)  # P_T = |δ| + ε > 0
        self._rebuild_base()  # fold in the items forgotten since the last refresh

    def _refresh_distribution(self) -> None:
        """Recompute ``P_C·[m ≤ ψ]`` of every slot (eq. 23–26) and the draw structure."""
        hi = self._td.hi
        n_blocks = -(-hi // _BLOCK)
        p = self._p[:hi]
        stale = self.refresh_every > 1
        if stale:
            # rank_C = ρ·rank_r + (1-ρ)·rank_T, -inf where not sampleable, written in place.
            p.copy_(self._reward.rank[:hi]).mul_(self.rho).add_(self._td.rank[:hi], alpha=1.0 - self.rho)
            if self._restore_live is not None:
                p.masked_fill_(~self._restore_live, -math.inf)
            else:
                p.masked_fill_(self._count[:hi] > self.psi, -math.inf)
                if self._td.n < hi:
                    p.masked_fill_(~self._td.occupied[:hi], -math.inf)
        else:
            torch.add(self._base[:hi], self._td.rank[:hi], alpha=1.0 - self.rho, out=p)  # rank_C or -inf
        if self.beta is not None:
            self._set_rank_c_max(float(p.max()))
        if self.eta == 1.0:
            p.reciprocal_()  # -0.0 for -inf: zero mass
        elif self.eta == 0.0:
            p.copy_(p > -math.inf)
        else:
            p.abs_().pow_(-self.eta)  # |-inf|^-η = 0
        self._p[hi : (n_blocks + 1) * _BLOCK].zero_()  # the last block's tail and the sentinel
        if stale:
            cdf = self._cdf[1 : hi + 1]
            torch.cumsum(p, 0, dtype=torch.float64, out=cdf)
            self._total = float(self._cdf[hi])
            self._last_pos = int(torch.searchsorted(cdf, cdf[-1:], right=False)) if hi else 0
            if self._restore_live is not None:
                self._restore_live = None
                if self._restore_rank_c_max is not None:
                    self._set_rank_c_max(self._restore_rank_c_max)
            self._restore_rank_c_max = None
        else:
            blocks = self._p[: n_blocks * _BLOCK].view(n_blocks, _BLOCK)
            torch.sum(blocks, 1, dtype=torch.float64, out=self._block_sum[:n_blocks])
            self._update_cdf(n_blocks)
        self._dist_valid = True

    @property
    def _min_weight_bound(self) -> float:
        """A weight below this cannot belong to the least likely item (``p·p_min_inv ≤ 1 + 1e-5``)."""
        return (1.0 + 2e-5) ** -self.beta

    def _set_rank_c_max(self, rank_c_max: float) -> None:
        self._rank_c_max = rank_c_max
        # 1 / p_min of the unnormalized P_C = rank_C^-η (the importance weights' reference).
        self._p_min_inv = rank_c_max**self.eta if math.isfinite(rank_c_max) else math.inf

    def _update_cdf(self, n_blocks: int) -> None:
        self._n_blocks = n_blocks
        torch.cumsum(self._block_sum[:n_blocks], 0, out=self._cum[1 : n_blocks + 1])
        self._total = float(self._cum[n_blocks])

    def _draw(self, batch_size: int) -> torch.Tensor:
        """``batch_size`` i.i.d. slots from the cached distribution (exact inverse CDF).

        Two levels: the block by a binary search of the block CDF (float64), then the item by
        a search of the block's float64 running sum. Block ``n_blocks`` is an all-zero sentinel,
        so no clamping is needed when ``u·total`` rounds up to the total.
        """
        n_blocks = self._n_blocks
        rng = self._rng
        dev = rng.device if rng is not None else self.device
        # uniform_(0, total) computes x·total + 0: bit-identical to rand() * total.
        u = torch.empty(batch_size, dtype=torch.float64, device=dev).uniform_(0.0, self._total, generator=rng)
        if dev != self.device:
            u = u.to(self.device)
        block = torch.searchsorted(self._cum[1 : n_blocks + 1], u, right=True)
        residual = u - self._cum.index_select(0, block)  # mass left inside the block
        rows = self._p[: (n_blocks + 1) * _BLOCK].view(n_blocks + 1, _BLOCK).index_select(0, block)
        within = torch.searchsorted(rows.cumsum(1, dtype=torch.float64), residual.unsqueeze(1), right=True)
        within = within.squeeze_(1)
        if int(within.max()) >= _BLOCK:
            # Rounding put u at or past the end of the mass (u·total rounded up to the total, or
            # the residual past the block's last item): take the last block with mass, then the
            # last item with mass inside the block.
            over = within >= _BLOCK
            cdf = self._cum[1 : n_blocks + 1]
            last_block = torch.searchsorted(cdf, cdf[-1:], right=False)
            block[over] = block[over].clamp_(max=last_block)
            u_over = u[over] - self._cum.index_select(0, block[over])
            rows = self._p[: n_blocks * _BLOCK].view(n_blocks, _BLOCK).index_select(0, block[over])
            within_over = (rows.cumsum(1, dtype=torch.float64) <= u_over.unsqueeze(1)).sum(1)
            still = within_over >= _BLOCK
            positive = (rows[still] > 0).to(torch.int8)
            within_over[still] = _BLOCK - 1 - positive.flip(1).argmax(1)
            within[over] = within_over
        return within.add_(block, alpha=_BLOCK)

    def _draw_stale(self, batch_size: int) -> torch.Tensor:
        """``refresh_every > 1``: i.i.d. slots from the distribution of the last refresh.

        One binary search of the float64 running sum per draw. ``u < total`` lands on an item
        with positive mass; ``u`` rounded up to the total is clamped to the last such item.
        """
        hi = self._td.hi
        rng = self._rng
        dev = rng.device if rng is not None else self.device
        u = torch.empty(batch_size, dtype=torch.float64, device=dev).uniform_(0.0, self._total, generator=rng)
        if dev != self.device:
            u = u.to(self.device)
        return torch.searchsorted(self._cdf[1 : hi + 1], u, right=True).clamp_(max=self._last_pos)

    def _reject_forgotten(self, index: torch.Tensor) -> torch.Tensor:
        """Redraw the draws of items forgotten since the last refresh (exact rejection sampling).

        Accepted draws follow the refresh's ``P_C`` restricted to the items still sampleable,
        i.e. exactly eq. 25–26 of the refresh's ranks and the current counts. After two rounds
        that still reject, the distribution is rebuilt from the counts (forgotten items get
        mass 0) and the remaining draws come from it; the all-forgotten rule applies there.
        """
        for attempt in range(3):
            count = self._count.index_select(0, index)
            if int(count.max()) <= self.psi:
                return index
            if attempt == 2:
                break
            redo = (count > self.psi).nonzero().squeeze(1)
            index.index_copy_(0, redo, self._draw_stale(redo.numel()))
        redo = (count > self.psi).nonzero().squeeze(1)
        self._refresh_distribution()  # the counts' forgetting, exactly
        if self._total <= 0:
            self._all_forgotten()
            return self._draw_stale(index.numel())
        index.index_copy_(0, redo, self._draw_stale(redo.numel()))
        return index

    def _check_min_forgotten(self, index: torch.Tensor) -> None:
        """``refresh_every > 1``: re-reference the weights if the least likely item was just forgotten."""
        crossed = index.masked_select(self._count.index_select(0, index) > self.psi)
        if crossed.numel() and float(self._p.index_select(0, crossed).min()) * self._p_min_inv <= 1.0 + 1e-5:
            hi = self._td.hi
            self._set_rank_c_max(float(self._rank_c(hi, self._live_mask()).max()))

    def _rank_c(self, hi: int, live: torch.Tensor) -> torch.Tensor:
        """rank_C of slots ``0..hi-1`` where ``live``, -inf elsewhere (a new tensor)."""
        base = self._reward.rank[:hi].to(torch.float32).mul_(self.rho)
        base.masked_fill_(~live, -math.inf)
        return base.add_(self._td.rank[:hi], alpha=1.0 - self.rho)

    def _forget(self, slots: torch.Tensor, maybe_min: bool = True) -> None:
        """Give ``slots`` (just past ψ; repeats allowed) probability 0 in the cached distribution.

        ``maybe_min=False``: the caller knows none of them is the least likely sampleable item.
        """
        was_min = False
        if self.beta is not None and maybe_min:
            # Was one of them the least likely sampleable item (the weights' reference)?
            was_min = float(self._p.index_select(0, slots).min()) * self._p_min_inv <= 1.0 + 1e-5
        self._base.index_fill_(0, slots, -math.inf)
        self._p.index_fill_(0, slots, 0.0)
        n_blocks = self._n_blocks
        blocks = slots.div(_BLOCK, rounding_mode="floor")
        rows = self._p[: n_blocks * _BLOCK].view(n_blocks, _BLOCK).index_select(0, blocks)
        self._block_sum.index_copy_(0, blocks, rows.sum(1, dtype=torch.float64))
        self._update_cdf(n_blocks)
        if self.beta is not None and was_min:
            hi = self._td.hi
            self._set_rank_c_max(float(torch.add(self._base[:hi], self._td.rank[:hi], alpha=1.0 - self.rho).max()))

    def _live_mask(self) -> torch.Tensor:
        hi = self._td.hi
        return self._td.occupied[:hi] & (self._count[:hi] <= self.psi)

    def _all_forgotten(self) -> None:
        """Every stored item is forgotten: raise, or start a new round (all counts ``m_i = 0``)."""
        if self.when_all_forgotten == "raise":
            raise RuntimeError(
                f"all {self._td.n} stored items are forgotten (sampled more than psi={self.psi:g} "
                "times); write new data or use when_all_forgotten='reset'"
            )
        self._count.zero_()
        self._rebuild_base()
        self._refresh_distribution()

    def _rebuild_base(self) -> None:
        self._dist_valid = False
        self._restore_live = self._restore_rank_c_max = None  # a real refresh is due
        if self._base is None:  # refresh_every > 1: rank_C is computed at the refresh
            return
        hi = self._td.hi
        base = self._reward.rank[:hi].to(torch.float32).mul_(self.rho)
        self._base[:hi] = torch.where(self._live_mask(), base, -math.inf)

    def _mark_written(self, index: int | torch.Tensor) -> None:
        if isinstance(index, tuple):
            raise ValueError("RewardTDPrioritizedSampler supports 1-D storages only")
        index = torch.as_tensor(index, dtype=torch.long, device=self.device).reshape(-1)
        if not index.numel():
            return
        # TorchRL announces each write twice (writer -> mark_update, buffer -> extend/add); two
        # consecutive announcements of the same slots mean the same thing: keep one.
        last = self._pending[-1] if self._pending else None
        if last is not None and last.shape == index.shape and torch.equal(last, index):
            return
        self._pending.append(index)

    def _flush(self, storage: Storage | None) -> None:
        """Fold newly written slots in: read their rewards, give them the default TD priority."""
        if not self._pending:
            return
        if storage is None:
            storage = self._storage_ref() if self._storage_ref is not None else None
        if storage is None:
            raise RuntimeError("newly written items are pending: pass the storage to read their rewards")
        self._storage_ref = weakref.ref(storage)
        self._apply_td()  # TD updates issued before these writes come first
        written = torch.cat(self._pending)
        if bool((written >= self._max_capacity).any()) or bool((written < 0).any()):
            self._pending = []
            raise IndexError(
                f"written slot out of range [0, {self._max_capacity}): max_capacity must match the storage"
            )
        slots, last = _unique_last(written)
        reward = self._read_rewards(storage, slots)
        self._pending = []
        stamps = torch.arange(written.numel(), device=self.device) + self._next_stamp
        self._next_stamp += written.numel()
        self._stamp[slots] = stamps[last]
        top = self._td.max_value()
        td_new = torch.full_like(reward, (1.0 + self.eps) if top is None else top)
        self._td.replace(slots, td_new)
        self._reward.replace(slots, reward + self.eps)
        self._count[slots] = 0
        self._rebuild_base()

    def _read_rewards(self, storage: Storage, slots: torch.Tensor) -> torch.Tensor:
        data = storage[slots.to(_storage_device(storage))]
        if not is_tensor_collection(data):
            raise TypeError(
                f"RewardTDPrioritizedSampler reads rewards from stored TensorDicts; the storage holds "
                f"{type(data).__name__}"
            )
        per_key = []
        for key in self.reward_keys:
            reward = data.get(key, None)
            if reward is None:
                raise KeyError(f"reward_key {key!r} not found in the stored data (keys: {list(data.keys(True, True))})")
            per_key.append(reward.reshape(slots.numel(), -1).to(self.device, torch.float32).mean(1))
        reward = torch.stack(per_key).mean(0)
        if not bool(torch.isfinite(reward).all()):
            raise ValueError(f"stored rewards under {self.reward_keys} contain NaN or inf")
        return reward

    def _empty(self) -> None:
        self._td.clear()
        self._reward.clear()
        self._count.zero_()
        if self._base is not None:
            self._base.fill_(-math.inf)
        self._stamp.zero_()
        self._next_stamp = 0
        self._pending = []
        self._pending_td = []
        self._td_calls = 0
        self._dist_valid = False

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly (ranks and the distribution are recomputed)."""
        pending = torch.cat(self._pending) if self._pending else torch.zeros(0, dtype=torch.long)
        if self._pending_td:
            pending_td_index = torch.cat([i for i, _ in self._pending_td])
            pending_td_value = torch.cat([v for _, v in self._pending_td])
        else:
            pending_td_index = torch.zeros(0, dtype=torch.long)
            pending_td_value = torch.zeros(0, dtype=torch.float32)
        return {
            "max_capacity": self._max_capacity,
            "rho": self.rho,
            "eta": self.eta,
            "eps": self.eps,
            "psi": self.psi,
            "beta": self.beta,
            "when_all_forgotten": self.when_all_forgotten,
            "refresh_every": self.refresh_every,
            "td_priority": self._td.values.cpu().clone(),
            "reward_priority": self._reward.values.cpu().clone(),
            "occupied": self._td.occupied.cpu().clone(),
            "count": self._count.cpu().clone(),
            "stamp": self._stamp.cpu().clone(),
            "next_stamp": self._next_stamp,
            "pending": pending.cpu().clone(),
            "pending_td_index": pending_td_index.cpu().clone(),
            "pending_td_value": pending_td_value.cpu().clone(),
            "td_calls": self._td_calls,
            # refresh_every > 1: which items the last refresh's distribution holds (forgotten
            # since then: rejected), and the weights' reference.
            "stale_live": (self._p[: self._td.hi] > 0).cpu().clone()
            if self.refresh_every > 1 and self._dist_valid
            else None,
            "rank_c_max": self._rank_c_max,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if state_dict["max_capacity"] != self._max_capacity:
            raise ValueError(
                f"checkpoint max_capacity={state_dict['max_capacity']} != sampler max_capacity={self._max_capacity}"
            )
        self.rho, self.eta, self.eps = state_dict["rho"], state_dict["eta"], state_dict["eps"]
        self.psi, self.beta = state_dict["psi"], state_dict["beta"]
        self.when_all_forgotten = state_dict["when_all_forgotten"]
        refresh_every = state_dict.get("refresh_every", 1)
        if (refresh_every > 1) != (self.refresh_every > 1):
            self.refresh_every = refresh_every
            self._allocate_distribution()
        self.refresh_every = refresh_every
        occupied = state_dict["occupied"].to(self.device)
        self._td.reset_from_values(state_dict["td_priority"], occupied)
        self._reward.reset_from_values(state_dict["reward_priority"], occupied)
        self._count.copy_(state_dict["count"].to(self.device))
        self._stamp.copy_(state_dict["stamp"].to(self.device))
        self._next_stamp = int(state_dict["next_stamp"])
        pending = state_dict["pending"].to(self.device)
        self._pending = [pending] if pending.numel() else []
        td_index = state_dict.get("pending_td_index", torch.zeros(0, dtype=torch.long)).to(self.device)
        td_value = state_dict.get("pending_td_value", torch.zeros(0)).to(self.device)
        self._pending_td = [(td_index, td_value)] if td_index.numel() else []
        self._td_calls = int(state_dict.get("td_calls", 0))
        self._rebuild_base()
        live = state_dict.get("stale_live", None)
        if live is not None and self.refresh_every > 1:
            self._restore_live = live.to(self.device)
            self._restore_rank_c_max = float(state_dict["rank_c_max"])

    def dumps(self, path: str | Path) -> None:
        path = Path(path).absolute()
        path.mkdir(parents=True, exist_ok=True)
        torch.save(self.state_dict(), path / _STATE_FILE)

    def loads(self, path: str | Path) -> None:
        path = Path(path).absolute()
        self.load_state_dict(torch.load(path / _STATE_FILE, weights_only=True))

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        state["_storage_ref"] = None  # weak references do not pickle; the buffer passes it again
        return state

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(max_capacity={self._max_capacity}, rho={self.rho}, eta={self.eta}, "
            f"eps={self.eps}, psi={self.psi}, beta={self.beta}, reward_key={self.reward_keys}, "
            f"refresh_every={self.refresh_every})"
        )


def _unique_last(index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unique slots and, for each, the position of its last occurrence in ``index``."""
    slots, inverse = torch.unique(index, return_inverse=True)
    position = torch.arange(index.numel(), device=index.device)
    last = torch.full((slots.numel(),), -1, dtype=torch.long, device=index.device)
    last.scatter_reduce_(0, inverse, position, reduce="amax", include_self=True)
    return slots, last


def _storage_device(storage: Storage) -> torch.device:
    device = getattr(storage, "device", None)
    if isinstance(device, torch.device) or (isinstance(device, str) and device != "auto"):
        return torch.device(device)
    return torch.device("cpu")
