"""The main job (examples/mw_maddpg.py) runs end to end on a seconds-long budget and reports every method."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uavswarm.config import ConfigError
from tests.scripts import ROOT, load_script



def _load():
    return load_script("examples/mw_maddpg.py")


@pytest.fixture(scope="module")
def example():
    return _load()


ARMS = ("mw-maddpg", "maml-maddpg", "maddpg", "dr-maddpg", "scratch")


def test_main_job_end_to_end_then_resume(example, tmp_path):
    """--budget test, two seeds: every output exists, the comparison has all five arms on both test
    scenarios with CIs and p-values, every arm ran on one learner, --resume reuses the runs.

    (About 40 s on 2 shared cores: four arms are pre-trained, five adapted on two scenarios, one
    battle is rendered.)
    """
    from uavswarm.maddpg.config import load_recipe
    from uavswarm.meta.compare import learner_config

    out = tmp_path / "run"
    argv = ["--budget", "test", "--seeds", "0", "1", "--output-dir", str(out), "--no-progress"]
    result = example.main(argv)
    for name in ("results.md", "results.json", "reward_curves.png", "success_curves.png", "task_weights.png",
                 "battle_test-1.gif"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    table = result["table"]
    for scenario in ("test-1", "test-2", "train-1", "train-2"):
        for method in ("mw-maddpg", "maml-maddpg", "maddpg", "dr-maddpg"):
            assert f"| {scenario} | {method} |" in table
    for title in ("| MW-MADDPG | 2 |", "| MAML-MADDPG | 2 |", "| MADDPG (train-1 + train-2) | 2 |",
                  "| domain-randomized MADDPG | 2 |", "| from scratch | 2 |"):
        assert table.count(title) == 2, title  # one row per test scenario
    assert "Welch's two-sided t-test" in table and "frames to 50 %" in table and "min to 80 %" in table
    assert "78.76 ± 7.94" in table and "13.88 ± 7.76" in table  # the paper's figures beside ours
    assert "| test-1 | scripted |" in table and "| train-2 | random |" in table
    assert "| test-2 | charge |" in table
    data = json.loads((out / "results.json").read_text())
    agg, units, comparison = data["aggregate"], data["units"], data["comparison"]
    assert set(agg["after"]["test-1"]) == set(ARMS)
    for method, row in agg["after"]["test-2"].items():
        assert 0.0 <= row["success_rate"][0] <= 100.0 and 0.0 <= row["attack_alive"][0] <= 3.0
    for scenario in ("test-1", "test-2"):
        assert set(comparison[scenario]) == set(ARMS)
        for arm, cell in comparison[scenario].items():
            assert cell["seeds"] == [0, 1] and cell["success"]["n"] == 2 and cell["success"]["ci95"] is not None
            assert (cell.get("welch_success") is None) == (arm == "mw-maddpg")
            if arm != "mw-maddpg":
                assert 0.0 <= cell["welch_reward"]["p"] <= 1.0
    frames = {u["method"]: u["pretrain_frames"] for u in units}
    assert frames["maddpg"] == frames["dr-maddpg"] == frames["mw-maddpg"] == frames["maml-maddpg"] > 0
    assert frames["scratch"] == 0
    assert {tuple(u.get("pretrain_scenarios", ())) for u in units if u["method"] == "dr-maddpg"} == {("random",)}
    assert all(u["train_eval"] == {} for u in units if u["method"] == "scratch")
    mw = next(u for u in units if u["method"] == "mw-maddpg")
    assert mw["task_names"] == ["train-1", "train-2"]  # one weight per training scenario, the plot's legend
    assert len(mw["weights_history"]) == 1 and len(mw["weights_history"][0]) == 2
    assert all(r["frames"] == 128 for u in units for r in u["test"].values())  # equal adaptation budgets

    # one learner: every arm pre-trains (if at all) and adapts with the same tables, those of the
    # default MADDPG recipe (scaled by the budget); adaptation anneals eps within its 128 frames
    default = learner_config(load_recipe(ROOT / "recipes" / "maddpg_rper_forget_ego_gated.toml"))
    pretrain = [u["learner"] for u in units if u["method"] != "scratch"]
    adapt = [u["adapt_learner"] for u in units]
    assert len(pretrain) == 8 and all(c == pretrain[0] for c in pretrain)
    assert len(adapt) == 10 and all(c == adapt[0] for c in adapt)
    for config in pretrain[0], adapt[0]:
        for table_name in ("replay",):
            assert config[table_name] == default[table_name]
        assert {k: v for k, v in config["maddpg"].items() if k != "updates_per_batch"} == {
            k: v for k, v in default["maddpg"].items() if k != "updates_per_batch"}
        assert config["network"] == {**default["network"], "hidden": [16, 16, 16]}
    assert pretrain[0]["exploration"] == default["exploration"]
    assert adapt[0]["exploration"] == {**default["exploration"], "annealing_frames": 64}
    for u in units:
        for res in u["test"].values():
            assert res["eps"][-1] == pytest.approx(0.1) and res["gate_frames"] == 0
    assert (out / "mw-maddpg-seed0" / "xi.pt").is_file() and (out / "logs").is_dir()

    again = example.main(argv + ["--resume", "--no-gif", "--no-references", "--methods", "mw-maddpg", "maddpg"])
    assert again["aggregate"]["after"]["test-1"]["mw-maddpg"] == result["aggregate"]["after"]["test-1"]["mw-maddpg"]
    assert "maml-maddpg" not in again["table"]


def test_help_explains_every_option(example, capsys):
    """--help lists each option with its explanation."""
    with pytest.raises(SystemExit) as exit_info:
        example.parse_args(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for option in ("--options", "--recipe-mw", "--recipe-maml", "--recipe-maddpg", "--adapt-gate", "--no-report",
                   "--methods", "--budget", "--iterations",
                   "--adapt-frames", "--pretrain-frames", "--max-steps", "--seeds", "--device", "--threads",
                   "--logger", "--wandb-online", "--output-dir", "--resume", "--no-gif", "--no-references", "--no-progress",
                   "--collector", "--num-collectors"):
        assert option in text


def test_bad_options_fail_with_one_line_errors(example, tmp_path, capsys):
    """Bad options and recipes are refused before any work, naming the problem."""
    with pytest.raises(SystemExit):
        example.parse_args(["--adapt-frames", "-5"])
    assert "--adapt-frames=-5 must be >= 0" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[meta]\nweighting = 'sometimes'\n")
    with pytest.raises(ConfigError, match="weighting='sometimes' is not one of"):
        example.main(["--recipe-mw", str(bad), "--output-dir", str(tmp_path / "x"), "--budget", "test"])
    with pytest.raises(ConfigError, match="must set meta.weighting = 'uniform'"):
        example.main(["--recipe-maml", str(ROOT / "recipes" / "mw_maddpg.toml"),
                      "--output-dir", str(tmp_path / "y"), "--budget", "test"])
    with pytest.raises(ConfigError, match="--adapt-gate: .*maddpg_rper_forget.toml has no policy gate"):
        example.main(["--options", "paper", "--adapt-gate", "--output-dir", str(tmp_path / "z"), "--budget", "test"])
    # from the command line: one line on stderr, exit status 2
    import subprocess
    import sys

    done = subprocess.run([sys.executable, str(ROOT / "examples" / "mw_maddpg.py"), "--recipe-mw", str(bad),
                           "--output-dir", str(tmp_path / "w"), "--budget", "test"], capture_output=True, text=True)
    assert done.returncode == 2 and "\n" not in done.stderr.strip(), done.stderr
    assert "error:" in done.stderr and "weighting='sometimes'" in done.stderr


def test_options_select_the_recipe_set_and_recipe_flags_override_it(example):
    """--options default (the default) / paper / ego picks each method's recipe file; an explicit --recipe-* wins."""
    default = example.parse_args([])
    assert [Path(default.recipe_mw).name, Path(default.recipe_maml).name, Path(default.recipe_maddpg).name] == [
        "mw_maddpg_default.toml", "maml_maddpg_default.toml", "maddpg_rper_forget_ego_gated.toml"]
    paper = example.parse_args(["--options", "paper"])
    assert [Path(paper.recipe_mw).name, Path(paper.recipe_maml).name, Path(paper.recipe_maddpg).name] == [
        "mw_maddpg.toml", "maml_maddpg.toml", "maddpg_rper_forget.toml"]
    ego = example.parse_args(["--options", "ego", "--recipe-maml", "mine.toml"])
    assert [Path(ego.recipe_mw).name, ego.recipe_maml, Path(ego.recipe_maddpg).name] == [
        "mw_maddpg_ego.toml", "mine.toml", "maddpg_rper_forget_ego.toml"]
    for name in ego.recipe_mw, ego.recipe_maddpg:
        assert Path(name).is_file()
    assert "large" in example.BUDGETS and example.BUDGETS["large"]["adapt_frames"] > example.BUDGETS["medium"]["adapt_frames"]


