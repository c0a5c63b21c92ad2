"""The policy gate's population of perturbed candidates (train.gate_population)."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictSequential
from tests.maddpg.test_trainer import MAX_STEPS, _result, env_fn, small_recipe

from uavswarm.config import ConfigError
from uavswarm.envs import SwarmEnv
from uavswarm.maddpg import population as pop
from uavswarm.maddpg.evaluation import evaluate, scripted_policy_module
from uavswarm.maddpg.trainer import MADDPGTrainer


def population_recipe(p=2, sigma=1e-2, margin=10.0):
    r = small_recipe()
    return r.replace(train=r.train.replace(eval_every=1, eval_seed=77, eval_battles=3, revert_margin=margin,
                                           gate_population=p, gate_sigma=sigma, checkpoint_every=0))


def test_config_needs_the_gate_and_a_positive_sigma():
    r = small_recipe()
    with pytest.raises(ConfigError, match="gate_population=2 needs revert_margin"):
        r.train.replace(gate_population=2)
    with pytest.raises(ConfigError, match="gate_population"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_population=-1)
    with pytest.raises(ConfigError, match="gate_sigma"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_population=2, gate_sigma=0.0)
    with pytest.raises(ConfigError, match="gate_sigma"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_population=2, gate_sigma=float("nan"))
    assert r.train.gate_population == 0  # off by default


def test_perturbation_touches_the_actors_only_with_the_given_std():
    trainer = MADDPGTrainer(population_recipe(), env_fn=env_fn)
    state = trainer.learner.actor_state()
    a = pop.perturb_actor_state(state, 0.05, torch.Generator().manual_seed(1))
    b = pop.perturb_actor_state(state, 0.05, torch.Generator().manual_seed(1))
    diffs = []
    for key, value in state["modules"].items():
        assert torch.equal(a["modules"][key], b["modules"][key])  # the generator decides
        if key.startswith("actors."):
            diffs.append((a["modules"][key] - value).flatten())
        else:  # target actors unchanged
            assert torch.equal(a["modules"][key], value)
    noise = torch.cat(diffs)
    assert noise.numel() > 1000 and abs(float(noise.std()) - 0.05) < 0.005 and abs(float(noise.mean())) < 0.005
    with pytest.raises(ValueError, match="sigma"):
        pop.perturb_actor_state(state, float("nan"), torch.Generator())


def test_population_policy_acts_with_each_policy_in_its_block():
    t1 = MADDPGTrainer(population_recipe(), env_fn=env_fn)
    torch.manual_seed(5)
    t2 = MADDPGTrainer(population_recipe().replace(train=population_recipe().train.replace(seed=9)), env_fn=env_fn)
    policy = pop.PopulationPolicy([t1.learner.policy, t2.learner.policy], 3, ["detect", "attack"])
    env = SwarmEnv("train-1", num_envs=6, seed=0)
    td = env.reset()
    out = policy(td.clone())
    for c, trainer in enumerate((t1, t2)):
        alone = trainer.learner.policy(td[c * 3:(c + 1) * 3].clone())
        for g in ("detect", "attack"):
            torch.testing.assert_close(out[g, "action"][c * 3:(c + 1) * 3], alone[g, "action"])
    assert not torch.allclose(out["attack", "action"][:3], out["attack", "action"][3:])
    with pytest.raises(ValueError, match="needs 6 battles"):
        policy(env.reset()[:4])


def test_one_state_population_is_a_plain_evaluation():
    trainer = MADDPGTrainer(population_recipe(), env_fn=env_fn)
    env = SwarmEnv("train-1", num_envs=4, seed=0, max_steps=MAX_STEPS)
    (res,) = pop.evaluate_population(trainer.learner.actors, [trainer.learner.actor_state()], env, 4, seed=31)
    ref = evaluate(TensorDictSequential(*trainer.learner.actors.values()),
                   env=SwarmEnv("train-1", num_envs=4, seed=0, max_steps=MAX_STEPS), num_battles=4, seed=31)
    for metric in ("reward", "success_rate", "ruin_number"):
        torch.testing.assert_close(res.per_battle[metric], ref.per_battle[metric])


def _scripted(scores):
    def fake(actors, states, env, battles, seed, scratch=None):
        assert len(states) == len(scores)
        return [_result(s) for s in scores]
    return fake


def test_a_perturbed_candidate_that_beats_both_becomes_the_incumbent(monkeypatch):
    """Scores [incumbent, trained, perturbed...]: the best perturbed copy above both is taken, and the learner trains on from it."""
    trainer = MADDPGTrainer(population_recipe(p=2), env_fn=env_fn)
    generator = torch.Generator().manual_seed(trainer.recipe.train.seed * 1_000_003)
    expected = [pop.perturb_actor_state(trainer.incumbent, 1e-2, generator) for _ in range(2)][1]
    monkeypatch.setattr(pop, "evaluate_population", _scripted([40.0, 30.0, 20.0, 60.0]))
    result, reverted = trainer.population_gate()
    assert not reverted and float(result.success_rate.mean) == 30.0
    assert trainer.perturbed_accepted == 1 and trainer.population_gates == 1
    for key, value in expected["modules"].items():
        if key.startswith("actors."):
            torch.testing.assert_close(trainer.incumbent["modules"][key], value)
            torch.testing.assert_close(trainer.learner.state_dict()[key], value)
            torch.testing.assert_close(trainer._acting.state_dict()[key[len("actors."):]], value)
    assert trainer.best["success_rate"] == 60.0


def test_without_a_better_perturbation_the_usual_gate_decides(monkeypatch):
    trainer = MADDPGTrainer(population_recipe(p=2, margin=10.0), env_fn=env_fn)
    monkeypatch.setattr(pop, "evaluate_population", _scripted([40.0, 50.0, 45.0, 50.0]))  # ties do not win
    _, reverted = trainer.population_gate()
    assert not reverted and trainer.perturbed_accepted == 0  # the trained candidate, within the margin
    monkeypatch.setattr(pop, "evaluate_population", _scripted([50.0, 10.0, 20.0, 5.0]))
    _, reverted = trainer.population_gate()
    assert reverted and trainer.reverts == 1  # 10 is more than 10 points below the best (50)
    assert trainer.population_gates == 2


def test_training_with_a_population_runs_and_resumes_its_counters(tmp_path):
    recipe = population_recipe(p=1)
    recipe = recipe.replace(train=recipe.train.replace(checkpoint_every=2))
    trainer = MADDPGTrainer(recipe, output_dir=tmp_path, env_fn=env_fn)
    trainer.train(frames=32, progress=False)
    assert trainer.population_gates == 0  # no rejection yet: the plain gate, at full speed
    trainer.reverts = 1  # as after a first rejection
    last = trainer.train(frames=64, progress=False)
    assert trainer.population_gates == 2 and "eval/incumbent_success_rate" in last
    assert last["eval/perturbed_accepted"] == trainer.perturbed_accepted
    resumed = MADDPGTrainer(recipe, output_dir=tmp_path, env_fn=env_fn, resume=True)
    assert (resumed.population_gates, resumed.perturbed_accepted) == (trainer.population_gates, trainer.perturbed_accepted)


# ---------------------------------------------------------------- the paired gate (train.gate_rule)
def paired_recipe(margin=5.0, rule="paired"):
    r = small_recipe()
    return r.replace(train=r.train.replace(eval_every=1, eval_seed=77, eval_battles=3, revert_margin=margin,
                                           gate_rule=rule, checkpoint_every=0))


def test_paired_gate_config():
    r = small_recipe()
    with pytest.raises(ConfigError, match="gate_rule='paired' needs revert_margin"):
        r.train.replace(gate_rule="paired")
    with pytest.raises(ConfigError, match="gate_rule"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_rule="sometimes")
    with pytest.raises(ConfigError, match="two gates"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_rule="paired", gate_population=2)
    with pytest.raises(ConfigError, match="gate_rule='champion' needs revert_margin"):
        r.train.replace(gate_rule="champion")
    with pytest.raises(ConfigError, match="two gates"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_rule="champion", gate_population=2)
    assert r.train.gate_rule == "best"


def test_paired_gate_compares_candidate_and_incumbent_on_the_same_fresh_battles(monkeypatch):
    """Both play one batched evaluation on seed eval_seed + k; the candidate is kept when it
    scores at least the incumbent minus the margin, else restored (actors and their optimizer)."""
    trainer = MADDPGTrainer(paired_recipe(margin=5.0), env_fn=env_fn)
    calls = []
    scores = iter([(50.0, 46.0), (50.0, 40.0), (0.0, 0.0)])

    def fake(actors, states, env, battles, seed, scratch=None):
        calls.append((len(states), battles, seed, env.batch_size[0]))
        inc, cand = next(scores)
        return [_result(inc), _result(cand)]

    monkeypatch.setattr(pop, "evaluate_population", fake)
    with torch.no_grad():  # a candidate that differs from the incumbent
        for p in trainer.learner.actors.parameters():
            p.add_(0.1)
    candidate = {k: v.clone() for k, v in trainer.learner.actors.state_dict().items()}
    result, reverted = trainer.paired_gate()  # 46 >= 50 - 5: kept
    assert not reverted and trainer.reverts == 0 and float(result.success_rate.mean) == 46.0
    for k, v in trainer._acting.state_dict().items():
        assert torch.equal(v, candidate[k]), k  # the collector acts with it now
    with torch.no_grad():
        for p in trainer.learner.actors.parameters():
            p.add_(0.1)
    result, reverted = trainer.paired_gate()  # 40 < 45: restored to the incumbent
    assert reverted and trainer.reverts == 1
    for k, v in trainer.learner.actors.state_dict().items():
        assert torch.equal(v, candidate[k]), k
    _, reverted = trainer.paired_gate()  # ties at 0 % are kept
    assert not reverted
    assert [c[2] for c in calls] == [77, 78, 79] and all(c[:2] == (2, 3) and c[3] == 6 for c in calls)
    assert trainer._last_incumbent_score == 0.0 and trainer.population_gates == 3


def test_paired_gate_runs_in_training_and_logs_the_incumbent(tmp_path):
    trainer = MADDPGTrainer(paired_recipe(), env_fn=env_fn)
    last = trainer.train(frames=64, progress=False)
    assert trainer.population_gates == 2  # one paired evaluation per iteration (eval_every = 1)
    assert "eval/incumbent_success_rate" in last and "eval/reverted" in last


def _state(module):
    return {k: v.clone() for k, v in module.state_dict().items()}


def _nudge(trainer):
    with torch.no_grad():
        for p in trainer.learner.actors.parameters():
            p.add_(0.1)


def test_champion_gate_adopts_only_a_candidate_at_least_as_good_and_restores_below_the_margin(monkeypatch):
    """The champion (the incumbent) is replaced by a candidate scoring >= it on the shared fresh
    battles; one within the margin below trains on, not adopted; one further below is restored."""
    trainer = MADDPGTrainer(paired_recipe(margin=5.0, rule="champion"), env_fn=env_fn)
    scores = iter([(0.0, 0.0), (50.0, 46.0), (50.0, 44.0), (60.0, 61.0)])
    seeds = []

    def fake(actors, states, env, battles, seed, scratch=None):
        seeds.append(seed)
        inc, cand = next(scores)
        return [_result(inc), _result(cand)]

    monkeypatch.setattr(pop, "evaluate_population", fake)
    _nudge(trainer)
    first = _state(trainer.learner.actors)
    _, reverted = trainer.paired_gate()  # a tie (0 % each, before any win) is adopted
    assert not reverted and all(torch.equal(v, first[k]) for k, v in trainer._acting.state_dict().items())
    _nudge(trainer)
    second = _state(trainer.learner.actors)
    result, reverted = trainer.paired_gate()  # 46 in [45, 50): trains on, the champion stays
    assert not reverted and trainer.reverts == 0 and float(result.success_rate.mean) == 46.0
    assert all(torch.equal(v, first[k]) for k, v in trainer._acting.state_dict().items())  # still the champion
    assert all(torch.equal(v, second[k]) for k, v in trainer.learner.actors.state_dict().items())  # not restored
    _nudge(trainer)
    _, reverted = trainer.paired_gate()  # 44 < 50 - 5: restored to the champion, not to the last candidate
    assert reverted and trainer.reverts == 1
    assert all(torch.equal(v, first[k]) for k, v in trainer.learner.actors.state_dict().items())
    _nudge(trainer)
    third = _state(trainer.learner.actors)
    _, reverted = trainer.paired_gate()  # 61 >= 60: the new champion
    assert not reverted and all(torch.equal(v, third[k]) for k, v in trainer._acting.state_dict().items())
    assert seeds == [77, 78, 79, 80] and trainer._last_incumbent_score == 60.0


def test_champion_gate_runs_in_training_and_resumes(tmp_path):
    recipe = paired_recipe(rule="champion")
    recipe = recipe.replace(train=recipe.train.replace(checkpoint_every=1))
    trainer = MADDPGTrainer(recipe, output_dir=tmp_path, env_fn=env_fn)
    last = trainer.train(frames=64, progress=False)
    assert trainer.population_gates == 2 and "eval/incumbent_success_rate" in last
    resumed = MADDPGTrainer(recipe, output_dir=tmp_path, env_fn=env_fn, resume=True)
    assert resumed.population_gates == 2
    for k, v in resumed._acting.state_dict().items():
        assert torch.equal(v, trainer._acting.state_dict()[k]), k


@pytest.mark.parametrize("rule", ["paired", "champion"])
def test_paired_gates_play_both_policies_on_the_same_battles(rule):
    """The gate's env shares its random numbers between its two blocks (SwarmEnv.random_blocks):
    one policy in both blocks (the scripted doctrine: battles with shots and hits) gets the same
    outcomes battle by battle, and a candidate equal to the incumbent the incumbent's score."""
    recipe = paired_recipe(rule=rule)
    recipe = recipe.replace(train=recipe.train.replace(eval_battles=8))
    trainer = MADDPGTrainer(recipe, env_fn=lambda n, seed: SwarmEnv("train-1", num_envs=n, seed=seed))
    result, reverted = trainer.paired_gate()
    env = trainer._population_env
    assert env.random_blocks == 2 and not reverted
    assert float(result.success_rate.mean) == trainer._last_incumbent_score
    for blocks in (2, 1):
        env.random_blocks = blocks
        both = evaluate(scripted_policy_module, env=env, num_battles=16, seed=5)
        same = all(torch.equal(v[:8], v[8:]) for v in both.per_battle.values())
        assert same == (blocks == 2)


