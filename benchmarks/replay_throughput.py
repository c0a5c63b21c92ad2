"""Replay throughput: Reward-TD sampler vs TorchRL's C++ PER and uniform sampling.

One cycle = ``sample(batch)`` from a full ``ReplayBuffer`` + ``update_priority`` of the sampled
batch (no update for uniform). Every contender runs in the same process on the same data, and
the timing runs are interleaved (contender A, B, C, A, B, C, ...) so that load from other
processes hits all of them alike; the median over runs is reported, as wall-clock and as this
process's CPU time. The ratio ours / TorchRL-PER is taken on CPU time. Also printed: the
sampler state in bytes per slot, and (``--naive``) a naive full re-sort per cycle.

Contenders: ours with exact eq. 25 (``refresh_every=1``) at ψ = 10 (Table 3) and ψ = ∞, ours
with bounded staleness (``--refresh-every k [k ...]``, default 32 and 64: TD updates reach the
distribution at most k - 1 cycles late; forgetting and writes stay exact), TorchRL
``PrioritizedSampler`` (α = 0.6, β = 0.4, C++ segment tree) and ``RandomSampler``. All use the
same ``ReplayBuffer`` call path (``rb.sample``, ``rb.update_priority``).

    OMP_NUM_THREADS=1 python benchmarks/replay_throughput.py              # 100k slots, batch 1024
    OMP_NUM_THREADS=1 python benchmarks/replay_throughput.py --naive --device cpu
    OMP_NUM_THREADS=1 python benchmarks/replay_throughput.py --no-exact --refresh-every 8 16 32 64
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, PrioritizedSampler, RandomSampler, ReplayBuffer

from uavswarm.replay import RewardTDPrioritizedSampler

PER_NAME = "TorchRL PrioritizedSampler a=0.6 b=0.4"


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
    def __init__(self, name: str, sampler, update: bool, args) -> None:
        self.name, self.sampler, self.update = name, sampler, update
        self.rb = _make_buffer(sampler, args.capacity, args.batch, args.device)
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


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--capacity", type=int, default=100_000, help="buffer size N (default 100000)")
    parser.add_argument("--batch", type=int, default=1024, help="batch size per cycle (default 1024)")
    parser.add_argument("--cycles", type=int, default=100, help="cycles per timing run (default 100)")
    parser.add_argument("--repeats", type=int, default=7, help="interleaved timing runs; median reported (default 7)")
    parser.add_argument(
        "--refresh-every", type=int, nargs="+", default=[32, 64],
        help="staleness bound(s) k of the bounded-staleness contender(s), one contender per value (default 32 64)",
    )
    parser.add_argument("--device", default="cpu", help="storage and sampler device (default cpu)")
    parser.add_argument("--naive", action="store_true", help="also time a naive full re-sort per cycle")
    parser.add_argument("--no-exact", action="store_true", help="skip the exact contenders (quick k sweeps)")
    args = parser.parse_args(argv)

    n, dev = args.capacity, args.device
    exact = RewardTDPrioritizedSampler(n, psi=10, beta=0.4, device=dev)
    specs = [] if args.no_exact else [
        ("reward-TD exact, psi=10", exact, True),
        ("reward-TD exact, psi=inf", RewardTDPrioritizedSampler(n, psi=float("inf"), beta=0.4, device=dev), True),
    ]
    specs += [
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
    contenders = [_Contender(name, sampler, update, args) for name, sampler, update in specs]
    for contender in contenders:  # warm-up: lazy init, allocator, rank snapshot
        for _ in range(20):
            contender.cycle()
    for _ in range(args.repeats):
        for contender in contenders:
            contender.run(args.cycles)

    per = next(c for c in contenders if c.name == PER_NAME)
    per_cpu = statistics.median(per.cpu)
    print(f"capacity={n} batch={args.batch} device={dev} torch_threads={torch.get_num_threads()} "
          f"cycles={args.cycles}x{args.repeats}")
    print("| sampler | ms/cycle (wall) | ms/cycle (CPU) | CPU ratio to TorchRL PER |")
    print("|---|---:|---:|---:|")
    ratios = {}
    for c in contenders:
        cpu = statistics.median(c.cpu)
        ratios[c.name] = cpu / per_cpu
        print(f"| {c.name} | {statistics.median(c.wall):.3f} | {cpu:.3f} | {cpu / per_cpu:.2f} |")
    ours = [c.sampler for c in contenders if isinstance(c.sampler, RewardTDPrioritizedSampler)]
    sizes = {("exact" if s.refresh_every == 1 else "refresh_every > 1"): s.nbytes_per_slot() for s in ours}
    print("reward-TD sampler state, bytes per slot: " + ", ".join(f"{v:.1f} ({k})" for k, v in sizes.items()))
    if not args.no_exact:
        print(f"ratio ours (exact, psi=10) / TorchRL-PER: {ratios['reward-TD exact, psi=10']:.2f}")
    for k in args.refresh_every:
        ratio = ratios[f"reward-TD refresh_every={k}, psi=10"]
        print(f"ratio ours (refresh_every={k}, psi=10) / TorchRL-PER: {ratio:.2f}")
    return ratios


if __name__ == "__main__":
    main()