def test_collector_flags_reach_the_meta_recipes_and_every_maddpg_run(example, capsys):
    """--collector process: meta-training with a worker per task (tasks.collector, per-task seeds);
    the MADDPG pre-training and every adaptation run on --num-collectors workers (default 2).
    Checked on the recipes and the adaptation's MADDPG recipe, without starting workers."""
    from uavswarm.meta.meta_test import maddpg_recipe_for

    args = example.parse_args(["--budget", "test", "--collector", "process"])
    assert args.num_collectors == 2
    base = example.load_base_recipes(args)
    meta = example.scaled_meta_recipe(base["mw-maddpg"], args, 0)
    assert meta.tasks.collector == "process" and meta.tasks.seeding == "per_task"
    maddpg = example.scaled_maddpg_recipe(base["maddpg"], meta, args)
    assert (maddpg.train.collector, maddpg.train.num_collectors) == ("process", 2)
    adapt = maddpg_recipe_for(meta, "test-1", frames=128, seed=0, device="cpu", test=meta.meta_test,
                              collector=args.collector, num_collectors=args.num_collectors)
    assert (adapt.train.collector, adapt.train.num_collectors) == ("process", 2)
    unset = example.parse_args(["--budget", "test"])
    assert unset.collector is None and example.scaled_meta_recipe(base["mw-maddpg"], unset, 0).tasks.collector == "direct"
    with pytest.raises(SystemExit):
        example.parse_args(["--num-collectors", "3"])
    assert "--num-collectors=3 needs --collector process or ray" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        example.parse_args(["--collector", "rpc"])
    assert "invalid choice: 'rpc'" in capsys.readouterr().err