def test_gate_lr_factor_config():
    r = small_recipe()
    with pytest.raises(ConfigError, match="gate_lr_factor=2.0 needs gate_rule 'paired' or 'champion'"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_lr_factor=2.0)
    with pytest.raises(ConfigError, match="gate_lr_factor"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_rule="champion", gate_lr_factor=1.0)
    assert r.train.replace(eval_every=1, revert_margin=5.0, gate_rule="champion", gate_lr_factor=2.0).gate_lr_factor == 2.0


def test_gate_lr_factor_scales_the_actor_step_with_the_gates_verdicts(monkeypatch, tmp_path):
    """Adopted: ×f (at most actor_lr); restored: ÷f (at least gate_actor_lr); in the band: kept.
    The optimizer steps at that rate after every verdict and restore, and a resumed run keeps it."""
    recipe = paired_recipe(margin=5.0, rule="champion")
    recipe = recipe.replace(train=recipe.train.replace(gate_lr_factor=4.0, gate_actor_lr=recipe.maddpg.actor_lr / 20,
                                                       checkpoint_every=1))
    top = recipe.maddpg.actor_lr
    trainer = MADDPGTrainer(recipe, output_dir=tmp_path, env_fn=env_fn)
    verdicts = iter([(0.0, 0.0), (50.0, 30.0), (50.0, 47.0), (50.0, 20.0), (50.0, 20.0), (50.0, 60.0), (60.0, 70.0)])
    monkeypatch.setattr(pop, "evaluate_population",
                        lambda actors, states, env, battles, seed, scratch=None: [_result(x) for x in next(verdicts)])
    expected = [top, top / 4, top / 4, top / 16, top / 20, top / 5, top * 4 / 5]
    for lr in expected:
        trainer.paired_gate()
        assert trainer.gate_lr == pytest.approx(lr)
        assert all(g["lr"] == pytest.approx(lr) for g in trainer.learner.actor_optimizer.param_groups)
    trainer.collect(recipe.train.frames_per_batch)  # a checkpoint needs a stored transition
    trainer.save_checkpoint()
    resumed = MADDPGTrainer(recipe, output_dir=tmp_path, env_fn=env_fn, resume=True)
    assert resumed.gate_lr == pytest.approx(expected[-1])
    assert all(g["lr"] == pytest.approx(expected[-1]) for g in resumed.learner.actor_optimizer.param_groups)


