"""benchmarks/learning_maddpg.py over many seeds and scenarios: the aggregate report's numbers on
synthetic curves, resuming a benchmark run in parts, the parallel runner, and the one-line
errors of its command line. Training itself is stubbed here (tests/maddpg/test_plot_learning.py
runs a real tiny training run)."""

from __future__ import annotations

import json
import math
import statistics
import sys
import time
from pathlib import Path

import pytest

from tests.scripts import ROOT, load_script

SMOKE = str(ROOT / "recipes" / "maddpg_smoke.toml")


@pytest.fixture(scope="module")
def bench():
    return load_script("benchmarks/learning_maddpg.py")


def synthetic_runs() -> list[dict]:
    """Five seeds evaluated at scheduled minutes 0, 2, …, 12 (seed 4 to 16), each evaluation a
    little after its scheduled minute, 1,000 frames and 10 updates per evaluation interval."""
    success = {
        0: [0, 85, 90, 90, 90, 90, 90],          # ≥ 80 from the 2-minute evaluation on
        1: [0, 0, 79.9, 80, 50, 50, 50],         # exactly 80 at 6 counts; 79.9 at 4 does not
        2: [0, 0, 0, 0, 0, 81, 95],              # reaches it at 10
        3: [0, 0, 0, 0, 0, 0, 0],                # never
        4: [0, 0, 0, 0, 0, 0, 0, 0, 88],         # a 16-minute run: only at 16
    }
    runs = []
    for seed, curve in success.items():
        n = len(curve)
        runs.append({
            "seed": seed, "success": [float(c) for c in curve],
            "scheduled": [2.0 * i for i in range(n)], "minutes": [2.0 * i + 0.05 * i for i in range(n)],
            "frames": [1000 * i for i in range(n)], "updates": [10 * i for i in range(n)],
            "baselines": {"random": {"success": 0.0, "reward": -1.0, "ruin_number": 0.0},
                          "charge": {"success": 60.0 + 2 * seed, "reward": 3.0, "ruin_number": 1.0}},
            "fresh_best": {"success": 70.0 + seed},
        })
    return runs


def test_aggregate_reads_fractions_medians_and_ci_off_synthetic_curves(bench):
    """The fraction of seeds at ≥ 80 % at 5/10/15 minutes comes from the last evaluation scheduled
    at or before the minute, and a run whose budget ends earlier is not counted; minutes, frames
    and updates to 80 % are those of the first evaluation at ≥ 80 %; their medians count a seed
    that never got there as the slowest; final/best get a Student t 95 % interval over seeds."""
    agg = bench.aggregate(synthetic_runs())
    assert agg["at_minutes"]["5"] == {"reached": 1, "of": 5, "fraction": 0.2}  # the 4-minute evaluation
    assert agg["at_minutes"]["10"] == {"reached": 2, "of": 5, "fraction": 0.4}
    assert agg["at_minutes"]["15"] == {"reached": 0, "of": 1, "fraction": 0.0}  # only seed 4 ran that long
    hits = agg["to_threshold"]
    assert hits["0"] == {"minutes": pytest.approx(2.05), "frames": 1000, "updates": 10}
    assert hits["1"] == {"minutes": pytest.approx(6.15), "frames": 3000, "updates": 30}
    assert hits["3"] is None and hits["4"]["frames"] == 8000
    assert (agg["reached"], agg["not_reached"]) == (4, 1)
    # sorted minutes 2.05, 6.15, 10.25, 16.4, never -> the middle one
    assert agg["median_minutes"] == pytest.approx(10.25) and agg["median_frames"] == 5000

    finals, bests = [90, 50, 95, 0, 88], [90, 80, 95, 0, 88]
    assert agg["final"]["per_seed"] == {str(s): float(v) for s, v in enumerate(finals)}
    assert agg["best"]["per_seed"] == {str(s): float(v) for s, v in enumerate(bests)}
    for key, values in (("final", finals), ("best", bests)):
        half = 2.776445 * statistics.stdev(values) / math.sqrt(5)  # t(0.975, 4)
        assert agg[key]["mean"] == pytest.approx(statistics.fmean(values))
        assert agg[key]["ci95"] == pytest.approx(half, rel=1e-6)
    assert agg["fresh_best"]["mean"] == pytest.approx(72.0)
    assert agg["baselines"]["charge"] == {"success": pytest.approx(64.0), "reward": 3.0, "ruin_number": 1.0}
    assert agg["baselines"]["random"]["success"] == 0.0

    text = bench.scenario_markdown("train-1", synthetic_runs(), agg)
    assert "5 min: 1/5, 10 min: 2/5, 15 min: 0/1" in text
    assert "10.2 training minutes, 5,000 frames; 4 of 5 seeds reached it, 1 not reached" in text
    assert "| 16 | — | — | — | — | 88.0 |" in text  # the curve table: seeds 0-3 stopped at 12
    assert "| 3 | 0.0 | 0.0 | not reached |" in text
    assert "Student t" in text and "charge 64.0" in text


