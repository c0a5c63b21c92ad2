"""Environment throughput: agent-steps per second of SwarmEnv against VMAS ``simple_spread``.

Both environments run through the same TorchRL loop a collector uses (``rand_action`` then
``step_and_maybe_reset``, random actions, auto-reset of finished battles), at the same batch
sizes, in the same process, in interleaved rounds. An *agent-step* is one agent acting once:
SwarmEnv has 7 agents per battle, ``simple_spread`` 3 per world. The ``ratio`` column is
ours / VMAS per agent-step. The ``battle_step`` column times the pure tensor step alone
(:func:`uavswarm.scenario.battle_step` + observations + global state), i.e. without TorchRL.
The ``checks`` column is what SwarmEnv's step spends checking its input first
(:meth:`SwarmEnv.check_actions`: shapes, dtype, device, NaN/inf), in microseconds per step,
the best of ``--repeats`` blocks of random actions; it is part of the SwarmEnv column.

Run (VMAS comes with the ``bench`` extra)::

    python benchmarks/env_throughput.py                     # 1, 64, 1024, 4096 battles
    python benchmarks/env_throughput.py --batches 4096 --repeats 7 --threads 2

Wall-clock timings by default; ``--clock cpu`` times this process's CPU time instead, which
other processes on a shared CPU disturb much less (use it with ``--threads 1``). Each batch size
runs ``--repeats`` rounds; a round times one block of each loop (SwarmEnv, its pure step, VMAS),
in an order that alternates between rounds, so a machine whose speed drifts during the run
slows all three alike. Rates are the best block of each loop; the ratio is the median of the
rounds' own ratios, with the least and largest in brackets. Target on a 2-core CPU at 4096
battles: >= 1,000,000 agent-steps/s and ratio >= 1.

The process first calls :func:`uavswarm.envs.retain_freed_memory` (glibc keeps freed blocks
for reuse, so the 10 MB observation tensors of large batches stop page-faulting); both
environments run under it. ``--no-retain-memory`` keeps glibc's defaults, for comparison.

On CPU SwarmEnv's observations come from the C kernel of :mod:`uavswarm.scenario.native`
(the header says so); ``UAVSWARM_NATIVE=0 python benchmarks/env_throughput.py`` times the
PyTorch-only path.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import torch
from tqdm import tqdm

from uavswarm.config import Config, ConfigError, check_choice, check_range
from uavswarm.envs import SwarmEnv, retain_freed_memory
from uavswarm.scenario import N_ATTACK, N_TARGETS, N_UAV, battle_step, n_random, native, observe_and_state


@dataclasses.dataclass
class ThroughputConfig(Config):
    """Settings of the throughput benchmark.

    Args:
        batches: numbers of parallel battles (worlds) to time.
        seconds: minimum timed seconds (of ``clock``) per block.
        min_steps: minimum timed steps per block.
        repeats: interleaved timed rounds per batch size (see the module docstring).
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
    repeats: int = 3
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


def _timed_block(step_fn, cfg: ThroughputConfig) -> float:
    """Steps/second of ``step_fn`` over one timed block (at least ``cfg.seconds`` and ``cfg.min_steps``)."""
    clock = time.perf_counter if cfg.clock == "wall" else time.process_time
    n, start = 0, clock()
    while n < cfg.min_steps or clock() - start < cfg.seconds:
        step_fn()
        n += 1
    return n / (clock() - start)


def time_interleaved(step_fns: dict, cfg: ThroughputConfig) -> dict[str, list[float]]:
    """Steps/second of every loop of ``step_fns``, ``cfg.repeats`` timed blocks each, in rounds.

    Each round times one block of every loop, in an order that alternates from round to round,
    so a machine that speeds up or slows down over the run affects all loops alike and the
    ratio of two loops within a round stays comparable (after three warm-up steps of each).

    Args:
        step_fns: name -> a function that runs one step.
        cfg: the benchmark settings (``repeats``, ``seconds``, ``min_steps``, ``clock``).

    Returns:
        name -> the steps/second of each round, in round order.

    Examples:
        >>> cfg = ThroughputConfig(seconds=0.001, min_steps=1, repeats=2)
        >>> rates = time_interleaved({"noop": lambda: None}, cfg)
        >>> len(rates["noop"])
        2
    """
    names = list(step_fns)
    for name in names:
        for _ in range(3):
            step_fns[name]()
    rates = {name: [] for name in names}
    for r in range(cfg.repeats):
        for name in names if r % 2 == 0 else reversed(names):
            rates[name].append(_timed_block(step_fns[name], cfg))
    return rates


def _torchrl_loop(env):
    state = {"td": env.reset()}

    def step():
        td = env.rand_action(state["td"])
        _, state["td"] = env.step_and_maybe_reset(td)

    return step


