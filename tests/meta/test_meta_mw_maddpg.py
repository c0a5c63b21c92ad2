"""MW-MADDPG / MAML-MADDPG on the real battle: Algorithm 1 wired to the MADDPG losses and SwarmEnv."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch

from uavswarm.config import ConfigError, load_toml
from uavswarm.maddpg.learner import MADDPGLearner
from uavswarm.meta import MetaRecipeConfig, MetaTrainer, load_initialization
from uavswarm.meta.mw_maddpg import MetaMADDPGTrainer, actor_params
from uavswarm.meta.tasks import LayoutTaskSampler

from tests.maddpg.maddpg_synthetic import GROUPS, STATE_DIM, action_specs, make_batch

ROOT = Path(__file__).parents[2]


def tiny_recipe(**tables) -> MetaRecipeConfig:
    """Seconds-long MW-MADDPG: 2 tasks x 2 battles x 10 steps, small networks."""
    base = {
        "meta": {"num_tasks": 2, "inner_lr": 0.01, "meta_lr": 0.01, "meta_optimizer": "sgd", "weights": {"init": 0.1, "lr": 0.01}},
        "tasks": {"num_envs": 2, "support_frames": 20, "query_frames": 20, "batch_size": 16},
        "meta_train": {"iterations": 2, "meta_steps_per_iteration": 2, "checkpoint_every": 1, "progress_bar": False},
        "network": {"hidden": [16, 16, 16]},
        "replay": {"capacity": 1000},
    }
    for name, table in tables.items():
        base[name] = {**base.get(name, {}), **table}
    return MetaRecipeConfig.from_dict(base)


def leaves(module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def xi_of(trainer: MetaMADDPGTrainer) -> dict[str, torch.Tensor]:
    return {**{f"a.{k}": v for k, v in leaves(trainer.learner.actors).items()},
            **{f"c.{k}": v for k, v in leaves(trainer.learner.critics).items()}}


def test_uniform_weights_reproduce_plain_maml_on_the_maddpg_losses():
    """weighting="uniform": one meta step equals hand-written second-order MAML on the summed MADDPG losses."""
    torch.manual_seed(0)
    learner = MADDPGLearner(GROUPS, STATE_DIM, action_specs(), network=None)
    reference = copy.deepcopy(learner)
    tasks = [(make_batch(32, seed=1), make_batch(32, seed=2)), (make_batch(32, seed=3), make_batch(32, seed=4))]
    alpha, beta = 0.05, 0.1

    meta = MetaTrainer(
        {"actor": learner.actors, "critic": learner.critics},
        tasks,
        lambda p, t: learner.loss(t[0].clone(), p)["loss"],
        lambda p, t: learner.loss(t[1].clone(), p)["loss"],
        num_tasks=2, inner_lr=alpha, meta_lr=beta, weighting="uniform",
    )
    metrics = meta.step()
    assert metrics["W_0"] == metrics["W_1"] == 0.5

    # Plain MAML by hand on the reference copy: ξ' = ξ - α∇L_s(ξ) (graph kept), ξ ← ξ - β∇ mean_k L_q(ξ'_k).
    params = reference.params()
    keys = list(params.keys(include_nested=True, leaves_only=True))
    xs = [params.get(k) for k in keys]
    total = 0.0
    for support, query in tasks:
        grads = torch.autograd.grad(reference.loss(support.clone(), params)["loss"], xs, create_graph=True, allow_unused=True)
        adapted = params.copy()
        for k, x, g in zip(keys, xs, grads):
            if g is not None:
                adapted.set(k, x - alpha * g)
        total = total + reference.loss(query.clone(), adapted)["loss"] / len(tasks)
    meta_grads = torch.autograd.grad(total, xs, allow_unused=True)
    with torch.no_grad():
        expected = {k: (x - beta * g) if g is not None else x for k, x, g in zip(keys, xs, meta_grads)}
    got = learner.params()
    for k in keys:
        torch.testing.assert_close(got.get(k).detach(), expected[k].detach(), rtol=1e-5, atol=1e-6)
    assert any(not torch.equal(got.get(k).detach(), params.get(k).detach()) for k in keys)


def test_inner_adaptation_leaves_xi_unchanged_and_the_meta_iteration_changes_it(tmp_path):
    """ξ is bit-identical after adapting to a task; one iteration moves ξ and, by τ, the target networks."""
    trainer = MetaMADDPGTrainer(tiny_recipe(), output_dir=tmp_path)
    xi0 = xi_of(trainer)
    targets0 = {g: leaves(l.target_value_network_params) for g, l in trainer.learner.loss_module.group_losses.items()}
    task = trainer.tasks[0]
    trainer._collect(task, task.support, 20, None, "support")
    adapted = trainer.meta.adapt(task)
    assert same(xi_of(trainer), xi0)
    changed = [k for k in adapted.keys(True, True) if not torch.equal(adapted.get(k).detach(), trainer.meta.params.get(k).detach())]
    assert any(k[0] == "actor" for k in changed) and any(k[0] == "critic" for k in changed)

    summary = trainer.iteration()
    assert not same(xi_of(trainer), xi0)
    for g, l in trainer.learner.loss_module.group_losses.items():
        assert not same(leaves(l.target_value_network_params), targets0[g])
    assert summary["frames"] == 20 + 2 * (20 + 20)  # the probe above, then support + query of 2 tasks
    assert {"W_0", "W_1", "meta_loss", "support_reward_0", "query_reward_1"} <= set(summary)


def test_query_data_is_collected_with_the_adapted_parameters(tmp_path, monkeypatch):
    """Support data are played by ξ (no params), query data by ξ'_k, which differs from ξ (Algorithm 1 line 8)."""
    trainer = MetaMADDPGTrainer(tiny_recipe(), output_dir=tmp_path)
    calls = []
    original = trainer._collect

    def spy(task, buffer, frames, params, phase):
        calls.append((phase, None if params is None else params.clone()))
        return original(task, buffer, frames, params, phase)

    monkeypatch.setattr(trainer, "_collect", spy)
    trainer.iteration()
    assert [c[0] for c in calls] == ["support", "support", "query", "query"]
    assert calls[0][1] is None and calls[1][1] is None
    xi = trainer.meta.params
    for _, params in calls[2:]:
        assert not params.requires_grad
        assert any(not torch.equal(params.get(k), xi.get(k).detach()) for k in params.keys(True, True))


