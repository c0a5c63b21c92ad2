"""Benchmark: the paper's main comparison (Table 4) — MW-MADDPG vs MAML-MADDPG vs MADDPG.

Runs ``examples/mw_maddpg.py`` at a chosen budget over at least three seeds and writes a
Markdown report: per method, test-1 / test-2 success rate and reward after the same adaptation
budget (plus every other Table 4 metric, the cold start and the training scenarios), the
paper's figures beside them, and the run time. The claim under test (paper §5.2, Table 4):
MW-MADDPG ≥ MAML-MADDPG ≫ MADDPG on the test scenarios (78.76 / 75.48 % vs 13.88 / 15.55 %).

    python benchmarks/results_mw_maddpg.py                       # budget "medium", seeds 0 1 2
    python benchmarks/results_mw_maddpg.py --budget small --seeds 0 1 2 3 4
    python benchmarks/results_mw_maddpg.py --iterations 80 --adapt-frames 65536
    python benchmarks/results_mw_maddpg.py --budget large --options ego --jobs 3   # the ~2 h run

``--jobs N`` runs the seeds as N parallel processes of the main job (one torch thread each, each
writing its finished (method, seed) results into the shared ``--output-dir``, logs in
``<output-dir>/worker-seed<S>.log``), then aggregates them with ``--resume``; the header's CPU
time then sums the workers'. A killed benchmark resumes where it stopped with ``--resume``.

Expected run time (measured on the 2-core development machine, one torch thread): ``small``
≈ 2.5 min of CPU per seed, ``medium`` ≈ 7.5 min of CPU per seed, ``large`` ≈ 43 min of CPU per seed
(``--options ego``, ``--jobs 3``: 66 min wall, 128 min CPU for 3 seeds); the wall time was 1.4–1.8×
that while the machine was shared (``medium``, 3 seeds: 39 min wall, 22 min CPU). Both figures
go into the report's header line. Any option of the main job
(``--help`` there) can be given after ``--``, e.g. ``-- --device cuda``.
"""

from __future__ import annotations

import argparse
import importlib.util
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _example():
    spec = importlib.util.spec_from_file_location("mw_maddpg_example", ROOT / "examples" / "mw_maddpg.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run_workers(base: list[str], seeds: list[int], jobs: int, out: Path) -> None:
    """Runs one main-job process per seed (``base`` options + ``--seeds S``), at most ``jobs`` at a
    time; any failure stops the benchmark."""
    out.mkdir(parents=True, exist_ok=True)
    pending, running = list(seeds), []
    while pending or running:
        while pending and len(running) < jobs:
            seed = pending.pop(0)
            log = open(out / f"worker-seed{seed}.log", "w")
            cmd = [sys.executable, str(ROOT / "examples" / "mw_maddpg.py"), *base, "--seeds", str(seed),
                   "--no-gif", "--no-references", "--no-progress"]
            running.append((seed, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), log))
            print(f"worker seed {seed} started (log {log.name})", flush=True)
        time.sleep(2.0)
        for item in list(running):
            seed, proc, log = item
            if proc.poll() is None:
                continue
            running.remove(item)
            log.close()
            if proc.returncode != 0:
                for _, other, _ in running:
                    other.terminate()
                raise SystemExit(f"error: worker seed {seed} failed (rc {proc.returncode}); see {log.name}")
            print(f"worker seed {seed} done", flush=True)


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--budget", default="medium", help="budget of the main job (test, small, medium, large, recipe)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds (at least three)")
    p.add_argument("--iterations", type=int, default=None, help="meta-training iterations (overrides the budget)")
    p.add_argument("--adapt-frames", type=int, default=None, help="adaptation frames per test scenario")
    p.add_argument("--output-dir", default=str(ROOT / "runs" / "bench_mw_maddpg"), help="run folder")
    p.add_argument("--report", default=None, help="Markdown report path (default <output-dir>/BENCHMARK.md)")
    p.add_argument("--options", default=None, choices=["paper", "ego"],
                   help="recipe set of the main job (unset: its default, paper)")
    p.add_argument("--jobs", type=int, default=1, help="parallel worker processes, one seed each")
    p.add_argument("--resume", action="store_true", help="reuse finished runs of --output-dir")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="further options for examples/mw_maddpg.py, after --")
    args = p.parse_args(argv)
    if len(args.seeds) < 3:
        p.error(f"--seeds {args.seeds}: the benchmark needs at least three seeds")
    if args.jobs < 1:
        p.error(f"--jobs={args.jobs} must be >= 1")
    forwarded = ["--budget", args.budget, "--output-dir", args.output_dir]
    if args.iterations is not None:
        forwarded += ["--iterations", str(args.iterations)]
    if args.adapt_frames is not None:
        forwarded += ["--adapt-frames", str(args.adapt_frames)]
    if args.options is not None:
        forwarded += ["--options", args.options]
    if args.resume:
        forwarded.append("--resume")
    rest = [a for a in args.rest if a != "--"]
    forwarded += rest

    t0 = time.perf_counter()
    if args.jobs > 1:
        _run_workers(forwarded, args.seeds, args.jobs, Path(args.output_dir))
        forwarded = forwarded + (["--resume"] if "--resume" not in forwarded else [])
    result = _example().main(forwarded + ["--seeds", *map(str, args.seeds)])
    wall = time.perf_counter() - t0
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    result["cpu_seconds"] += children.ru_utime + children.ru_stime
    command = "python benchmarks/results_mw_maddpg.py " + " ".join(sys.argv[1:] if argv is None else argv)
    report = Path(args.report) if args.report else Path(args.output_dir) / "BENCHMARK.md"
    agg = result["aggregate"]["after"]
    summary = ["| method | test-1 success % | test-1 reward | test-2 success % | test-2 reward |", "|---|---|---|---|---|"]
    for method in ("mw-maddpg", "maml-maddpg", "maddpg"):
        cells = []
        for scenario in ("test-1", "test-2"):
            row = agg.get(scenario, {}).get(method)
            cells += ["—", "—"] if row is None else [
                f"{row['success_rate'][0]:.2f} ± {row['success_rate'][1]:.2f}", f"{row['reward'][0]:.2f} ± {row['reward'][1]:.2f}"
            ]
        summary.append(f"| {method} | " + " | ".join(cells) + " |")
    text = "\n".join([
        "# Benchmark: MW-MADDPG vs MAML-MADDPG vs MADDPG",
        "",
        f"Command: `{command}` — wall time {wall / 60:.1f} min (process CPU {result['cpu_seconds'] / 60:.1f} min).",
        "",
        "Paper (Table 4, test-1 / test-2 success): MW-MADDPG 78.76 / 75.48 %, MADDPG 13.88 / 15.55 %.",
        "",
        *summary,
        "",
        result["table"],
    ])
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(text)
    print(f"\nwrote {report}")
    return report


if __name__ == "__main__":
    main()
