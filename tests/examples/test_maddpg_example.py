"""examples/maddpg.py: --help documents every option; a tiny run trains, evaluates, films a
battle and resumes; a bad recipe is a one-line error before any work."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "maddpg.py"


def _load():
    return load_script("examples/maddpg.py")


def _run(*args, timeout=120):
    return subprocess.run([sys.executable, str(EXAMPLE), *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, cwd=ROOT)


def test_help_explains_every_option():
    proc = _run("--help")
    assert proc.returncode == 0
    for opt in ("--recipe", "--scenario", "--frames", "--seed", "--device", "--logger", "--output-dir", "--resume",
                "--eval-battles", "--no-gif", "--gif-steps", "--policy", "--collector", "--num-collectors"):
        assert opt in proc.stdout
    parser = _load().build_parser()
    for action in parser._actions:
        assert action.help, f"option {action.option_strings} has no help text"


def test_bad_recipe_value_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[maddpg]\ntau = 3.0\n")
    with pytest.raises(SystemExit) as exit_:
        _load().main(["--recipe", str(bad), "--output-dir", str(tmp_path / "run")])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "examples/maddpg.py: error: bad.maddpg: tau=3.0 is out of range: must be <= 1.0"
    assert not (tmp_path / "run").exists()  # nothing was started


def test_bad_override_is_rejected_before_training(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        _load().main(["--recipe", str(ROOT / "recipes" / "maddpg_smoke.toml"), "--scenario", "train-7",
                      "--output-dir", str(tmp_path / "run")])
    assert exit_.value.code == 2
    assert "scenario='train-7' is not one of" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_tiny_run_trains_evaluates_films_and_resumes(tmp_path, capsys):
    """Smoke recipe at 256 frames, then --resume to 512: the second run starts at frame 256."""
    example = _load()
    out = tmp_path / "run"
    common = ["--recipe", str(ROOT / "recipes" / "maddpg_smoke.toml"), "--output-dir", str(out),
              "--eval-battles", "4", "--no-progress", "--no-baselines"]
    assert example.main([*common, "--frames", "256", "--gif-steps", "3"]) == 0
    text = capsys.readouterr().out
    assert "| train-1 MADDPG |" in text and "| test-1 MADDPG |" in text
    assert (out / "battle.gif").stat().st_size > 0
    assert (out / "eval.md").read_text().startswith("# maddpg_smoke: Table 4 metrics after 256 frames")
    # --policy best is the default; no periodic evaluation ran in 2 iterations (eval_every = 4)
    assert "no periodic evaluation ran (train.eval_every); evaluating the last policy" in text
    assert "Policy: the last policy." in (out / "eval.md").read_text()
    assert (out / "scalars" / "loss" / "loss_value.csv").is_file()
    with pytest.raises(SystemExit):  # refusing to overwrite a run without --resume
        example.main([*common, "--frames", "512", "--no-gif"])
    capsys.readouterr()
    assert example.main([*common, "--frames", "512", "--no-gif", "--resume", "--policy", "best"]) == 0
    text = capsys.readouterr().out
    assert "resuming at frame 256 of 512" in text
    report = (out / "eval.md").read_text()
    assert "after 512 frames" in report
    assert "Policy: the best periodic evaluation's policy (frame " in report  # kept across the resume


def _train_smoke_with(collector: str, out):
    """``examples/maddpg.py`` on the smoke recipe, 256 frames, ``--collector <collector> --num-collectors 2``:
    it exits cleanly and writes its Table 4 report; the finished process."""
    proc = _run("--recipe", str(ROOT / "recipes" / "maddpg_smoke.toml"), "--output-dir", str(out), "--frames", "256",
                "--eval-battles", "4", "--no-progress", "--no-baselines", "--no-gif",
                "--collector", collector, "--num-collectors", "2", timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (out / "eval.md").read_text().startswith("# maddpg_smoke: Table 4 metrics after 256 frames")
    return proc


def test_process_collector_trains_the_smoke_recipe_end_to_end(tmp_path):
    """``--collector process --num-collectors 2``: TorchRL's process backend trains, evaluates and exits cleanly."""
    _train_smoke_with("process", tmp_path / "run")
    bad = _run("--recipe", str(ROOT / "recipes" / "maddpg_smoke.toml"), "--output-dir", str(tmp_path / "bad"),
               "--collector", "process", "--num-collectors", "3")
    assert bad.returncode == 2 and "num_envs=8 must be a multiple of num_collectors=3" in bad.stderr


def test_ray_collector_trains_the_smoke_recipe_end_to_end(tmp_path):
    """``--collector ray --num-collectors 2``: TorchRL's Ray backend (a local Ray the trainer
    starts and stops) trains, evaluates and exits cleanly."""
    pytest.importorskip("ray")
    proc = _train_smoke_with("ray", tmp_path / "run")
    assert "Started a local Ray instance" in proc.stderr


def test_ray_collector_without_ray_is_a_one_line_error(tmp_path):
    """Where ``import ray`` fails, ``--collector ray`` is a usage error naming the extra, before any training."""
    hide = tmp_path / "no_ray"
    hide.mkdir()
    # as if ray were not installed: import ray fails, importlib.util.find_spec("ray") is None
    (hide / "sitecustomize.py").write_text('import sys\nsys.modules["ray"] = None\n')
    env = {**os.environ, "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(hide), *filter(None, [os.environ.get("PYTHONPATH")])])}
    proc = subprocess.run([sys.executable, str(EXAMPLE), "--recipe", str(ROOT / "recipes" / "maddpg_smoke.toml"),
                           "--output-dir", str(tmp_path / "run"), "--collector", "ray"],
                          capture_output=True, text=True, timeout=120, env=env, cwd=ROOT)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines()[-1] == (
        "maddpg.py: error: train.collector='ray' needs the ray package: pip install "
        "'uavswarm[distributed]' (or use collector 'process')")
    assert not (tmp_path / "run" / "checkpoints").exists()