def _pure_loop(env: SwarmEnv):
    """One pure tensor step (battle_step + observations + global state) of ``env``'s battles."""
    const, dev, batch = env.const, env.device, env.num_envs
    gen = torch.Generator(device=dev).manual_seed(0)
    holder = {"state": env.battle_state}

    def step():
        turn = torch.rand((batch, N_UAV), generator=gen, device=dev) * 2 - 1
        accel = torch.rand((batch, N_UAV), generator=gen, device=dev) * 2 - 1
        choice = torch.randint(0, N_TARGETS, (batch, N_ATTACK), generator=gen, device=dev)
        uniforms = torch.rand((batch, n_random(const)), generator=gen, device=dev)
        state, _ = battle_step(holder["state"], const, turn, accel, choice, uniforms)
        observe_and_state(state, const)
        holder["state"] = state

    return step


def check_cost_us(env: SwarmEnv, cfg: ThroughputConfig) -> float:
    """Microseconds per call of ``env.check_actions`` on random actions: the best of
    ``cfg.repeats`` timed blocks (each at least ``cfg.min_steps`` calls and ``cfg.seconds / 4``).

    Examples:
        >>> cfg = ThroughputConfig(seconds=0.001, min_steps=2, repeats=1)
        >>> check_cost_us(SwarmEnv(num_envs=2, seed=0), cfg) > 0
        True
    """
    td = env.rand_action(env.reset())
    quick = dataclasses.replace(cfg, seconds=cfg.seconds / 4)
    return 1e6 / max(_timed_block(lambda: env.check_actions(td), quick) for _ in range(cfg.repeats))


def batch_row(batch: int, cfg: ThroughputConfig) -> dict:
    """One table row: agent-steps/s of SwarmEnv through TorchRL, of its pure tensor step, and of
    VMAS ``simple_spread`` (``nan`` without ``cfg.vmas``), each the best of its rounds, the
    ratio ours / VMAS per agent-step (the median over rounds, with its least and largest
    value), and the microseconds per step of SwarmEnv's input checks (``checks_us``)."""
    env = SwarmEnv(cfg.scenario, num_envs=batch, device=cfg.device, seed=0)
    loops, agents = {"ours": _torchrl_loop(env), "pure": _pure_loop(env)}, {"ours": N_UAV, "pure": N_UAV}
    if cfg.vmas:
        from torchrl.envs.libs.vmas import VmasEnv

        ref = VmasEnv("simple_spread", num_envs=batch, continuous_actions=True, device=cfg.device, seed=0)
        loops["vmas"], agents["vmas"] = _torchrl_loop(ref), ref.n_agents
    rates = {k: [v * batch * agents[k] for v in vs] for k, vs in time_interleaved(loops, cfg).items()}
    row = {"batch": batch, "ours": max(rates["ours"]), "pure": max(rates["pure"]), "vmas": float("nan"),
           "ratio": float("nan"), "ratio_min": float("nan"), "ratio_max": float("nan"),
           "checks_us": check_cost_us(env, cfg)}
    if cfg.vmas:
        median, low, high = round_ratios(rates["ours"], rates["vmas"])
        row.update(vmas=max(rates["vmas"]), ratio=median, ratio_min=low, ratio_max=high)
    return row


def round_ratios(ours: list[float], ref: list[float]) -> tuple[float, float, float]:
    """Median, least and largest of the per-round ratios ``ours[i] / ref[i]``.

    Examples:
        >>> round_ratios([2.0, 3.0, 1.0], [2.0, 2.0, 2.0])
        (1.0, 0.5, 1.5)
    """
    if len(ours) != len(ref) or not ours:
        raise ValueError(f"need the same positive number of rounds, got {len(ours)} and {len(ref)}")
    ratios = sorted(o / r for o, r in zip(ours, ref))
    return statistics.median(ratios), ratios[0], ratios[-1]


def _observation_path(device: str) -> str:
    """Which code builds SwarmEnv's observations on ``device`` (for the table's header)."""
    if torch.device(device).type != "cpu":
        return "PyTorch"
    if not native.enabled():
        return "PyTorch (UAVSWARM_NATIVE=0)"
    return "C kernel" if native.available() else f"PyTorch (C kernel not built: {native.build_error()})"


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
        rows.append(batch_row(batch, cfg))
    print(f"\nSwarmEnv({cfg.scenario!r}) vs VMAS simple_spread, device={cfg.device}, "
          f"torch threads={torch.get_num_threads()}, random actions, agent-steps per {cfg.clock}-clock second "
          f"(best of {cfg.repeats} interleaved rounds; ratio: median of the rounds' ratios [least, largest]), "
          f"retain_freed_memory: "
          f"{'not called' if retained is None else ('on' if retained else 'unavailable (not glibc)')}, "
          f"observations: {_observation_path(cfg.device)}\n")
    print("| battles | SwarmEnv (TorchRL) | battle_step only | VMAS simple_spread (TorchRL) | ratio ours/VMAS "
          "| checks (µs/step) |")
    print("|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['batch']} | {r['ours']:,.0f} | {r['pure']:,.0f} | {r['vmas']:,.0f} | "
              f"{r['ratio']:.2f} [{r['ratio_min']:.2f}, {r['ratio_max']:.2f}] | {r['checks_us']:.1f} |")
    return rows


if __name__ == "__main__":
    main()
