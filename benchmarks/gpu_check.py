"""GPU path check: the env, the Reward-TD sampler, MADDPG updates and a meta-iteration on a
device against the CPU path, then the device's env and training throughput.

Everything of uavswarm runs on any torch device (``device=``); the tests run on the CPU only.
This script is what checks the other path, on ``--device`` (default ``cuda``) against
``--reference`` (default ``cpu``), in four kinds of check:

- **bitwise**, where the code claims bit-identical results: the primitives of
  :mod:`uavswarm.scenario.ops` and :func:`~uavswarm.scenario.sensing.vector_length` equal the
  obvious PyTorch call on the device ("they work on any device"); on the reference CPU the C
  observation kernel equals :func:`~uavswarm.scenario.observe.observe_and_state_torch`; the
  env is deterministic on its device (same seed, same policy: the same rollout,
  ``docs/environment.md``); the sampler's ranks, integers by construction, are equal on both.
- **tolerance**, the same computation on identical inputs: ``battle_step`` and the
  observations on the states, actions and uniforms of a reference rollout (every float leaf
  to ``rtol = atol = 1e-5``, a battle-step counted out of tolerance when any leaf is; at most
  ``--max-out`` of them may be, since a rounding difference can flip a threshold); the
  sampler's probabilities, importance weights and the indices it draws from the same
  uniforms; and ``--updates`` MADDPG updates from the same parameters on the same minibatches
  (the default recipe through the fused and the reference loss path, the paper's recipe
  fused): every loss and TD error to ``rtol = 1e-3``, the parameter steps to 1 % in norm.
- **distribution**, where the random streams differ (a generator on CUDA draws other numbers
  than one on CPU): ``--battles`` battles on each device under the scripted red doctrine, with
  independent seeds, compared per battle: outcome counts (chi-square), return and length
  (two-sample Kolmogorov–Smirnov) and the mean of every observation and state feature over the
  battle (KS), at a family-wise ``--alpha`` (Bonferroni); a continuous quantity's difference
  also has to exceed 0.1 % of its scale (``|mean| + std``) in mean or std to count, more than
  the devices' different rounding moves a nearly deterministic one. And the sampler's draws
  from the device's own generator against the reference's probabilities (chi-square).
- **runs**: one iteration of the MADDPG loop (collect, store, gradient steps) and one
  MW-MADDPG meta-iteration of a small recipe on the device: finite metrics, every parameter
  and the task weights on the device, ξ and the weights moved; the reference's numbers beside.

Then, on the device only, the throughput at ``--throughput-battles`` (default 4096 and 65536):
battle-steps/s and agent-steps/s of ``SwarmEnv`` with random actions, and env frames/s and
updates/s of the MADDPG loop (the default recipe without its evaluations, ``--train-steps``
steps of every battle per collection, 16 by default as in the recipe).

Run (a GPU machine; about a few minutes, most of it the CPU reference)::

    python benchmarks/gpu_check.py --json gpu_check.json
    python benchmarks/gpu_check.py --device cpu --battles 64 --max-steps 20 --throughput-battles 8

Without CUDA it prints ``skipped: no CUDA ...`` and exits 0. ``--device cpu`` runs every check
CPU against CPU (what its tests do, at tiny sizes). Exit status: 0 when every check passed (or
the run was skipped), 1 when one failed, 2 for bad arguments. Matmuls run in full float32
(TF32 off) during the comparisons.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import json
import logging
import math
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import torch

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))

from uavswarm.config import Config, ConfigError, check_range  # noqa: E402

#: The checks, in the order they run (``--only`` / ``--skip`` take these names).
SECTIONS = ("ops", "env", "step", "sampler", "maddpg", "meta", "throughput")
#: Per-battle outcomes compared as counts (the others of ``EPISODE_KEYS`` by KS).
CATEGORICAL = ("win", "command_post_destroyed", "airport_destroyed", "radars_destroyed", "detect_alive",
               "attack_alive")


@dataclasses.dataclass
class CheckConfig(Config):
    """Settings of the GPU check.

    Args:
        device: the device checked (``cuda``, ``cuda:N``; ``cpu`` for a CPU-against-CPU run).
        reference: the device it is checked against.
        scenario: the scenario of the env checks.
        battles: battles per device of the distribution check.
        max_steps: battle length (0: the scenario's, 150).
        step_battles: battles of the identical-input ``battle_step`` check.
        step_steps: steps of that check's reference rollout.
        sampler_items: items in the sampler checks' buffers.
        sampler_draws: draws of the sampler's distribution check.
        updates: MADDPG updates compared.
        alpha: family-wise significance level of each distribution check.
        max_out: largest fraction of battle-steps out of tolerance in the identical-input check.
        throughput_battles: battle counts of the throughput tables.
        throughput_seconds: timed seconds per env measurement.
        train_steps: steps of every battle per collection in the training throughput (at least
            the default recipe's ``n_step``, 16: its own ``frames_per_batch / num_envs``).
        train_iterations: timed iterations of the training throughput (after one warm-up).
        seed: seed of the reference side (the device's distribution samples use ``seed + 1``).
        sections: the checks to run, a subset of :data:`SECTIONS`.

    Examples:
        >>> CheckConfig(battles=64).battles
        64
        >>> CheckConfig(alpha=1.5)
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: alpha=1.5 is out of range: must be < 1.0
    """

    device: str = "cuda"
    reference: str = "cpu"
    scenario: str = "train-1"
    battles: int = 4096
    max_steps: int = 0
    step_battles: int = 256
    step_steps: int = 60
    sampler_items: int = 2000
    sampler_draws: int = 200_000
    updates: int = 3
    alpha: float = 1e-3
    max_out: float = 1e-3
    throughput_battles: tuple[int, ...] = (4096, 65536)
    throughput_seconds: float = 2.0
    train_steps: int = 16
    train_iterations: int = 2
    seed: int = 0
    sections: tuple[str, ...] = SECTIONS

    def check(self) -> None:
        for name in ("device", "reference"):
            try:
                torch.device(getattr(self, name))
            except (RuntimeError, TypeError):
                raise ConfigError(f"{name}={getattr(self, name)!r} is not a torch device (cpu, cuda, cuda:N)") from None
        for name in ("step_battles", "step_steps", "updates", "train_steps", "train_iterations"):
            check_range(name, getattr(self, name), 1)
        check_range("battles", self.battles, 2)
        check_range("sampler_items", self.sampler_items, 2)
        check_range("sampler_draws", self.sampler_draws, 100)
        check_range("max_steps", self.max_steps, 0)
        check_range("alpha", self.alpha, 0.0, 1.0, low_open=True, high_open=True)
        check_range("max_out", self.max_out, 0.0, 1.0)
        check_range("throughput_seconds", self.throughput_seconds, 0.0, low_open=True)
        for b in self.throughput_battles:
            check_range("throughput_battles", b, 1)
        unknown = [s for s in self.sections if s not in SECTIONS]
        if unknown:
            raise ConfigError(f"sections={list(self.sections)!r}: unknown {unknown} (known: {', '.join(SECTIONS)})")


@dataclasses.dataclass
class CheckResult:
    """One line of the report.

    Args:
        name: what was compared.
        kind: ``bitwise``, ``tolerance``, ``distribution`` or ``runs``.
        passed: whether it holds.
        detail: the numbers behind the verdict.
    """

    name: str
    kind: str
    passed: bool
    detail: str


# ---------------------------------------------------------------------------- comparison helpers
def bitwise_equal(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Whether two tensors hold the same bits: shape, dtype and every byte (a NaN equals a NaN
    of the same payload; ``0.0`` and ``-0.0`` differ), wherever they live.

    Args:
        a: a tensor.
        b: another, on any device.

    Examples:
        >>> bitwise_equal(torch.tensor([0.0, float("nan")]), torch.tensor([0.0, float("nan")]))
        True
        >>> bitwise_equal(torch.tensor([0.0]), torch.tensor([-0.0]))
        False
    """
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    a, b = a.detach().cpu().contiguous(), b.detach().cpu().contiguous()
    if a.dtype.is_floating_point or a.dtype.is_complex:
        return bool(torch.equal(a.view(torch.uint8), b.view(torch.uint8)))
    return bool(torch.equal(a, b))


def normalized_error(ref: torch.Tensor, other: torch.Tensor, rtol: float, atol: float) -> torch.Tensor:
    """``|other - ref| / (atol + rtol·|ref|)`` elementwise, in float64 on the CPU: ``<= 1`` is
    within tolerance. NaN against NaN is 0, NaN against a number infinite; equal infinities 0.

    Args:
        ref: the reference values.
        other: the values checked (same shape, any device).
        rtol: relative tolerance.
        atol: absolute tolerance.

    Examples:
        >>> [round(e, 3) for e in normalized_error(torch.tensor([1.0, 2.0]), torch.tensor([1.0, 2.001]), 1e-3, 0.0).tolist()]
        [0.0, 0.5]
    """
    r = ref.detach().to("cpu", torch.float64)
    o = other.detach().to("cpu", torch.float64)
    err = (o - r).abs() / (atol + rtol * r.abs())
    same = (r == o) | (r.isnan() & o.isnan())  # equal infinities give inf - inf = NaN otherwise
    return torch.where(same, torch.zeros_like(err), torch.nan_to_num(err, nan=math.inf))


def rows_out_of_tolerance(ref: dict[str, torch.Tensor], other: dict[str, torch.Tensor], rtol: float = 1e-5,
                          atol: float = 1e-5) -> tuple[torch.Tensor, dict[str, float]]:
    """Which rows (dim 0: battles) differ anywhere, and the worst in-tolerance error per leaf.

    Float leaves compare by :func:`normalized_error`, the others (bool, int) exactly.

    Args:
        ref: ``{name: (B, ...)}`` reference leaves.
        other: the same names, compared.
        rtol: relative tolerance of float leaves.
        atol: absolute tolerance of float leaves.

    Returns:
        ``(out (B,) bool, {name: largest normalized error of the rows within tolerance}``, 0 for
        exact leaves).

    Examples:
        >>> ref = {"x": torch.tensor([[1.0], [2.0]]), "k": torch.tensor([1, 2])}
        >>> out, worst = rows_out_of_tolerance(ref, {"x": torch.tensor([[1.0], [2.5]]), "k": torch.tensor([1, 2])})
        >>> out.tolist(), worst
        ([False, True], {'x': 0.0, 'k': 0.0})
    """
    if ref.keys() != other.keys():
        raise ValueError(f"different leaves: {sorted(set(ref) ^ set(other))}")
    out, errors = None, {}
    for name, r in ref.items():
        o = other[name]
        if r.shape != o.shape:
            raise ValueError(f"{name}: shape {tuple(o.shape)} against {tuple(r.shape)}")
        if r.dtype.is_floating_point:
            err = normalized_error(r, o, rtol, atol).reshape(r.shape[0], -1).amax(1)
        else:
            err = torch.where((r.cpu() != o.cpu()).reshape(r.shape[0], -1).any(1), math.inf, 0.0).double()
        errors[name] = err
        bad = err > 1
        out = bad if out is None else out | bad
    worst = {n: float(e[~out].max()) if bool((~out).any()) else 0.0 for n, e in errors.items()}
    return out, worst


def negligible_difference(ref: torch.Tensor, other: torch.Tensor, rel: float = 1e-3) -> bool:
    """Whether two samples' means and stds differ by at most ``rel`` of the scale ``|mean| + std``.

    Rounding differs between devices (another ``sin``, another order of a sum), and over a
    battle it moves a nearly deterministic quantity (a fixed layout's positions, say) by far
    less than this, yet enough for a two-sample test of such near-constants to reject.

    Args:
        ref: one sample.
        other: another.
        rel: the margin, relative to the reference's scale.

    Examples:
        >>> negligible_difference(torch.full((50,), 0.3), torch.full((50,), 0.3 + 1e-7))
        True
        >>> negligible_difference(torch.full((50,), 0.3), torch.full((50,), 0.31))
        False
    """
    ref, other = ref.double(), other.double()
    margin = rel * (float(ref.mean().abs()) + float(ref.std())) + 1e-12
    return abs(float(ref.mean() - other.mean())) <= margin and abs(float(ref.std() - other.std())) <= margin


def ks_pvalue(ref: torch.Tensor, other: torch.Tensor) -> float:
    """Two-sample Kolmogorov–Smirnov p-value (two-sided; conservative for discrete values).

    Args:
        ref: one sample, ``(n,)``.
        other: another, ``(m,)``.

    Examples:
        >>> ks_pvalue(torch.arange(100.0), torch.arange(100.0)) == 1.0
        True
    """
    from scipy.stats import ks_2samp

    return float(ks_2samp(ref.double().cpu().numpy(), other.double().cpu().numpy()).pvalue)


def counts_pvalue(ref: torch.Tensor, other: torch.Tensor) -> float:
    """Chi-square p-value that two samples of a discrete value come from one distribution.

    Categories whose pooled count is below 10 are merged into one (so that every expected
    count is at least about 5); one category in all is p = 1.

    Args:
        ref: one sample of discrete values, ``(n,)``.
        other: another, ``(m,)``.

    Examples:
        >>> counts_pvalue(torch.tensor([0, 1] * 50), torch.tensor([0, 1] * 40)) > 0.9
        True
        >>> counts_pvalue(torch.tensor([0] * 90 + [1] * 10), torch.tensor([0] * 10 + [1] * 90)) < 1e-9
        True
    """
    from scipy.stats import chi2_contingency

    values = torch.cat([ref.cpu(), other.cpu()]).double()
    cats, inverse = values.unique(return_inverse=True)
    table = torch.zeros(2, len(cats), dtype=torch.float64)
    table[0].index_add_(0, inverse[: len(ref)], torch.ones(len(ref), dtype=torch.float64))
    table[1].index_add_(0, inverse[len(ref):], torch.ones(len(other), dtype=torch.float64))
    small = table.sum(0) < 10
    if bool(small.any()):
        table = torch.cat([table[:, ~small], table[:, small].sum(1, keepdim=True)], 1)
        table = table[:, table.sum(0) > 0]
    if table.shape[1] < 2:
        return 1.0
    return float(chi2_contingency(table.numpy(), correction=False).pvalue)


def compare_samples(ref: dict[str, torch.Tensor], other: dict[str, torch.Tensor], *, alpha: float,
                    categorical: Callable[[str], bool] = lambda name: False) -> list[dict[str, Any]]:
    """Two-sample tests of every quantity, at family-wise level ``alpha`` (Bonferroni).

    A quantity differs when its p-value is below ``alpha / m`` (``m`` quantities) and, for a
    continuous one, its mean or std differs by more than :func:`negligible_difference` allows
    (0.1 % of its scale): two devices round differently, which a KS test of a nearly constant
    quantity would call a difference.

    Args:
        ref: ``{name: (n,)}`` per-battle values of the reference.
        other: the same names, ``(m,)`` values of the device.
        alpha: family-wise significance level.
        categorical: which names are discrete outcomes (chi-square on counts; else KS).

    Returns:
        one dict per quantity: ``name``, ``test``, ``p``, ``ref_mean``, ``other_mean``, ``differs``.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> a = {"x": torch.randn(500, generator=g)}
        >>> compare_samples(a, {"x": torch.randn(500, generator=g)}, alpha=1e-3)[0]["differs"]
        False
        >>> compare_samples(a, {"x": torch.randn(500, generator=g) + 1}, alpha=1e-3)[0]["differs"]
        True
    """
    if ref.keys() != other.keys():
        raise ValueError(f"different quantities: {sorted(set(ref) ^ set(other))}")
    threshold = alpha / max(len(ref), 1)
    rows = []
    for name, r in ref.items():
        o = other[name]
        discrete = categorical(name)
        p = counts_pvalue(r, o) if discrete else ks_pvalue(r, o)
        differs = p < threshold and (discrete or not negligible_difference(r, o))
        rows.append({"name": name, "test": "chi2" if discrete else "ks", "p": p, "ref_mean": float(r.double().mean()),
                     "other_mean": float(o.double().mean()), "differs": bool(differs)})
    return rows


def distribution_result(name: str, rows: list[dict[str, Any]], alpha: float) -> CheckResult:
    """One report line for a family of :func:`compare_samples` rows (names the worst ones).

    Args:
        name: the family's name.
        rows: the rows.
        alpha: the family-wise level they were tested at.

    Examples:
        >>> distribution_result("x", [{"name": "a", "test": "ks", "p": 0.5, "ref_mean": 0.0,
        ...                            "other_mean": 0.0, "differs": False}], 1e-3).passed
        True
    """
    failed = [r for r in rows if r["differs"]]
    lowest = min(rows, key=lambda r: r["p"])
    detail = (f"{len(rows)} quantities at family-wise alpha {alpha:g}; lowest p {lowest['p']:.2g} "
              f"({lowest['name']}, {lowest['test']})")
    if failed:
        detail += "; differ: " + ", ".join(
            f"{r['name']} (p {r['p']:.2g}, mean {r['ref_mean']:.4g} vs {r['other_mean']:.4g})" for r in failed[:5])
        if len(failed) > 5:
            detail += f" and {len(failed) - 5} more"
    return CheckResult(name, "distribution", not failed, detail)


def on_device(t: torch.Tensor | torch.device, device: str | torch.device) -> bool:
    """Whether ``t`` lives on ``device`` (``cuda`` means the current CUDA device, as in torch).

    Examples:
        >>> on_device(torch.zeros(1), "cpu")
        True
    """
    where = t if isinstance(t, torch.device) else t.device
    want = torch.device(device)
    if want.type == "cuda" and want.index is None:
        want = torch.device("cuda", torch.cuda.current_device())
    if where.type == "cuda" and where.index is None:
        where = torch.device("cuda", torch.cuda.current_device())
    return where == want


def quiet_torchrl() -> None:
    """Only warnings and errors from torchrl's logger (its import sets it to INFO: import first)."""
    import torchrl  # noqa: F401

    logging.getLogger("torchrl").setLevel(logging.WARNING)


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


@contextlib.contextmanager
def full_float32():
    """Matmuls and convolutions in full float32 (TF32 off) inside the block, as on the CPU."""
    saved = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32)
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    try:
        yield
    finally:
        torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = saved


# ---------------------------------------------------------------------------- ops (bitwise)
def check_ops(cfg: CheckConfig) -> list[CheckResult]:
    """The primitives of :mod:`uavswarm.scenario.ops` against the obvious calls, on the device."""
    from uavswarm.scenario.ops import amin_short, float_mask, mask_zero, stack_last
    from uavswarm.scenario.sensing import vector_length

    dev = torch.device(cfg.device)
    g = torch.Generator(device=dev).manual_seed(cfg.seed)
    x = torch.randn(4096, 7, 3, generator=g, device=dev) * 50
    mask = torch.rand(4096, 7, 3, generator=g, device=dev) < 0.5
    cases = {
        "float_mask == mask.to(float32)": (float_mask(mask), mask.to(torch.float32)),
        "mask_zero == x * float_mask (finite x)": (mask_zero(mask, x), x * float_mask(mask)),
        "stack_last == torch.stack(-1)": (stack_last(list(x.unbind(-1))), torch.stack(list(x.unbind(-1)), -1)),
        "amin_short == amin (dim 1)": (amin_short(x, 1), x.amin(1)),
        "vector_length == pow(2).sum(-1).sqrt()": (vector_length(x[..., :2]), x[..., :2].pow(2).sum(-1).sqrt()),
    }
    return [CheckResult(f"ops: {name}", "bitwise", bitwise_equal(a, b), f"{a.numel()} values on {dev}")
            for name, (a, b) in cases.items()]


# ---------------------------------------------------------------------------- env
def _overrides(cfg: CheckConfig) -> dict:
    return {"max_steps": cfg.max_steps} if cfg.max_steps else {}


def env_sample(device: str, scenario: str, battles: int, seed: int, max_steps: int = 0) -> dict[str, torch.Tensor]:
    """Per-battle quantities of ``battles`` battles played to their end by the scripted red doctrine.

    Each battle's first episode: its outcomes (``episode/<key>`` of ``EPISODE_KEYS`` and
    ``episode/length``) and the mean over its steps of every feature of the detect and attack
    observations (averaged over the group's UAVs: ``obs/<group>/<i>``) and of the global state
    (``state/<i>``).

    Args:
        device: the env's device.
        scenario: scenario name.
        battles: number of battles (one batched env).
        seed: the env's seed.
        max_steps: battle length (0: the scenario's).

    Returns:
        ``{name: (battles,) float64}`` on the CPU.

    Examples:
        >>> s = env_sample("cpu", "train-1", 4, seed=0, max_steps=5)
        >>> s["episode/length"].tolist(), len(s) > 100
        ([5.0, 5.0, 5.0, 5.0], True)
    """
    from uavswarm.envs import SwarmEnv
    from uavswarm.envs.swarm_env import EPISODE_KEYS, GROUPS

    env = SwarmEnv(scenario, num_envs=battles, device=device, seed=seed, **({"max_steps": max_steps} if max_steps else {}))
    dev = env.device
    td = env.reset()
    finished = torch.zeros(battles, dtype=torch.bool, device=dev)
    length = torch.zeros(battles, dtype=torch.float64, device=dev)
    steps = torch.zeros(battles, dtype=torch.float64, device=dev)
    sums = {g: None for g in GROUPS}
    state_sum = None
    outcomes = {k: torch.zeros(battles, dtype=torch.float64, device=dev) for k in EPISODE_KEYS}
    with torch.no_grad():
        for t in range(env.scenario.max_steps):
            td = env.scripted_action(td)
            td, root = env.step_and_maybe_reset(td)
            nxt = td["next"]
            active = (~finished).double()
            for g in GROUPS:
                obs = nxt[g, "observation"].double().mean(1) * active[:, None]  # (B, OBS_DIM)
                sums[g] = obs if sums[g] is None else sums[g] + obs
            state = nxt["state"].double() * active[:, None]
            state_sum = state if state_sum is None else state_sum + state
            steps += active
            done = nxt["done"].reshape(battles)
            newly = done & ~finished
            for k in EPISODE_KEYS:
                outcomes[k] = torch.where(newly, nxt["episode", k].reshape(battles).double(), outcomes[k])
            length = torch.where(newly, torch.full_like(length, t + 1), length)
            finished |= done
            td = root
            if bool(finished.all()):
                break
    out = {f"episode/{k}": v for k, v in outcomes.items()}
    out["episode/length"] = length
    for g, s in sums.items():
        mean = s / steps[:, None]
        out.update({f"obs/{g}/{i}": mean[:, i] for i in range(mean.shape[1])})
    mean = state_sum / steps[:, None]
    out.update({f"state/{i}": mean[:, i] for i in range(mean.shape[1])})
    return {k: v.cpu() for k, v in out.items()}


def _is_categorical(name: str) -> bool:
    return name.startswith("episode/") and name.split("/", 1)[1] in CATEGORICAL


def check_env(cfg: CheckConfig) -> list[CheckResult]:
    """The env on the device: deterministic (bitwise), and distributed as on the reference."""
    from uavswarm.envs import SwarmEnv

    results = []
    # Same seed, same (deterministic) policy: the same rollout on one device, resets included.
    steps = 40
    runs = []
    for _ in range(2):
        env = SwarmEnv(cfg.scenario, num_envs=min(cfg.battles, 512), device=cfg.device, seed=cfg.seed,
                       max_steps=min(cfg.max_steps or 25, 25))
        td, leaves = env.reset(), []
        with torch.no_grad():
            for _ in range(steps):
                td = env.scripted_action(td)
                td, root = env.step_and_maybe_reset(td)
                leaves.append(td["next"].clone())
                td = root
        runs.append(torch.stack(leaves, 1))
    keys = sorted(runs[0].keys(True, True), key=str)
    same = all(bitwise_equal(runs[0][k], runs[1][k]) for k in keys)
    results.append(CheckResult("env: same seed, same policy, same rollout (device)", "bitwise", same,
                               f"{len(keys)} leaves of {steps} steps of {runs[0].shape[0]} battles, with resets"))

    ref = env_sample(cfg.reference, cfg.scenario, cfg.battles, cfg.seed, cfg.max_steps)
    dev = env_sample(cfg.device, cfg.scenario, cfg.battles, cfg.seed + 1, cfg.max_steps)
    rows = compare_samples({k: v for k, v in ref.items() if k.startswith("episode/")},
                           {k: v for k, v in dev.items() if k.startswith("episode/")},
                           alpha=cfg.alpha, categorical=_is_categorical)
    win = (float(ref["episode/win"].mean()) * 100, float(dev["episode/win"].mean()) * 100)
    outcome = distribution_result(f"env: battle outcomes, {cfg.battles} battles per device", rows, cfg.alpha)
    outcome.detail += f"; red wins {win[0]:.1f} % vs {win[1]:.1f} %"
    results.append(outcome)
    rows = compare_samples({k: v for k, v in ref.items() if not k.startswith("episode/")},
                           {k: v for k, v in dev.items() if not k.startswith("episode/")}, alpha=cfg.alpha)
    results.append(distribution_result("env: per-battle means of observation and state features", rows, cfg.alpha))
    return results


def _state_leaves(state, out: dict | None = None, prefix: str = "") -> dict[str, torch.Tensor]:
    leaves = {f"{prefix}{k}": v for k, v in state.to_tensordict().items(True, True)}
    for k, v in (out or {}).items():
        if isinstance(v, torch.Tensor):
            leaves[f"out.{k}"] = v
    return leaves


def check_step(cfg: CheckConfig) -> list[CheckResult]:
    """``battle_step`` and the observations on identical inputs, reference against device.

    Along a reference rollout of the scripted doctrine, every step's state, actions and
    uniforms are copied to the device and stepped there too; each step restarts from the
    reference state, so rounding never accumulates. Also the claim that the C kernel is the
    PyTorch observation code bit for bit, on the reference CPU.
    """
    from uavswarm.scenario import BattleConstants, battle_step, initial_state, n_random, observe_and_state, scenario_config
    from uavswarm.scenario import native, scripted_policy
    from uavswarm.scenario.observe import observe_and_state_torch

    scen = scenario_config(cfg.scenario, **_overrides(cfg))
    ref_dev, dev = torch.device(cfg.reference), torch.device(cfg.device)
    const_ref, const_dev = BattleConstants.from_config(scen, ref_dev), BattleConstants.from_config(scen, dev)
    gen = torch.Generator(device=ref_dev).manual_seed(cfg.seed)
    state = initial_state(const_ref, cfg.step_battles, gen)
    out_rows = torch.zeros(0, dtype=torch.bool)
    obs_rows = torch.zeros(0, dtype=torch.bool)
    worst_step: dict[str, float] = {}
    worst_obs: dict[str, float] = {}
    kernel_same = True
    with torch.no_grad():
        for _ in range(cfg.step_steps):
            turn, accel, choice = scripted_policy(state, const_ref)
            uniforms = torch.rand((cfg.step_battles, n_random(const_ref)), generator=gen, device=ref_dev)
            nxt_ref, info_ref = battle_step(state, const_ref, turn, accel, choice, uniforms)
            nxt_dev, info_dev = battle_step(state.to(dev), const_dev, turn.to(dev), accel.to(dev), choice.to(dev),
                                            uniforms.to(dev))
            bad, worst = rows_out_of_tolerance(_state_leaves(nxt_ref, info_ref), _state_leaves(nxt_dev, info_dev))
            out_rows = torch.cat([out_rows, bad])
            for k, v in worst.items():
                worst_step[k] = max(worst_step.get(k, 0.0), v)
            obs_ref = observe_and_state(nxt_ref, const_ref)
            obs_dev = observe_and_state(nxt_ref.to(dev), const_dev)
            bad, worst = rows_out_of_tolerance({"observation": obs_ref[0], "state": obs_ref[1]},
                                               {"observation": obs_dev[0], "state": obs_dev[1]})
            obs_rows = torch.cat([obs_rows, bad])
            for k, v in worst.items():
                worst_obs[k] = max(worst_obs.get(k, 0.0), v)
            if ref_dev.type == "cpu":
                torch_path = observe_and_state_torch(nxt_ref, const_ref)
                kernel_same &= bitwise_equal(obs_ref[0], torch_path[0]) and bitwise_equal(obs_ref[1], torch_path[1])
            state = nxt_ref
    n = len(out_rows)
    results = []
    for name, rows, worst in (("battle_step (state and outcomes)", out_rows, worst_step),
                              ("observe_and_state", obs_rows, worst_obs)):
        frac = float(rows.double().mean())
        top = max(worst, key=worst.get)
        results.append(CheckResult(
            f"step: {name} on identical inputs", "tolerance", frac <= cfg.max_out,
            f"{int(rows.sum())} of {n} battle-steps out of rtol=atol=1e-5 (allowed {cfg.max_out:g}); worst "
            f"in-tolerance error {worst[top]:.3g} of the tolerance ({top})"))
    if ref_dev.type == "cpu":
        path = "C kernel" if native.available() else "PyTorch (kernel unavailable: nothing to compare)"
        results.append(CheckResult("step: observations, C kernel == PyTorch code (reference CPU)", "bitwise",
                                   kernel_same, f"{n} battle-steps; CPU observations from the {path}"))
    return results


# ---------------------------------------------------------------------------- sampler
def _sampler_buffer(device: str, items: int, generator: torch.Generator, batch_size: int):
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    from uavswarm.replay import RewardTDPrioritizedSampler

    sampler = RewardTDPrioritizedSampler(items, device=device, psi=math.inf, beta=0.4)
    rb = ReplayBuffer(storage=LazyTensorStorage(items, device=device), sampler=sampler, batch_size=batch_size,
                      generator=generator)
    return rb, sampler


def check_sampler(cfg: CheckConfig) -> list[CheckResult]:
    """The Reward-TD sampler on the device against the reference, on the same stored data."""
    from tensordict import TensorDict

    n, batch = cfg.sampler_items, 1000
    g = torch.Generator().manual_seed(cfg.seed)
    reward = (torch.randn(n, generator=g) * 2).round(decimals=1)  # rounded: many reward ties
    td_abs = torch.empty(n).exponential_(generator=g)
    td_abs[: n // 20] = td_abs[n // 20]  # and some TD ties
    data = TensorDict({"observation": torch.arange(n, dtype=torch.float32)[:, None], "reward": reward}, [n])
    buffers = {}
    for side in ("reference", "device"):
        device = getattr(cfg, side)
        rb, sampler = _sampler_buffer(device, n, torch.Generator().manual_seed(cfg.seed + 7), batch)
        rb.extend(data.to(device))
        rb.update_priority(torch.arange(n, device=device), td_abs.to(device))
        buffers[side] = (rb, sampler)
    (rb_r, s_r), (rb_d, s_d) = buffers["reference"], buffers["device"]
    results = []
    ranks_r, ranks_d = s_r.ranks(), s_d.ranks()
    same = all(bitwise_equal(ranks_r[k], ranks_d[k]) for k in ("rank_td", "rank_reward"))
    results.append(CheckResult("sampler: TD and reward ranks (integers)", "bitwise", same, f"{n} items with ties"))
    p_r, p_d = s_r.probabilities(), s_d.probabilities()
    err = float(normalized_error(p_r, p_d, 1e-5, 1e-12).max())
    results.append(CheckResult("sampler: probabilities (eq. 25)", "tolerance", err <= 1,
                               f"worst error {err:.3g} of rtol=1e-5"))
    # The trainer draws from a CPU generator on every device: the same uniforms on both.
    idx_r, idx_d, w_err = [], [], 0.0
    for _ in range(5):
        _, info_r = rb_r.sample(return_info=True)
        _, info_d = rb_d.sample(return_info=True)
        idx_r.append(torch.as_tensor(info_r["index"]).cpu())
        idx_d.append(torch.as_tensor(info_d["index"]).cpu())
        same_rows = idx_r[-1] == idx_d[-1]
        w_err = max(w_err, float(normalized_error(torch.as_tensor(info_r["priority_weight"])[same_rows],
                                                  torch.as_tensor(info_d["priority_weight"]).cpu()[same_rows],
                                                  1e-5, 1e-9).max()))
        new_td = torch.rand(batch, generator=g)
        rb_r.update_priority(info_r["index"], new_td.to(cfg.reference))
        rb_d.update_priority(info_d["index"], new_td.to(cfg.device))
    agree = float((torch.cat(idx_r) == torch.cat(idx_d)).double().mean())
    results.append(CheckResult("sampler: indices drawn from the same uniforms, and their weights", "tolerance",
                               agree >= 1 - cfg.max_out and w_err <= 1,
                               f"{agree * 100:.3f} % of {5 * batch} draws equal (allowed {cfg.max_out * 100:g} % "
                               f"apart); weights' worst error {w_err:.3g} of rtol=1e-5"))
    ranks_r, ranks_d = s_r.ranks(), s_d.ranks()
    if agree == 1.0:
        same = all(bitwise_equal(ranks_r[k], ranks_d[k]) for k in ("rank_td", "rank_reward", "count"))
        results.append(CheckResult("sampler: ranks and counts after 5 draw + TD-update cycles", "bitwise", same,
                                   "same draws, same TD updates"))
    # The device's own generator: its draws distributed as the reference's probabilities.
    rb_o, s_o = _sampler_buffer(cfg.device, n, torch.Generator(device=cfg.device).manual_seed(cfg.seed + 11), batch)
    rb_o.extend(data.to(cfg.device))
    rb_o.update_priority(torch.arange(n, device=cfg.device), td_abs.to(cfg.device))
    counts = torch.zeros(n, dtype=torch.float64)
    rounds = max(1, cfg.sampler_draws // batch)
    for _ in range(rounds):
        _, info = rb_o.sample(return_info=True)
        counts += torch.bincount(torch.as_tensor(info["index"]).cpu(), minlength=n).double()
    results.append(_chi_square_result(counts, p_r, cfg.alpha))
    return results


def _chi_square_result(counts: torch.Tensor, p: torch.Tensor, alpha: float) -> CheckResult:
    """Drawn ``counts`` against probabilities ``p`` (bins of expected count < 5 pooled)."""
    from scipy.stats import chisquare

    expected = p.double().cpu() * counts.sum()
    small = expected < 5
    obs = torch.cat([counts[~small], counts[small].sum().reshape(1)]) if bool(small.any()) else counts
    exp = torch.cat([expected[~small], expected[small].sum().reshape(1)]) if bool(small.any()) else expected
    keep = exp > 0
    pvalue = float(chisquare(obs[keep].numpy(), exp[keep].numpy() * obs[keep].sum().item() / exp[keep].sum().item()).pvalue)
    return CheckResult("sampler: draws of the device's own generator against the reference's probabilities",
                       "distribution", pvalue >= alpha,
                       f"chi-square over {int(keep.sum())} bins, {int(counts.sum())} draws: p {pvalue:.3g} (alpha {alpha:g})")


# ---------------------------------------------------------------------------- MADDPG
def _maddpg_recipe(name: str, device: str, num_envs: int = 8, frames_per_batch: int = 256):
    from uavswarm.maddpg.config import load_recipe

    recipe = load_recipe(ROOT / "recipes" / name)
    train = recipe.train.replace(num_envs=num_envs, frames_per_batch=frames_per_batch, warmup_frames=frames_per_batch,
                                 eval_every=0, checkpoint_every=0, progress_bar=False, revert_margin=None,
                                 gate_actor_lr=None, device=device)
    return recipe.replace(train=train, logger=recipe.logger.replace(backend="none"))


def _parameters(learner) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in learner.state_dict().items() if v.dtype.is_floating_point}


def _learner_copy(learner, recipe, device: str, fused: bool):
    from uavswarm.envs import SwarmEnv
    from uavswarm.maddpg.learner import MADDPGLearner

    env = SwarmEnv(recipe.train.scenario, num_envs=2, device=device, seed=0)  # for the specs, on the device
    copy_ = MADDPGLearner.from_env(env, maddpg=recipe.maddpg, network=recipe.network, exploration=recipe.exploration,
                                   device=device)
    copy_.load_state_dict({k: v.to(device) for k, v in learner.state_dict().items()})
    if not fused:
        copy_.loss_module.fused_loss = None
    return copy_


def compare_updates(recipe_name: str, cfg: CheckConfig, fused: bool) -> CheckResult:
    """``cfg.updates`` MADDPG updates from the same parameters on the same minibatches, both devices."""
    from uavswarm.maddpg.trainer import MADDPGTrainer

    recipe = _maddpg_recipe(recipe_name, cfg.reference)
    trainer = MADDPGTrainer(recipe)  # collects the minibatches on the reference
    trainer.collect()
    batches = []
    for _ in range(cfg.updates):
        b = trainer.replay_buffer.sample()
        if not recipe.maddpg.use_is_weights and "priority_weight" in b.keys():
            b = b.exclude("priority_weight")
        batches.append(b)
    ref = _learner_copy(trainer.learner, recipe, cfg.reference, fused)
    dev = _learner_copy(trainer.learner, recipe, cfg.device, fused)
    start = _parameters(ref)
    loss_err, td_err = 0.0, 0.0
    with full_float32():
        for b in batches:
            b_ref, b_dev = b.clone().to(cfg.reference), b.clone().to(cfg.device)
            out_ref, out_dev = ref.update(b_ref), dev.update(b_dev)
            for k in out_ref.keys():
                loss_err = max(loss_err, float(normalized_error(out_ref[k], out_dev[k], 1e-3, 1e-6).max()))
            td_err = max(td_err, float(normalized_error(b_ref["td_error"], b_dev["td_error"], 1e-3, 1e-6).max()))
    end_ref, end_dev = _parameters(ref), _parameters(dev)
    step_err = 0.0
    for k in start:
        step_ref, step_dev = end_ref[k] - start[k], end_dev[k] - start[k]
        norm = float(step_ref.norm())
        if norm > 0:
            step_err = max(step_err, float((step_dev - step_ref).norm()) / norm)
    path = "fused" if fused else "reference"
    passed = loss_err <= 1 and td_err <= 1 and step_err <= 1e-2
    return CheckResult(f"maddpg: {cfg.updates} updates, {recipe_name.removesuffix('.toml')} ({path} path)",
                       "tolerance", passed,
                       f"losses' worst error {loss_err:.3g} and TD errors' {td_err:.3g} of rtol=1e-3; parameter "
                       f"steps' worst relative difference {step_err:.3g} (allowed 1e-2)")


def check_maddpg(cfg: CheckConfig) -> list[CheckResult]:
    """MADDPG updates against the reference, then one whole loop iteration on the device."""
    from uavswarm.maddpg.config import DEFAULT_RECIPE, PAPER_RECIPE
    from uavswarm.maddpg.trainer import MADDPGTrainer

    results = [compare_updates(DEFAULT_RECIPE, cfg, fused=True), compare_updates(DEFAULT_RECIPE, cfg, fused=False),
               compare_updates(PAPER_RECIPE, cfg, fused=True)]
    metrics = {}
    for side in ("reference", "device"):
        trainer = MADDPGTrainer(_maddpg_recipe(DEFAULT_RECIPE, getattr(cfg, side)))
        metrics[side] = trainer.train(frames=trainer.recipe.train.frames_per_batch, progress=False)
        if side == "device":
            params_here = all(on_device(p, cfg.device) for p in trainer.learner.state_dict().values())
            storage = trainer.replay_buffer.storage
            stored_on = torch.device(storage.device) if getattr(storage, "device", None) is not None else None
    keys = ("loss/loss_value", "loss/loss_actor", "updates")
    finite = all(math.isfinite(metrics["device"].get(k, math.nan)) for k in keys)
    same_keys = set(metrics["device"]) == set(metrics["reference"])
    results.append(CheckResult(
        "maddpg: one loop iteration (collect, store, gradient steps) on the device", "runs",
        finite and same_keys and params_here and stored_on is not None and on_device(stored_on, cfg.device),
        ", ".join(f"{k} {metrics['device'].get(k, math.nan):.4g} (reference {metrics['reference'].get(k, math.nan):.4g})"
                  for k in keys) + f"; parameters on the device: {params_here}; buffer on {stored_on}"))
    return results


# ---------------------------------------------------------------------------- meta
def _meta_recipe(device: str, seed: int):
    from uavswarm.meta.config import load_meta_recipe

    recipe = load_meta_recipe(ROOT / "recipes" / "mw_maddpg.toml")
    return recipe.replace(
        tasks=recipe.tasks.replace(num_envs=4, support_frames=64, query_frames=64, batch_size=32),
        meta_train=recipe.meta_train.replace(iterations=1, meta_steps_per_iteration=2, checkpoint_every=0,
                                             progress_bar=False, device=device, seed=seed),
        replay=recipe.replay.replace(capacity=1024),
        logger=recipe.logger.replace(backend="none"),
    )


def check_meta(cfg: CheckConfig) -> list[CheckResult]:
    """One MW-MADDPG meta-iteration (recipes/mw_maddpg.toml, small tasks) on each device."""
    from uavswarm.meta.mw_maddpg import MetaMADDPGTrainer

    summaries, verdicts = {}, {}
    for side in ("reference", "device"):
        device = torch.device(getattr(cfg, side))
        with tempfile.TemporaryDirectory() as tmp, full_float32():
            trainer = MetaMADDPGTrainer(_meta_recipe(str(device), cfg.seed), output_dir=tmp)
            before = {k: v.detach().cpu().clone() for k, v in trainer.initialization()["actor"]["attack"].items()}
            w0 = trainer.meta.meta_weights.normalized().detach().cpu().clone()
            summary = trainer.iteration()
            after = trainer.initialization()["actor"]["attack"]
            weights = trainer.meta.meta_weights.normalized()
        moved = any(not torch.equal(before[k], after[k].cpu()) for k in before)
        tensors = list(trainer.learner.state_dict().values()) + [weights]
        verdicts[side] = {
            "finite": all(math.isfinite(v) for v in summary.values()),
            "on_device": all(on_device(t, device) for t in tensors),
            "xi_moved": moved,
            "weights_positive": bool((weights > 0).all()),
            "weights_moved": not torch.equal(w0, weights.detach().cpu()) or trainer.recipe.meta.weighting == "uniform",
        }
        summaries[side] = summary
    ok = all(verdicts["device"].values()) and set(summaries["device"]) == set(summaries["reference"])
    failed = [k for k, v in verdicts["device"].items() if not v]
    detail = (f"meta_loss {summaries['device']['meta_loss']:.4g} (reference {summaries['reference']['meta_loss']:.4g}), "
              f"W {[round(summaries['device'][k], 4) for k in sorted(summaries['device']) if k.startswith('W_')]} "
              f"(reference {[round(summaries['reference'][k], 4) for k in sorted(summaries['reference']) if k.startswith('W_')]})")
    if failed:
        detail += "; failed: " + ", ".join(failed)
    return [CheckResult("meta: one MW-MADDPG meta-iteration on the device", "runs", ok, detail)]


# ---------------------------------------------------------------------------- throughput
def env_throughput(device: str, battles: int, seconds: float, scenario: str = "train-1") -> dict[str, float]:
    """Battle-steps and agent-steps per second of ``SwarmEnv`` with random actions and auto-reset.

    The collector's loop (``rand_action``, ``step_and_maybe_reset``), timed with the device
    synchronized, after three warm-up steps.

    Args:
        device: the env's device.
        battles: parallel battles.
        seconds: at least this long (and at least 5 steps).
        scenario: scenario name.

    Examples:
        >>> r = env_throughput("cpu", 4, 0.01)
        >>> r["battles"], r["agent_steps_per_s"] == 7 * r["battle_steps_per_s"]
        (4, True)
    """
    from uavswarm.envs import SwarmEnv
    from uavswarm.scenario import N_UAV

    env = SwarmEnv(scenario, num_envs=battles, device=device, seed=0)
    dev = env.device
    td = env.reset()

    def step():
        nonlocal td
        td = env.rand_action(td)
        _, td = env.step_and_maybe_reset(td)

    with torch.no_grad():
        for _ in range(3):
            step()
        _synchronize(dev)
        n, start = 0, time.perf_counter()
        while n < 5 or time.perf_counter() - start < seconds:
            step()
            n += 1
            if n % 10 == 0:
                _synchronize(dev)
        _synchronize(dev)
        elapsed = time.perf_counter() - start
    rate = n * battles / elapsed
    return {"battles": battles, "battle_steps_per_s": rate, "agent_steps_per_s": rate * N_UAV}


def train_throughput(device: str, battles: int, steps: int, iterations: int) -> dict[str, float]:
    """Frames/s of collection, updates/s and frames/s of whole iterations of the MADDPG loop.

    The default recipe without its evaluations and gate, ``battles`` battles, each collection
    ``steps`` steps of every battle, the recipe's gradient steps per collection; the replay
    capacity holds at least two collections. Medians of ``iterations`` after one warm-up.

    Args:
        device: the trainer's device.
        battles: parallel battles.
        steps: steps of every battle per collection.
        iterations: timed iterations.

    Examples:
        >>> quiet_torchrl()  # no buffer-size lines
        >>> r = train_throughput("cpu", 2, 16, 1)  # 16 steps: the default recipe's n_step
        >>> r["frames_per_batch"], r["updates_per_batch"] > 0
        (32, True)
    """
    from uavswarm.maddpg.config import DEFAULT_RECIPE
    from uavswarm.maddpg.trainer import MADDPGTrainer

    fpb = battles * steps
    recipe = _maddpg_recipe(DEFAULT_RECIPE, device, num_envs=battles, frames_per_batch=fpb)
    recipe = recipe.replace(replay=recipe.replay.replace(capacity=max(recipe.replay.capacity, 2 * fpb)),
                            train=recipe.train.replace(warmup_frames=fpb))
    trainer = MADDPGTrainer(recipe)
    dev, updates = torch.device(device), recipe.maddpg.updates_per_batch
    collect_s, train_s = [], []
    for it in range(iterations + 1):
        _synchronize(dev)
        t0 = time.perf_counter()
        trainer.collect(fpb)
        _synchronize(dev)
        t1 = time.perf_counter()
        for _ in range(updates):
            trainer.train_step()
        _synchronize(dev)
        t2 = time.perf_counter()
        if it:
            collect_s.append(t1 - t0)
            train_s.append(t2 - t1)
    c, t = sorted(collect_s)[len(collect_s) // 2], sorted(train_s)[len(train_s) // 2]
    return {"battles": battles, "frames_per_batch": fpb, "updates_per_batch": updates, "collect_frames_per_s": fpb / c,
            "updates_per_s": updates / t, "iteration_frames_per_s": fpb / (c + t)}


def measure_throughput(cfg: CheckConfig) -> dict[str, list[dict]]:
    """Both throughput tables on the device (a row that runs out of memory says so)."""
    tables: dict[str, list[dict]] = {"env": [], "train": []}
    for battles in cfg.throughput_battles:
        for name, fn in (("env", lambda: env_throughput(cfg.device, battles, cfg.throughput_seconds, cfg.scenario)),
                         ("train", lambda: train_throughput(cfg.device, battles, cfg.train_steps, cfg.train_iterations))):
            try:
                tables[name].append(fn())
            except torch.cuda.OutOfMemoryError:
                tables[name].append({"battles": battles, "error": "out of memory"})
            except Exception as err:  # reported in its row; the other rows still run
                traceback.print_exc()
                tables[name].append({"battles": battles, "error": f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"})
            finally:
                if torch.device(cfg.device).type == "cuda":
                    torch.cuda.empty_cache()
    return tables


# ---------------------------------------------------------------------------- report
def skip_reason(device: str) -> str | None:
    """Why the check cannot run on ``device`` here (``None``: it can).

    Args:
        device: the device asked for.

    Examples:
        >>> skip_reason("cpu") is None
        True
    """
    if torch.device(device).type == "cuda" and not torch.cuda.is_available():
        return "skipped: no CUDA (torch.cuda.is_available() is False); nothing was checked"
    return None


def markdown_report(results: list[CheckResult], throughput: dict | None, cfg: CheckConfig, device_name: str) -> str:
    """The report: the checks' table, then the throughput tables.

    Examples:
        >>> print(markdown_report([CheckResult("ops: x", "bitwise", True, "4 values")], None, CheckConfig(), "cpu"))
        ... # doctest: +ELLIPSIS
        # GPU path check: cuda (cpu) against cpu
        ...
        | ops: x | bitwise | pass | 4 values |
        ...
    """
    lines = [f"# GPU path check: {cfg.device} ({device_name}) against {cfg.reference}", "",
             f"torch {torch.__version__}; scenario {cfg.scenario}; seed {cfg.seed}.", "",
             "| check | kind | result | detail |", "|---|---|---|---|"]
    lines += [f"| {r.name} | {r.kind} | {'pass' if r.passed else 'FAIL'} | {r.detail} |" for r in results]
    failed = sum(not r.passed for r in results)
    lines += ["", f"{len(results) - failed} passed, {failed} failed"]
    if throughput:
        lines += ["", f"## Throughput on {cfg.device} ({device_name})", "",
                  "| battles | battle-steps/s | agent-steps/s |", "|---:|---:|---:|"]
        for r in throughput["env"]:
            lines.append(f"| {r['battles']} | {r['error']} | |" if "error" in r else
                         f"| {r['battles']} | {r['battle_steps_per_s']:,.0f} | {r['agent_steps_per_s']:,.0f} |")
        lines += ["", f"MADDPG loop, default recipe without evaluations, {cfg.train_steps} steps of every battle per "
                  f"collection (median of {cfg.train_iterations} iterations):", "",
                  "| battles | frames/batch | updates/batch | collect frames/s | updates/s | iteration frames/s |",
                  "|---:|---:|---:|---:|---:|---:|"]
        for r in throughput["train"]:
            lines.append(f"| {r['battles']} | {r['error']} | | | | |" if "error" in r else
                         f"| {r['battles']} | {r['frames_per_batch']} | {r['updates_per_batch']} | "
                         f"{r['collect_frames_per_s']:,.0f} | {r['updates_per_s']:,.1f} | "
                         f"{r['iteration_frames_per_s']:,.0f} |")
    return "\n".join(lines) + "\n"


CHECKS: dict[str, Callable[[CheckConfig], list[CheckResult]]] = {
    "ops": check_ops, "env": check_env, "step": check_step, "sampler": check_sampler, "maddpg": check_maddpg,
    "meta": check_meta,
}


def build_parser() -> argparse.ArgumentParser:
    d = CheckConfig()
    p = argparse.ArgumentParser(prog="benchmarks/gpu_check.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--device", default=d.device, help="the device checked (cpu: a CPU-against-CPU run)")
    p.add_argument("--reference", default=d.reference, help="the device it is checked against")
    p.add_argument("--scenario", default=d.scenario, help="scenario of the env checks")
    p.add_argument("--battles", type=int, default=d.battles, help="battles per device of the distribution check")
    p.add_argument("--max-steps", type=int, default=d.max_steps, help="battle length (0: the scenario's)")
    p.add_argument("--step-battles", type=int, default=d.step_battles, help="battles of the identical-input step check")
    p.add_argument("--step-steps", type=int, default=d.step_steps, help="steps of the identical-input step check")
    p.add_argument("--sampler-items", type=int, default=d.sampler_items, help="items in the sampler checks' buffers")
    p.add_argument("--sampler-draws", type=int, default=d.sampler_draws, help="draws of the sampler's distribution check")
    p.add_argument("--updates", type=int, default=d.updates, help="MADDPG updates compared")
    p.add_argument("--alpha", type=float, default=d.alpha, help="family-wise significance level of each distribution check")
    p.add_argument("--max-out", type=float, default=d.max_out,
                   help="largest fraction of battle-steps (or draws) out of tolerance on identical inputs")
    p.add_argument("--throughput-battles", type=int, nargs="*", default=list(d.throughput_battles),
                   help="battle counts of the throughput tables (none: no throughput)")
    p.add_argument("--throughput-seconds", type=float, default=d.throughput_seconds, help="seconds per env measurement")
    p.add_argument("--train-steps", type=int, default=d.train_steps,
                   help="steps of every battle per collection in the training throughput")
    p.add_argument("--train-iterations", type=int, default=d.train_iterations,
                   help="timed iterations of the training throughput")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the reference side (the device's samples: seed + 1)")
    p.add_argument("--only", nargs="+", choices=SECTIONS, default=None, metavar="CHECK",
                   help=f"run only these checks ({', '.join(SECTIONS)})")
    p.add_argument("--skip", nargs="+", choices=SECTIONS, default=(), metavar="CHECK", help="leave these checks out")
    p.add_argument("--json", default=None, help="also write the results and throughput to this JSON file")
    return p


def parse_config(argv: list[str] | None = None) -> tuple[CheckConfig, argparse.Namespace]:
    """The validated settings of a command line (a bad value: the usage and exit status 2).

    Examples:
        >>> cfg, _ = parse_config(["--device", "cpu", "--battles", "64", "--skip", "throughput", "meta"])
        >>> cfg.device, cfg.battles, cfg.sections
        ('cpu', 64, ('ops', 'env', 'step', 'sampler', 'maddpg'))
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    sections = tuple(s for s in (args.only or SECTIONS) if s not in args.skip)
    if not args.throughput_battles:
        sections = tuple(s for s in sections if s != "throughput")
    try:
        cfg = CheckConfig(device=args.device, reference=args.reference, scenario=args.scenario, battles=args.battles,
                          max_steps=args.max_steps, step_battles=args.step_battles, step_steps=args.step_steps,
                          sampler_items=args.sampler_items, sampler_draws=args.sampler_draws, updates=args.updates,
                          alpha=args.alpha, max_out=args.max_out, throughput_battles=tuple(args.throughput_battles),
                          throughput_seconds=args.throughput_seconds, train_steps=args.train_steps,
                          train_iterations=args.train_iterations, seed=args.seed, sections=sections)
    except ConfigError as err:
        parser.error(str(err))
    dev = torch.device(cfg.device)
    if dev.type == "cuda" and torch.cuda.is_available() and dev.index is not None and dev.index >= torch.cuda.device_count():
        parser.error(f"--device {cfg.device}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return cfg, args


def main(argv: list[str] | None = None) -> int:
    """Run the checks; print the report; 0 when all passed or skipped, 1 when one failed."""
    cfg, args = parse_config(argv)
    quiet_torchrl()
    reason = skip_reason(cfg.device)
    if reason is not None:
        print(reason, flush=True)
        return 0
    dev = torch.device(cfg.device)
    device_name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else "CPU"
    results: list[CheckResult] = []
    for name in cfg.sections:
        if name in CHECKS:
            t0 = time.perf_counter()
            try:
                part = CHECKS[name](cfg)
            except Exception as err:  # one broken path must not hide the others' results
                traceback.print_exc()
                part = [CheckResult(f"{name}: the check raised", "runs", False,
                                    f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}")]
            results += part
            print(f"{name}: {sum(r.passed for r in part)}/{len(part)} passed ({time.perf_counter() - t0:.1f} s)",
                  file=sys.stderr, flush=True)
    throughput = measure_throughput(cfg) if "throughput" in cfg.sections else None
    report = markdown_report(results, throughput, cfg, device_name)
    print(report)
    if args.json:
        Path(args.json).write_text(json.dumps({"config": cfg.to_dict(), "device_name": device_name,
                                               "results": [dataclasses.asdict(r) for r in results],
                                               "throughput": throughput}, indent=1))
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