def test_actor_params_swaps_the_policy_and_restores_it():
    """Inside actor_params the learner's policy acts with the given actor parameters; outside, with its own."""
    torch.manual_seed(0)
    learner = MADDPGLearner(GROUPS, STATE_DIM, action_specs())
    batch = make_batch(4)
    own = learner.policy(batch.clone())["attack", "action"].clone()
    zero = learner.params().detach().clone().zero_()
    with torch.no_grad(), actor_params(learner, zero):
        inside = learner.policy(batch.clone())["attack", "action"]
    assert torch.equal(inside, torch.zeros_like(inside))  # zero weights: tanh(0) = 0
    assert torch.equal(learner.policy(batch.clone())["attack", "action"], own)


def test_maml_recipe_keeps_uniform_weights_and_mw_moves_them(tmp_path):
    """MAML-MADDPG's W_k stay 1/K through training; MW-MADDPG's leave 1/K after the first step."""
    maml = MetaMADDPGTrainer(tiny_recipe(meta={"weighting": "uniform"}), output_dir=tmp_path / "maml")
    maml.train(progress=False)
    assert torch.equal(maml.weights_history, torch.full((4, 2), 0.5, dtype=maml.weights_history.dtype))
    mw = MetaMADDPGTrainer(tiny_recipe(), output_dir=tmp_path / "mw")
    mw.train(progress=False)
    W = mw.weights_history
    assert W.shape == (4, 2) and torch.allclose(W.sum(1), torch.ones(4, dtype=W.dtype))
    assert (W[:, 0] != 0.5).all()
    # One weight per task of the run, never reset: t counts every meta step of both iterations.
    assert mw.meta.meta_weights.step_count == 4 and mw.meta.meta_weights.keys == ["train-1", "train-2"]
    assert mw.task_names == ["train-1", "train-2"]
    # ... and every W_k is logged per meta step through the recipe's torchrl CSV logger.
    rows = (tmp_path / "mw" / "scalars" / "meta" / "W_0.csv").read_text().split()
    assert [int(r.split(",")[0]) for r in rows] == [1, 2, 3, 4]
    assert [float(r.split(",")[1]) for r in rows] == pytest.approx(W[:, 0].tolist())


