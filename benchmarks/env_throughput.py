"""Environment throughput: agent-steps per second of SwarmEnv against VMAS ``simple_spread``.

Both environments run through the same TorchRL loop a collector uses (``rand_action`` then
``step_and_maybe_reset``, random actions, auto-reset of finished battles), at the same batch
sizes, in the same process, one after the other. An *agent-step* is one agent acting once:
SwarmEnv has 7 agents per battle, ``simple_spread`` 3 per world. The ``ratio`` column is
ours / VMAS per agent-step. The ``battle_step`` column times the pure tensor step alone
(:func:`uavswarm.scenario.battle_step` + observations + global state), i.e. without TorchRL.

Run (VMAS comes with the ``bench`` extra)::

    python benchmarks/env_throughput.py                     # 1, 64, 1024, 4096 battles
    python benchmarks/env_throughput.py --batches 4096 --repeats 3 --threads 2

Wall-clock timings by default; ``--clock cpu`` times this process's CPU time instead, which
other processes on a shared CPU disturb much less (use it with ``--threads 1``). The best of
``--repeats`` timed runs per cell is reported. Target on a 2-core CPU at 4096 battles: >= 1,000,000 agent-steps/s and ratio >= 1.

The process first calls :func:`uavswarm.envs.retain_freed_memory` (glibc keeps freed blocks
for reuse, so the 10 MB observation tensors of large batches stop page-faulting); both
environments run under it. ``--no-retain-memory`` keeps glibc's defaults, for comparison.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch
from tqdm import tqdm

from uavswarm.config import Config, ConfigError, check_choice, check_range
from uavswarm.envs import SwarmEnv, retain_freed_memory
from uavswarm.scenario import N_ATTACK, N_TARGETS, N_UAV, battle_step, n_random, observe_and_state


@dataclasses.dataclass
class ThroughputConfig(Config):
    """Settings of the throughput benchmark.

    Args:
        batches: numbers of parallel battles (worlds) to time.
        seconds: minimum timed wall-clock seconds per cell and repeat.
        min_steps: minimum timed steps per cell and repeat.
        repeats: timed runs per cell; the best is reported.
        threads: torch intra-op threads (0 = torch's default).
        device: device of both environments.
        scenario: SwarmEnv scenario name.
        vmas: also time VMAS ``simple_spread``.
        clock: ``"wall"`` (``time.perf_counter``) or ``"cpu"`` (``time.process_time``).
        retain_memory: call :func:`uavswarm.envs.retain_freed_memory` before timing.
    """

    batches: tuple[int, ...] = (1, 64, 1024, 4096)
    seconds: float = 2.0
    min_steps: int = 10
    repeats: int = 2
    threads: int = 0
    device: str = "cpu"
    scenario: str = "train-1"
    vmas: bool = True
    clock: str = "wall"
    retain_memory: bool = True

    def check(self) -> None:
        for b in self.batches:
            check_range("batches", b, 1)
        check_range("seconds", self.seconds, 0.0, low_open=True)
        check_range("min_steps", self.min_steps, 1)
        check_range("repeats", self.repeats, 1)
        check_range("threads", self.threads, 0)
        check_choice("clock", self.clock, ("wall", "cpu"))


def _time_loop(step_fn, cfg: ThroughputConfig) -> float:
    """Best steps/second of ``step_fn`` over ``cfg.repeats`` timed runs (after a warm-up)."""
    for _ in range(3):
        step_fn()
    clock = time.perf_counter if cfg.clock == "wall" else time.process_time
    best = 0.0
    for _ in range(cfg.repeats):
        n, start = 0, clock()
        while n < cfg.min_steps or clock() - start < cfg.seconds:
            step_fn()
            n += 1
        best = max(best, n / (clock() - start))
    return best


def _torchrl_loop(env):
    state = {"td": env.reset()}

    def step():
        td = env.rand_action(state["td"])
        _, state["td"] = env.step_and_maybe_reset(td)

    return step


def swarm_rate(batch: int, cfg: ThroughputConfig) -> tuple[float, float]:
    """Agent-steps/s of SwarmEnv through TorchRL, and of the pure tensor step."""
    env = SwarmEnv(cfg.scenario, num_envs=batch, device=cfg.device, seed=0)
    env_rate = _time_loop(_torchrl_loop(env), cfg) * batch * N_UAV

    const, dev = env.const, env.device
    gen = torch.Generator(device=dev).manual_seed(0)
    holder = {"state": env.battle_state}

    def pure_step():
        turn = torch.rand((batch, N_UAV), generator=gen, device=dev) * 2 - 1
        accel = torch.rand((batch, N_UAV), generator=gen, device=dev) * 2 - 1
        choice = torch.randint(0, N_TARGETS, (batch, N_ATTACK), generator=gen, device=dev)
        uniforms = torch.rand((batch, n_random(const)), generator=gen, device=dev)
        state, _ = battle_step(holder["state"], const, turn, accel, choice, uniforms)
        observe_and_state(state, const)
        holder["state"] = state

    pure_rate = _time_loop(pure_step, cfg) * batch * N_UAV
    return env_rate, pure_rate


def vmas_rate(batch: int, cfg: ThroughputConfig) -> float:
    """Agent-steps/s of VMAS simple_spread through TorchRL's VmasEnv."""
    from torchrl.envs.libs.vmas import VmasEnv

    env = VmasEnv("simple_spread", num_envs=batch, continuous_actions=True, device=cfg.device, seed=0)
    return _time_loop(_torchrl_loop(env), cfg) * batch * env.n_agents


def main(argv: list[str] | None = None) -> list[dict]:
    """Parse arguments, time every batch size, print the Markdown table and return its rows."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    defaults = ThroughputConfig()
    parser.add_argument("--batches", type=int, nargs="+", default=list(defaults.batches))
    parser.add_argument("--seconds", type=float, default=defaults.seconds)
    parser.add_argument("--min-steps", type=int, default=defaults.min_steps)
    parser.add_argument("--repeats", type=int, default=defaults.repeats)
    parser.add_argument("--threads", type=int, default=defaults.threads)
    parser.add_argument("--device", default=defaults.device)
    parser.add_argument("--scenario", default=defaults.scenario)
    parser.add_argument("--no-vmas", action="store_true", help="skip the VMAS reference")
    parser.add_argument("--clock", default=defaults.clock, help="wall (default) or cpu (this process's CPU time)")
    parser.add_argument("--no-retain-memory", action="store_true",
                        help="keep glibc's malloc defaults (no retain_freed_memory)")
    args = parser.parse_args(argv)
    try:
        cfg = ThroughputConfig(
            batches=tuple(args.batches), seconds=args.seconds, min_steps=args.min_steps, repeats=args.repeats,
            threads=args.threads, device=args.device, scenario=args.scenario, vmas=not args.no_vmas, clock=args.clock,
            retain_memory=not args.no_retain_memory,
        )
    except ConfigError as err:
        parser.error(str(err))
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if cfg.vmas:
        try:
            import vmas  # noqa: F401
        except ImportError:
            parser.error("VMAS is not installed: pip install 'uavswarm[bench]' (or pass --no-vmas)")

    retained = retain_freed_memory() if cfg.retain_memory else None
    rows = []
    for batch in tqdm(cfg.batches, desc="batch sizes"):
        ours, pure = swarm_rate(batch, cfg)
        ref = vmas_rate(batch, cfg) if cfg.vmas else float("nan")
        rows.append({"batch": batch, "ours": ours, "pure": pure, "vmas": ref, "ratio": ours / ref})
    print(f"\nSwarmEnv({cfg.scenario!r}) vs VMAS simple_spread, device={cfg.device}, "
          f"torch threads={torch.get_num_threads()}, random actions, agent-steps per {cfg.clock}-clock second "
          f"(best of {cfg.repeats}), retain_freed_memory: "
          f"{'not called' if retained is None else ('on' if retained else 'unavailable (not glibc)')}\n")
    print("| battles | SwarmEnv (TorchRL) | battle_step only | VMAS simple_spread (TorchRL) | ratio ours/VMAS |")
    print("|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['batch']} | {r['ours']:,.0f} | {r['pure']:,.0f} | {r['vmas']:,.0f} | {r['ratio']:.2f} |")
    return rows


if __name__ == "__main__":
    main()