def test_medians_with_most_seeds_short_of_the_threshold(bench):
    """The median is "not reached" as soon as the median seed did not reach it; an even count
    averages the middle two."""
    assert bench.median_reached([3.0, None, None]) is None
    assert bench.median_reached([3.0, 5.0, None]) == 5.0
    assert bench.median_reached([3.0, 5.0, 7.0, None]) == 6.0
    assert bench.median_reached([3.0, None]) is None
    assert bench.median_reached([]) is None


def test_confidence_interval_uses_student_t(bench):
    """The interval half-width is t(0.975, n - 1) · s / √n, the t quantile matching scipy's to
    1e-7 for every df (the table to 30, the expansion beyond); one seed has no interval."""
    stats = pytest.importorskip("scipy.stats")
    for df in range(1, 120):
        assert bench.t_quantile_975(df) == pytest.approx(float(stats.t.ppf(0.975, df)), abs=1e-7)
    values = [12.0, 30.0, 45.5, 80.0]
    lo, hi = stats.t.interval(0.95, len(values) - 1, loc=statistics.fmean(values), scale=stats.sem(values))
    mean, half = bench.mean_ci95(values)
    assert (mean - half, mean + half) == pytest.approx((lo, hi), rel=1e-6)
    assert bench.mean_ci95([42.0]) == (42.0, None) and bench.mean_ci95([]) == (None, None)


def _record(bench, args, scenario: str, seed: int, success: list[float]) -> dict:
    """A finished run's JSON record with the settings of ``args``."""
    n = len(success)
    return {"scenario": scenario, "seed": seed, "recipe": Path(args.recipe).name,
            "settings": bench.settings_of(args), "complete": True,
            "baselines": {"scripted": {"success": 85.0, "reward": 9.0, "ruin_number": 1.0}},
            "scheduled": [0.5 * i for i in range(n)], "minutes": [0.5 * i for i in range(n)],
            "frames": [100 * i for i in range(n)], "updates": [4 * i for i in range(n)],
            "battles": [i for i in range(n)], "success": success, "reward": [0.0] * n,
            "fresh_best": {"success": max(success)}}


PAIRS = ["--recipe", SMOKE, "--scenarios", "train-1", "--seeds", "0", "1"]
BUDGET = ["--minutes", "1", "--eval-every", "0.5", "--battles", "2"]
ARGV = PAIRS + BUDGET


