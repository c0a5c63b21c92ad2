"""The Reward-TD prioritized sampler with forgetting (paper §4.3, eq. 21–26, Algorithm 2).

This is the replay layer's core: a :class:`torchrl.data.replay_buffers.Sampler` that any
TorchRL buffer (``ReplayBuffer``, ``TensorDictReplayBuffer``, ``RemoteTensorDictReplayBuffer``,
our :class:`~uavswarm.replay.RewardTDReplayBuffer`) can use in place of ``PrioritizedSampler``,
over any TorchRL storage of TensorDicts (``LazyTensorStorage``, ``LazyMemmapStorage``,
``TensorStorage``, ``ListStorage``, ...) and with any writer, including those that skip items
(``TensorDictMaxValueWriter``). It ranks every stored transition twice — by TD priority
``|δ| + ε`` (eq. 21) and by reward priority ``r + ε`` (eq. 22) — combines the ranks (eq. 23),
turns them into priorities ``(1/rank_C)^η`` (eq. 24) and probabilities (eq. 25), and zeroes the
probability of any item sampled more than ``ψ`` times (eq. 26). Rewards are read from the
stored data when items are written; TD errors arrive through ``update_priority`` exactly as
for TorchRL's PER. The numbers live in :mod:`uavswarm.replay._order`: both rank orders are
kept sorted and merged incrementally, and the distribution is one pass over the TD order (a C
kernel on CPU, bit for bit the PyTorch code); measured figures against TorchRL's C++ PER are in
``docs/replay.md``. ``refresh_every=k`` lets TD updates wait for at most ``k - 1`` calls so
that one merge and one pass serve ``k`` cycles; forgetting stays exact.
"""

from __future__ import annotations

import math
import numbers
import weakref
from pathlib import Path
from typing import Any, Literal, Sequence

import torch
from tensordict import is_tensor_collection
from torchrl.data.replay_buffers.samplers import PrioritizedSampler, Sampler
from torchrl.data.replay_buffers.storages import Storage

from uavswarm.config import ConfigError, check_choice, check_range
from uavswarm.replay._order import OrderEngine

__all__ = ["RewardTDPrioritizedSampler"]

NestedKey = str | tuple[str, ...]

# float32 represents every integer rank exactly up to 2**24.
_MAX_CAPACITY = 2**24
_STATE_FILE = "reward_td_sampler.pt"
_COUNT_MAX = 2**31 - 1  # sample counts are int32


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


