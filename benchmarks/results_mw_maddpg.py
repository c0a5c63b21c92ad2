"""Benchmark: the paper's main comparison (Table 4) — MW-MADDPG vs MAML-MADDPG vs MADDPG.

Runs ``examples/mw_maddpg.py`` at a chosen budget over at least three seeds and writes a
Markdown report: per method, test-1 / test-2 success rate and reward after the same adaptation
budget (plus every other Table 4 metric, the cold start and the training scenarios), the
paper's figures beside them, and the run time. The claim under test (paper §5.2, Table 4):
MW-MADDPG ≥ MAML-MADDPG ≫ MADDPG on the test scenarios (78.76 / 75.48 % vs 13.88 / 15.55 %).

    python benchmarks/results_mw_maddpg.py                       # budget "medium", seeds 0 1 2
    python benchmarks/results_mw_maddpg.py --budget small --seeds 0 1 2 3 4
    python benchmarks/results_mw_maddpg.py --iterations 80 --adapt-frames 65536

Expected run time (measured on the 2-core development machine, one torch thread): ``small``
≈ 2.5 min of CPU per seed, ``medium`` ≈ 7.5 min of CPU per seed; the wall time was 1.4–1.8×
that while the machine was shared (``medium``, 3 seeds: 39 min wall, 22 min CPU). Both figures
go into the report's header line. Any option of the main job
(``--help`` there) can be given after ``--``, e.g. ``-- --device cuda``.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _example():
    spec = importlib.util.spec_from_file_location("mw_maddpg_example", ROOT / "examples" / "mw_maddpg.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--budget", default="medium", help="budget of the main job (test, small, medium, recipe)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds (at least three)")
    p.add_argument("--iterations", type=int, default=None, help="meta-training iterations (overrides the budget)")
    p.add_argument("--adapt-frames", type=int, default=None, help="adaptation frames per test scenario")
    p.add_argument("--output-dir", default=str(ROOT / "runs" / "bench_mw_maddpg"), help="run folder")
    p.add_argument("--report", default=None, help="Markdown report path (default <output-dir>/BENCHMARK.md)")
    p.add_argument("--resume", action="store_true", help="reuse finished runs of --output-dir")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="further options for examples/mw_maddpg.py, after --")
    args = p.parse_args(argv)
    if len(args.seeds) < 3:
        p.error(f"--seeds {args.seeds}: the benchmark needs at least three seeds")
    forwarded = ["--budget", args.budget, "--seeds", *map(str, args.seeds), "--output-dir", args.output_dir]
    if args.iterations is not None:
        forwarded += ["--iterations", str(args.iterations)]
    if args.adapt_frames is not None:
        forwarded += ["--adapt-frames", str(args.adapt_frames)]
    if args.resume:
        forwarded.append("--resume")
    rest = [a for a in args.rest if a != "--"]
    forwarded += rest

    t0 = time.perf_counter()
    result = _example().main(forwarded)
    wall = time.perf_counter() - t0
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
