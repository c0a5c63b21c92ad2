"""Benchmark: the paper's main comparison (Table 4) over five arms and at least five seeds.

Runs the main job (``examples/mw_maddpg.py``) once per (arm, seed) — MW-MADDPG, MAML-MADDPG,
MADDPG on train-1 + train-2, domain-randomized MADDPG and from scratch, all on one learner — as
``--jobs`` parallel worker processes, then aggregates every finished unit into one report: per arm
and test scenario the success and reward after adaptation, the cold start, adaptation frames and
wall minutes to 50 % / 80 % success, mean ± 95 % confidence interval over the seeds (Student t),
Welch's t-test of MW-MADDPG against each other arm, the paper's Table 4 beside. The claim under
test (paper §5.2, Table 4): MW-MADDPG ≥ MAML-MADDPG ≫ MADDPG on the test scenarios
(78.76 / 75.48 % vs 13.88 / 15.55 %); the report gives the ordering whichever way it falls.

    python benchmarks/results_mw_maddpg.py                      # budget "bench", seeds 0-4, every arm, 2 jobs
    python benchmarks/results_mw_maddpg.py --resume             # continue: only the (arm, seed) units not done
    python benchmarks/results_mw_maddpg.py --budget small --seeds 0 1 2 --arms mw-maddpg scratch

Each finished (arm, seed) unit is written atomically to ``<output-dir>/results/<arm>-seed<S>.json``
by its worker (log: ``<output-dir>/worker-<arm>-seed<S>.log``), so an interrupted benchmark loses
no finished unit; ``--resume`` skips those and lets an interrupted meta-training continue from its
latest checkpoint. Progress goes to stdout, one line per unit started and finished, with the
elapsed time and an estimate of the rest.

Sizing (``--budget bench``): 60 meta-iterations × 8 meta steps on K = 2 training scenarios × 16
battles (576,000 meta-training frames; the MADDPG arms the same number on their scenarios) and
131,072 adaptation frames on each of test-1 and test-2, 64 evaluation battles every 16
collections: about 19 CPU-minutes per pre-trained arm and seed and 8 for ``scratch``, i.e. about
3.5 hours of wall time for five seeds of the five arms on two cores with ``--jobs 2`` (estimated
from the rates of the default run, see ``docs/meta.md``).
Any option of the main job (``--help`` there) can be given after ``--``, e.g. ``-- --adapt-gate``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))
ARMS = ("mw-maddpg", "maml-maddpg", "maddpg", "dr-maddpg", "scratch")


def _example():
    spec = importlib.util.spec_from_file_location("mw_maddpg_example", ROOT / "examples" / "mw_maddpg.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def unit_file(out: Path, arm: str, seed: int) -> Path:
    """Where the main job stores the finished (arm, seed) unit."""
    return out / "results" / f"{arm}-seed{seed}.json"


def _fmt(seconds: float) -> str:
    return f"{seconds / 60:.1f} min"


def run_units(base: list[str], plan: list[tuple[str, int]], jobs: int, out: Path, *, resume: bool) -> dict:
    """Run one main-job process per (arm, seed) of ``plan``, at most ``jobs`` at a time.

    With ``resume`` the units already stored are skipped and the workers get ``--resume``.
    Any failure stops the benchmark (the units finished so far stay stored).

    Returns:
        ``{"done": units run now, "skipped": units found stored, "seconds": {(arm, seed): wall s}}``.
    """
    out.mkdir(parents=True, exist_ok=True)
    todo = [(a, s) for a, s in plan if not (resume and unit_file(out, a, s).is_file())]
    skipped = len(plan) - len(todo)
    if skipped:
        print(f"resume: {skipped} of {len(plan)} units already done, {len(todo)} to run", flush=True)
    t_start, seconds = time.perf_counter(), {}
    pending, running = list(todo), []
    while pending or running:
        while pending and len(running) < jobs:
            arm, seed = pending.pop(0)
            log = open(out / f"worker-{arm}-seed{seed}.log", "w")
            cmd = [sys.executable, str(ROOT / "examples" / "mw_maddpg.py"), *base, "--methods", arm,
                   "--seeds", str(seed), "--no-gif", "--no-references", "--no-progress", "--no-report"]
            if resume:
                cmd.append("--resume")
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
            running.append((arm, seed, proc, log, time.perf_counter()))
            print(f"started {arm} seed {seed} (log {Path(log.name).name})", flush=True)
        time.sleep(1.0)
        for item in list(running):
            arm, seed, proc, log, t0 = item
            if proc.poll() is None:
                continue
            running.remove(item)
            log.close()
            if proc.returncode != 0:
                for *_, other, other_log, _ in running:
                    other.terminate()
                    other.wait()
                    other_log.close()
                raise SystemExit(f"error: {arm} seed {seed} failed (rc {proc.returncode}); see {log.name}")
            seconds[(arm, seed)] = time.perf_counter() - t0
            done = len(seconds)
            elapsed = time.perf_counter() - t_start
            left = len(todo) - done
            eta = elapsed / done * left if done else float("nan")
            print(f"[{done + skipped}/{len(plan)}] {arm} seed {seed} done in {_fmt(seconds[(arm, seed)])}; "
                  f"elapsed {_fmt(elapsed)}, about {_fmt(eta)} left", flush=True)
    return {"done": len(seconds), "skipped": skipped, "seconds": seconds}


def main(argv: list[str] | None = None) -> Path:
    """Run the benchmark; returns the report's path.

    Args:
        argv: command-line arguments (``None``: ``sys.argv[1:]``).

    Examples:
        >>> # main(["--budget", "test", "--seeds", "0", "1", "2", "--output-dir", "/tmp/b"])
    """
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--budget", default="bench", help="budget of the main job (test, small, bench, medium, large, recipe)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="seeds (at least three)")
    p.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS, metavar="ARM",
                   help=f"arms to run, any of {', '.join(ARMS)}")
    p.add_argument("--iterations", type=int, default=None, help="meta-training iterations (overrides the budget)")
    p.add_argument("--adapt-frames", type=int, default=None, help="adaptation frames per test scenario")
    p.add_argument("--output-dir", default=str(ROOT / "runs" / "bench_mw_maddpg"), help="run folder")
    p.add_argument("--report", default=None, help="Markdown report path (default <output-dir>/BENCHMARK.md)")
    p.add_argument("--options", default=None, choices=["default", "paper", "ego"],
                   help="recipe set of the main job (unset: its default, default)")
    p.add_argument("--jobs", type=int, default=2, help="parallel worker processes, one (arm, seed) unit each")
    p.add_argument("--resume", action="store_true",
                   help="continue: run only the (arm, seed) units not stored in --output-dir yet")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="further options for examples/mw_maddpg.py, after --")
    args = p.parse_args(argv)
    if len(args.seeds) < 3:
        p.error(f"--seeds {args.seeds}: the benchmark needs at least three seeds (five for the report's claims)")
    if len(set(args.seeds)) != len(args.seeds):
        p.error(f"--seeds {args.seeds} repeats a seed")
    if args.jobs < 1:
        p.error(f"--jobs={args.jobs} must be >= 1")
    example = _example()
    if args.budget not in example.BUDGETS:
        p.error(f"--budget={args.budget!r} is not one of {', '.join(example.BUDGETS)}")
    forwarded = ["--budget", args.budget, "--output-dir", args.output_dir]
    if args.iterations is not None:
        forwarded += ["--iterations", str(args.iterations)]
    if args.adapt_frames is not None:
        forwarded += ["--adapt-frames", str(args.adapt_frames)]
    if args.options is not None:
        forwarded += ["--options", args.options]
    forwarded += [a for a in args.rest if a != "--"]
    example.load_base_recipes(example.parse_args(forwarded))  # bad options or recipes fail here, before any worker

    t0 = time.perf_counter()
    out = Path(args.output_dir)
    plan = [(arm, seed) for seed in args.seeds for arm in ARMS if arm in args.arms]
    ran = run_units(forwarded, plan, args.jobs, out, resume=args.resume)
    print("aggregating every unit ...", flush=True)
    result = example.main(forwarded + ["--resume", "--no-gif", "--no-progress", "--methods", *args.arms,
                                       "--seeds", *map(str, args.seeds)])
    wall = time.perf_counter() - t0
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = result["cpu_seconds"] + children.ru_utime + children.ru_stime
    command = "python benchmarks/results_mw_maddpg.py " + " ".join(sys.argv[1:] if argv is None else argv)
    units = result["units"]
    unit_minutes = sum(u["pretrain_seconds"] + u["meta_test_seconds"] for u in units) / 60
    report = Path(args.report) if args.report else out / "BENCHMARK.md"
    text = "\n".join([
        "# Benchmark: MW-MADDPG against MAML-MADDPG, MADDPG, domain-randomized MADDPG and from scratch",
        "",
        f"Command: `{command}` — wall time of this call {wall / 60:.1f} min (process CPU {cpu / 60:.1f} min, workers "
        f"included); {ran['done']} units run now, {ran['skipped']} reused; the {len(units)} units took "
        f"{unit_minutes:.1f} min of wall time in all ({unit_minutes / max(len(units), 1):.1f} min per unit, "
        f"{args.jobs} at a time).",
        "",
        "Paper (Table 4, test-1 / test-2 success): MW-MADDPG 78.76 / 75.48 %, MADDPG 13.88 / 15.55 %.",
        "",
        result["table"],
    ])
    report.parent.mkdir(parents=True, exist_ok=True)
    tmp = report.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(report)
    (out / "benchmark.json").write_text(json.dumps({"command": command, "wall_seconds": wall, "cpu_seconds": cpu,
                                                   "units_run": ran["done"], "units_reused": ran["skipped"]}))
    print(f"\nwrote {report}")
    return report


if __name__ == "__main__":
    from uavswarm.config import run_main

    sys.exit(run_main(main))
