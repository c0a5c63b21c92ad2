"""The main job (examples/mw_maddpg.py) runs end to end on a seconds-long budget and reports every method."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.scripts import ROOT, load_script



def _load():
    return load_script("examples/mw_maddpg.py")


@pytest.fixture(scope="module")
def example():
    return _load()


def test_main_job_end_to_end_then_resume(example, tmp_path):
    """--budget test: every output exists, the table has all methods on both test scenarios, --resume reuses the runs.

    (About 20 s on 2 shared cores: three methods are pre-trained, meta-tested on two scenarios and
    evaluated on four, and one battle is rendered.)
    """
    out = tmp_path / "run"
    argv = ["--budget", "test", "--seeds", "0", "--output-dir", str(out), "--no-progress"]
    result = example.main(argv)
    for name in ("results.md", "results.json", "reward_curves.png", "success_curves.png", "task_weights.png",
                 "battle_test-1.gif"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    table = result["table"]
    for scenario in ("test-1", "test-2", "train-1", "train-2"):
        for method in ("mw-maddpg", "maml-maddpg", "maddpg"):
            assert f"| {scenario} | {method} |" in table
    assert "78.76 ± 7.94" in table and "13.88 ± 7.76" in table  # the paper's figures beside ours
    assert "| test-1 | scripted |" in table and "| train-2 | random |" in table
    assert "| test-2 | charge |" in table
    agg = json.loads((out / "results.json").read_text())["aggregate"]
    assert set(agg["after"]["test-1"]) == {"mw-maddpg", "maml-maddpg", "maddpg"}
    for method, row in agg["after"]["test-2"].items():
        assert 0.0 <= row["success_rate"][0] <= 100.0 and 0.0 <= row["attack_alive"][0] <= 3.0
    units = json.loads((out / "results.json").read_text())["units"]
    frames = {u["method"]: u["pretrain_frames"] for u in units}
    assert frames["maddpg"] == frames["mw-maddpg"] == frames["maml-maddpg"]  # equal pre-training budgets
    mw = next(u for u in units if u["method"] == "mw-maddpg")
    assert mw["task_names"] == ["train-1", "train-2"]  # one weight per training scenario, the plot's legend
    assert len(mw["weights_history"]) == 1 and len(mw["weights_history"][0]) == 2
    assert all(r["frames"] == 64 for u in units for r in u["test"].values())  # equal adaptation budgets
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
    for option in ("--options", "--recipe-mw", "--recipe-maml", "--recipe-maddpg", "--methods", "--budget", "--iterations",
                   "--adapt-frames", "--pretrain-frames", "--max-steps", "--seeds", "--device", "--threads",
                   "--logger", "--wandb-online", "--output-dir", "--resume", "--no-gif", "--no-references", "--no-progress"):
        assert option in text


def test_bad_options_fail_with_one_line_errors(example, tmp_path, capsys):
    """Bad options and recipes are refused before any work, naming the problem."""
    with pytest.raises(SystemExit):
        example.parse_args(["--adapt-frames", "-5"])
    assert "--adapt-frames=-5 must be >= 0" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[meta]\nweighting = 'sometimes'\n")
    with pytest.raises(SystemExit, match="weighting='sometimes' is not one of"):
        example.main(["--recipe-mw", str(bad), "--output-dir", str(tmp_path / "x"), "--budget", "test"])
    with pytest.raises(SystemExit, match="must set meta.weighting = 'uniform'"):
        example.main(["--recipe-maml", str(ROOT / "recipes" / "mw_maddpg.toml"),
                      "--output-dir", str(tmp_path / "y"), "--budget", "test"])


def test_options_select_the_recipe_set_and_recipe_flags_override_it(example):
    """--options paper (default) / ego picks each method's recipe file; an explicit --recipe-* wins."""
    paper = example.parse_args([])
    assert [Path(paper.recipe_mw).name, Path(paper.recipe_maml).name, Path(paper.recipe_maddpg).name] == [
        "mw_maddpg.toml", "maml_maddpg.toml", "maddpg_rper_forget.toml"]
    ego = example.parse_args(["--options", "ego", "--recipe-maml", "mine.toml"])
    assert [Path(ego.recipe_mw).name, ego.recipe_maml, Path(ego.recipe_maddpg).name] == [
        "mw_maddpg_ego.toml", "mine.toml", "maddpg_rper_forget_ego.toml"]
    for name in ego.recipe_mw, ego.recipe_maddpg:
        assert Path(name).is_file()
    assert "large" in example.BUDGETS and example.BUDGETS["large"]["adapt_frames"] > example.BUDGETS["medium"]["adapt_frames"]


def _benchmark():
    return load_script("benchmarks/results_mw_maddpg.py")


def test_benchmark_parallel_workers_write_every_seed_and_one_report(tmp_path):
    """results_mw_maddpg.py --jobs 2: one worker process per seed, then one report over all three seeds."""
    out = tmp_path / "bench"
    report = _benchmark().main(["--budget", "test", "--options", "ego", "--jobs", "2", "--seeds", "0", "1", "2",
                                "--output-dir", str(out), "--", "--methods", "mw-maddpg", "--no-progress",
                                "--no-gif", "--no-references"])
    for seed in (0, 1, 2):
        assert (out / "results" / f"mw-maddpg-seed{seed}.json").is_file()
        assert (out / f"worker-seed{seed}.log").is_file()
    text = report.read_text()
    assert "| mw-maddpg |" in text and "mw_maddpg_ego.toml" in text
    units = json.loads((out / "results.json").read_text())["units"]
    assert sorted(u["seed"] for u in units) == [0, 1, 2]
