"""Table 4 evaluation (``uavswarm.maddpg.evaluation``) on scripted outcomes: the metrics are
computed from each battle's final ``("episode", ...)`` values, counted once per battle."""

from __future__ import annotations

import pytest
import torch
from tests.maddpg.maddpg_synthetic import EPISODE_FIELDS, GROUPS, STATE_DIM, action_specs, make_contract_env
from tensordict import TensorDict

from uavswarm.maddpg.evaluation import (
    METRICS,
    RandomPolicy,
    episode_metrics,
    evaluate,
    random_policy,
    summarize,
)
from uavswarm.maddpg.learner import MADDPGLearner

F = {k: i for i, k in enumerate(EPISODE_FIELDS)}


def _table(rows):
    """rows[e][k] = dict of outcome fields for env e's k-th battle."""
    out = torch.zeros(len(rows), len(rows[0]), len(EPISODE_FIELDS))
    for e, battles in enumerate(rows):
        for k, b in enumerate(battles):
            for name, v in b.items():
                out[e, k, F[name]] = v
    return out


def _b(win, cp, ap, det, att, ret):
    return dict(win=win, command_post_destroyed=cp, airport_destroyed=ap, detect_alive=det, attack_alive=att,
                **{"return": ret})


def test_episode_metrics_by_hand():
    """reward = return; success = 100·win; ruin = command post + airport; survivors as given."""
    ep = TensorDict({k: torch.tensor([[1.0], [0.0], [1.0]]) for k in ("win", "command_post_destroyed")}, [3])
    ep["airport_destroyed"] = torch.tensor([[1.0], [1.0], [0.0]])
    ep["radars_destroyed"] = torch.tensor([[3.0], [1.0], [0.0]])
    ep["detect_alive"] = torch.tensor([[4.0], [0.0], [2.0]])
    ep["attack_alive"] = torch.tensor([[3.0], [1.0], [0.0]])
    ep["return"] = torch.tensor([[25.0], [-2.0], [14.0]])
    m = episode_metrics(ep)
    assert m["ruin_number"].tolist() == [2.0, 1.0, 1.0]
    assert m["success_rate"].tolist() == [100.0, 0.0, 100.0]
    res = summarize(m)
    assert res.success_rate.mean == pytest.approx(200 / 3)
    assert res.success_rate.std == pytest.approx(torch.tensor([100.0, 0, 100]).std(unbiased=False).item())
    assert res.reward.mean == pytest.approx(37 / 3)
    assert res.as_dict()["detect_alive"] == pytest.approx((2.0, (8 / 3) ** 0.5))
    assert list(res.as_dict()) == list(METRICS)
    with pytest.raises(KeyError, match="lacks"):
        episode_metrics(ep.exclude("return"))


def test_evaluate_reads_final_outcomes_of_each_env_first_battle_per_round():
    """Battles of unequal length: each env's first battle of a round counts (the short ones
    are not over-represented), values are read at ``done`` only (running values are -99)."""
    rows = [
        [_b(1, 1, 0, 4, 3, 20.0), _b(0, 0, 0, 0, 0, -5.0), _b(1, 1, 1, 1, 1, 30.0), _b(0, 0, 0, 0, 0, -9.0)],
        [_b(0, 0, 1, 2, 1, 3.0), _b(1, 1, 1, 4, 2, 25.0), _b(0, 0, 0, 0, 0, -9.0), _b(0, 0, 0, 0, 0, -9.0)],
    ]
    # Round 1 lasts 5 steps: env 0 finishes battle k=0 at t=2 (counted) and k=1 at t=4 (not
    # counted; it is auto-reset), env 1 finishes k=0 at t=5. Round 2 restarts both; env 0's
    # first battle there is k=2.
    env = make_contract_env(2, episode_len=[2, 5], outcome_table=_table(rows))
    res = evaluate(RandomPolicy(action_specs()), env=env, num_battles=3, seed=0)
    assert res.num_battles == 3
    assert res.per_battle["reward"].tolist() == [20.0, 3.0, 30.0]
    assert res.ruin_number.mean == pytest.approx((1 + 1 + 2) / 3)
    assert res.success_rate.mean == pytest.approx(200 / 3)
    assert res.detect_alive.mean == pytest.approx((4 + 2 + 1) / 3)


def test_evaluate_is_deterministic_and_noise_free():
    """Same seed ⇒ same metrics; the exploration policy gives the deterministic one's result
    (OU noise is off under ExplorationType.DETERMINISTIC)."""
    torch.manual_seed(0)
    learner = MADDPGLearner(GROUPS, STATE_DIM, action_specs())
    from torchrl.envs import InitTracker, TransformedEnv

    env = TransformedEnv(make_contract_env(4, episode_len=3), InitTracker())
    a = evaluate(learner.policy, env=env, num_battles=8, seed=1)
    b = evaluate(learner.policy, env=env, num_battles=8, seed=1)
    c = evaluate(learner.exploration_policy, env=env, num_battles=8, seed=1)
    assert a.as_dict() == b.as_dict() == c.as_dict()
    d = evaluate(learner.policy, env=env, num_battles=8, seed=2)
    assert d.reward.mean != a.reward.mean