def test_resume_reuses_finished_pairs_and_refuses_other_settings(bench, tmp_path, monkeypatch, capsys):
    """With --resume a pair whose record is in --out-dir with the same settings is not rerun (its
    files stay as they were) and joins the summary; without --resume every pair is run; a record
    made with other settings stops the command with one line rather than being mixed in."""
    out = tmp_path / "bench"
    args = bench.build_parser().parse_args(ARGV + ["--out-dir", str(out)])
    done = bench.run_paths(out, "train-1", 0)["json"]
    done.parent.mkdir(parents=True)
    done.write_text(json.dumps(_record(bench, args, "train-1", 0, [0.0, 90.0, 95.0])))
    before = done.read_bytes()
    launched = []

    def fake_run_commands(commands, jobs, *, threads=1, poll_s=0.25):
        for (scenario, seed), argv, log in commands:
            launched.append((scenario, seed))
            bench.run_paths(out, scenario, seed)["json"].write_text(
                json.dumps(_record(bench, args, scenario, seed, [0.0, 10.0, 20.0])))
        return {key: 0 for key, _, _ in commands}

    monkeypatch.setattr(bench, "run_commands", fake_run_commands)
    assert bench.main(ARGV + ["--out-dir", str(out), "--resume"]) == 0
    assert launched == [("train-1", 1)]
    assert done.read_bytes() == before
    summary = json.loads((out / "summary.json").read_text())["scenarios"]["train-1"]
    assert summary["final"]["per_seed"] == {"0": 95.0, "1": 20.0} and summary["missing_seeds"] == []
    assert "reusing" in capsys.readouterr().out

    launched.clear()
    assert bench.main(ARGV + ["--out-dir", str(out), "--resume"]) == 0
    assert launched == []  # both finished now
    assert bench.main(ARGV + ["--out-dir", str(out)]) == 0
    assert launched == [("train-1", 0), ("train-1", 1)]

    with pytest.raises(SystemExit) as err:
        bench.main([*PAIRS, "--minutes", "2", "--eval-every", "0.5", "--battles", "2",
                    "--out-dir", str(out), "--resume"])
    message = str(err.value.code)
    assert message.startswith("error: ") and "\n" not in message
    assert "seed0.json was run with minutes=1.0 (not 2.0)" in message


STUB = """
import json, os, sys, time
out, scenario, seed, fail = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4] == "1"
start = time.time()
time.sleep(0.8)
print("threads", os.environ["OMP_NUM_THREADS"], "start", start, "end", time.time())
if fail:
    sys.exit("stub: simulated crash")
record = json.loads(sys.argv[5])
record.update(scenario=scenario, seed=seed)
path = os.path.join(out, scenario, f"seed{seed}.json")
os.makedirs(os.path.dirname(path), exist_ok=True)
open(path, "w").write(json.dumps(record))
"""


def test_parallel_runner_runs_jobs_at_a_time(bench, tmp_path):
    """--jobs 2 runs two processes at once, --jobs 1 one after the other; each gets
    OMP_NUM_THREADS=1 and its own log, and a failing one's exit status is reported."""

    def spans(jobs: int, fail_last: bool = False) -> tuple[dict, list[tuple[float, float]]]:
        commands = [(k, [sys.executable, "-c", STUB, str(tmp_path), "train-1", str(k),
                         "1" if fail_last and k == 1 else "0", "{}"], tmp_path / f"j{jobs}" / f"{k}.log")
                    for k in range(2)]
        codes = bench.run_commands(commands, jobs, poll_s=0.05)
        out = []
        for _, _, log in commands:
            words = log.read_text().split()
            assert words[:2] == ["threads", "1"]
            out.append((float(words[3]), float(words[5])))
        return codes, out

    codes, (a, b) = spans(2)
    assert codes == {0: 0, 1: 0}
    assert b[0] < a[1] and a[0] < b[1]  # overlapping
    codes, (a, b) = spans(1, fail_last=True)
    assert codes == {0: 0, 1: 1}
    assert b[0] >= a[1]  # one after the other
    assert "stub: simulated crash" in (tmp_path / "j1" / "1.log").read_text()


