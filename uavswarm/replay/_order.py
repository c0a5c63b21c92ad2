"""The Reward-TD sampler's engine: two rank orders, the distribution of eq. 23–26 and its draw.

:class:`~uavswarm.replay.RewardTDPrioritizedSampler` keeps its semantics (what is pending, when
TD updates apply, forgetting rules, weights, checkpoints); this module keeps its numbers. Every
stored item sits in two **orders**, by TD priority and by reward priority: the items sorted by
descending priority, ties by ascending slot, held as ascending ``int64`` composite keys
``descending_key(value) · 2**32 + slot``. A change of ``K`` items is a merge (``O(n + K log K)``,
no sort of the ``n`` items), and the competition rank of position ``i`` is ``1 + `` the position
of the first item of its tie group, read off the order in one pass.

An order is stored as two ``int32`` arrays, the value key and the slot of each position. The
TD order carries, per position, ``base = ρ·rank_r`` of its item (``-inf`` once the item is
forgotten). One **distribution pass** along it computes ``rank_C = base + (1−ρ)·rank_T`` (eq.
23), ``P_C`` (eq. 24; 0 where forgotten, eq. 26) and the float64 sum of ``P_C`` over each block
of 32 positions (a fixed pairwise tree), then the blocks' CDF. A **draw** finds the block by
binary search of that CDF and the item by the block's float64 running sum (i.i.d. draws from
eq. 25–26: the order of the items in the CDF does not change the distribution). Forgetting
zeroes an item and re-sums its block. The state is a pure function of the stored values and
counts, so a checkpoint restores it exactly.

Two implementations give the same bits: the PyTorch code here (any device) and
``native_order.c`` (CPU), compiled on first use through :mod:`uavswarm._native` and used when
it builds, unless ``UAVSWARM_NATIVE=0``. Every float operation of the C code is the one the
PyTorch code does, in the same order (``tests/replay/test_order.py`` compares the two).
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import torch

from uavswarm._native import FLAGS, Kernel, build_library, enabled

__all__ = ["BLOCK", "OrderEngine", "composite_keys", "descending_key", "exact_ranks"]

BLOCK = 32  # positions per block of the two-level draw
_TWO32 = 2**32
_LOW32 = 0xFFFFFFFF
_SOURCE = Path(__file__).with_name("native_order.c")
_P, _I64, _F32, _F64, _INT = ctypes.c_void_p, ctypes.c_int64, ctypes.c_float, ctypes.c_double, ctypes.c_int
_SIGNATURES = {
    "rtd_replace": ([_I64, _P, _P, _P, _I64, _P, _P, _P, _P, _P, _P, _I64, _F32, _P, _P, _P], _I64),
    "rtd_update": ([_I64, _I64, _P, _P, _P, _I64, _P, _P, _P, _P, _P, _P, _P, _P, _I64, _F32, _P, _P, _P, _F32, _INT,
                    _P, _P, _P, _P, _P, _P], _F64),
    "rtd_prepare": ([_P, _P, _I64, _F32, _P, _I64, _INT, _P, _P], None),
    "rtd_ranks_to_slots": ([_P, _P, _I64, _P], None),
    "rtd_base": ([_P, _I64, _P, _P, _I64, _F32, _P], None),
    "rtd_blocks": ([_P, _I64, _I64, _P, _P], _F64),
    "rtd_distribution": ([_P, _P, _P, _I64, _F32, _INT, _P, _P, _P, _P, _P], _F64),
    "rtd_rc_max": ([_P, _P, _I64, _F32], _F32),
    "rtd_draw": ([_P, _I64, _P, _P, _I64, _P, _P, _P], None),
    "rtd_count_and_forget": ([_P, _P, _I64, _P, _I64, _P, _P, _I64, _P, _P, _P, _P], _I64),
    "rtd_last_unique": ([_P, _P, _I64, _P, _P, _P], _I64),
}


def _flags() -> tuple[str, ...]:
    """The shared flags, plus ``-mavx2`` where PyTorch itself runs AVX2 kernels on this CPU.

    The results do not depend on it: every float operation is IEEE-rounded in either build
    (``-ffp-contract=off`` forbids fused multiply-adds); AVX2 does eight at a time.
    """
    if torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512"):
        return (*FLAGS, "-mavx2")
    return FLAGS


def _build() -> ctypes.CDLL:
    lib = build_library(_SOURCE, "native_order", _flags())
    for name, (argtypes, restype) in _SIGNATURES.items():
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = argtypes, restype
    return lib


_kernel = Kernel(_build, "the C replay-sampler kernel")


def native_available() -> bool:
    """Whether the C engine is enabled and built (building it now if it was not tried yet).

    Examples:
        >>> isinstance(native_available(), bool)
        True
    """
    return _kernel.available()


def native_build_error() -> str | None:
    """Why the C engine could not be built (``None`` if it was, or was not tried yet)."""
    return _kernel.error


def descending_key(values: torch.Tensor, positive: bool = False) -> torch.Tensor:
    """An ``int32`` key whose ascending order is the descending order of finite float32 ``values``.

    Equal values get equal keys (``-0.0`` and ``0.0`` included), so ties stay ties.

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


