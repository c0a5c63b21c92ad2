"""Entry points end a bad setting or a bad checkpoint with one line on stderr and exit status 2
(uavswarm.config.run_main), never with a traceback; --resume skips what it cannot read."""

import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from uavswarm.checkpoint import CheckpointError, CheckpointManager
from uavswarm.config import ConfigError, run_main

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("error", [ConfigError("gamma=nan is out of range: must be a number, not NaN"),
                                   CheckpointError("cannot read checkpoint 'x': truncated\nsecond line")])
def test_run_main_turns_the_error_into_one_line(error, capsys):
    def main(argv):
        assert argv == ["--flag"]
        raise error

    assert run_main(main, ["--flag"], prog="train.py") == 2
    err = capsys.readouterr().err
    assert err == f"train.py: error: {str(error).splitlines()[0]}\n"


def test_run_main_passes_success_and_other_errors(capsys):
    assert run_main(lambda argv: {"result": 1}, []) == 0
    with pytest.raises(ZeroDivisionError):
        run_main(lambda argv: 1 / 0, [])
    assert capsys.readouterr().err == ""


class _Payload:
    def __reduce__(self):
        return (print, ("code ran",))


def _run_maddpg_resume(out: Path) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(ROOT / "examples" / "maddpg.py"), "--recipe", str(ROOT / "recipes" / "maddpg_smoke.toml"),
           "--output-dir", str(out), "--resume", "--no-gif", "--no-baselines", "--no-progress"]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_maddpg_resume_refuses_a_tampered_checkpoint_in_one_line(tmp_path):
    mgr = CheckpointManager(tmp_path / "run" / "checkpoints")
    path = mgr.save({"version": 0}, step=100)
    with open(path / "state.pt", "wb") as f:
        pickle.dump({"evil": _Payload()}, f)
    done = _run_maddpg_resume(tmp_path / "run")
    assert done.returncode == 2, done.stderr[-2000:]
    assert "Traceback" not in done.stderr and "code ran" not in done.stdout
    errors = [line for line in done.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and errors[0].startswith("maddpg.py: error: refusing to load")


def test_maddpg_resume_with_only_damaged_checkpoints_stops_in_one_line(tmp_path):
    mgr = CheckpointManager(tmp_path / "run" / "checkpoints")
    path = mgr.save({"w": torch.zeros(100)}, step=100)
    data = (path / "state.pt").read_bytes()
    (path / "state.pt").write_bytes(data[: len(data) // 2])
    done = _run_maddpg_resume(tmp_path / "run")
    assert done.returncode == 2, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert any("skipping checkpoint" in line and "ckpt_0000000100" in line for line in lines)
    assert lines[-1].startswith("maddpg.py: error: none of the 1 checkpoints")