def test_main_runs_pairs_as_processes_and_writes_summary_and_plots(bench, tmp_path, monkeypatch, capsys):
    """Two scenarios × two seeds with --jobs 2 run four processes (the real runner, a stub in
    place of the training); the summary covers each scenario, a failed pair makes the exit status
    1 and is listed as missing, and each scenario gets its PNG."""
    out = tmp_path / "bench"
    argv = ["--recipe", SMOKE, "--scenarios", "train-1", "test-2", "--seeds", "0", "1", *BUDGET,
            "--out-dir", str(out), "--jobs", "2"]
    args = bench.build_parser().parse_args(argv)

    def stub_command(a, scenario, seed, out_dir):
        record = _record(bench, args, scenario, seed, [0.0, 40.0 * (seed + 1), 85.0])
        fail = scenario == "test-2" and seed == 1
        return [sys.executable, "-c", STUB, str(out_dir), scenario, str(seed), "1" if fail else "0",
                json.dumps(record)]

    monkeypatch.setattr(bench, "pair_command", stub_command)
    t0 = time.perf_counter()
    assert bench.main(argv) == 1
    assert time.perf_counter() - t0 < 20
    captured = capsys.readouterr()
    assert "test-2 seed 1: FAILED (exit status 1" in captured.err and "stub: simulated crash" in captured.err
    summary = json.loads((out / "summary.json").read_text())["scenarios"]
    assert summary["train-1"]["seeds"] == ["0", "1"] and summary["train-1"]["missing_seeds"] == []
    assert summary["test-2"]["seeds"] == ["0"] and summary["test-2"]["missing_seeds"] == [1]
    assert summary["train-1"]["best"]["per_seed"] == {"0": 85.0, "1": 85.0}
    assert summary["train-1"]["to_threshold"]["1"] == {"minutes": 0.5, "frames": 100, "updates": 4}
    text = (out / "summary.md").read_text()
    assert "## train-1 (2 seeds)" in text and "No finished run for seed 1" in text
    for scenario in ("train-1", "test-2"):
        assert (out / f"learning_{scenario}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_pair_command_runs_the_same_settings(bench):
    """A pair's process is this script with the pair's scenario and seed and otherwise the
    command's settings (so its record passes --resume's check), writing no summary."""
    argv = ["--recipe", SMOKE, "--scenarios", "train-1", "test-2", "--seeds", "4", "7", "--minutes", "0.1",
            "--eval-every", "0.03", "--battles", "3", "--env", "dt=20", "--jobs", "2", "--resume"]
    args = bench.build_parser().parse_args(argv)
    command = bench.pair_command(args, "test-2", 7, Path("runs/x"))
    assert command[:2] == [sys.executable, str(ROOT / "benchmarks" / "learning_maddpg.py")]
    child = bench.build_parser().parse_args(command[2:])
    assert (child.scenarios, child.seeds, child.no_summary, child.out_dir) == (["test-2"], [7], True, "runs/x")
    assert bench.settings_of(child) == bench.settings_of(args)


@pytest.mark.parametrize("extra, message", [
    (["--scenario", "train-9"], "scenario='train-9' is not one of"),
    (["--scenarios", "train-1", "nowhere"], "scenario='nowhere' is not one of"),
    (["--minutes", "0"], "--minutes 0: must be positive"),
    (["--minutes", "-3"], "--minutes -3: must be positive"),
    (["--eval-every", "0"], "--eval-every 0: must be positive"),
    (["--jobs", "0"], "--jobs 0: must be at least 1"),
    (["--battles", "0"], "--battles 0: must be at least 1"),
    (["--seeds", "0", "1", "--out", "x.md"], "--out takes the table of one run"),
])
def test_bad_arguments_are_one_line_errors(bench, tmp_path, extra, message):
    """Each bad value stops the command before any run with one line naming it."""
    with pytest.raises(SystemExit) as err:
        bench.main(["--recipe", SMOKE, "--out-dir", str(tmp_path), *extra])
    text = str(err.value.code)
    assert text.startswith("error: ") and message in text and "\n" not in text
    assert not any(tmp_path.iterdir())