@pytest.mark.parametrize("buffer_iterations", [1, 0])
def test_resume_restores_the_run_exactly(tmp_path, buffer_iterations):
    """Resuming from the checkpoint after iteration 1 gives the same ξ, weights and moments after
    iteration 2, the weights continuing from where the checkpoint left them (t = 4, not 2).

    With buffer_iterations=0 the task buffers live across iterations and are part of the checkpoint.
    """
    recipe = tiny_recipe(tasks={"buffer_iterations": buffer_iterations})
    full = MetaMADDPGTrainer(recipe, output_dir=tmp_path / "a")
    full.train(1, progress=False)
    checkpoint = full.checkpoints.latest()
    full.train(2, progress=False)

    resumed = MetaMADDPGTrainer(recipe, output_dir=tmp_path / "b")
    assert resumed.resume(checkpoint) == 1
    resumed.train(2, progress=False)
    assert same(xi_of(resumed), xi_of(full))
    for a, b in zip(resumed.meta.meta_weights.moments + (resumed.meta.meta_weights.weights,),
                    full.meta.meta_weights.moments + (full.meta.meta_weights.weights,)):
        assert torch.equal(a, b)
    assert resumed.meta.meta_weights.step_count == full.meta.meta_weights.step_count == 4
    assert [t.scenario for t in resumed.tasks] == [t.scenario for t in full.tasks]
    assert resumed.history == full.history
    if buffer_iterations == 0:
        assert len(resumed.tasks[0].support) == 40


def default_run_recipe() -> MetaRecipeConfig:
    """recipes/mw_maddpg.toml with the default example run's meta-steps (5 iterations x 4) on tiny envs."""
    recipe = load_toml(ROOT / "recipes" / "mw_maddpg.toml", MetaRecipeConfig)
    return recipe.replace(
        max_steps=20,
        tasks=recipe.tasks.replace(num_envs=2, support_frames=20, query_frames=20, batch_size=16),
        meta_train=recipe.meta_train.replace(iterations=5, meta_steps_per_iteration=4, checkpoint_every=0,
                                             progress_bar=False),
        network=recipe.network.replace(hidden=(16, 16, 16)),
        replay=recipe.replay.replace(capacity=1000),
        logger=recipe.logger.replace(backend="none"),
    )


def test_the_recipe_weighting_persists_and_moves_w_out_of_the_middle_band_when_task_losses_differ(tmp_path):
    """recipes/mw_maddpg.toml over the default run's 20 meta steps, with task 0's query loss raised
    by 0.05 (a persistent difference between the tasks): the weights are never reset, so task 0's
    W_k falls step after step, below 0.4; with weights reset at every iteration it would stay
    within [0.46, 0.54]."""
    trainer = MetaMADDPGTrainer(default_run_recipe(), output_dir=tmp_path)
    query_loss = trainer.meta.query_loss

    def harder_task_0(params, task):
        loss = query_loss(params, task)
        return loss + 0.05 if task is trainer.tasks[0] else loss

    trainer.meta.query_loss = harder_task_0
    trainer.train(progress=False)
    W = trainer.weights_history
    assert W.shape == (20, 2)
    assert W[-1, 0] < 0.4 and W[-1, 1] > 0.6
    assert (W[1:, 0] < W[:-1, 0]).all()  # one consistent direction, across iteration boundaries
    assert trainer.meta.meta_weights.step_count == 20


def test_random_tasks_are_drawn_once_per_run_and_keep_their_weights(tmp_path):
    """source="random": K layouts drawn once from the task distribution (the run's seed), the same
    tasks and envs in every iteration, each weight named after its layout."""
    trainer = MetaMADDPGTrainer(tiny_recipe(tasks={"source": "random"}), output_dir=tmp_path)
    tasks = list(trainer.tasks)
    layouts = [t.scenario for t in tasks]
    trainer.train(progress=False)
    assert all(a is b for a, b in zip(trainer.tasks, tasks)) and [t.scenario for t in trainer.tasks] == layouts
    assert trainer.task_names == ["layout-0", "layout-1"] == trainer.meta.meta_weights.keys
    assert all(not s.randomize_layout for s in layouts) and layouts[0].command_post != layouts[1].command_post
    again = MetaMADDPGTrainer(tiny_recipe(tasks={"source": "random"}), output_dir=tmp_path / "again")
    assert [t.scenario for t in again.tasks] == layouts
    for k, task in enumerate(trainer.tasks):
        assert bool((task.env.base_env.battle_state.command_post_pos == torch.tensor(layouts[k].command_post)).all())