def _count_limit(psi: float) -> int:
    """Forgetting (eq. 26) on an integer count: ``m > ψ`` iff ``m > floor(ψ)``."""
    return _COUNT_MAX if psi >= _COUNT_MAX else int(math.floor(psi))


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

    Storage and data. Any TorchRL storage of TensorDicts (or tensorclasses) works, a
    ``ListStorage`` of TensorDicts included; data that are not tensor collections (plain
    tensors, pytrees) carry no reward key and are refused with a ``TypeError`` when first
    read. Writers that skip items (``TensorDictMaxValueWriter`` announces them as slot ``-1``
    or ``None``) are followed: only slots really written become items.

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
    ``k - 1`` draws. Draws in between follow eq. 25 of the ranks as of the last refresh;
    forgetting (eq. 26), new writes, the importance weights (of the distribution drawn from)
    and the all-forgotten rule stay exact.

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
        device: device of the sampler's tensors (default CPU, where the C engine runs; a
            CUDA storage may stay on the GPU, its rewards are copied once per write).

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
        if isinstance(refresh_every, bool) or not isinstance(refresh_every, int):
            raise ConfigError(f"refresh_every={refresh_every!r} must be an int")
        check_range("refresh_every", refresh_every, 1)
        self._max_capacity = int(max_capacity)
        self.rho, self.eta, self.eps, self.psi, self.beta = rho, eta, eps, psi, beta
        self.reward_keys = _as_key_list(reward_key)
        self.when_all_forgotten = when_all_forgotten
        self.refresh_every = refresh_every
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self._u = torch.zeros(0, dtype=torch.float64, device=self.device)  # the draw's uniforms
        self._stamp = torch.zeros(self._max_capacity, dtype=torch.int64, device=self.device)
        self._storage_ref: weakref.ref | None = None
        self._new_engine()
        self._empty()

    def _new_engine(self) -> None:
        self._eps32 = float(torch.tensor(self.eps, dtype=torch.float32))  # ε as it is added in float32
        self._engine = OrderEngine(
            self._max_capacity, rho=self.rho, eta=self.eta, limit=_count_limit(self.psi), device=self.device
        )

    # -- TorchRL Sampler API -------------------------------------------------------------------
    @property
    def max_size(self) -> int:
        return self._max_capacity

    @property
    def default_priority(self) -> float:
        """The ``|δ|`` a newly written item gets: the current maximum, or 1 when empty."""
        self._apply_td()
        top = self._engine.td_max()
        return 1.0 if top is None else top - self.eps

    def add(self, index: int | torch.Tensor | None) -> None:
        self._mark_written(index)

    def extend(self, index: torch.Tensor | None) -> None:
        self._mark_written(index)

    def mark_update(self, index: int | torch.Tensor | None, *, storage: Storage | None = None) -> None:
        """Slots whose content changed are treated as new items (count 0, default TD priority)."""
        if storage is not None:
            # TorchRL's buffers pass their storage on every write: remember it (weakly) so that
            # introspection (probabilities(), ranks(), ...) can fold the new items in by itself.
            self._storage_ref = weakref.ref(storage)
        self._mark_written(index)

    def _sampleable_count(self, storage: Storage, batch_size: int) -> int:
        self._flush(storage)
        engine = self._engine
        if self.when_all_forgotten == "reset":
            return engine.n
        return int((engine.occupied & (engine.count <= engine.limit)).sum())

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        # No autograd context: nothing here requires grad (the rewards and TD errors are detached).
        self._flush(storage)
        engine = self._engine
        if engine.n == 0:
            raise RuntimeError("Cannot sample from an empty storage.")
        self._apply_due_td()
        if not self._dist_valid:
            self._refresh_distribution()
        if engine.total <= 0:  # every stored item is forgotten
            self._all_forgotten()
        if self._rc_max_stale:
            engine.recompute_rc_max()
            self._rc_max_stale = False
        rng = self._rng
        dev = rng.device if rng is not None else self.device
        # uniform_(0, total) computes x·total + 0: bit-identical to rand() * total.
        if dev == self.device:
            if self._u.numel() < batch_size:
                self._u = torch.empty(batch_size, dtype=torch.float64, device=dev)
            u = self._u[:batch_size].uniform_(0.0, engine.total, generator=rng)
        else:
            u = torch.empty(batch_size, dtype=torch.float64, device=dev).uniform_(0.0, engine.total, generator=rng)
            u = u.to(self.device)
        pos, index = engine.draw(u)
        info: dict[str, torch.Tensor] = {}
        p_min_inv = 1.0
        if self.beta is not None:
            # (p_i / p_min)^-β with p_min = (max rank_C)^-η, the least likely sampleable item.
            p_min_inv = engine.rc_max**self.eta
            weight = engine.p.index_select(0, pos).mul_(p_min_inv)
            info["priority_weight"] = weight.pow_(-self.beta)
        forgotten, min_p = engine.count_and_forget(pos, index)
        if forgotten and self.beta is not None and min_p * p_min_inv <= 1.0 + 1e-5:
            # One of them may have been the least likely sampleable item (the weights' reference).
            self._rc_max_stale = True
        return index, info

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
            priority = priority.reshape(1).to(torch.float32).expand(index.numel())
        else:
            if priority.shape[0] != index.numel():
                raise ValueError(
                    f"priority of shape {tuple(priority.shape)} does not match {index.numel()} indices"
                )
            if priority.ndim > 1:
                priority = priority.reshape(index.numel(), -1).to(torch.float32).abs().mean(1)
            else:
                priority = priority.to(torch.float32)
        if index.numel() == 0:
            return
        index, priority = index.contiguous(), priority.contiguous()
        value, (low, high, bad, empty) = self._engine.prepare_td(index, priority, self._eps32)
        if high >= self._max_capacity:
            raise IndexError(f"update_priority: slot {high} is out of range [0, {self._max_capacity})")
        if bad:
            raise ValueError("update_priority: priority contains NaN or inf")
        if empty >= 0:
            holes = index[(index >= 0) & ~self._engine.occupied[index.clamp(min=0)]].unique()
            storage = storage if storage is not None else self._storage_ref() if self._storage_ref else None
            held = len(storage) if storage is not None else 0
            if not bool((holes < held).all()):
                raise IndexError(f"update_priority: slots {holes[holes >= held].tolist()[:8]} hold no data")
            # The storage holds items that were not written through this sampler's buffer (a
            # TensorStorage built on data, which TorchRL's buffers give the default priority
            # when they start): as for TorchRL's PER, they are items from now on.
            self._mark_written(holes)
            self._flush(storage)
        if low < 0:
            keep = index >= 0  # -1 marks "do not update" (TorchRL's MaxValueWriter convention)
            index, value = index[keep], value[keep]
            if index.numel() == 0:
                return
        # Held until the next draw (exact mode) or the refresh (refresh_every > 1).
        self._pending_td.append((index, value))
        self._td_calls += 1

    def refresh(self) -> None:
        """Apply every pending TD update now (the next draw is exact eq. 25–26)."""
        self._apply_td()

    # -- introspection -------------------------------------------------------------------------
    @torch.no_grad()
    def probabilities(self, storage: Storage | None = None) -> torch.Tensor:
        """Sampling probabilities ``p'_i`` (eq. 25–26) the next :meth:`sample` uses, slots ``0..hi-1``.

        ``hi`` is one past the highest slot ever written; empty slots get 0.

        Args:
            storage: pass it to fold in items written since the last sample/update.

        Returns:
            float64 tensor summing to 1 (all zeros if every item is forgotten).
        """
        self._flush_if_possible(storage)
        self._apply_due_td()
        if self._hi == 0:
            return torch.zeros(0, dtype=torch.float64, device=self.device)
        if not self._dist_valid:
            self._refresh_distribution()
        p = self._engine.p_by_slot(self._hi).to(torch.float64)
        total = self._engine.total
        return p / total if total > 0 else p

    def ranks(self) -> dict[str, torch.Tensor]:
        """``rank_T``, ``rank_r`` (int32; 0 for empty slots) and sample counts ``m`` of slots ``0..hi-1``.

        As the next :meth:`sample` sees them: TD updates that ``refresh_every`` still holds
        back are not included.
        """
        self._flush_if_possible(None)
        self._apply_due_td()
        engine, hi = self._engine, self._hi
        return {
            "rank_td": engine.td_ranks_by_slot(hi),
            "rank_reward": engine.rank_r[:hi].masked_fill(~engine.occupied[:hi], 0),
            "count": engine.count[:hi].clone(),
        }

    def priorities(self) -> dict[str, torch.Tensor]:
        """``P_T = |δ|+ε`` and ``P_r = r+ε`` (float32) of slots ``0..hi-1``.

        As :meth:`ranks`: TD updates that ``refresh_every`` still holds back are not included.
        """
        self._flush_if_possible(None)
        self._apply_due_td()
        engine, hi = self._engine, self._hi
        return {"td": engine.td_value[:hi].clone(), "reward": engine.reward_value[:hi].clone()}

    @torch.no_grad()
    def eviction_order(self, k: int, storage: Storage | None = None) -> torch.Tensor:
        """The ``k`` slots with the lowest sampling priority ``p'``, lowest first.

        Forgotten items (``p' = 0``) come first; ties are broken oldest-written first (FIFO).
        Pending TD updates are applied first. Used by :class:`~uavswarm.replay.ForgettingWriter`.

        Args:
            k: how many slots, ``0 ≤ k ≤`` the number of stored items.
            storage: pass it to fold in items written since the last sample/update.

        Returns:
            ``(k,)`` int64 slots.
        """
        self._flush_if_possible(storage)
        self._apply_td()
        engine, hi = self._engine, self._hi
        n = engine.n
        if not 0 <= k <= n:
            raise ValueError(f"cannot evict k={k} of {n} stored items")
        if k == 0:
            return torch.zeros(0, dtype=torch.long, device=self.device)
        if not self._dist_valid:
            self._refresh_distribution()
        p = engine.p_by_slot(hi)
        if n < hi:
            p = torch.where(engine.occupied[:hi], p, math.inf)  # empty slots are never victims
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
        stamp = self._stamp.numel() * self._stamp.element_size()
        return (self._engine.nbytes() + stamp) / self._max_capacity

    @property
    def native(self) -> bool:
        """Whether the C engine does the work (CPU, a C compiler, ``UAVSWARM_NATIVE`` not ``0``)."""
        return self._engine.native

    # -- internals -------------------------------------------------------------------------------
    def _flush_if_possible(self, storage: Storage | None) -> None:
        if storage is None and self._storage_ref is not None:
            storage = self._storage_ref()
        if storage is not None:
            self._flush(storage)

    def _apply_due_td(self) -> None:
        if self._td_calls >= self.refresh_every:
            self._apply_td()

    def _apply_td(self, distribution: bool = True) -> None:
        """Fold the pending TD updates into the TD order (last value wins for repeated slots).

        With ``distribution``, the distribution is recomputed in the same pass.
        """
        self._td_calls = 0
        if not self._pending_td:
            return
        if len(self._pending_td) == 1:
            index, value = self._pending_td[0]
        else:
            index = torch.cat([i for i, _ in self._pending_td])
            value = torch.cat([v for _, v in self._pending_td])
        self._pending_td = []
        self._engine.update_td(index, value, distribution=distribution)
        self._dist_valid = distribution
        self._rc_max_stale = False

    def _refresh_distribution(self) -> None:
        """Recompute ``P_C·[m ≤ ψ]`` of every item (eq. 23–26) and the draw structure."""
        self._engine.distribution()
        self._dist_valid = True
        self._rc_max_stale = False

    def _all_forgotten(self) -> None:
        """Every stored item is forgotten: raise, or start a new round (all counts ``m_i = 0``)."""
        if self.when_all_forgotten == "raise":
            raise RuntimeError(
                f"all {self._engine.n} stored items are forgotten (sampled more than psi={self.psi:g} "
                "times); write new data or use when_all_forgotten='reset'"
            )
        self._engine.reset_counts()
        self._refresh_distribution()

    def _mark_written(self, index: int | torch.Tensor | None) -> None:
        if index is None:  # a writer that kept nothing (TensorDictMaxValueWriter.add)
            return
        if isinstance(index, tuple):
            raise ValueError("RewardTDPrioritizedSampler supports 1-D storages only")
        index = torch.as_tensor(index, dtype=torch.long, device=self.device).reshape(-1)
        if not index.numel():
            return
        if bool((index < 0).any()):  # -1: an item the writer did not keep (TensorDictMaxValueWriter)
            index = index[index >= 0]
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
        self._apply_td(distribution=False)  # TD updates issued before these writes come first
        written = torch.cat(self._pending)
        if bool((written >= self._max_capacity).any()):
            self._pending = []
            raise IndexError(
                f"written slot {int(written.max())} out of range [0, {self._max_capacity}): "
                f"max_capacity must match the storage's max_size"
            )
        slots, last = _unique_last(written)
        reward = self._read_rewards(storage, slots)
        self._pending = []
        stamps = torch.arange(written.numel(), device=self.device) + self._next_stamp
        self._next_stamp += written.numel()
        self._stamp[slots] = stamps[last]
        self._hi = max(self._hi, int(slots[-1]) + 1)  # slots are sorted
        top = self._engine.td_max()
        td_new = torch.full_like(reward, (1.0 + self._eps32) if top is None else top)
        self._engine.write(slots, reward.add_(self._eps32), td_new)
        self._dist_valid = False

    def _read_rewards(self, storage: Storage, slots: torch.Tensor) -> torch.Tensor:
        data = storage.get(slots.to(_storage_device(storage)))
        per_key = [_stored_rewards(data, key, slots.numel()).detach().to(self.device) for key in self.reward_keys]
        reward = torch.stack(per_key).mean(0)
        if not bool(torch.isfinite(reward).all()):
            raise ValueError(f"stored rewards under {self.reward_keys} contain NaN or inf")
        return reward

    def _empty(self) -> None:
        self._engine.clear()
        self._stamp.zero_()
        self._next_stamp = 0
        self._hi = 0
        self._pending: list[torch.Tensor] = []  # slots written since the last flush
        self._pending_td: list[tuple[torch.Tensor, torch.Tensor]] = []  # (slots, P_T) not applied
        self._td_calls = 0  # update_priority calls since the last refresh
        self._dist_valid = False
        self._rc_max_stale = False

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
        engine = self._engine
        return {
            "max_capacity": self._max_capacity,
            "rho": self.rho,
            "eta": self.eta,
            "eps": self.eps,
            "psi": self.psi,
            "beta": self.beta,
            "when_all_forgotten": self.when_all_forgotten,
            "refresh_every": self.refresh_every,
            "td_priority": engine.td_value.cpu().clone(),
            "reward_priority": engine.reward_value.cpu().clone(),
            "occupied": engine.occupied.cpu().clone(),
            "count": engine.count.cpu().clone(),
            "stamp": self._stamp.cpu().clone(),
            "next_stamp": self._next_stamp,
            "hi": self._hi,
            "pending": pending.cpu().clone(),
            "pending_td_index": pending_td_index.cpu().clone(),
            "pending_td_value": pending_td_value.cpu().clone(),
            "td_calls": self._td_calls,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if state_dict["max_capacity"] != self._max_capacity:
            raise ValueError(
                f"checkpoint max_capacity={state_dict['max_capacity']} != sampler max_capacity={self._max_capacity}"
            )
        self.rho, self.eta, self.eps = state_dict["rho"], state_dict["eta"], state_dict["eps"]
        self.psi, self.beta = state_dict["psi"], state_dict["beta"]
        self.when_all_forgotten = state_dict["when_all_forgotten"]
        self.refresh_every = state_dict.get("refresh_every", 1)
        self._new_engine()
        self._empty()
        dev = self.device
        occupied = state_dict["occupied"].to(dev)
        self._engine.load(state_dict["td_priority"].to(dev), state_dict["reward_priority"].to(dev), occupied,
                          state_dict["count"].to(dev))
        self._stamp.copy_(state_dict["stamp"].to(dev))
        self._next_stamp = int(state_dict["next_stamp"])
        written = occupied.nonzero()
        self._hi = int(state_dict.get("hi", int(written.max()) + 1 if written.numel() else 0))
        pending = state_dict["pending"].to(dev)
        self._pending = [pending] if pending.numel() else []
        td_index = state_dict.get("pending_td_index", torch.zeros(0, dtype=torch.long)).to(dev)
        td_value = state_dict.get("pending_td_value", torch.zeros(0)).to(dev)
        self._pending_td = [(td_index, td_value)] if td_index.numel() else []
        self._td_calls = int(state_dict.get("td_calls", 0))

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
            f"refresh_every={self.refresh_every}, stored={self._engine.n})"
        )


