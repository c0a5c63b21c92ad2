"""TorchRL's process collector backend under MADDPGTrainer (``train.collector = "process"``).

Two worker processes, each with its own 4-battle env: exact frame counts, the policy's weights
and noise scale reach the workers before every batch, checkpoints, clean shutdown, and the
recipe keys' validation of every backend (``"ray"`` included; its runs are in
``test_collector_ray.py``), with the error of ``"ray"`` without the ``ray`` package.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uavswarm.config import ConfigError
from uavswarm.maddpg.config import load_recipe
from uavswarm.maddpg.trainer import MADDPGTrainer

ROOT = Path(__file__).resolve().parents[2]


def _recipe(**train):
    recipe = load_recipe(ROOT / "recipes" / "maddpg_smoke.toml")
    return recipe.replace(train=recipe.train.replace(collector="process", num_collectors=2, progress_bar=False, **train))


@pytest.fixture(scope="module")
def trainer():
    run = MADDPGTrainer(_recipe())
    yield run
    run.close()


def test_process_backend_collects_exact_frames_and_trains(trainer):
    """Every collection is frames_per_batch transitions from both workers' battles, stored as
    (battles · T) flat transitions; training steps run on them."""
    assert_exact_frames(trainer)


def assert_exact_frames(trainer) -> None:
    """One collection, then two batches of training: frames, updates and stored transitions exact
    (shared with the Ray backend's tests)."""
    per_batch = trainer.recipe.train.frames_per_batch
    before = trainer.frames
    data = trainer.collect()
    assert data.shape == (per_batch,) and trainer.frames == before + per_batch
    trainer.train(frames=2 * per_batch, progress=False)
    assert trainer.frames == before + 3 * per_batch and trainer.learner.num_updates > 0
    assert len(trainer.replay_buffer) == 3 * per_batch


def test_workers_act_with_the_pushed_weights_and_noise_scale(trainer):
    """With the noise scale set to 0 and new actor weights in the training process, the next
    batch's actions are exactly what the (new) deterministic policy gives on its observations."""
    assert_workers_act_with_pushed_weights(trainer)


def assert_workers_act_with_pushed_weights(trainer) -> None:
    """New actor weights and noise scale 0 in the training process; the workers' next batch is
    exactly the new deterministic policy's actions (shared with the Ray backend's tests)."""
    with torch.no_grad():
        for p in trainer.learner.actors.parameters():
            p.add_(torch.randn_like(p) * 0.3)
        for noise in trainer.learner.noises.values():
            noise.eps.fill_(0.0)
    data = trainer.collect()
    obs = data.select(*[(g, "observation") for g in trainer.groups]).clone()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        expected = trainer.policy(obs)
    for g in trainer.groups:
        torch.testing.assert_close(data[g, "action"], expected[g, "action"], rtol=0, atol=1e-6)


def test_checkpoint_round_trip_and_shutdown(tmp_path):
    """A checkpoint of a process-backend run restores the learner and counters; close() ends the workers."""
    run = MADDPGTrainer(_recipe(checkpoint_every=0), output_dir=tmp_path)
    try:
        run.train(frames=2 * run.recipe.train.frames_per_batch, progress=False)
        path = run.save_checkpoint()
        frames, updates = run.frames, run.learner.num_updates
        weights = {k: v.clone() for k, v in run.learner.state_dict().items()}
    finally:
        run.close()
    assert all(not p.is_alive() for p in run.collector.procs)
    run.close()  # idempotent
    again = MADDPGTrainer(_recipe(checkpoint_every=0), output_dir=tmp_path)
    try:
        again.load_checkpoint(path)
        assert again.frames == frames and again.learner.num_updates == updates
        for k, v in again.learner.state_dict().items():
            assert torch.equal(v, weights[k]), k
        again.collect()  # the workers go on with battles of their own
        assert again.frames == frames + again.recipe.train.frames_per_batch
    finally:
        again.close()


@pytest.mark.parametrize("bad, message", [
    (dict(collector="direct", num_collectors=2), "num_collectors=2 needs collector = 'process' or 'ray'"),
    (dict(collector="process", num_collectors=3), "num_envs=8 must be a multiple of num_collectors=3"),
    (dict(collector="ray", num_collectors=3), "num_envs=8 must be a multiple of num_collectors=3"),
    (dict(collector="rpc"), "collector='rpc' is not one of 'direct', 'process', 'ray'"),
    (dict(num_collectors=0), "num_collectors"),
    (dict(collector="process", num_collectors=2, ray_address="auto"), "ray_address='auto' needs collector = 'ray'"),
    (dict(collector="ray", ray_address="head node"), "ray_address='head node' is not a Ray address"),
    (dict(collector="ray", ray_address=""), "ray_address='' is not a Ray address"),
    (dict(collector="direct", ray_gpus_per_collector=1.0), "ray_gpus_per_collector=1.0 needs collector = 'ray'"),
    (dict(collector="ray", ray_gpus_per_collector=-0.5), "ray_gpus_per_collector"),
    (dict(collector="ray", ray_gpus_per_collector=1.0), "ray_gpus_per_collector=1.0 needs a cuda device"),
])
def test_bad_backend_settings_fail_before_work(bad, message):
    recipe = load_recipe(ROOT / "recipes" / "maddpg_smoke.toml")
    with pytest.raises(ConfigError, match=re.escape(message)):
        recipe.replace(train=recipe.train.replace(**bad))


@pytest.mark.parametrize("address", ["auto", "10.0.0.5:6379", "ray://head.cluster:10001", "localhost:6379"])
def test_ray_addresses_that_validate(address):
    recipe = load_recipe(ROOT / "recipes" / "maddpg_smoke.toml")
    train = recipe.train.replace(collector="ray", num_collectors=2, ray_address=address)
    assert train.ray_address == address


def test_ray_backend_without_the_ray_package_is_a_one_line_error(monkeypatch):
    """collector = "ray" where ``import ray`` fails: a ConfigError naming the extra, raised
    by the trainer's constructor before it builds anything (the recipe itself validates)."""
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    recipe = load_recipe(ROOT / "recipes" / "maddpg_smoke.toml")
    recipe = recipe.replace(train=recipe.train.replace(collector="ray", num_collectors=2, progress_bar=False))
    with pytest.raises(ConfigError, match=r"^train\.collector='ray' needs the ray package: pip install 'uavswarm\[distributed\]'"):
        MADDPGTrainer(recipe)
