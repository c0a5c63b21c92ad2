"""Resuming never stops at a damaged checkpoint when an intact one is beside it
(``CheckpointManager.latest_readable``, used by the MADDPG and meta trainers): unreadable ones
are skipped with a one-line warning naming them, a tampered one that could run code stops the
resume, and a run whose every checkpoint is damaged is not silently restarted."""

import logging
import pickle
from pathlib import Path

import pytest
import torch

from uavswarm.checkpoint import CheckpointError, CheckpointManager, UnsafeCheckpointError
from uavswarm.envs import SwarmEnv
from uavswarm.maddpg.config import RecipeConfig
from uavswarm.maddpg.trainer import MADDPGTrainer


class _Payload:
    """Unpickling this touches a marker file: code execution from a checkpoint."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def _truncate(file: Path) -> None:
    data = file.read_bytes()
    file.write_bytes(data[: len(data) // 2])


def _three(tmp_path) -> tuple[CheckpointManager, list[Path]]:
    mgr = CheckpointManager(tmp_path / "ckpts", keep=3)
    return mgr, [mgr.save({"step": s, "w": torch.full((3,), float(s))}, step=s) for s in (10, 20, 30)]


def test_a_truncated_latest_falls_back_to_the_one_before(tmp_path, caplog):
    mgr, (first, second, third) = _three(tmp_path)
    _truncate(third / "state.pt")
    with caplog.at_level(logging.WARNING, logger="uavswarm.checkpoint"):
        assert mgr.latest_readable() == second
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 1 and "\n" not in messages[0]
    assert str(third) in messages[0] and "cannot be read" in messages[0]
    assert mgr.load()["state"]["step"] == 20  # the default of load() is the same fallback
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        mgr.load(third)  # a checkpoint asked for by name is not replaced by another


def test_every_damaged_kind_is_skipped(tmp_path, caplog):
    """A missing state.pt, an empty one, a garbled buffer JSON file: each is skipped in turn."""
    mgr = CheckpointManager(tmp_path / "ckpts", keep=4)
    good = mgr.save({"step": 1}, step=1)
    paths = [mgr.save({"step": s}, step=s) for s in (2, 3, 4)]
    (paths[0] / "state.pt").write_bytes(b"")
    (paths[1] / "buffer" / "storage").mkdir(parents=True)
    for name in ("sampler", "writer"):
        (paths[1] / "buffer" / name).mkdir()
    (paths[1] / "buffer" / "storage" / "meta.json").write_text('{"shape": [4,')
    (paths[2] / "state.pt").unlink()
    with caplog.at_level(logging.WARNING, logger="uavswarm.checkpoint"):
        assert mgr.latest_readable() == good
    assert [str(p) in r.getMessage() for r, p in zip(caplog.records, reversed(paths))] == [True] * 3


def test_the_pointer_is_not_needed(tmp_path):
    mgr, (first, second, third) = _three(tmp_path)
    (mgr.root / mgr.POINTER).unlink()
    assert mgr.latest_readable() == third
    (mgr.root / mgr.POINTER).write_text("ckpt_gone\n")
    assert mgr.latest_readable() == third


def test_a_tampered_latest_stops_the_resume_without_running_code(tmp_path):
    marker = tmp_path / "pwned"
    mgr, (first, second, third) = _three(tmp_path)
    with open(third / "state.pt", "wb") as f:
        pickle.dump({"step": 30, "evil": _Payload(str(marker))}, f)
    with pytest.raises(UnsafeCheckpointError, match="refusing to load"):
        mgr.latest_readable()
    (third / "state.pt").unlink()
    (second / "buffer").mkdir()
    (second / "buffer" / "prefetch.pkl").write_bytes(pickle.dumps(_Payload(str(marker))))
    with pytest.raises(UnsafeCheckpointError, match="unexpected file 'prefetch.pkl'"):
        mgr.latest_readable()
    assert not marker.exists()


def test_no_checkpoint_is_none_but_only_damaged_ones_is_an_error(tmp_path):
    assert CheckpointManager(tmp_path / "empty").latest_readable() is None
    mgr, paths = _three(tmp_path)
    for path in paths:
        _truncate(path / "state.pt")
    with pytest.raises(CheckpointError, match=r"none of the 3 checkpoints in .* can be read \(newest: ckpt_0000000030\)"):
        mgr.latest_readable()


def _recipe() -> RecipeConfig:
    return RecipeConfig.from_dict({
        "name": "fallback",
        "train": {"num_envs": 4, "frames_per_batch": 32, "total_frames": 128, "warmup_frames": 32,
                  "eval_every": 0, "checkpoint_every": 2, "keep_checkpoints": 3, "progress_bar": False},
        "maddpg": {"updates_per_batch": 1},
        "network": {"hidden": [8, 8, 8]},
        "replay": {"capacity": 512},
    })


def _env_fn(num_envs, seed):
    return SwarmEnv("train-1", num_envs=num_envs, seed=seed, max_steps=12)


def test_the_maddpg_trainer_resumes_from_the_newest_readable_checkpoint(tmp_path, caplog):
    run = MADDPGTrainer(_recipe(), output_dir=tmp_path, env_fn=_env_fn)
    run.train(progress=False)
    mgr = CheckpointManager(tmp_path / "checkpoints")
    assert [p.name for p in mgr.checkpoints()] == ["ckpt_0000000128", "ckpt_0000000064"]
    _truncate(mgr.checkpoints()[0] / "state.pt")
    with caplog.at_level(logging.WARNING, logger="uavswarm.checkpoint"):
        resumed = MADDPGTrainer(_recipe(), output_dir=tmp_path, env_fn=_env_fn, resume=True)
    assert resumed.frames == 64
    assert any("ckpt_0000000128" in r.getMessage() for r in caplog.records)
