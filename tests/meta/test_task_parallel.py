"""Task-parallel meta collection (``tasks.collector = "process"``): one TorchRL worker per task.

A module trainer with two worker processes (one per task of the tiny recipe): each worker
plays its own task's pushed weights, frame counts are exact, a run equals the same run's
in-process reference (``collector = "direct"``, ``collection_seeds = "per_task"``) bit for bit,
and the workers end on ``close()`` and when a ``with`` block is left by an exception. The
recipe keys' validation, the error without ``ray`` and the ``prepare_queries`` hook of
``MetaTrainer`` run without workers. The Ray variant is ``test_task_parallel_ray.py``.
"""

from __future__ import annotations

import functools
import re
import sys

import pytest
import torch
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uavswarm.config import ConfigError
from uavswarm.meta import MetaRecipeConfig, MetaTrainer
from uavswarm.meta.mw_maddpg import MetaMADDPGTrainer, actor_params, make_task_env
from uavswarm.meta.parallel import TaskCollectors, task_env

from tests.meta.test_meta_mw_maddpg import tiny_recipe, xi_of


def parallel_recipe(collector: str, **tasks):
    return tiny_recipe(tasks={"collector": collector, **tasks}, logger={"backend": "none"})


@pytest.fixture(scope="module")
def trainer(tmp_path_factory):
    run = MetaMADDPGTrainer(parallel_recipe("process"), output_dir=tmp_path_factory.mktemp("process"))
    yield run
    run.close()


def assert_each_worker_plays_its_own_task_weights(trainer) -> None:
    """Two different actor parameter sets (as two adapted ξ'_k), noise scale 0: every task's
    batch holds exactly its own parameters' deterministic actions, not the other task's
    (shared with the Ray variant)."""
    K = len(trainer.tasks)
    xi = trainer.meta.params.detach()
    params = []
    for k in range(K):
        p = xi.clone()
        for key in p.keys(True, True):
            if key[0] == "actor":
                p.set(key, p.get(key) + 0.3 * torch.randn_like(p.get(key)))
        params.append(p)
    weights = [trainer._policy_weights(p) for p in params]
    for w in weights:
        for key in w.keys(True, True):
            if key[-1] == "eps":  # the OU noise scale, a buffer of the policy: exploration off
                w.set(key, torch.zeros_like(w.get(key)))
    frames = trainer.recipe.tasks.support_frames
    batches = trainer.task_collectors.collect(weights, frames, seed=123)
    groups = list(trainer.learner.groups)
    for k, batch in enumerate(batches):
        assert batch.numel() == frames
        obs = batch.select(*[(g, "observation") for g in groups]).clone()
        for j in range(K):
            with torch.no_grad(), actor_params(trainer.learner, params[j]), \
                    set_exploration_type(ExplorationType.DETERMINISTIC):
                expected = trainer.learner.policy(obs.clone())
            gap = max(float((batch[g, "action"] - expected[g, "action"]).abs().max()) for g in groups)
            if j == k:
                assert gap < 1e-5, (k, gap)
            else:
                assert gap > 0.1, (k, j, gap)


def test_each_worker_plays_its_own_task_weights(trainer):
    assert trainer.task_collectors.backend == "process"
    assert len(trainer.task_collectors.collector.procs) == len(trainer.tasks) == 2
    with torch.random.fork_rng():  # the module trainer's random stream stays as built, for the next test
        assert_each_worker_plays_its_own_task_weights(trainer)


def assert_same_as_the_in_process_reference(trainer, tmp_path) -> None:
    """Two meta-iterations with workers equal the in-process run of the same schedule and seed
    bit for bit (history, ξ, weights), frames counted exactly (shared with the Ray variant)."""
    history = trainer.train(progress=False)
    reference = MetaMADDPGTrainer(parallel_recipe("direct", collection_seeds="per_task"), output_dir=tmp_path)
    with reference:
        expected = reference.train(progress=False)
        assert history == expected
        assert all(torch.equal(a, b) for a, b in zip(xi_of(trainer).values(), xi_of(reference).values()))
        assert torch.equal(trainer.weights_history, reference.weights_history)
    t = trainer.recipe.tasks
    assert trainer.frames == 2 * 2 * (t.support_frames + t.query_frames)  # iterations x tasks x phases
    assert [h["frames"] for h in history] == [80.0, 160.0]
    for task in trainer.tasks:
        assert len(task.support) == t.support_frames and len(task.query) == t.query_frames


