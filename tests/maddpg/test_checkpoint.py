"""Atomic, code-free checkpoints (``uavswarm.checkpoint``): round trips, crash safety, refusal
of tampered files."""

from __future__ import annotations

import os
import pickle
import random
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from tests.maddpg.maddpg_synthetic import make_batch

from uavswarm.checkpoint import (
    CheckpointError,
    CheckpointManager,
    atomic_save,
    get_rng_state,
    safe_load,
    set_rng_state,
)
from uavswarm.maddpg.config import ReplayConfig
from uavswarm.maddpg.replay_factory import add_team_reward, make_replay_buffer


class _Payload:
    """Unpickling this calls ``Path.touch`` on a marker file: code execution from a checkpoint."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def test_atomic_save_round_trip(tmp_path):
    """Tensors, numbers, strings and nested containers come back equal."""
    obj = {"w": torch.randn(3, 4), "step": 7, "name": "x", "nested": {"l": [1.5, torch.ones(2)]}}
    atomic_save(obj, tmp_path / "s.pt")
    back = safe_load(tmp_path / "s.pt")
    torch.testing.assert_close(back["w"], obj["w"])
    assert back["step"] == 7 and back["name"] == "x"
    torch.testing.assert_close(back["nested"]["l"][1], torch.ones(2))
    assert [p.name for p in tmp_path.iterdir()] == ["s.pt"]  # no temp file left behind


def test_tampered_checkpoint_is_refused_without_running_code(tmp_path):
    """A pickle with a ``__reduce__`` payload is refused with CheckpointError; the payload never runs."""
    marker = tmp_path / "pwned"
    mgr = CheckpointManager(tmp_path / "ckpts")
    path = mgr.save({"step": 1, "w": torch.zeros(2)}, step=1)
    with open(path / "state.pt", "wb") as f:  # replace with a plain pickle carrying code
        pickle.dump({"step": 1, "evil": _Payload(str(marker))}, f)
    with pytest.raises(CheckpointError, match="refusing to load"):
        mgr.load()
    assert not marker.exists()
    # the same payload inside a torch.save zip file is refused too
    torch.save({"evil": _Payload(str(marker))}, path / "state.pt")
    with pytest.raises(CheckpointError, match="refusing to load"):
        safe_load(path / "state.pt")
    assert not marker.exists()


def test_pickle_file_in_buffer_folder_is_refused(tmp_path):
    """TorchRL would unpickle a stray ``*.pkl`` in a buffer dump; we refuse the checkpoint."""
    rb = make_replay_buffer(ReplayConfig.arm("uniform", capacity=64), batch_size=8)
    rb.extend(add_team_reward(make_batch(16)))
    mgr = CheckpointManager(tmp_path)
    path = mgr.save({"step": 1}, step=1, buffer=rb)
    (path / "buffer" / "storage" / "pickle.pkl").write_bytes(pickle.dumps(_Payload(str(tmp_path / "x"))))
    rb2 = make_replay_buffer(ReplayConfig.arm("uniform", capacity=64), batch_size=8)
    with pytest.raises(CheckpointError, match="unexpected file"):
        mgr.load(buffer=rb2)
    assert not (tmp_path / "x").exists()


def test_tampered_sampler_state_in_buffer_is_refused(tmp_path):
    """The Reward-TD sampler's ``.pt`` state is checked as plain data before any loader reads it."""
    rb = make_replay_buffer(ReplayConfig.arm("rtd+forgetting", capacity=64), batch_size=8)
    rb.extend(add_team_reward(make_batch(16)))
    mgr = CheckpointManager(tmp_path)
    path = mgr.save({"step": 1}, step=1, buffer=rb)
    (pt,) = (path / "buffer" / "sampler").glob("*.pt")
    torch.save({"evil": _Payload(str(tmp_path / "x"))}, pt)
    rb2 = make_replay_buffer(ReplayConfig.arm("rtd+forgetting", capacity=64), batch_size=8)
    with pytest.raises(CheckpointError, match="refusing to load"):
        mgr.load(buffer=rb2)
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("arm", ["rtd+forgetting", "rtd+fifo", "per", "uniform"])
def test_buffer_round_trip_gives_same_next_samples(tmp_path, arm):
    """Storage, sampler state (ranks, counts, sum trees) and writer cursor restore exactly:
    with the same generator state the restored buffer draws the same next minibatches."""
    cfg = ReplayConfig.arm(arm, capacity=64)
    rb = make_replay_buffer(cfg, batch_size=8, generator=torch.Generator().manual_seed(3))
    rb.extend(add_team_reward(make_batch(48, seed=2)))
    rb.extend(add_team_reward(make_batch(32, seed=3)))  # wraps around: eviction/FIFO exercised
    for _ in range(5):  # sample counts, TD priorities
        batch = rb.sample()
        batch["td_error"] = torch.rand(8)
        rb.update_tensordict_priority(batch)
    mgr = CheckpointManager(tmp_path)
    mgr.save({"rng": rb._rng.get_state()}, step=5, buffer=rb)
    expected = [rb.sample()["index"] for _ in range(3)]
    rb.extend(add_team_reward(make_batch(4, seed=9)))
    expected_write = rb.sample()["index"]

    rb2 = make_replay_buffer(cfg, batch_size=8, generator=torch.Generator().manual_seed(99))
    out = mgr.load(buffer=rb2)
    rb2._rng.set_state(out["state"]["rng"])
    got = [rb2.sample()["index"] for _ in range(3)]
    rb2.extend(add_team_reward(make_batch(4, seed=9)))
    for e, g in zip(expected, got):
        torch.testing.assert_close(g, e)
    torch.testing.assert_close(rb2.sample()["index"], expected_write)
    assert len(rb2) == len(rb)