def _benchmark():
    return load_script("benchmarks/results_mw_maddpg.py")


def test_benchmark_runs_every_unit_in_parallel_and_resumes_only_what_is_missing(tmp_path, capsys):
    """results_mw_maddpg.py --jobs 2: one worker per (arm, seed), one report over all of them;
    --resume after losing one unit runs that unit alone and leaves the stored ones untouched."""
    out = tmp_path / "bench"
    argv = ["--budget", "test", "--jobs", "2", "--seeds", "0", "1", "2", "--arms", "mw-maddpg", "scratch",
            "--output-dir", str(out), "--", "--no-references"]
    report = _benchmark().main(argv)
    files = {(a, s): out / "results" / f"{a}-seed{s}.json" for a in ("mw-maddpg", "scratch") for s in (0, 1, 2)}
    for (arm, seed), path in files.items():
        assert path.is_file() and (out / f"worker-{arm}-seed{seed}.log").is_file()
    text = report.read_text()
    assert "| MW-MADDPG | 3 |" in text and "| from scratch | 3 |" in text and "mw_maddpg_default.toml" in text
    assert "[6/6]" in capsys.readouterr().out  # progress lines
    units = json.loads((out / "results.json").read_text())["units"]
    assert sorted((u["method"], u["seed"]) for u in units) == sorted(files)

    kept = {k: p.stat().st_mtime_ns for k, p in files.items() if k != ("scratch", 1)}
    files[("scratch", 1)].unlink()
    _benchmark().main(argv[:-2] + ["--resume", "--", "--no-references"])
    printed = capsys.readouterr().out
    assert "resume: 5 of 6 units already done, 1 to run" in printed and "started scratch seed 1" in printed
    assert "started mw-maddpg" not in printed
    assert files[("scratch", 1)].is_file()
    assert {k: files[k].stat().st_mtime_ns for k in kept} == kept


def test_benchmark_refuses_bad_options_before_any_worker(tmp_path, capsys):
    with pytest.raises(SystemExit):
        _benchmark().main(["--seeds", "0", "1", "--output-dir", str(tmp_path)])
    assert "at least three seeds" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _benchmark().main(["--budget", "huge", "--output-dir", str(tmp_path)])
    assert "--budget='huge' is not one of" in capsys.readouterr().err
    assert not (tmp_path / "results").exists()