def test_a_run_equals_the_in_process_reference_bit_for_bit(trainer, tmp_path):
    assert_same_as_the_in_process_reference(trainer, tmp_path)


def test_query_data_are_collected_once_per_iteration_after_every_task_is_adapted(tmp_path, monkeypatch):
    """The per-task schedule, in process: one support collection of all tasks (ξ), then on the
    first meta step every task adapted before one query collection of all tasks, each with
    its own ξ'_k (none equal to ξ, none to the other's); the second meta step collects nothing."""
    run = MetaMADDPGTrainer(parallel_recipe("direct", collection_seeds="per_task"), output_dir=tmp_path)
    assert run.task_collectors.backend == "direct"
    calls, adapted = [], []
    collect, adapt = run.task_collectors.collect, run.meta.adapt

    def spy_collect(weights, frames, seed):
        calls.append(([w.clone() for w in weights], len(adapted)))
        return collect(weights, frames, seed)

    def spy_adapt(task, **kw):
        adapted.append(task)
        return adapt(task, **kw)

    monkeypatch.setattr(run.task_collectors, "collect", spy_collect)
    monkeypatch.setattr(run.meta, "adapt", spy_adapt)
    with run:
        run.iteration()
    assert [n for _, n in calls] == [0, 2]  # support before any adaptation, queries after both
    support, query = calls[0][0], calls[1][0]
    assert all(torch.equal(a, b) for a, b in zip(support[0].values(True, True), support[1].values(True, True)))
    xi = support[0]
    for w in query:
        assert any(not torch.equal(a, b) for a, b in zip(w.values(True, True), xi.values(True, True)))
    assert any(not torch.equal(a, b) for a, b in zip(query[0].values(True, True), query[1].values(True, True)))
    assert len(adapted) == 2 * run.recipe.meta_train.meta_steps_per_iteration


def test_close_ends_the_workers_also_when_a_with_block_fails(trainer):
    """Leaving a ``with`` block by an exception ends the workers; close() is idempotent and a
    closed trainer refuses to iterate. (Closes the module's trainer: its last test.)"""
    procs = list(trainer.task_collectors.collector.procs)
    assert all(p.is_alive() for p in procs)
    with pytest.raises(KeyError, match="boom"):
        with trainer:
            raise KeyError("boom")
    for p in procs:
        p.join(timeout=30)
    assert not any(p.is_alive() for p in procs)
    trainer.close()
    with pytest.raises(RuntimeError, match="closed"):
        trainer.iteration()


def test_the_default_is_the_original_sequential_schedule():
    """collector = "direct" keeps the shared-RNG schedule (no task collectors, lazy query
    collection); a worker backend implies per-task seeds."""
    default = MetaRecipeConfig()
    assert default.tasks.collector == "direct" and default.tasks.seeding == "shared"
    assert parallel_recipe("process").tasks.seeding == "per_task"
    assert parallel_recipe("direct", collection_seeds="per_task").tasks.seeding == "per_task"


@pytest.mark.parametrize("tasks, message", [
    (dict(collector="rpc"), "tasks: collector='rpc' is not one of 'direct', 'process', 'ray'"),
    (dict(collection_seeds="global"), "tasks: collection_seeds='global' is not one of 'shared', 'per_task'"),
    (dict(collector="process", collection_seeds="shared"), "collection_seeds='shared' needs collector = 'direct'"),
    (dict(collector="process", ray_address="auto"), "ray_address='auto' needs collector = 'ray'"),
    (dict(collector="ray", ray_address="head node"), "ray_address='head node' is not a Ray address"),
    (dict(collector="direct", ray_gpus_per_collector=1.0), "ray_gpus_per_collector=1.0 needs collector = 'ray'"),
    (dict(collector="ray", ray_gpus_per_collector=-1.0), "ray_gpus_per_collector"),
    (dict(collector="ray", ray_gpus_per_collector=0.5), "tasks.ray_gpus_per_collector=0.5 needs a cuda device"),
])
def test_bad_collector_settings_fail_in_one_line(tasks, message):
    with pytest.raises(ConfigError, match=re.escape(message)) as err:
        MetaRecipeConfig.from_dict({"tasks": tasks})
    assert "\n" not in str(err.value)