# ---------------------------------------------------------------- the line-search gate (gate_rule = "line")
def line_recipe(snapshots=(1, 3), eval_every=1, gate_actor_lr=None):
    r = small_recipe()  # 3 updates per iteration
    return r.replace(train=r.train.replace(eval_every=eval_every, eval_seed=77, eval_battles=3, revert_margin=15.0,
                                           gate_rule="line", gate_snapshots=snapshots, gate_actor_lr=gate_actor_lr,
                                           checkpoint_every=0))


def test_line_gate_config():
    r = small_recipe()
    with pytest.raises(ConfigError, match="gate_rule='line' needs gate_snapshots"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_rule="line")
    with pytest.raises(ConfigError, match="gate_snapshots=\\[4, 2\\] must be increasing"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_rule="line", gate_snapshots=[4, 2])
    with pytest.raises(ConfigError, match="gate_snapshots"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_rule="line", gate_snapshots=[0, 2])
    with pytest.raises(ConfigError, match="needs gate_rule = 'line'"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_snapshots=[2])
    with pytest.raises(ConfigError, match="gate_rule='line' needs revert_margin"):
        r.train.replace(eval_every=1, gate_rule="line", gate_snapshots=[2])
    with pytest.raises(ConfigError, match="goes past the 3 updates between two gate evaluations"):
        r.replace(train=r.train.replace(eval_every=1, revert_margin=5.0, gate_rule="line", gate_snapshots=[2, 4]))
    assert line_recipe().train.gate_snapshots == (1, 3)


