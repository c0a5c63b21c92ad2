"""Task-parallel meta collection on Ray (``tasks.collector = "ray"``): one Ray actor per task.

One local Ray of 2 CPUs on the loopback address for the module (the MADDPG Ray tests'
fixture), which the module's trainer joins with two actors, one per task of the tiny
recipe: each actor plays its own task's pushed weights, a run equals the in-process
reference of the same schedule and seed bit for bit with exact frame counts, and close()
kills the actors and leaves the program's Ray running. Skipped without the ``ray`` package
(the ``distributed`` extra); the error without it is in ``test_task_parallel.py``.
"""

from __future__ import annotations

import pytest
import torch

ray = pytest.importorskip("ray")

from tests.maddpg.test_collector_ray import assert_close_ends_the_actors, local_ray  # noqa: E402,F401  (the module's local Ray)
from tests.meta.test_task_parallel import (  # noqa: E402
    assert_each_worker_plays_its_own_task_weights,
    assert_same_as_the_in_process_reference,
    parallel_recipe,
)

from uavswarm.meta.mw_maddpg import MetaMADDPGTrainer  # noqa: E402


@pytest.fixture(scope="module")
def trainer(local_ray, tmp_path_factory):  # noqa: F811
    run = MetaMADDPGTrainer(parallel_recipe("ray"), output_dir=tmp_path_factory.mktemp("ray"))
    yield run
    run.close()


def test_each_actor_plays_its_own_task_weights(trainer):
    assert trainer.task_collectors.backend == "ray"
    assert len(trainer.task_collectors.collector.remote_collectors) == len(trainer.tasks) == 2
    with torch.random.fork_rng():  # the module trainer's random stream stays as built, for the next test
        assert_each_worker_plays_its_own_task_weights(trainer)


def test_a_ray_run_equals_the_in_process_reference_bit_for_bit(trainer, tmp_path):
    assert_same_as_the_in_process_reference(trainer, tmp_path)


def test_close_kills_the_actors_and_leaves_the_running_ray_up(trainer):
    """close() ends the trainer's Ray actors (and TorchRL's weight-sync rendezvous actor) and
    keeps the Ray the program started. (Closes the module's trainer: its last test.)"""
    actors = list(trainer.task_collectors.collector.remote_collectors)
    assert all(ray.get([a.__ray_ready__.remote() for a in actors], timeout=60))
    assert_close_ends_the_actors(trainer, actors)