def test_random_policy_factory_uses_the_evaluation_env():
    """``evaluate(random_policy, ...)`` builds the baseline on the env it evaluates."""
    env = make_contract_env(3, episode_len=2)
    res = evaluate(random_policy, env=env, num_battles=6, seed=0)
    assert res.num_battles == 6
    assert -14.0 <= res.reward.mean <= 0.0  # 2 steps × 7 UAVs × reward in [-2, 0]
    pol = random_policy(env)
    td = pol(env.reset())
    for g, s in GROUPS.items():
        act = td[g, "action"]
        assert act.shape == (3, s.n_agents, s.action_dim)
        assert act.abs().max() <= 1.0 and act.std() > 0.3  # spread over the box


def test_bad_arguments():
    env = make_contract_env(2, episode_len=2)
    with pytest.raises(ValueError, match="num_battles"):
        evaluate(random_policy, env=env, num_battles=0)
    with pytest.raises(TypeError, match="policy"):
        evaluate(42, env=env, num_battles=1)


def test_baselines_give_the_scale_on_swarm_env():
    """On train-1, the random policy wins rarely and the scripted doctrine wins mostly — the
    scale learned policies are read against (seeded, so the numbers are fixed)."""
    from uavswarm.maddpg.baselines import baseline_table
    from uavswarm.maddpg.evaluation import scripted_policy_module

    rand = evaluate(random_policy, "train-1", num_battles=64, seed=0)
    scripted = evaluate(scripted_policy_module, "train-1", num_battles=64, seed=0)
    assert rand.success_rate.mean <= 10.0
    assert scripted.success_rate.mean >= 50.0
    assert scripted.ruin_number.mean >= scripted.success_rate.mean / 100  # a win ruins the command post
    table = baseline_table(("train-1",), num_battles=64, seed=0)
    assert f"| train-1 | random | {rand.reward} | {rand.success_rate} |" in table
    assert f"| train-1 | scripted | {scripted.reward} | {scripted.success_rate} |" in table


def test_charge_baseline_flies_straight_and_targets_the_command_post():
    """The open-loop charge: constant actions, and on train-1 (command post on the start heading)
    it wins often while on test-2 (command post far south of it) it flies past."""
    from uavswarm.envs import SwarmEnv
    from uavswarm.maddpg.baselines import BASELINES, baseline_table
    from uavswarm.maddpg.evaluation import charge_policy_module
    from uavswarm.scenario import N_DETECT

    env = SwarmEnv("train-1", num_envs=4, seed=0)
    td = charge_policy_module(env)(env.reset())
    assert (td["detect", "action"] == torch.tensor([0.0, 1.0])).all()
    assert (td["attack", "action"][..., :2] == torch.tensor([0.0, 1.0])).all()
    assert (td["attack", "action"][..., 2:].argmax(-1) == 4).all()  # TARGET_NAMES[4] = command_post
    start = env.battle_state.uav_pos.clone()
    env.rollout(5, policy=charge_policy_module(env))
    moved = env.battle_state.uav_pos - start
    assert (moved[..., 1].abs() < 1e-4).all() and (moved[..., 0] > 0).all()  # due east, never turning
    assert env.battle_state.uav_speed[:, N_DETECT:].min() > env.scenario.start_speed  # accelerating

    near = evaluate(charge_policy_module, "train-1", num_battles=64, seed=0)
    far = evaluate(charge_policy_module, "test-2", num_battles=64, seed=0)
    assert near.success_rate.mean >= 40.0
    assert far.success_rate.mean <= 10.0
    assert list(BASELINES) == ["random", "charge", "scripted"]
    assert f"| train-1 | charge | {near.reward} | {near.success_rate} |" in baseline_table(("train-1",), num_battles=64, seed=0)


def test_evaluate_runs_noise_modules_only_in_random_exploration_mode():
    """exploration_type=RANDOM lets OU noise act (the open-loop charge then rarely wins);
    the default DETERMINISTIC run of the same noisy policy equals the noise-free charge."""
    from tensordict.nn import TensorDictSequential
    from torchrl.envs import InitTracker, TransformedEnv
    from torchrl.envs.utils import ExplorationType

    from uavswarm.envs import SwarmEnv
    from uavswarm.maddpg.config import ExplorationConfig
    from uavswarm.maddpg.evaluation import charge_policy_module, evaluate
    from uavswarm.maddpg.exploration import GroupOUNoise

    env = TransformedEnv(SwarmEnv("train-1", num_envs=64, seed=3), InitTracker())
    cfg = ExplorationConfig(sigma=0.2, eps_init=1.0, eps_end=1.0)
    noisy = TensorDictSequential(
        charge_policy_module(env), *[GroupOUNoise(env.full_action_spec[g, "action"], g, cfg) for g in ("detect", "attack")]
    )
    torch.manual_seed(0)
    clean = evaluate(charge_policy_module, env=env, num_battles=64, seed=3)
    quiet = evaluate(noisy, env=env, num_battles=64, seed=3)
    loud = evaluate(noisy, env=env, num_battles=64, seed=3, exploration_type=ExplorationType.RANDOM)
    assert quiet.success_rate.mean == clean.success_rate.mean > 50.0
    assert loud.success_rate.mean < 10.0