# A prioritized sampler in TorchRL's sense (update_priority, default_priority): registered as a
# virtual subclass, TorchRL's own buffers treat it as one — TensorDictReplayBuffer's
# update_tensordict_priority reaches it, and a buffer built on a storage that already holds data
# hands those items to it with the default priority. No PrioritizedSampler code is inherited.
PrioritizedSampler.register(RewardTDPrioritizedSampler)


def _unique_last(index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unique slots (ascending) and, for each, the position of its last occurrence in ``index``."""
    slots, inverse = torch.unique(index, return_inverse=True)
    position = torch.arange(index.numel(), device=index.device)
    last = torch.full((slots.numel(),), -1, dtype=torch.long, device=index.device)
    last.scatter_reduce_(0, inverse, position, reduce="amax", include_self=True)
    return slots, last


def _stored_rewards(data: Any, key: NestedKey, k: int) -> torch.Tensor:
    """One float32 reward per item of ``k`` stored items under ``key`` (mean over trailing dims).

    ``data`` is what the storage returns: a TensorDict (or tensorclass) with batch size ``k``,
    or, from a ``ListStorage``, a list of ``k`` of them.
    """
    if isinstance(data, list):  # a ListStorage's items (a tuple would be a pytree)
        bad = next((item for item in data if not is_tensor_collection(item)), None)
        if bad is not None:
            raise TypeError(
                "RewardTDPrioritizedSampler reads rewards from stored TensorDicts; the storage holds "
                f"{type(bad).__name__} items"
            )
        rewards = [_get_reward(item, key) for item in data]
        try:
            reward = torch.stack(rewards)
        except RuntimeError:  # items of different reward shapes: reduce each one
            reward = torch.stack([r.reshape(-1).to(torch.float32).mean() for r in rewards])
    elif is_tensor_collection(data):
        reward = _get_reward(data, key)
    else:
        raise TypeError(
            f"RewardTDPrioritizedSampler reads rewards from stored TensorDicts; the storage holds "
            f"{type(data).__name__}"
        )
    return reward.reshape(k, -1).to(torch.float32).mean(1)


def _get_reward(data: Any, key: NestedKey) -> torch.Tensor:
    reward = data.get(key, None)
    if reward is None:
        raise KeyError(f"reward_key {key!r} not found in the stored data (keys: {list(data.keys(True, True))})")
    return reward


def _storage_device(storage: Storage) -> torch.device:
    device = getattr(storage, "device", None)
    if isinstance(device, torch.device) or (isinstance(device, str) and device != "auto"):
        return torch.device(device)
    return torch.device("cpu")
