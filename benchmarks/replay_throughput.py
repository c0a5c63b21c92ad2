"""Replay throughput: Reward-TD sampler vs TorchRL's C++ PER and uniform sampling, side by side.

One cycle = ``sample(batch)`` from a full ``ReplayBuffer`` + ``update_priority`` of the sampled
batch (no update for uniform), through the same ``ReplayBuffer`` call path (``rb.sample``,
``rb.update_priority``) for every contender. All contenders run in one process on the same data,
and the timing runs are interleaved (contender A, B, C, A, B, C, ...) so that load from other
processes hits all of them alike; the median over runs is reported, as wall-clock and as this
process's CPU time. The ratio ours / TorchRL-PER is taken on CPU time. Each capacity in
``--capacity`` is one such comparison.

Contenders: ours with exact eq. 25 (``refresh_every=1``) at ψ = 10 (Table 3) and ψ = ∞, ours
with bounded staleness (``--refresh-every k [k ...]``, default 32: TD updates reach the
distribution at most k - 1 cycles late; forgetting and writes stay exact), TorchRL
``PrioritizedSampler`` (α = 0.6, β = 0.4, C++ segment tree) and ``RandomSampler``; ``--naive``
adds a naive full re-sort per cycle. Also printed: which engine ran (C, its build, or PyTorch),
the sampler state in bytes per slot, two memory floors at this capacity (one read pass over
the ``N`` float32 priorities; one copy of the TD order, 12 bytes per item), and with
``--breakdown`` where the exact cycle's time goes.

    OMP_NUM_THREADS=1 python benchmarks/replay_throughput.py              # 1e5 and 1e6 slots, batch 1024
    OMP_NUM_THREADS=1 python benchmarks/replay_throughput.py --capacity 100000 --breakdown
    OMP_NUM_THREADS=1 python benchmarks/replay_throughput.py --naive --capacity 100000
    UAVSWARM_NATIVE=0 OMP_NUM_THREADS=1 python benchmarks/replay_throughput.py   # the PyTorch engine
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, PrioritizedSampler, RandomSampler, ReplayBuffer

import uavswarm.replay._order as order
from uavswarm.replay import RewardTDPrioritizedSampler

PER_NAME = "TorchRL PrioritizedSampler a=0.6 b=0.4"
EXACT_NAME = "reward-TD exact, psi=10"


class _NaiveRewardTD(RewardTDPrioritizedSampler):
    """Same semantics, but both rank orders rebuilt by full sorts of the N priorities per cycle."""

    def _apply_td(self, distribution: bool = True) -> None:
        self._td_calls = 0
        if not self._pending_td:
            return
        index = torch.cat([i for i, _ in self._pending_td])
        value = torch.cat([v for _, v in self._pending_td])
        self._pending_td = []
        engine = self._engine
        slots, value = engine.last_unique(index, value)
        td = engine.td_value.clone()
        td[slots] = value
        engine.load(td, engine.reward_value.clone(), engine.occupied.clone(), engine.count.clone())
        self._dist_valid = False


def _make_buffer(sampler, capacity: int, batch: int, device: str) -> ReplayBuffer:
    generator = torch.Generator(device=device).manual_seed(0)
    rb = ReplayBuffer(
        storage=LazyTensorStorage(capacity, device=device), sampler=sampler, batch_size=batch, generator=generator
    )
    g = torch.Generator().manual_seed(1)
    data = TensorDict(
        {
            "observation": torch.randn(capacity, 8, generator=g),
            "action": torch.randn(capacity, 2, generator=g),
            "reward": torch.randn(capacity, 1, generator=g),
        },
        [capacity],
    ).to(device)
    rb.extend(data)
    return rb


class _Contender:
    def __init__(self, name: str, sampler, update: bool, capacity: int, args) -> None:
        self.name, self.sampler, self.update = name, sampler, update
        self.rb = _make_buffer(sampler, capacity, args.batch, args.device)
        self.g = torch.Generator(device=args.device).manual_seed(2)
        self.args = args
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def cycle(self) -> None:
        _, info = self.rb.sample(return_info=True)
        if self.update:
            priority = torch.rand(self.args.batch, generator=self.g, device=self.args.device)
            self.rb.update_priority(info["index"], priority)

    def run(self, cycles: int) -> None:
        cuda = self.args.device.startswith("cuda")
        if cuda:
            torch.cuda.synchronize()
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(cycles):
            self.cycle()
        if cuda:
            torch.cuda.synchronize()
        self.wall.append((time.perf_counter() - wall) / cycles * 1e3)
        self.cpu.append((time.process_time() - cpu) / cycles * 1e3)


def _engine_name(sampler: RewardTDPrioritizedSampler) -> str:
    if not sampler.native:
        reason = order.native_build_error() or "disabled or not on CPU"
        return f"PyTorch ({reason})"
    return "C, " + ("AVX2 build" if "-mavx2" in order._flags() else "portable build")


def _floors(capacity: int, repeats: int = 50) -> tuple[float, float]:
    """Median ms of one read pass over N float32 values and of one copy of 12 bytes per item."""
    values = torch.rand(capacity)
    src = torch.empty(capacity * 3, dtype=torch.int32)
    dst = torch.empty_like(src)
    read, copy = [], []
    for _ in range(repeats):
        t = time.process_time()
        values.sum()
        read.append(time.process_time() - t)
        t = time.process_time()
        dst.copy_(src)
        copy.append(time.process_time() - t)
    return statistics.median(read) * 1e3, statistics.median(copy) * 1e3


def _breakdown(contender: _Contender, cycles: int) -> dict[str, float]:
    """CPU ms per cycle in the exact sampler's parts (engine calls timed in place)."""
    sampler = contender.sampler
    engine = sampler._engine
    spent: dict[str, float] = {}
    originals = {}

    def timed(obj, name, label):
        fn = getattr(obj, name)
        originals[(obj, name)] = fn

        def wrapper(*a, **k):
            t = time.process_time()
            out = fn(*a, **k)
            spent[label] = spent.get(label, 0.0) + time.process_time() - t
            return out

        setattr(obj, name, wrapper)

    timed(engine, "update_td", "merge + distribution pass (update_td)")
    timed(engine, "draw", "draw (block CDF, in-block sums)")
    timed(engine, "count_and_forget", "counts and forgetting")
    timed(engine, "prepare_td", "update_priority checks (prepare_td)")
    timed(sampler, "sample", "sampler.sample, total")
    timed(sampler, "update_priority", "sampler.update_priority, total")
    t = time.process_time()
    for _ in range(cycles):
        contender.cycle()
    total = time.process_time() - t
    for (obj, name), fn in originals.items():
        setattr(obj, name, fn)
    out = {label: s / cycles * 1e3 for label, s in spent.items()}
    out["whole cycle (incl. the buffer's data fetch)"] = total / cycles * 1e3
    return out