def test_ray_without_the_ray_package_is_a_one_line_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(ConfigError, match=r"^tasks\.collector='ray' needs the ray package: pip install 'uavswarm\[distributed\]'"):
        MetaMADDPGTrainer(parallel_recipe("ray"), output_dir=tmp_path)


def _closure_factory():
    def factory(scenario, num_envs, seed, device):  # a closure: does not pickle
        return make_task_env(scenario, num_envs, seed, device)
    return factory


def test_an_env_factory_that_does_not_pickle_is_refused_before_any_worker_starts():
    fns = [functools.partial(task_env, _closure_factory(), "train-1", 2, 0, "cpu")]
    with pytest.raises(ValueError, match="env factory of task 0 does not pickle .*module-level function"):
        TaskCollectors(fns, nn.Linear(1, 1), frames_per_batch=20, backend="process")


def test_collections_must_be_whole_batches():
    fns = [functools.partial(task_env, make_task_env, "train-1", 2, 0, "cpu")]
    from uavswarm.maddpg.learner import MADDPGLearner

    learner = MADDPGLearner.from_env(fns[0]())
    with TaskCollectors(fns, learner.exploration_policy, frames_per_batch=20, backend="direct") as tc:
        with pytest.raises(ValueError, match="frames=30 must be a positive multiple of frames_per_batch=20"):
            tc.collect([learner.params()], 30, seed=0)
    with pytest.raises(RuntimeError, match="closed"):
        tc.collect([learner.params()], 20, seed=0)


def test_prepare_queries_sees_every_adapted_task_before_the_first_query_loss():
    """MetaTrainer's hook: called once per step with all K adapted params, before any query
    loss; with deterministic losses the step's results equal those of the step without it."""
    x = torch.linspace(-1, 1, 16).unsqueeze(-1)
    results, events = [], []
    for hooked in (False, True):
        torch.manual_seed(0)
        net = nn.Linear(1, 1)

        def mse(params, slope, net=net):
            with params.to_module(net):
                return (net(x) - slope * x).pow(2).mean()

        def query(params, slope):
            events.append(("query", slope))
            return mse(params, slope)

        def hook(adapted, tasks):
            events.append(("hook", tuple(tasks), len(adapted)))

        trainer = MetaTrainer(net, [0.5, 2.0], mse, query, num_tasks=2, inner_lr=0.1, meta_lr=0.1,
                              prepare_queries=hook if hooked else None)
        results.append(trainer.step())
    assert results[0] == results[1]
    assert events[2:] == [("hook", (0.5, 2.0), 2), ("query", 0.5), ("query", 2.0)]


def test_resume_with_per_task_seeds_is_exact(tmp_path):
    """Per-task seeds: a run resumed from its checkpoint after iteration 1 ends iteration 2 with
    the uninterrupted run's ξ, weights and history (the collections depend on the iteration, not
    on the collectors' past; in process, the reference of the worker backends)."""
    recipe = parallel_recipe("direct", collection_seeds="per_task")
    with MetaMADDPGTrainer(recipe, output_dir=tmp_path / "a") as full:
        full.train(1, progress=False)
        checkpoint = full.checkpoints.latest()
        full.train(2, progress=False)
    with MetaMADDPGTrainer(recipe, output_dir=tmp_path / "b") as resumed:
        assert resumed.resume(checkpoint) == 1
        resumed.train(2, progress=False)
    assert resumed.history == full.history
    assert all(torch.equal(a, b) for a, b in zip(xi_of(resumed).values(), xi_of(full).values()))