def test_removed_task_keys_fail_with_an_explanation():
    """The keys of the old per-iteration re-draw fail with one line that says why they are gone."""
    for key, value in (("resample_every", 1), ("reset_weights_on_resample", True)):
        with pytest.raises(ConfigError, match=rf"^MetaRecipeConfig.tasks.{key} was removed: .*delete the key$"):
            MetaRecipeConfig.from_dict({"tasks": {key: value}})
    with pytest.raises(ConfigError, match="scenarios repeats 'train-1'"):
        MetaRecipeConfig.from_dict({"tasks": {"scenarios": ["train-1", "train-1"]}})


def test_resume_refuses_the_weights_of_other_tasks(tmp_path):
    """A checkpoint of the same [meta] settings but other tasks is refused: its weights are theirs."""
    a = MetaMADDPGTrainer(tiny_recipe(), output_dir=tmp_path)
    a.train(1, progress=False)
    b = MetaMADDPGTrainer(tiny_recipe(tasks={"scenarios": ["train-2", "train-1"]}), output_dir=tmp_path)
    with pytest.raises(ValueError, match=r"weights of tasks \['train-1', 'train-2'\], not of \['train-2', 'train-1'\]"):
        b.resume()


def test_resume_refuses_a_checkpoint_of_other_meta_settings(tmp_path):
    """A checkpoint written under other [meta] settings is refused with a clear error."""
    a = MetaMADDPGTrainer(tiny_recipe(), output_dir=tmp_path)
    a.train(1, progress=False)
    b = MetaMADDPGTrainer(tiny_recipe(meta={"weighting": "uniform"}), output_dir=tmp_path)
    with pytest.raises(Exception, match=r"different \[meta\] settings"):
        b.resume()


def test_saved_initialization_starts_a_fresh_learner_with_targets_equal_to_xi(tmp_path):
    """save_initialization + load_initialization copy actors and critics, and reset the targets to them."""
    trainer = MetaMADDPGTrainer(tiny_recipe(), output_dir=tmp_path)
    trainer.train(1, progress=False)
    path = trainer.save_initialization()
    fresh = MADDPGLearner.from_env(trainer.tasks[0].env, network=trainer.recipe.network)
    load_initialization(fresh, path)
    assert same(leaves(fresh.actors), leaves(trainer.learner.actors))
    assert same(leaves(fresh.critics), leaves(trainer.learner.critics))
    for g, loss in fresh.loss_module.group_losses.items():
        assert same(leaves(loss.target_value_network_params), leaves(loss.value_network_params))
        assert same(leaves(loss.target_actor_network_params), leaves(loss.actor_network_params))


def test_layout_tasks_are_pinned_reproducible_and_resumable():
    """The sampler gives fixed layouts (randomize_layout off) from its own seed; state_dict replays the next draw."""
    a = LayoutTaskSampler(seed=3)
    first = a(2)
    assert all(not t.randomize_layout for t in first) and first[0].command_post != first[1].command_post
    state = a.state_dict()
    nxt = a(2)
    b = LayoutTaskSampler(seed=99)
    b.load_state_dict(state)
    assert b(2) == nxt
    assert LayoutTaskSampler(seed=3)(2) == first


@pytest.mark.parametrize("path", sorted((ROOT / "recipes").glob("mw_maddpg*.toml")) + sorted((ROOT / "recipes").glob("maml_maddpg*.toml")), ids=lambda p: p.name)
def test_meta_recipes_load_and_name_their_method(path):
    """Every meta recipe is a valid MetaRecipeConfig; maml_* recipes use uniform weights, mw_* learned ones."""
    cfg = load_toml(path, MetaRecipeConfig)
    assert cfg.method == ("maml-maddpg" if path.name.startswith("maml") else "mw-maddpg")


def test_meta_recipe_errors_name_the_key():
    """Unknown keys and bad values in a meta recipe fail with one line naming them, before any work."""
    with pytest.raises(ConfigError, match="unknown key 'inner_step' in MetaRecipeConfig.meta"):
        MetaRecipeConfig.from_dict({"meta": {"inner_step": 2}})
    with pytest.raises(ConfigError, match="meta_test.scenarios='test-9'"):
        MetaRecipeConfig.from_dict({"meta_test": {"scenarios": ["test-9"]}})
    with pytest.raises(ConfigError, match="inner_lr needs exactly the keys 'actor' and 'critic'"):
        MetaRecipeConfig.from_dict({"meta": {"inner_lr": {"actors": 0.1}}})
    with pytest.raises(TypeError, match="MetaRecipeConfig"):
        MetaMADDPGTrainer({"meta": {}})