def test_line_gate_copies_the_actors_after_the_listed_updates_and_adopts_the_best_copy(monkeypatch):
    """Copies after updates 1 and 3 of the interval; the copy that beats the incumbent on the shared
    battles becomes the incumbent and the learner's actors, otherwise the learner is restored to a
    winning incumbent (gate_actor_lr from then on) or, before any win, trains on."""
    trainer = MADDPGTrainer(line_recipe(gate_actor_lr=1e-6), env_fn=env_fn)
    copies = []
    real_state = trainer.learner.actor_state

    def spy():
        state = real_state()
        copies.append((trainer.learner.num_updates, state))
        return state

    monkeypatch.setattr(trainer.learner, "actor_state", spy)
    scores = iter([[(0.0, 1.0), (0.0, 2.0), (0.0, 0.5)],     # reward breaks the tie: copy 1 (after 1 update)
                   [(50.0, 5.0), (40.0, 9.0), (50.0, 5.0)],  # no copy above the incumbent: restored
                   [(0.0, 0.0), (0.0, 0.0), (0.0, 0.0)]])
    calls = []

    def fake(actors, states, env, battles, seed, scratch=None):
        calls.append((len(states), battles, seed, env.batch_size[0]))
        assert len(states) == 3 and all(a is b for a, b in zip(states[1:], [s for _, s in copies[-2:]]))
        return [_result(*x) for x in next(scores)]

    monkeypatch.setattr(pop, "evaluate_population", fake)
    trainer.train(frames=32, progress=False)  # one iteration of 3 updates (the warm-up batch is this one): gate 1
    assert [n for n, _ in copies] == [1, 3] and calls[-1][:2] == (3, 3) and calls[-1][3] == 9
    adopted = copies[0][1]
    for k, v in trainer._acting.state_dict().items():
        assert torch.equal(v, adopted["modules"]["actors." + k]), k
    for k, v in trainer.learner.state_dict().items():
        if k in adopted["modules"]:
            assert torch.equal(v, adopted["modules"][k]), k
    assert trainer.line_adopted == 1 and trainer.reverts == 0
    assert trainer.learner.actor_optimizer.param_groups[0]["lr"] == trainer.recipe.maddpg.actor_lr
    trainer.train(frames=32, progress=False)  # gate 2: restored to the (winning) incumbent
    assert trainer.reverts == 1 and trainer.line_adopted == 1
    for k, v in trainer.learner.state_dict().items():
        if k in adopted["modules"]:
            assert torch.equal(v, adopted["modules"][k]), k
    assert trainer.learner.actor_optimizer.param_groups[0]["lr"] == 1e-6
    trainer.train(frames=32, progress=False)  # gate 3: no copy better, but the incumbent wins nothing: train on
    assert trainer.reverts == 1 and trainer.line_adopted == 1
    assert [c[2] for c in calls] == [77, 78, 79]
    current = {k: v.clone() for k, v in trainer.learner.actors.state_dict().items()}
    for k, v in trainer._acting.state_dict().items():
        assert torch.equal(v, current[k]), k  # the learner's actors are the incumbent now