def _compare(capacity: int, args) -> dict[str, float]:
    n, dev = capacity, args.device
    specs = [
        (EXACT_NAME, RewardTDPrioritizedSampler(n, psi=10, beta=0.4, device=dev), True),
        ("reward-TD exact, psi=inf", RewardTDPrioritizedSampler(n, psi=float("inf"), beta=0.4, device=dev), True),
        *(
            (
                f"reward-TD refresh_every={k}, psi=10",
                RewardTDPrioritizedSampler(n, psi=10, beta=0.4, refresh_every=k, device=dev),
                True,
            )
            for k in args.refresh_every
        ),
        (PER_NAME, PrioritizedSampler(n, alpha=0.6, beta=0.4), True),
        ("TorchRL RandomSampler (uniform)", RandomSampler(), False),
    ]
    if args.naive:
        specs.append(("reward-TD naive full re-sort, psi=10", _NaiveRewardTD(n, psi=10, beta=0.4, device=dev), True))
    contenders = [_Contender(name, sampler, update, n, args) for name, sampler, update in specs]
    for contender in contenders:  # warm-up: lazy init, allocator, caches
        for _ in range(20):
            contender.cycle()
    for _ in range(args.repeats):
        for contender in contenders:
            contender.run(args.cycles)

    per = next(c for c in contenders if c.name == PER_NAME)
    exact = contenders[0]
    per_cpu = statistics.median(per.cpu)
    print(f"capacity={n} batch={args.batch} device={dev} torch_threads={torch.get_num_threads()} "
          f"cycles={args.cycles}x{args.repeats} engine={_engine_name(exact.sampler)}")
    print("| sampler | ms/cycle (wall) | ms/cycle (CPU) | CPU ratio to TorchRL PER |")
    print("|---|---:|---:|---:|")
    ratios = {}
    for c in contenders:
        cpu = statistics.median(c.cpu)
        ratios[c.name] = cpu / per_cpu
        print(f"| {c.name} | {statistics.median(c.wall):.3f} | {cpu:.3f} | {cpu / per_cpu:.2f} |")
    print(f"reward-TD sampler state: {exact.sampler.nbytes_per_slot():.1f} bytes per slot")
    read, copy = _floors(n)
    print(f"memory floors at N={n}: one read pass over N float32 {read:.3f} ms; "
          f"one copy of 12 bytes per item {copy:.3f} ms")
    if args.breakdown:
        print("| exact cycle, psi=10 (CPU, in the loop) | ms |")
        print("|---|---:|")
        for label, ms in _breakdown(exact, args.cycles * 2).items():
            print(f"| {label} | {ms:.3f} |")
    print(f"ratio ours (exact, psi=10) / TorchRL-PER at {n}: {ratios[EXACT_NAME]:.2f}")
    for k in args.refresh_every:
        print(f"ratio ours (refresh_every={k}, psi=10) / TorchRL-PER at {n}: "
              f"{ratios[f'reward-TD refresh_every={k}, psi=10']:.2f}")
    print()
    return ratios


def main(argv: list[str] | None = None) -> dict[int, dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--capacity", type=int, nargs="+", default=[100_000, 1_000_000],
                        help="buffer size(s) N, one comparison each (default 100000 1000000)")
    parser.add_argument("--batch", type=int, default=1024, help="batch size per cycle (default 1024)")
    parser.add_argument("--cycles", type=int, default=50, help="cycles per timing run (default 50)")
    parser.add_argument("--repeats", type=int, default=15,
                        help="interleaved timing runs; median reported (default 15)")
    parser.add_argument(
        "--refresh-every", type=int, nargs="*", default=[32],
        help="staleness bound(s) k of the bounded-staleness contender(s), one contender per value (default 32)",
    )
    parser.add_argument("--device", default="cpu", help="storage and sampler device (default cpu)")
    parser.add_argument("--naive", action="store_true", help="also time a naive full re-sort per cycle")
    parser.add_argument("--breakdown", action="store_true", help="also time the parts of the exact cycle")
    args = parser.parse_args(argv)
    return {capacity: _compare(capacity, args) for capacity in args.capacity}


if __name__ == "__main__":
    main()