def test_first_and_second_order_variants_take_different_meta_steps(tmp_path):
    """Same seed, same data: the first-order meta step moves ξ, but not exactly as the second-order one does."""
    runs = {}
    for first_order in (False, True):
        trainer = MetaMADDPGTrainer(tiny_recipe(meta={"first_order": first_order}, meta_train={"meta_steps_per_iteration": 1}),
                                    output_dir=tmp_path / str(first_order))
        xi0 = xi_of(trainer)
        trainer.iteration()
        runs[first_order] = {k: v - xi0[k] for k, v in xi_of(trainer).items()}
    second, first = runs[False], runs[True]
    assert any(v.abs().max() > 0 for v in first.values())
    assert any(not torch.allclose(first[k], second[k], atol=0, rtol=0) for k in first)
    # The Hessian term is a correction, not a different direction: the two steps stay well aligned.
    a = torch.cat([v.flatten() for v in first.values()])
    b = torch.cat([v.flatten() for v in second.values()])
    assert torch.nn.functional.cosine_similarity(a, b, dim=0) > 0.9


@pytest.mark.parametrize("module_name", ["uavswarm.meta.tasks", "uavswarm.meta.plots"])
def test_docstring_examples_of_the_maddpg_layer_run(module_name):
    """The Examples blocks of the task samplers and plots are correct (run as doctests)."""
    import doctest
    import importlib

    result = doctest.testmod(importlib.import_module(module_name), optionflags=doctest.ELLIPSIS, extraglobs={"torch": torch})
    assert result.attempted > 0 and result.failed == 0


def test_meta_test_starts_from_xi_evaluates_the_cold_start_and_adapts(tmp_path):
    """meta_test: the cold-start metrics are ξ's own, the curve has one point per eval_every batches, ξ's copy is trained."""
    from uavswarm.maddpg.evaluation import evaluate
    from uavswarm.meta.meta_test import meta_test
    from uavswarm.scenario import scenario_config

    recipe = tiny_recipe(meta_test={"frames": 64, "num_envs": 4, "frames_per_batch": 16, "warmup_frames": 16,
                                    "eval_every": 2, "eval_battles": 2}, maddpg={"updates_per_batch": 2})
    recipe = recipe.replace(max_steps=12)
    trainer = MetaMADDPGTrainer(recipe, output_dir=tmp_path)
    xi = trainer.initialization()
    res = meta_test(xi, recipe, "test-2", seed=0)
    assert [f for f, _ in res.curve] == [0, 32, 64] and res.frames == 64
    direct = evaluate(trainer.learner.policy, scenario_config("test-2", max_steps=12), num_battles=2, seed=recipe.meta_test.eval_seed)
    assert res.before.as_dict() == direct.as_dict()
    adapted = res.trainer.learner
    assert adapted.num_updates > 0
    assert not same(leaves(adapted.actors), {k: v for k, v in leaves(trainer.learner.actors).items()})
    zero_shot = meta_test(xi, recipe, "test-2", frames=0)
    assert len(zero_shot.curve) == 1 and zero_shot.after is zero_shot.before


@pytest.mark.parametrize("name", ["mw_maddpg", "maml_maddpg"])
def test_ego_meta_recipes_are_the_paper_recipes_plus_the_four_options(name):
    """*_ego.toml changes exactly the four learning options of maddpg_rper_forget_ego.toml, nothing else."""
    ego = load_toml(ROOT / "recipes" / f"{name}_ego.toml", MetaRecipeConfig)
    paper = load_toml(ROOT / "recipes" / f"{name}.toml", MetaRecipeConfig)
    assert ego.network == paper.network.replace(target_head="straight_through", egocentric=True)
    assert ego.exploration == paper.exploration.replace(target_flip=0.3)
    assert ego.maddpg == paper.maddpg.replace(actor_preact_l2=0.01)
    assert ego.replace(name=paper.name, description=paper.description, network=paper.network,
                       exploration=paper.exploration, maddpg=paper.maddpg) == paper
