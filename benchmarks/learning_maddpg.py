"""Learning benchmark: success rate on a scenario against wall-clock minutes of MADDPG training.

Trains the default recipe (``recipes/maddpg_rper_forget_ego_gated.toml``,
:data:`uavswarm.maddpg.config.DEFAULT_RECIPE`: Table 3 MADDPG with Reward-TD prioritized replay
and forgetting, plus the options of ``docs/maddpg.md`` that make it learn train-1; pass
``--recipe recipes/maddpg_rper_forget.toml`` for the paper's recipe without them) and, every
``--eval-every`` minutes of training time, evaluates the deterministic policy (no exploration
noise) for ``--battles`` battles. The random, charge and scripted baselines are measured in the
same run, on the same scenario, seed and battle count, so the numbers are comparable on a
shared machine. Evaluation time is not counted as training time.

One run (a scenario and a seed) prints (and writes with ``--out``) a Markdown table: minutes,
frames, gradient updates, success rate, team episode reward, ruin number; then the best of
those evaluated policies (``MADDPGTrainer.track_best``) re-evaluated on a fresh seed, since a
policy that has won may be lost again by later updates.

``--seeds`` and ``--scenarios`` take several values (``--seed`` and ``--scenario`` are the same
options): every (scenario, seed) pair is one run, in its own process when there are several,
``--jobs`` of them at a time, each with one torch and OpenMP thread (``--threads``). Each run
writes ``<out-dir>/<scenario>/seed<S>.md`` (its table), ``seed<S>.log`` (what it printed, when
run as a separate process) and, once finished, ``seed<S>.json`` (its curve: scheduled and
actual training minutes, frames, updates, success, reward, ruin number, plus its baselines and
settings). ``--resume`` reuses a pair whose ``.json`` is there and was made with the same
settings, so a long benchmark can run in parts: rerun the same command. Then an aggregate
report over the pairs of the command is printed and written to ``<out-dir>/summary.md`` and
``summary.json``, with one plot per scenario, ``<out-dir>/learning_<scenario>.png``
(:mod:`plot_learning`). Per scenario it gives:

* the success curve per seed (evaluations × seeds);
* the fraction of seeds at or above 80 % success at 5, 10 and 15 training minutes, each read
  from the last evaluation *scheduled* at or before that minute (an evaluation is scheduled
  every ``--eval-every`` minutes and runs at the end of the first training iteration past
  it); a run whose budget ends before the minute is not counted there;
* minutes, frames and updates to the first evaluation at or above 80 % per seed, and the
  median minutes and frames over the seeds (a seed that never reached 80 % counts as later
  than every seed that did; "not reached" when the median seed did not);
* the final and best evaluated success per seed, with the mean and a 95 % confidence
  interval over seeds (Student t, n − 1 degrees of freedom);
* the same-run baselines, mean over the runs.

A recipe with the policy gate (``train.revert_margin``) keeps its own periodic evaluations of
the candidate (their time counts as training time; they need a ``train.eval_seed`` other than
this benchmark's); the table then evaluates ``trainer.policy``, the incumbent the trainer acts
with, and the best policy is the one the gate's evaluations selected.

``--env KEY=VALUE`` (repeatable) changes the battle for training and evaluation alike, e.g. the
threat-free "sanity" layout of ``docs/maddpg.md`` (command post 110 km ahead, fire units out of
the way), on which a learner must at least learn to fly there and fire. Values are JSON
(lists become tuples) and are validated like every scenario setting.

Run::

    OMP_NUM_THREADS=1 python benchmarks/learning_maddpg.py --minutes 30 --out runs/learning_maddpg.md
    python benchmarks/learning_maddpg.py --seeds 0 1 2 3 4 --scenarios train-1 test-2 --jobs 2 \
        --minutes 15 --eval-every 2.5 --battles 64 --resume
    OMP_NUM_THREADS=1 python benchmarks/learning_maddpg.py --recipe recipes/maddpg_per.toml --minutes 4 \
        --eval-every 0.75 --env command_post=[120,160] --env airport=[5,230] \
        --env "fire_units=[[230,20],[230,40],[230,60]]"
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from uavswarm.config import ConfigError
from uavswarm.envs import SwarmEnv
from uavswarm.maddpg.baselines import BASELINES
from uavswarm.maddpg.config import DEFAULT_RECIPE, load_recipe
from uavswarm.maddpg.evaluation import evaluate
from uavswarm.maddpg.trainer import MADDPGTrainer
from uavswarm.scenario import scenario_config

ROOT = Path(__file__).resolve().parents[1]

#: Success rate (%) a run must reach: the paper's ≈ 80 % on the training scenarios (§5).
THRESHOLD = 80.0
#: Training minutes at which the fraction of seeds at or above :data:`THRESHOLD` is reported.
MARK_MINUTES = (5.0, 10.0, 15.0)
#: Seed of the benchmark's evaluations; the best policy is re-evaluated on ``EVAL_SEED + 1``.
EVAL_SEED = 12345
#: Settings a finished run must share with the command to be reused by ``--resume``.
COMPARED_SETTINGS = ("recipe_sha256", "minutes", "eval_every", "battles", "threads", "env")

# Two-sided 95 % Student t quantiles t(0.975, df) for df = 1..30; beyond, the Cornish-Fisher
# expansion (Abramowitz & Stegun 26.7.5) is within 3e-8 of the exact value (scipy.stats.t.ppf).
_T975 = (12.706204736, 4.302652730, 3.182446305, 2.776445105, 2.570581836, 2.446911851, 2.364624252,
         2.306004135, 2.262157163, 2.228138852, 2.200985160, 2.178812830, 2.160368656, 2.144786688,
         2.131449546, 2.119905299, 2.109815578, 2.100922040, 2.093024054, 2.085963447, 2.079613845,
         2.073873068, 2.068657610, 2.063898562, 2.059538553, 2.055529439, 2.051830516, 2.048407142,
         2.045229642, 2.042272456)


def parse_env_overrides(pairs: list[str]) -> dict:
    """``["key=json", ...]`` as ScenarioConfig overrides (JSON lists become tuples).

    Examples:
        >>> parse_env_overrides(["dt=20", "command_post=[120, 160]", "name=sanity"])
        {'dt': 20, 'command_post': (120, 160), 'name': 'sanity'}
    """

    def tuples(v):
        return tuple(tuples(x) for x in v) if isinstance(v, list) else v

    out = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"--env {pair!r}: expected KEY=VALUE")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text  # a bare string
        out[key] = tuples(value)
    return out


# ---------------------------------------------------------------------------- aggregation
def t_quantile_975(df: int) -> float:
    """The 0.975 quantile of Student's t with ``df`` degrees of freedom (two-sided 95 %).

    Args:
        df: degrees of freedom, at least 1.

    Examples:
        >>> round(t_quantile_975(4), 4), round(t_quantile_975(1000), 4)
        (2.7764, 1.9623)
    """
    if df < 1:
        raise ValueError(f"df={df}: need at least 1 degree of freedom")
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959963984540054
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160
    return z + g1 / df + g2 / df**2 + g3 / df**3 + g4 / df**4


def mean_ci95(values: list[float]) -> tuple[float | None, float | None]:
    """Mean of ``values`` and the half-width of its 95 % Student t confidence interval.

    The interval is ``mean ± t(0.975, n - 1) · s / √n`` with ``s`` the sample standard
    deviation (n − 1 in the denominator): seeds are a sample of the seeds one could run.

    Args:
        values: one number per seed.

    Returns:
        ``(mean, half_width)``; ``(None, None)`` for no values and ``(mean, None)`` for one.

    Examples:
        >>> m, h = mean_ci95([80.0, 90.0, 100.0])
        >>> m, round(h, 2)  # 4.302653 * 10 / sqrt(3)
        (90.0, 24.84)
    """
    if not values:
        return None, None
    mean = statistics.fmean(values)
    if len(values) == 1:
        return mean, None
    return mean, t_quantile_975(len(values) - 1) * statistics.stdev(values) / math.sqrt(len(values))


def _scheduled(run: dict) -> list[float]:
    return run["scheduled"] if "scheduled" in run else run["minutes"]


def success_at(run: dict, minute: float) -> float | None:
    """Success of ``run`` at the last evaluation scheduled at or before ``minute``.

    Args:
        run: a run's curve: ``"success"`` and ``"scheduled"`` (the evaluations' scheduled
            training minutes; ``"minutes"`` when absent) in evaluation order.
        minute: training minutes.

    Returns:
        The success rate %, or ``None`` when the run's last evaluation is scheduled before
        ``minute`` (its budget ended earlier: it says nothing about that minute).

    Examples:
        >>> run = {"scheduled": [0.0, 2.0, 4.0, 6.0], "success": [0.0, 10.0, 85.0, 90.0]}
        >>> success_at(run, 5), success_at(run, 6), success_at(run, 7)
        (85.0, 90.0, None)
    """
    scheduled = _scheduled(run)
    if scheduled[-1] < minute - 1e-9:
        return None
    i = max(k for k, m in enumerate(scheduled) if m <= minute + 1e-9)
    return run["success"][i]


def first_reaching(run: dict, threshold: float = THRESHOLD) -> dict | None:
    """The first evaluation of ``run`` with success at or above ``threshold``.

    Args:
        run: a run's curve (``"minutes"``, ``"frames"``, ``"success"``; ``"updates"`` optional).
        threshold: success rate %.

    Returns:
        ``{"minutes", "frames", "updates"}`` of that evaluation (actual training minutes;
        ``updates`` is ``None`` when the curve has none), or ``None`` if no evaluation reached it.

    Examples:
        >>> first_reaching({"minutes": [0.0, 2.1, 4.05], "frames": [0, 40960, 81920],
        ...                 "success": [0.0, 81.2, 79.0]})
        {'minutes': 2.1, 'frames': 40960, 'updates': None}
    """
    for i, success in enumerate(run["success"]):
        if success >= threshold:
            updates = run.get("updates")
            return {"minutes": run["minutes"][i], "frames": run["frames"][i],
                    "updates": updates[i] if updates else None}
    return None


def median_reached(values: list[float | None]) -> float | None:
    """Median of per-seed times to a threshold, ``None`` entries being seeds that never reached it.

    Such a seed counts as later than every seed that did; the result is ``None`` ("not
    reached") when the median falls on one of them.

    Args:
        values: minutes (or frames) per seed, ``None`` for not reached.

    Examples:
        >>> median_reached([4.0, 2.0, None]), median_reached([4.0, None, None]), median_reached([2.0, 6.0])
        (4.0, None, 4.0)
    """
    if not values:
        return None
    median = statistics.median(math.inf if v is None else v for v in values)
    return None if math.isinf(median) else median


def aggregate(runs: list[dict], *, threshold: float = THRESHOLD, marks: tuple[float, ...] = MARK_MINUTES) -> dict:
    """The aggregate report of one scenario's runs (one per seed).

    Args:
        runs: the runs' JSON records (:func:`run_pair`), or any dicts with ``"seed"``,
            ``"minutes"``, ``"frames"``, ``"success"`` (and optionally ``"scheduled"``,
            ``"updates"``, ``"baselines"`` as ``{name: {"success", "reward", "ruin_number"}}``,
            ``"fresh_best"``).
        threshold: the success rate % counted as reached.
        marks: training minutes at which the fraction of seeds at or above ``threshold`` is given.

    Returns:
        ``{"seeds", "at_minutes": {"5": {"reached", "of", "fraction"}, ...},
        "to_threshold": {seed: {"minutes", "frames", "updates"} | None}, "reached",
        "not_reached", "median_minutes", "median_frames", "final": {"per_seed", "mean",
        "ci95"}, "best": {...}, "fresh_best": {...}, "baselines": {name: {metric: mean over
        runs}}}`` (seeds as strings, as in JSON; ``ci95`` the half-width).

    Examples:
        >>> runs = [{"seed": s, "minutes": [0.0, 5.0, 10.0], "frames": [0, 100, 200], "success": c}
        ...         for s, c in [(0, [0, 90, 95]), (1, [0, 10, 85]), (2, [0, 0, 0])]]
        >>> a = aggregate(runs)
        >>> a["at_minutes"]["5"], a["median_minutes"], a["median_frames"], a["not_reached"]
        ({'reached': 1, 'of': 3, 'fraction': 0.3333333333333333}, 10.0, 200, 1)
    """
    seeds = [str(r["seed"]) for r in runs]
    at_minutes = {}
    for mark in marks:
        values = [v for v in (success_at(r, mark) for r in runs) if v is not None]
        reached = sum(v >= threshold for v in values)
        at_minutes[f"{mark:g}"] = {"reached": reached, "of": len(values),
                                   "fraction": reached / len(values) if values else None}
    to_threshold = {s: first_reaching(r, threshold) for s, r in zip(seeds, runs)}
    hits = list(to_threshold.values())

    def over_seeds(per_seed: dict) -> dict:
        mean, half = mean_ci95([v for v in per_seed.values() if v is not None])
        return {"per_seed": per_seed, "mean": mean, "ci95": half}

    baselines: dict[str, dict[str, float]] = {}
    for name in dict.fromkeys(n for r in runs for n in r.get("baselines", {})):
        metrics = [r["baselines"][name] for r in runs if name in r.get("baselines", {})]
        baselines[name] = {m: statistics.fmean(x[m] for x in metrics) for m in metrics[0]}
    return {
        "seeds": seeds,
        "at_minutes": at_minutes,
        "to_threshold": to_threshold,
        "reached": sum(h is not None for h in hits),
        "not_reached": sum(h is None for h in hits),
        "median_minutes": median_reached([h and h["minutes"] for h in hits]),
        "median_frames": median_reached([h and h["frames"] for h in hits]),
        "final": over_seeds({s: r["success"][-1] for s, r in zip(seeds, runs)}),
        "best": over_seeds({s: max(r["success"]) for s, r in zip(seeds, runs)}),
        "fresh_best": over_seeds({s: r["fresh_best"]["success"] if "fresh_best" in r else None
                                  for s, r in zip(seeds, runs)}),
        "baselines": baselines,
    }


def _plot_learning():
    """``benchmarks/plot_learning.py``, the plotting half of this benchmark (a script, not a package module)."""
    spec = importlib.util.spec_from_file_location("plot_learning", Path(__file__).resolve().with_name("plot_learning.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{value:.1f}"


def _mean_ci(stat: dict) -> str:
    if stat["mean"] is None:
        return "—"
    return f"{stat['mean']:.1f}" + ("" if stat["ci95"] is None else f" ± {stat['ci95']:.1f}")


def scenario_markdown(scenario: str, runs: list[dict], agg: dict, *, threshold: float = THRESHOLD,
                      missing: list[int] = ()) -> str:
    """The Markdown section of one scenario in ``summary.md``.

    Args:
        scenario: its name.
        runs: its finished runs, in seed order (as given to :func:`aggregate`).
        agg: :func:`aggregate` of ``runs``.
        threshold: the success rate % of ``agg``.
        missing: seeds of the command with no finished run.

    Examples:
        >>> runs = [{"seed": 0, "minutes": [0.0, 5.1], "scheduled": [0.0, 5.0], "frames": [0, 99],
        ...          "success": [0.0, 90.0]}]
        >>> print(scenario_markdown("train-1", runs, aggregate(runs)).splitlines()[0])
        ## train-1 (1 seed)
    """
    n = len(runs)
    lines = [f"## {scenario} ({n} seed{'s' * (n != 1)})", ""]
    if missing:
        lines += [f"No finished run for seed{'s' * (len(missing) != 1)} {', '.join(map(str, missing))} "
                  "(see its .log).", ""]
    if agg["baselines"]:
        lines += ["Same-run baselines, success % (mean over the runs): "
                  + ", ".join(f"{k} {v['success']:.1f}" for k, v in agg["baselines"].items()) + ".", ""]
    if not runs:
        return "\n".join(lines) + "\n"
    marks = ", ".join(
        f"{m} min: {a['reached']}/{a['of']}" if a["of"] else f"{m} min: — (the runs end before)"
        for m, a in agg["at_minutes"].items())
    med_m, med_f = agg["median_minutes"], agg["median_frames"]
    median = ("not reached" if med_m is None else f"{med_m:.1f} training minutes") + (
        "" if med_f is None else f", {med_f:,.0f} frames")
    lines += [
        f"Seeds at or above {threshold:g} % success: {marks} (each read from the last evaluation scheduled "
        "at or before that training minute).",
        "",
        f"Median to the first evaluation at or above {threshold:g} %: {median}; {agg['reached']} of {n} seeds "
        f"reached it, {agg['not_reached']} not reached (a seed that did not counts as later than every seed "
        "that did).",
        "",
        "Success rate % per evaluation (scheduled training minute; the actual minute is at the end of the "
        "first training iteration past it):",
        "",
        "| minute | " + " | ".join(f"seed {r['seed']}" for r in runs) + " |",
        "|---:|" + "---:|" * n,
    ]
    table: dict[float, dict[int, float]] = {}
    for k, r in enumerate(runs):
        for m, s in zip(_scheduled(r), r["success"]):
            table.setdefault(round(m, 4), {})[k] = s
    for m in sorted(table):
        lines.append(f"| {m:g} | " + " | ".join(_pct(table[m].get(k)) for k in range(n)) + " |")
    lines += [
        "",
        f"| seed | final % | best % | minutes to {threshold:g} % | frames to {threshold:g} % | "
        f"updates to {threshold:g} % | frames | best policy on the fresh seed % |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r, s in zip(runs, agg["seeds"]):
        hit = agg["to_threshold"][s]
        lines.append(
            f"| {s} | {_pct(agg['final']['per_seed'][s])} | {_pct(agg['best']['per_seed'][s])} | "
            + (f"{hit['minutes']:.2f} | {hit['frames']:,} | " + ("—" if hit["updates"] is None else f"{hit['updates']:,}")
               if hit else "not reached | not reached | not reached")
            + f" | {r['frames'][-1]:,} | {_pct(agg['fresh_best']['per_seed'][s])} |")
    lines.append(f"| mean ± 95 % CI | {_mean_ci(agg['final'])} | {_mean_ci(agg['best'])} | | | | | "
                 f"{_mean_ci(agg['fresh_best'])} |")
    lines += ["", "(95 % confidence interval over seeds: Student t with n − 1 degrees of freedom, "
                  "sample standard deviation; none for one seed.)", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- one run
def run_paths(out_dir: Path, scenario: str, seed: int) -> dict[str, Path]:
    """Where the run of ``(scenario, seed)`` writes: ``{"md", "json", "log"}``.

    Examples:
        >>> run_paths(Path("runs/x"), "train-1", 3)["json"].as_posix()
        'runs/x/train-1/seed3.json'
    """
    base = Path(out_dir) / scenario / f"seed{seed}"
    return {ext: base.with_suffix(f".{ext}") for ext in ("md", "json", "log")}


#: How a run measures its training minutes (``--clock``).
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def settings_of(args: argparse.Namespace) -> dict:
    """The settings of the command that a run's results depend on (recorded in its JSON).

    Args:
        args: the parsed command line; ``args.recipe`` must be readable (its SHA-256 is kept,
            so a recipe edited between two parts of a benchmark is not mixed with the old one).

    Examples:
        >>> s = settings_of(build_parser().parse_args(["--minutes", "12"]))
        >>> s["recipe"], s["minutes"], s["env"]
        ('maddpg_rper_forget_ego_gated.toml', 12.0, [])
    """
    recipe = Path(args.recipe)
    return {"recipe": recipe.name, "recipe_sha256": hashlib.sha256(recipe.read_bytes()).hexdigest(),
            "minutes": args.minutes, "eval_every": args.eval_every, "battles": args.battles,
            "threads": args.threads, "env": list(args.env), "clock": args.clock}


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def load_finished(path: Path, settings: dict) -> dict | None:
    """The finished run recorded at ``path``, if any, checked against the command's ``settings``.

    Args:
        path: a run's ``seed<S>.json``.
        settings: :func:`settings_of` the command.

    Returns:
        The run's record, or ``None`` when there is no finished record there.

    Raises:
        SystemExit: the record was made with other settings (one line naming them).

    Examples:
        >>> load_finished(Path("runs/no-such-folder/seed0.json"), {}) is None
        True
    """
    try:
        run = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not run.get("complete"):
        return None
    differ = [f"{k}={run.get('settings', {}).get(k)!r} (not {settings[k]!r})" for k in COMPARED_SETTINGS
              if run.get("settings", {}).get(k) != settings[k]]
    if differ:
        raise SystemExit(f"error: {path} was run with {', '.join(differ)}; pass the same settings, another "
                         "--out-dir, or remove it")
    return run


def prepare_recipe(path: str):
    """Load the recipe at ``path`` and check it suits this benchmark.

    Args:
        path: the recipe TOML.

    Returns:
        ``(recipe, gated)``: the :class:`~uavswarm.maddpg.config.RecipeConfig` and whether it
        has the policy gate (``train.revert_margin``).

    Raises:
        SystemExit: a one-line error (unreadable recipe, or a gated one whose ``eval_seed``
            collides with this benchmark's evaluation seeds).

    Examples:
        >>> prepare_recipe(str(ROOT / "recipes" / "maddpg_smoke.toml"))[1]
        False
    """
    try:
        recipe = load_recipe(path)
    except ConfigError as err:
        raise SystemExit(f"error: {err}") from None
    # A recipe with a policy gate (train.revert_margin) keeps its own periodic evaluations: they
    # are part of its training, so their time counts, and they must not run on the battles
    # measured here.
    gated = recipe.train.revert_margin is not None
    if gated and recipe.train.eval_seed in (None, EVAL_SEED, EVAL_SEED + 1):
        raise SystemExit(f"error: {path}: a gated recipe needs a train.eval_seed other than {EVAL_SEED} "
                         f"and {EVAL_SEED + 1}, the seeds of this benchmark's evaluations")
    return recipe, gated


def run_pair(args: argparse.Namespace, scenario_name: str, seed: int) -> tuple[str, dict]:
    """Train and evaluate one (scenario, seed) pair in this process, printing as it goes.

    Args:
        args: the parsed command line (:func:`build_parser`).
        scenario_name: the scenario to train and evaluate on.
        seed: the training seed.

    Returns:
        ``(markdown, record)``: the run's table and its JSON record (``complete: True``).

    Examples:
        >>> args = build_parser().parse_args(["--recipe", "recipes/maddpg_smoke.toml", "--minutes", "0.01",
        ...                                   "--eval-every", "0.005", "--battles", "2"])
        >>> text, record = run_pair(args, "train-1", 0)  # doctest: +SKIP
        >>> record["frames"][-1] > 0, record["baselines"]["charge"]["success"]  # doctest: +SKIP
        (True, 50.0)
    """
    overrides = parse_env_overrides(args.env)
    scenario = scenario_config(scenario_name, **overrides)
    recipe, gated = prepare_recipe(args.recipe)
    recipe = recipe.replace(train=recipe.train.replace(scenario=scenario_name, seed=seed,
                                                        eval_every=recipe.train.eval_every if gated else 0,
                                                        checkpoint_every=0, progress_bar=False))
    lines = [
        f"# MADDPG learning on {scenario_name} (recipe `{Path(args.recipe).name}`, seed {seed})",
        "",
        *([f"Scenario overrides: `{overrides}`", ""] if overrides else []),
        f"Evaluation: {args.battles} noise-free battles, seed {EVAL_SEED}; torch threads {args.threads}; "
        "shared 2-core CPU.",
        "",
    ]
    record = {"scenario": scenario_name, "seed": seed, "recipe": Path(args.recipe).name,
              "settings": settings_of(args), "eval_seed": EVAL_SEED, "baselines": {},
              **{k: [] for k in ("scheduled", "minutes", "frames", "updates", "battles", "success", "reward",
                                 "ruin_number")}}
    lines += ["| policy | success rate % | episode reward | ruin number |", "|---|---|---|---|"]
    for name, factory in BASELINES.items():
        res = evaluate(factory, scenario, num_battles=args.battles, seed=EVAL_SEED)
        print(f"{name:9s} baseline: success {res.success_rate}  reward {res.reward}", flush=True)
        lines.append(f"| {name} | {res.success_rate} | {res.reward} | {res.ruin_number} |")
        record["baselines"][name] = {"success": res.success_rate.mean, "reward": res.reward.mean,
                                     "ruin_number": res.ruin_number.mean}
    lines += [
        "",
        "| train minutes | frames | updates | battles | success rate % | episode reward | ruin number |",
        "|---|---|---|---|---|---|---|",
    ]

    trainer = MADDPGTrainer(recipe, env_fn=lambda n, s: SwarmEnv(scenario, num_envs=n, seed=s))
    fpb = recipe.train.frames_per_batch

    def row(train_s: float, scheduled_min: float) -> str:
        res = evaluate(trainer.policy, scenario, num_battles=args.battles, seed=EVAL_SEED)
        if not gated:  # a gated trainer selects on its own evaluations
            trainer.track_best(res)
        for key, value in (("scheduled", scheduled_min), ("minutes", train_s / 60), ("frames", trainer.frames),
                           ("updates", trainer.learner.num_updates), ("battles", trainer.episodes),
                           ("success", res.success_rate.mean), ("reward", res.reward.mean),
                           ("ruin_number", res.ruin_number.mean)):
            record[key].append(value)
        line = (
            f"| {train_s / 60:.1f} | {trainer.frames} | {trainer.learner.num_updates} | {trainer.episodes} | "
            f"{res.success_rate} | {res.reward} | {res.ruin_number} |"
        )
        print(line, flush=True)
        return line

    lines.append(row(0.0, 0.0))
    train_s, every, budget = 0.0, args.eval_every * 60, args.minutes * 60
    next_eval = every
    now = CLOCKS[args.clock]
    while train_s < budget:
        t0 = now()
        trainer.train(frames=fpb, progress=False)
        train_s += now() - t0
        if train_s >= next_eval or train_s >= budget:
            # the evaluation stands for the last scheduled minute it has passed (or the budget)
            k = math.floor(train_s / every + 1e-9)
            lines.append(row(train_s, args.minutes if train_s >= budget else k * args.eval_every))
            next_eval = (k + 1) * every
    # The evaluations above select the best policy; a fresh seed gives an unbiased figure for it.
    if trainer.best is None:  # a gated run too short for one gate evaluation
        trainer.track_best(evaluate(trainer.policy, scenario, num_battles=args.battles, seed=EVAL_SEED))
    best = trainer.best
    fresh = evaluate(trainer.best_policy(), scenario, num_battles=args.battles, seed=EVAL_SEED + 1)
    selection = (f"the gate's evaluations (seed {recipe.train.eval_seed}, every {recipe.train.eval_every} iterations; "
                 f"{trainer.reverts} reverts)" if gated else "these evaluations")
    lines += [
        "",
        f"Best policy of {selection}: from {best['frames']} frames, success {best['success_rate']:.2f} % "
        f"(selection seed {recipe.train.eval_seed if gated else EVAL_SEED}); re-evaluated on seed {EVAL_SEED + 1}: "
        f"success {fresh.success_rate} %, reward {fresh.reward}, ruin number {fresh.ruin_number}.",
    ]
    print(lines[-1], flush=True)
    record["best"] = {"frames": best["frames"], "success": best["success_rate"]}
    record["fresh_best"] = {"success": fresh.success_rate.mean, "reward": fresh.reward.mean,
                            "ruin_number": fresh.ruin_number.mean}
    record["reverts"] = trainer.reverts if gated else None
    recipe_arg = "" if Path(args.recipe).resolve() == (ROOT / "recipes" / DEFAULT_RECIPE).resolve() else (
        f"--recipe {args.recipe} ")
    lines += ["", f"Command: `OMP_NUM_THREADS={args.threads} python benchmarks/learning_maddpg.py {recipe_arg}"
                  f"--minutes {args.minutes:g} --eval-every {args.eval_every:g} --battles {args.battles} "
                  f"--scenario {scenario_name} --seed {seed}" + (" --clock cpu" if args.clock == "cpu" else "")
                  + "".join(f" --env '{pair}'" for pair in args.env) + "`"]
    record["complete"] = True
    return "\n".join(lines) + "\n", record


# ---------------------------------------------------------------------------- many runs
def pair_command(args: argparse.Namespace, scenario: str, seed: int, out_dir: Path) -> list[str]:
    """The command line that runs one pair of ``args`` as a separate process (no summary).

    Args:
        args: the parsed command line (:func:`build_parser`).
        scenario: the pair's scenario.
        seed: the pair's training seed.
        out_dir: the ``--out-dir`` the process writes its run under.

    Examples:
        >>> args = build_parser().parse_args(["--seeds", "0", "1", "--minutes", "12", "--env", "dt=20"])
        >>> pair_command(args, "test-2", 1, Path("runs/x"))[2:][-11:]
        ['--battles', '128', '--threads', '1', '--out-dir', 'runs/x', '--no-summary', '--clock', 'wall', '--env', 'dt=20']
    """
    # the process runs in this one's working directory, so relative paths stay valid
    argv = [sys.executable, str(Path(__file__).resolve()), "--recipe", args.recipe,
            "--scenario", scenario, "--seed", str(seed), "--minutes", repr(args.minutes),
            "--eval-every", repr(args.eval_every), "--battles", str(args.battles), "--threads", str(args.threads),
            "--out-dir", str(out_dir), "--no-summary", "--clock", args.clock]
    for pair in args.env:
        argv += ["--env", pair]
    return argv


def run_commands(commands: list[tuple[object, list[str], Path]], jobs: int, *, threads: int = 1,
                 poll_s: float = 0.25) -> dict[object, int]:
    """Run ``commands`` as separate processes, at most ``jobs`` at a time.

    Each process gets ``OMP_NUM_THREADS``/``MKL_NUM_THREADS`` = ``threads`` and its stdout and
    stderr go to its log file. If this process is interrupted, the running ones are terminated.

    Args:
        commands: ``(key, argv, log_path)`` per process, started in this order.
        jobs: how many run at once (at least 1).
        threads: the thread count of each process.
        poll_s: seconds between checks for finished processes.

    Returns:
        ``{key: exit status}``.

    Examples:
        >>> import tempfile
        >>> log = Path(tempfile.mkdtemp()) / "a.log"
        >>> run_commands([("a", [sys.executable, "-c", "print(6 * 7)"], log)], jobs=1), log.read_text()
        ({'a': 0}, '42\\n')
    """
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    pending, running, codes = list(commands), {}, {}
    try:
        while pending or running:
            while pending and len(running) < jobs:
                key, argv, log = pending.pop(0)
                log.parent.mkdir(parents=True, exist_ok=True)
                handle = log.open("w")
                running[key] = (subprocess.Popen(argv, stdout=handle, stderr=subprocess.STDOUT, env=env), handle)
            time.sleep(poll_s)
            for key, (proc, handle) in list(running.items()):
                if proc.poll() is not None:
                    handle.close()
                    codes[key] = proc.returncode
                    del running[key]
    finally:
        for proc, handle in running.values():
            proc.terminate()
            proc.wait()
            handle.close()
    return codes


def _last_line(path: Path) -> str:
    try:
        lines = [line for line in path.read_text().splitlines() if line.strip()]
    except OSError:
        return ""
    return lines[-1] if lines else ""


def build_parser() -> argparse.ArgumentParser:
    """The command line of this benchmark (``--seed``/``--scenario`` are ``--seeds``/``--scenarios``).

    Examples:
        >>> args = build_parser().parse_args(["--seed", "3", "--scenarios", "train-1", "test-2"])
        >>> args.seeds, args.scenarios, args.jobs, args.out_dir
        ([3], ['train-1', 'test-2'], 1, 'runs/learning_maddpg')
    """
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipe", default=str(ROOT / "recipes" / DEFAULT_RECIPE),
                   help=f"MADDPG recipe TOML (default recipes/{DEFAULT_RECIPE})")
    p.add_argument("--scenarios", "--scenario", dest="scenarios", nargs="+", default=["train-1"], metavar="SCENARIO",
                   help="training and evaluation scenarios, one run each per seed (default train-1)")
    p.add_argument("--minutes", type=float, default=30.0, help="training wall-clock budget in minutes (default 30)")
    p.add_argument("--eval-every", type=float, default=3.0, help="minutes of training between evaluations (default 3)")
    p.add_argument("--battles", type=int, default=128, help="battles per evaluation (default 128)")
    p.add_argument("--seeds", "--seed", dest="seeds", nargs="+", type=int, default=[0], metavar="SEED",
                   help=f"training seeds, one run each per scenario (default 0; evaluation uses seed {EVAL_SEED})")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads per run (default 1)")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario setting for training and evaluation (JSON value; repeatable)")
    p.add_argument("--jobs", type=int, default=1, help="runs at a time, each its own process (default 1)")
    p.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                   help="what a training minute is: wall-clock (default) or the run's own CPU time, which "
                        "lets more runs than cores share a machine without each getting less training")
    p.add_argument("--out-dir", default="runs/learning_maddpg",
                   help="folder of the runs' tables, curves and logs and of the summary (default runs/learning_maddpg)")
    p.add_argument("--resume", action="store_true",
                   help="reuse the finished runs in --out-dir made with the same settings instead of rerunning them")
    p.add_argument("--no-summary", action="store_true", help="only run the pairs; write no summary or plot")
    p.add_argument("--out", default=None, help="also write the Markdown table of the (single) run to this file")
    return p


def validate(args: argparse.Namespace) -> None:
    """Check the command line before any work; a bad value raises a one-line ``SystemExit``.

    Args:
        args: the parsed command line (:func:`build_parser`).

    Examples:
        >>> validate(build_parser().parse_args(["--jobs", "0"]))
        Traceback (most recent call last):
        ...
        SystemExit: error: --jobs 0: must be at least 1
    """
    for name in ("minutes", "eval_every"):
        if not getattr(args, name) > 0:
            raise SystemExit(f"error: --{name.replace('_', '-')} {getattr(args, name):g}: must be positive")
    for name in ("battles", "jobs", "threads"):
        if getattr(args, name) < 1:
            raise SystemExit(f"error: --{name} {getattr(args, name)}: must be at least 1")
    overrides = parse_env_overrides(args.env)
    for name in args.scenarios:
        try:
            scenario_config(name, **overrides)
        except ConfigError as err:
            raise SystemExit(f"error: {err}") from None
    if args.out and len(args.scenarios) * len(args.seeds) > 1:
        raise SystemExit("error: --out takes the table of one run; several runs write theirs under --out-dir")
    prepare_recipe(args.recipe)


def write_summary(args: argparse.Namespace, out_dir: Path, runs: dict[tuple[str, int], dict]) -> str:
    """Write ``summary.md``, ``summary.json`` and one plot per scenario; returns the Markdown.

    Args:
        args: the parsed command line.
        out_dir: the ``--out-dir`` folder.
        runs: ``{(scenario, seed): record}`` of the finished runs (:func:`run_pair`); the
            command's pairs without one are listed as missing.

    Examples:
        >>> args = build_parser().parse_args(["--seeds", "0", "1", "--minutes", "12"])
        >>> text = write_summary(args, Path("runs/learning_maddpg"), runs)  # doctest: +SKIP
    """
    settings = settings_of(args)
    lines = [f"# MADDPG learning benchmark: recipe `{settings['recipe']}`", "",
             f"{args.minutes:g} training minutes per run, an evaluation every {args.eval_every:g} minutes of "
             f"{args.battles} noise-free battles (seed {EVAL_SEED}), {args.threads} torch thread(s) per run; "
             f"seeds {', '.join(map(str, args.seeds))}."
             + (f" Scenario overrides: `{' '.join(args.env)}`." if args.env else ""), ""]
    summary = {"settings": settings, "threshold": THRESHOLD, "marks": list(MARK_MINUTES),
               "ci": "95 % Student t over seeds, n - 1 degrees of freedom", "scenarios": {}}
    for scenario in args.scenarios:
        mine = [runs[(scenario, s)] for s in args.seeds if (scenario, s) in runs]
        missing = [s for s in args.seeds if (scenario, s) not in runs]
        agg = aggregate(mine)
        summary["scenarios"][scenario] = {**agg, "missing_seeds": missing, "curves": {
            str(r["seed"]): {k: r[k] for k in ("scheduled", "minutes", "frames", "updates", "success", "reward")}
            for r in mine}}
        lines.append(scenario_markdown(scenario, mine, agg, missing=missing))
        if mine:
            png = _plot_learning().plot_reports(mine, out_dir / f"learning_{scenario}.png", threshold=THRESHOLD,
                               baselines={k: v["success"] for k, v in agg["baselines"].items()},
                               title=f"MADDPG on {scenario}: recipe {settings['recipe']}, {len(mine)} seeds")
            lines += [f"![Success rate on {scenario} against training minutes]({png.name})", ""]
    text = "\n".join(lines).rstrip() + "\n"
    _write_atomic(out_dir / "summary.md", text)
    _write_atomic(out_dir / "summary.json", json.dumps(summary, indent=1) + "\n")
    return text


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    args.seeds = list(dict.fromkeys(args.seeds))
    args.scenarios = list(dict.fromkeys(args.scenarios))
    validate(args)
    out_dir = Path(args.out_dir)
    settings = settings_of(args)
    pairs = [(scenario, seed) for scenario in args.scenarios for seed in args.seeds]
    runs = {}
    if args.resume:
        for scenario, seed in pairs:
            run = load_finished(run_paths(out_dir, scenario, seed)["json"], settings)
            if run is not None:
                runs[(scenario, seed)] = run
                print(f"{scenario} seed {seed}: reusing {run_paths(out_dir, scenario, seed)['json']}", flush=True)
    todo = [pair for pair in pairs if pair not in runs]
    failed = []
    if len(pairs) == 1 and todo:  # one run: in this process, printing as it goes
        torch.set_num_threads(args.threads)
        text, record = run_pair(args, *todo[0])
        print(text)
        paths = run_paths(out_dir, *todo[0])
        _write_atomic(paths["md"], text)
        _write_atomic(paths["json"], json.dumps(record, indent=1) + "\n")
        if args.out:
            _write_atomic(Path(args.out), text)
        runs[todo[0]] = record
    elif todo:
        print(f"running {len(todo)} of {len(pairs)} runs, {args.jobs} at a time; logs in {out_dir}/<scenario>/",
              flush=True)
        t0 = time.perf_counter()
        codes = run_commands([(pair, pair_command(args, *pair, out_dir), run_paths(out_dir, *pair)["log"])
                              for pair in todo], args.jobs, threads=args.threads)
        for pair in todo:
            paths = run_paths(out_dir, *pair)
            run = load_finished(paths["json"], settings) if codes.get(pair) == 0 else None
            if run is None:
                failed.append(pair)
                print(f"{pair[0]} seed {pair[1]}: FAILED (exit status {codes.get(pair)}; {paths['log']}: "
                      f"{_last_line(paths['log'])})", file=sys.stderr, flush=True)
            else:
                runs[pair] = run
                print(f"{pair[0]} seed {pair[1]}: final {run['success'][-1]:.1f} %, best {max(run['success']):.1f} %, "
                      f"{run['frames'][-1]:,} frames", flush=True)
        print(f"{len(todo)} runs in {(time.perf_counter() - t0) / 60:.1f} minutes", flush=True)
    if not args.no_summary:
        print(write_summary(args, out_dir, runs))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