def test_line_gate_waits_without_copies_and_resumes_mid_interval(tmp_path):
    """A gate before the first listed update count decides nothing; a checkpoint between two gates
    keeps the copies taken so far, so a run resumed there ends as the run without the stop."""
    recipe = line_recipe(snapshots=(2, 6), eval_every=2)
    recipe = recipe.replace(train=recipe.train.replace(checkpoint_every=1))
    full = MADDPGTrainer(recipe, output_dir=tmp_path / "full", env_fn=env_fn)
    full.train(frames=64, progress=False)  # 2 iterations, 6 updates: copies after 2 and 6, one gate
    part = MADDPGTrainer(recipe, output_dir=tmp_path / "part", env_fn=env_fn)
    part.train(frames=32, progress=False)  # 3 updates: one copy (after 2), no gate yet (every 2 iterations)
    assert len(part._snapshots) == 1 and part._gate_updates == 3 and part.population_gates == 0
    resumed = MADDPGTrainer(recipe, output_dir=tmp_path / "part", env_fn=env_fn, resume=True)
    assert resumed._gate_updates == 3 and len(resumed._snapshots) == 1
    for k, v in resumed._snapshots[0]["modules"].items():
        assert torch.equal(v, part._snapshots[0]["modules"][k]), k
    resumed.train(frames=32, progress=False)
    assert full.population_gates == resumed.population_gates == 1
    assert (full.line_adopted, full.reverts) == (resumed.line_adopted, resumed.reverts)
    for k, v in resumed._acting.state_dict().items():
        assert torch.equal(v, full._acting.state_dict()[k]), k
    early = line_recipe(snapshots=(3,), eval_every=1)
    early = MADDPGTrainer(early.replace(train=early.train.replace(warmup_frames=64)), env_fn=env_fn)
    early.train(frames=32, progress=False)  # a warm-up iteration has no update: the gate waits
    assert early.population_gates == 0 and early.reverts == 0