def test_rng_state_round_trip():
    """torch, numpy and Python RNG continue identically after set_rng_state."""
    state = get_rng_state()
    a = (torch.rand(3), np.random.rand(3), random.random())
    set_rng_state(state)
    b = (torch.rand(3), np.random.rand(3), random.random())
    torch.testing.assert_close(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2] == b[2]


def test_manager_keeps_newest_and_points_to_latest(tmp_path):
    mgr = CheckpointManager(tmp_path, keep=2)
    for step in (1, 2, 3):
        mgr.save({"step": step}, step=step)
    assert sorted(p.name for p in tmp_path.glob("ckpt_*")) == ["ckpt_0000000002", "ckpt_0000000003"]
    assert mgr.load()["state"]["step"] == 3
    with pytest.raises(CheckpointError, match="no checkpoint"):
        CheckpointManager(tmp_path / "empty").load()


def test_kill_during_save_leaves_previous_checkpoint_intact(tmp_path):
    """A process killed (``os._exit``, no cleanup) in the middle of writing checkpoint 2
    leaves checkpoint 1 and the LATEST pointer valid; the next save cleans the debris."""
    script = textwrap.dedent(
        f"""
        import os, sys, torch
        sys.path.insert(0, {str(Path(__file__).parents[2])!r})
        from tests.maddpg.maddpg_synthetic import make_batch
        import uavswarm.checkpoint as ck
        from uavswarm.maddpg.config import ReplayConfig
        from uavswarm.maddpg.replay_factory import add_team_reward, make_replay_buffer
        rb = make_replay_buffer(ReplayConfig.arm("rtd+forgetting", capacity=64), batch_size=8)
        rb.extend(add_team_reward(make_batch(32)))
        mgr = ck.CheckpointManager({str(tmp_path)!r})
        mgr.save({{"step": 1, "w": torch.ones(3)}}, step=1, buffer=rb)
        real_dump = ck.dump_buffer
        def dying_dump(buffer, path):
            real_dump(buffer, path)  # half the checkpoint is on disk ...
            os._exit(17)             # ... and the process dies before publishing it
        ck.dump_buffer = dying_dump
        mgr.save({{"step": 2, "w": torch.zeros(3)}}, step=2, buffer=rb)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 17, proc.stderr
    assert any(p.name.startswith(".ckpt_0000000002") for p in tmp_path.iterdir())  # debris exists
    mgr = CheckpointManager(tmp_path)
    assert mgr.latest().name == "ckpt_0000000001"
    rb = make_replay_buffer(ReplayConfig.arm("rtd+forgetting", capacity=64), batch_size=8)
    out = mgr.load(buffer=rb)
    assert out["state"]["step"] == 1
    torch.testing.assert_close(out["state"]["w"], torch.ones(3))
    assert len(rb) == 32
    mgr.save({"step": 3}, step=3)
    assert not any(p.name.startswith(".ckpt_") for p in tmp_path.iterdir())


def test_kill_during_atomic_save_keeps_old_file(tmp_path, monkeypatch):
    """An exception inside torch.save (disk full, kill) leaves the old file untouched."""
    atomic_save({"v": 1}, tmp_path / "s.pt")

    def broken_save(obj, f, *a, **k):
        f.write(b"partial garbage")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError):
        atomic_save({"v": 2}, tmp_path / "s.pt")
    monkeypatch.undo()
    assert safe_load(tmp_path / "s.pt")["v"] == 1
