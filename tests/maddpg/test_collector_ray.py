"""TorchRL's Ray collector backend under MADDPGTrainer (``train.collector = "ray"``).

One local Ray of 2 CPUs on the loopback address for the module, started by the module (as a
program would), which the module's trainer joins: two Ray actors (one CPU each), each with its
own 4-battle env; exact frame counts, the policy's weights and noise scale reach the actors
before every batch, checkpoints, and close() kills the actors and leaves that Ray running (the
last of these tests). A trainer that finds no Ray running starts a local one on the loopback
address and close() stops it again (in a fresh interpreter). Skipped without the ``ray``
package (the ``distributed`` extra); the recipe keys' validation and the error without
``ray`` are in ``test_collector_backends.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ray = pytest.importorskip("ray")

from tests.maddpg.test_collector_backends import assert_exact_frames, assert_workers_act_with_pushed_weights  # noqa: E402

from uavswarm.maddpg.config import TrainConfig, load_recipe  # noqa: E402
from uavswarm.maddpg.trainer import MADDPGTrainer, _init_ray  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _recipe(**train):
    recipe = load_recipe(ROOT / "recipes" / "maddpg_smoke.toml")
    train = {"num_collectors": 2, **train}
    return recipe.replace(train=recipe.train.replace(collector="ray", progress_bar=False, **train))


@pytest.fixture(scope="module")
def local_ray():
    # the trainer's own ray.init for a local Ray: 2 CPUs, no dashboard, loopback only
    started = _init_ray(TrainConfig(collector="ray", num_collectors=2))
    yield
    if started:
        ray.shutdown()


@pytest.fixture(scope="module")
def trainer(local_ray):
    run = MADDPGTrainer(_recipe())
    yield run
    run.close()


def test_ray_backend_collects_exact_frames_and_trains(trainer):
    """Every collection is frames_per_batch transitions from both actors' battles, stored as
    (battles · T) flat transitions; training steps run on them."""
    assert_exact_frames(trainer)
    assert len(trainer.collector.remote_collectors) == 2
    assert trainer.collector.collected_frames == 3 * trainer.recipe.train.frames_per_batch


def test_actors_act_with_the_pushed_weights_and_noise_scale(trainer):
    """With the noise scale set to 0 and new actor weights in the training process, the next
    batch's actions are exactly what the (new) deterministic policy gives on its observations."""
    assert_workers_act_with_pushed_weights(trainer)


def test_checkpoint_round_trip(trainer, tmp_path):
    """A checkpoint of a Ray-backend run restores the learner and counters; the actors go on
    with the battles they have (those are not in the checkpoint)."""
    path = trainer.save_checkpoint(tmp_path / "ckpt")
    frames, updates = trainer.frames, trainer.learner.num_updates
    weights = {k: v.clone() for k, v in trainer.learner.state_dict().items()}
    trainer.train(frames=trainer.recipe.train.frames_per_batch, progress=False)
    assert trainer.learner.num_updates > updates
    trainer.load_checkpoint(path)
    assert trainer.frames == frames and trainer.learner.num_updates == updates
    for k, v in trainer.learner.state_dict().items():
        assert torch.equal(v, weights[k]), k
    trainer.collect()
    assert trainer.frames == frames + trainer.recipe.train.frames_per_batch


def assert_close_ends_the_actors(trainer, actors) -> None:
    """``trainer.close()`` kills ``actors`` and TorchRL's weight-sync rendezvous actor, keeps the
    Ray the program started, and a second ``close()`` is harmless."""
    trainer.close()
    for actor in actors:
        with pytest.raises(ray.exceptions.RayActorError):
            ray.get(actor.__ray_ready__.remote(), timeout=60)
    named = [a["name"] for a in ray.util.list_named_actors(all_namespaces=True)]
    assert not [n for n in named if n.startswith("torchrl_weight_sync")], named
    assert ray.is_initialized()
    trainer.close()  # idempotent


def test_close_kills_the_actors_and_leaves_a_running_ray_up(trainer):
    """close() ends the trainer's Ray actors (and TorchRL's weight-sync rendezvous actor),
    keeps the Ray the program started, and is idempotent. (Closes the module's trainer: the
    last test of it; its 2 actors hold the module Ray's 2 CPUs, so no second trainer fits.)"""
    actors = list(trainer.collector.remote_collectors)
    assert len(actors) == 2 and all(ray.get([a.__ray_ready__.remote() for a in actors], timeout=60))
    assert any(a["name"].startswith("torchrl_weight_sync") for a in ray.util.list_named_actors(all_namespaces=True))
    assert_close_ends_the_actors(trainer, actors)


_OWN_RAY = """
import ray
from uavswarm.maddpg.config import load_recipe
from uavswarm.maddpg.trainer import MADDPGTrainer
recipe = load_recipe("recipes/maddpg_smoke.toml")
recipe = recipe.replace(train=recipe.train.replace(collector="ray", num_collectors=1, progress_bar=False))
assert not ray.is_initialized()
run = MADDPGTrainer(recipe)
run.collect()
res = ray.cluster_resources()
print("started", ray.is_initialized(), res.get("CPU"), ray.util.get_node_ip_address(),
      ray.nodes()[0]["NodeManagerAddress"], ray.get_runtime_context().gcs_address.split(":")[0])
run.close()
print("after close", ray.is_initialized())
"""


def test_a_trainer_without_a_running_ray_starts_a_small_local_one_and_stops_it():
    """No Ray running and no train.ray_address: the trainer starts a local Ray of num_collectors
    CPUs whose servers are on the loopback address, and close() shuts it down."""
    proc = subprocess.run([sys.executable, "-c", _OWN_RAY], capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    assert "started True 1.0 127.0.0.1 127.0.0.1 127.0.0.1" in lines, proc.stdout
    assert lines[-1] == "after close False", proc.stdout