def composite_keys(values: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
    """``int64`` keys ``descending_key(values) · 2**32 + slots``: ascending = descending value, then slot.

    Args:
        values: ``(k,)`` float32 priorities.
        slots: ``(k,)`` int64 slot indices in ``[0, 2**32)``.

    Returns:
        ``(k,)`` int64 tensor; ``key & 0xFFFFFFFF`` is the slot, ``key >> 32`` the value's key.

    Examples:
        >>> keys = composite_keys(torch.tensor([0.5, 2.0, 0.5]), torch.tensor([0, 1, 2]))
        >>> (keys.sort().values & 0xFFFFFFFF).tolist()
        [1, 0, 2]
    """
    return descending_key(values).to(torch.int64).mul_(_TWO32).add_(slots)


def exact_ranks(values: torch.Tensor) -> torch.Tensor:
    """Competition ranks (rank 1 = largest, ties share the smallest rank) by one full sort.

    The ``O(n log n)`` reference the tests compare the orders with.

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


def _competition_ranks(vkey: torch.Tensor) -> torch.Tensor:
    """Competition ranks (int64) of the positions of an order, from its value keys ``(n,)``."""
    n = vkey.numel()
    first = torch.ones(n, dtype=torch.bool, device=vkey.device)
    torch.ne(vkey[1:], vkey[:-1], out=first[1:])
    position = torch.arange(1, n + 1, dtype=torch.int64, device=vkey.device)
    return position.masked_fill_(~first, 0).cummax(0).values


def _tree_block_sums(rows: torch.Tensor) -> torch.Tensor:
    """The float64 sum of each row of 32: ``q[j] + q[j+16]``, then pairs ``j, j+8``, ``j, j+4``, ..."""
    x = rows.to(torch.float64)
    for half in (16, 8, 4, 2, 1):
        x = x[:, :half] + x[:, half : 2 * half]
    return x[:, 0]


def _ptr(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


class _Order:
    """The positions of one order: value key and slot (``int32``), and for the TD order ``base``."""

    def __init__(self, capacity: int, device: torch.device, carry: bool) -> None:
        self.vkey = torch.zeros(capacity, dtype=torch.int32, device=device)
        self.slot = torch.zeros(capacity, dtype=torch.int32, device=device)
        self.carry = torch.zeros(capacity, dtype=torch.float32, device=device) if carry else None

    def composite(self, n: int) -> torch.Tensor:
        return self.vkey[:n].to(torch.int64).mul_(_TWO32).add_(self.slot[:n])

    def set_composite(self, keys: torch.Tensor) -> None:
        k = keys.numel()
        self.vkey[:k] = keys >> 32
        self.slot[:k] = keys & _LOW32

    def tensors(self) -> tuple[torch.Tensor, ...]:
        return (self.vkey, self.slot) if self.carry is None else (self.vkey, self.slot, self.carry)


class OrderEngine:
    """The stored items' two rank orders and the distribution of eq. 23–26, on one device.

    Per slot: TD priority ``td_value`` (``P_T``), reward priority ``reward_value`` (``P_r``),
    ``occupied``, sample count ``count``, reward rank ``rank_r``. Per position ``i < n`` of the
    TD order: value key, slot, ``base`` and ``p`` (``P_C``, or 0 once forgotten); per block of
    32 positions: ``block_sum``; ``cum`` = the block CDF with a leading 0, ``total`` =
    ``cum[nb]``; ``rc_max`` = the largest ``rank_C`` of a sampleable item. An item is forgotten
    when its count exceeds ``limit``.

    Args:
        capacity: number of slots.

    Keyword Args:
        rho: ρ of eq. 23.
        eta: η of eq. 24.
        limit: the forgetting threshold on the integer count (``floor(ψ)``).
        device: where the tensors live.
        native: ``None`` (default) uses the C engine on CPU when it builds and
            ``UAVSWARM_NATIVE`` allows it; ``False`` the PyTorch code; ``True`` requires C.

    Examples:
        >>> engine = OrderEngine(4, rho=0.5, eta=1.0, limit=10)
        >>> engine.write(torch.tensor([0, 1, 2]), torch.tensor([3.0, 1.0, 2.0]), torch.ones(3))
        >>> engine.distribution()
        >>> engine.rank_r[:3].tolist(), engine.td_ranks_by_slot(3).tolist()
        ([1, 3, 2], [1, 1, 1])
        >>> [round(v, 4) for v in (engine.p_by_slot(3) / engine.total).tolist()]
        [0.4615, 0.2308, 0.3077]
    """

    def __init__(
        self,
        capacity: int,
        *,
        rho: float,
        eta: float,
        limit: int,
        device: torch.device | str | None = None,
        native: bool | None = None,
    ) -> None:
        self.capacity = cap = int(capacity)
        self.device = dev = torch.device(device) if device is not None else torch.device("cpu")
        self.eta = float(eta)
        self.limit = int(limit)
        # ρ and 1 − ρ as float32 values: every product below is one float32 rounding.
        self._rho32 = float(torch.tensor(rho, dtype=torch.float32))
        self._omr32 = float(torch.tensor(1.0 - rho, dtype=torch.float32))
        self._mode = 1 if self.eta == 1.0 else 0 if self.eta == 0.0 else 2
        if native and (dev.type != "cpu" or not native_available()):
            raise RuntimeError(f"the C engine is not available here ({native_build_error() or dev})")
        self._use_native = native is not False and dev.type == "cpu"
        self._lib: ctypes.CDLL | None = None
        self._resolve_native()
        f32, i32 = torch.float32, torch.int32
        self.td_value = torch.zeros(cap, dtype=f32, device=dev)
        self.reward_value = torch.zeros(cap, dtype=f32, device=dev)
        self.occupied = torch.zeros(cap, dtype=torch.bool, device=dev)
        self.count = torch.zeros(cap, dtype=i32, device=dev)
        self.rank_r = torch.zeros(cap, dtype=i32, device=dev)
        self.td = _Order(cap, dev, carry=True)
        self.reward = _Order(cap, dev, carry=False)
        # The C merges write into this and swap it in; between merges its float buffer is the
        # scratch of rtd_last_unique.
        self._spare = _Order(cap, dev, carry=True)
        max_blocks = -(-cap // BLOCK)
        self.p = torch.zeros((max_blocks + 1) * BLOCK, dtype=f32, device=dev)  # + an all-zero block
        self.block_sum = torch.zeros(max_blocks, dtype=torch.float64, device=dev)
        self.cum = torch.zeros(max_blocks + 1, dtype=torch.float64, device=dev)
        # C engine: the composite key of every 64th position of the TD order as of the last
        # distribution pass (a search index for the next update; checked before it is trusted).
        self._coarse = torch.zeros(-(-cap // 64) + 1, dtype=torch.int64, device=dev)
        self.n = 0
        self.nb = 0
        self.total = 0.0
        self.rc_max = -math.inf
        self._info = torch.zeros(4, dtype=torch.int64)  # rtd_prepare's results
        self._pos = torch.zeros(0, dtype=torch.int64)  # the positions of the last draw (C engine)
        self._pos_valid = -1  # how many of them the last draw wrote

    def _resolve_native(self) -> None:
        self._lib = _kernel.load() if self._use_native and enabled() else None

    @property
    def native(self) -> bool:
        """Whether the C engine does the work."""
        return self._lib is not None

    @property
    def base(self) -> torch.Tensor:
        """``ρ·rank_r`` (``-inf`` once forgotten) of each position of the TD order."""
        return self.td.carry

    # -- changes ---------------------------------------------------------------------------
    def write(self, slots: torch.Tensor, reward_priority: torch.Tensor, td_priority: torch.Tensor) -> None:
        """New items in ``slots`` (unique; overwritten ones leave first) with count 0.

        Recomputes every reward rank and ``base``; call :meth:`distribution` before drawing.

        Args:
            slots: ``(k,)`` int64 unique slots.
            reward_priority: ``(k,)`` float32 ``P_r``.
            td_priority: ``(k,)`` float32 ``P_T``.
        """
        self.count.index_fill_(0, slots, 0)
        n_reward = self._replace(False, slots, reward_priority)
        n_td = self._replace(True, slots, td_priority)
        if n_reward != n_td:
            raise RuntimeError(f"the rank orders disagree ({n_reward} vs {n_td} items)")
        self.occupied.index_fill_(0, slots, True)
        self.n = n_td
        self._reward_ranks()
        self.rebuild_base()

    def prepare_td(self, index: torch.Tensor, priority: torch.Tensor, eps32: float) -> tuple[torch.Tensor, tuple[int, int, bool, int]]:
        """``|priority| + ε`` (float32) and the checks of an update: ``(low, high, any not finite, first empty slot)``.

        Args:
            index: ``(m,)`` int64 slots (any values: the checks are what the caller acts on).
            priority: ``(m,)`` float32.
            eps32: ε as a float32 value.

        Returns:
            ``(value, (smallest index, largest index, whether a priority is NaN or inf, the first
            index in range whose slot is empty or -1))``; empty slots are only looked for while
            the storage is not full.
        """
        m = index.numel()
        check = self.n < self.capacity
        if self._lib is not None:
            value = torch.empty(m, dtype=torch.float32)
            info = self._info
            self._lib.rtd_prepare(_ptr(index), _ptr(priority), m, eps32, _ptr(self.occupied), self.capacity, int(check),
                                  _ptr(value), _ptr(info))
            low, high, bad, empty = info.tolist()
            return value, (low, high, bool(bad), empty)
        value = priority.abs().add_(eps32)
        low, high = (int(v) for v in torch.aminmax(index)) if m else (0, 0)
        bad = not bool(torch.isfinite(priority).all())
        empty = -1
        if check:
            inside = index[(index >= 0) & (index < self.capacity)]
            holes = inside[~self.occupied.index_select(0, inside)]
            empty = int(holes[0]) if holes.numel() else -1
        return value, (low, high, bad, empty)

    def update_td(self, index: torch.Tensor, td_priority: torch.Tensor, distribution: bool = True) -> None:
        """New TD priorities of stored items (``index`` int64; the last value of a repeated slot wins).

        With ``distribution``, :meth:`distribution` follows (in C, in the same pass as the merge).
        """
        if self._lib is not None and distribution:
            index = index.contiguous()
            td_priority = td_priority.to(torch.float32).contiguous()
            rc_max, n = ctypes.c_float(), ctypes.c_int64()
            src, dst = self.td, self._spare
            # The positions of the last draw: right for each slot still there (checked in C).
            hint = self._pos if self._pos_valid == index.numel() else None
            total = self._lib.rtd_update(
                self.capacity, self.n, _ptr(src.vkey), _ptr(src.slot), _ptr(src.carry), index.numel(), _ptr(index),
                _ptr(td_priority), _ptr(hint), _ptr(dst.carry), _ptr(self.td_value),  # dst.carry: the int32 scratch
                _ptr(self.occupied),
                _ptr(self.rank_r), _ptr(self.count), self.limit, self._rho32, _ptr(dst.vkey), _ptr(dst.slot),
                _ptr(dst.carry), self._omr32, self._mode, _ptr(self.p), _ptr(self.block_sum), _ptr(self.cum),
                ctypes.byref(rc_max), _ptr(self._coarse), ctypes.byref(n),
            )
            if n.value != self.n:
                raise RuntimeError("the rank order is inconsistent" if n.value >= -1 else "out of memory")
            self.td, self._spare = dst, src
            self.nb = -(-self.n // BLOCK)
            self.rc_max = float(rc_max.value)
            if self._mode != 2:
                self.total = float(total)
            else:
                self.p[: self.n].abs_().pow_(-self.eta)
                self._blocks(0)
            return
        slots, values = self.last_unique(index, td_priority)
        n = self._replace(True, slots, values)
        if n != self.n:
            raise RuntimeError(f"TD update of slots that hold no item ({n} != {self.n})")
        if distribution:
            self.distribution()

    def last_unique(self, index: torch.Tensor, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The last value of each slot in ``index`` (``(m,)`` int64, ``values`` float32)."""
        if self._lib is not None:
            index, values = index.contiguous(), values.contiguous()
            out_slots = torch.empty_like(index)
            out_values = torch.empty_like(values)
            k = self._lib.rtd_last_unique(_ptr(index), _ptr(values), index.numel(),
                                          _ptr(self._spare.carry.view(torch.int32)), _ptr(out_slots),
                                          _ptr(out_values))
            return out_slots[:k], out_values[:k]
        slots, inverse = torch.unique(index, return_inverse=True)
        position = torch.arange(index.numel(), device=index.device)
        last = torch.full((slots.numel(),), -1, dtype=torch.long, device=index.device)
        last.scatter_reduce_(0, inverse, position, reduce="amax", include_self=True)
        return slots, values.index_select(0, last)

    def _replace(self, td: bool, slots: torch.Tensor, new_values: torch.Tensor) -> int:
        """Move ``slots`` to their new values in the TD (``td``) or reward order; the new length."""
        values = self.td_value if td else self.reward_value
        order = self.td if td else self.reward
        slots = slots.contiguous()
        new_values = new_values.to(torch.float32).contiguous()
        if self._lib is not None:
            dst = self._spare
            n = self._lib.rtd_replace(
                self.n, _ptr(order.vkey), _ptr(order.slot), _ptr(order.carry), slots.numel(), _ptr(slots),
                _ptr(new_values), _ptr(values), _ptr(self.occupied), _ptr(self.rank_r), _ptr(self.count), self.limit,
                self._rho32, _ptr(dst.vkey), _ptr(dst.slot), _ptr(dst.carry if td else None),
            )
            if n < 0:
                raise RuntimeError("the rank order is inconsistent" if n == -1 else "out of memory")
            if td:
                self.td, self._spare = dst, order
            else:  # the spare's float buffer stays with the spare
                self.reward.vkey, dst.vkey = dst.vkey, self.reward.vkey
                self.reward.slot, dst.slot = dst.slot, self.reward.slot
            return int(n)
        n = self.n
        occupied = self.occupied.index_select(0, slots)
        removed = slots[occupied]
        rm = composite_keys(values.index_select(0, removed), removed).sort().values
        ins, by_key = composite_keys(new_values, slots).sort()
        values.index_copy_(0, slots, new_values)
        src = order.composite(n)
        src_carry = order.carry[:n].clone() if td else None  # the merge writes order.carry in place
        if rm.numel():
            at = torch.searchsorted(src, rm)
            if int(at.max()) >= n or not torch.equal(src.index_select(0, at), rm):
                raise RuntimeError("the rank order is inconsistent")
            keep = torch.ones(n, dtype=torch.bool, device=self.device)
            keep.index_fill_(0, at, False)
            src = torch.masked_select(src, keep)
            src_carry = torch.masked_select(src_carry, keep) if td else None
        m, k = src.numel(), ins.numel()
        dest = torch.searchsorted(src, ins).add_(torch.arange(k, device=self.device))
        kept = torch.ones(m + k, dtype=torch.bool, device=self.device)
        kept.index_fill_(0, dest, False)
        merged = torch.empty(m + k, dtype=torch.int64, device=self.device)
        merged.index_copy_(0, dest, ins)
        merged.masked_scatter_(kept, src)
        order.set_composite(merged)
        if td:
            merged_carry = order.carry[: m + k]
            merged_carry.masked_scatter_(kept, src_carry)
            merged_carry.index_copy_(0, dest, self._base_of(slots.index_select(0, by_key)))
        return m + k

    def _base_of(self, slots: torch.Tensor) -> torch.Tensor:
        base = self.rank_r.index_select(0, slots).to(torch.float32).mul_(self._rho32)
        return base.masked_fill_(self.count.index_select(0, slots) > self.limit, -math.inf)

    def _reward_ranks(self) -> None:
        n = self.n
        if self._lib is not None:
            self._lib.rtd_ranks_to_slots(_ptr(self.reward.vkey), _ptr(self.reward.slot), n, _ptr(self.rank_r))
            return
        ranks = _competition_ranks(self.reward.vkey[:n]).to(torch.int32)
        self.rank_r.index_copy_(0, self.reward.slot[:n].long(), ranks)

    def rebuild_base(self) -> None:
        """``base`` of every position from the reward ranks and counts (after writes or resets)."""
        n = self.n
        if self._lib is not None:
            self._lib.rtd_base(_ptr(self.td.slot), n, _ptr(self.rank_r), _ptr(self.count), self.limit, self._rho32,
                               _ptr(self.base))
            return
        self.base[:n] = self._base_of(self.td.slot[:n].long())

    def reset_counts(self) -> None:
        """Every count to 0 (a new round: nothing is forgotten); call :meth:`distribution` next."""
        self.count.zero_()
        self.rebuild_base()

    # -- the distribution --------------------------------------------------------------------
    def distribution(self) -> None:
        """Recompute ``p``, the block sums, the CDF, ``total`` and ``rc_max`` from the TD order."""
        n = self.n
        nb = self.nb = -(-n // BLOCK)
        if self._lib is not None:
            rc_max = ctypes.c_float()
            total = self._lib.rtd_distribution(_ptr(self.td.vkey), _ptr(self.td.slot), _ptr(self.base), n, self._omr32,
                                               self._mode, _ptr(self.p), _ptr(self.block_sum), _ptr(self.cum),
                                               ctypes.byref(rc_max), _ptr(self._coarse))
            self.rc_max = float(rc_max.value)
            if self._mode != 2:
                self.total = float(total)
                return
        else:
            rc = self.p[:n]
            torch.mul(_competition_ranks(self.td.vkey[:n]).to(torch.float32), self._omr32, out=rc)
            rc.add_(self.base[:n])  # rank_C = ρ·rank_r + (1 − ρ)·rank_T, -inf where forgotten
            self.rc_max = float(rc.max()) if n else -math.inf
            if self._mode == 1:
                rc.reciprocal_()  # 1 / -inf = -0.0: no mass
            elif self._mode == 0:
                self.p[:n] = rc > -math.inf
            self.p[n : (nb + 1) * BLOCK] = 0.0
        if self._mode == 2:
            self.p[:n].abs_().pow_(-self.eta)  # |-inf|^-η = 0
        self._blocks(0)

    def _blocks(self, first: int) -> None:
        nb = self.nb
        if self._lib is not None:
            self.total = float(self._lib.rtd_blocks(_ptr(self.p), nb, first, _ptr(self.block_sum), _ptr(self.cum)))
            return
        rows = self.p[first * BLOCK : nb * BLOCK].view(-1, BLOCK)
        self.block_sum[first:nb] = _tree_block_sums(rows)
        self.cum[0] = 0.0
        torch.cumsum(self.block_sum[:nb], 0, out=self.cum[1 : nb + 1])
        self.total = float(self.cum[nb])

    def recompute_rc_max(self) -> None:
        """``rc_max`` (the largest rank_C of a sampleable item) from the TD order."""
        n = self.n
        if self._lib is not None:
            self.rc_max = float(self._lib.rtd_rc_max(_ptr(self.td.vkey), _ptr(self.base), n, self._omr32))
            return
        if n == 0:
            self.rc_max = -math.inf
            return
        rc = _competition_ranks(self.td.vkey[:n]).to(torch.float32).mul_(self._omr32).add_(self.base[:n])
        self.rc_max = float(rc.max())

    # -- draws -------------------------------------------------------------------------------
    def draw(self, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions and slots (int64) of the items whose mass intervals hold ``u`` (float64, in ``[0, total]``)."""
        nb, m = self.nb, u.numel()
        if self._lib is not None:
            u = u.contiguous()
            if self._pos.numel() < m:
                self._pos = torch.empty(m, dtype=torch.int64)
            pos = self._pos[:m]
            self._pos_valid = m
            slot = torch.empty(m, dtype=torch.int64)
            self._lib.rtd_draw(_ptr(u), m, _ptr(self.p), _ptr(self.cum), nb, _ptr(self.td.slot), _ptr(pos),
                               _ptr(slot))
            return pos, slot
        cdf = self.cum[1 : nb + 1]
        block = torch.searchsorted(cdf, u, right=True)
        residual = u - self.cum.index_select(0, block)  # mass left inside the block
        blocks = self.p[: (nb + 1) * BLOCK].view(nb + 1, BLOCK)  # block nb: the all-zero sentinel
        rows = blocks.index_select(0, block)
        within = torch.searchsorted(rows.cumsum(1, dtype=torch.float64), residual.unsqueeze(1), right=True)
        within = within.squeeze_(1)
        over = within >= BLOCK
        if bool(over.any()):
            # Rounding put u at or past the end of the mass: the last item with mass of the
            # block (of the first block whose CDF reaches the total, for the sentinel).
            last_block = torch.searchsorted(cdf, self.cum[nb : nb + 1], right=False)
            target = torch.where(block[over] < nb, block[over], last_block)
            positive = (blocks.index_select(0, target) > 0).to(torch.int8)
            block[over] = target
            within[over] = BLOCK - 1 - positive.flip(1).argmax(1)
        pos = within.add_(block, alpha=BLOCK)
        return pos, self.td.slot.index_select(0, pos).long()

    def count_and_forget(self, pos: torch.Tensor, slot: torch.Tensor) -> tuple[int, float]:
        """Count one draw per entry; forget the drawn items now past the limit (eq. 26).

        Returns:
            ``(number newly forgotten, smallest p among them)`` (``+inf`` if none).
        """
        if self._lib is not None:
            total, min_p = ctypes.c_double(), ctypes.c_float()
            forgotten = self._lib.rtd_count_and_forget(
                _ptr(pos), _ptr(slot), pos.numel(), _ptr(self.count), self.limit, _ptr(self.base), _ptr(self.p),
                self.nb, _ptr(self.block_sum), _ptr(self.cum), ctypes.byref(total), ctypes.byref(min_p),
            )
            self.total = float(total.value)
            return int(forgotten), float(min_p.value)
        self.count.index_add_(0, slot, torch.ones(1, dtype=torch.int32, device=self.device).expand(slot.numel()))
        crossed = self.count.index_select(0, slot) > self.limit
        if not bool(crossed.any()):
            return 0, math.inf
        gone = pos[crossed].unique()
        min_p = float(self.p.index_select(0, gone).min())
        self.base.index_fill_(0, gone, -math.inf)
        self.p.index_fill_(0, gone, 0.0)
        blocks = gone.div(BLOCK, rounding_mode="floor")
        rows = self.p[: self.nb * BLOCK].view(self.nb, BLOCK).index_select(0, blocks)
        self.block_sum.index_copy_(0, blocks, _tree_block_sums(rows))
        self.cum[0] = 0.0
        torch.cumsum(self.block_sum[: self.nb], 0, out=self.cum[1 : self.nb + 1])
        self.total = float(self.cum[self.nb])
        return gone.numel(), min_p

    # -- views by slot -----------------------------------------------------------------------
    def td_max(self) -> float | None:
        """The largest stored TD priority (the first item of the TD order), ``None`` when empty."""
        if self.n == 0:
            return None
        return float(self.td_value[int(self.td.slot[0])])

    def slots_in_order(self) -> torch.Tensor:
        """The slot (int64) of each position of the TD order."""
        return self.td.slot[: self.n].long()

    def td_ranks_by_slot(self, hi: int) -> torch.Tensor:
        """Competition TD ranks of slots ``0..hi-1`` (int32; 0 for empty slots)."""
        out = torch.zeros(hi, dtype=torch.int32, device=self.device)
        return out.index_copy_(0, self.slots_in_order(), _competition_ranks(self.td.vkey[: self.n]).to(torch.int32))

    def p_by_slot(self, hi: int) -> torch.Tensor:
        """``P_C`` (0 if forgotten or empty) of slots ``0..hi-1``, float32, as of the last pass."""
        out = torch.zeros(hi, dtype=torch.float32, device=self.device)
        return out.index_copy_(0, self.slots_in_order(), self.p[: self.n].abs())  # -0.0 -> 0.0

    # -- whole-state operations ---------------------------------------------------------------
    def load(self, td_value: torch.Tensor, reward_value: torch.Tensor, occupied: torch.Tensor,
             count: torch.Tensor) -> None:
        """Set every per-slot value and rebuild both orders by one sort each (a checkpoint)."""
        self.td_value.copy_(td_value)
        self.reward_value.copy_(reward_value)
        self.occupied.copy_(occupied)
        self.count.copy_(count)
        slots = self.occupied.nonzero().squeeze(1)
        self.n = slots.numel()
        self.td.set_composite(composite_keys(self.td_value.index_select(0, slots), slots).sort().values)
        self.reward.set_composite(composite_keys(self.reward_value.index_select(0, slots), slots).sort().values)
        self.rank_r.zero_()
        self._reward_ranks()
        self.rebuild_base()

    def clear(self) -> None:
        """Empty every slot."""
        for t in (self.td_value, self.reward_value, self.occupied, self.count, self.rank_r, self.p):
            t.zero_()
        self.n = self.nb = 0
        self.total = 0.0
        self.rc_max = -math.inf

    def nbytes(self) -> int:
        """Bytes of every tensor held."""
        tensors = (self.td_value, self.reward_value, self.occupied, self.count, self.rank_r, *self.td.tensors(),
                   *self.reward.tensors(), *self._spare.tensors(), self.p, self.block_sum, self.cum, self._coarse)
        return sum(t.numel() * t.element_size() for t in tensors)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_lib"] = None  # a loaded library does not pickle; found again on unpickling
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._resolve_native()
