"""Bad input through SwarmEnv's public API never corrupts a run: every wrong, missing or
non-finite action is refused with one line naming the group before the battle changes, a
refused step leaves the env able to go on, and ``seed=`` agrees with ``set_seed``."""

import pytest
import torch
from tensordict import TensorDict

from tests.envs.env_helpers import random_policy
from uavswarm.envs import SwarmEnv
from uavswarm.scenario import SCENARIO_NAMES

B = 4


def _actions(env, detect=None, attack=None):
    td = env.rand_action(env.reset())
    if detect is not None:
        td["detect", "action"] = detect
    if attack is not None:
        td["attack", "action"] = attack
    return td


def _assert_refused(env, td, error, pattern):
    """The step raises ``error`` with a one-line message matching ``pattern``, and nothing of the
    battle changed (the same state object, not written since)."""
    state = env.battle_state
    fields = {k: v.clone() for k, v in state._tensordict.items()}
    with pytest.raises(error, match=pattern) as info:
        env.step(td)
    message = str(info.value)
    assert "\n" not in message, message
    assert env.battle_state is state
    assert all(torch.equal(v, fields[k]) for k, v in state._tensordict.items())
    return message


@pytest.mark.parametrize(
    "group, shape",
    [("attack", (B, 3, 7)), ("attack", (B, 3, 9)), ("attack", (B, 3, 2)), ("detect", (B, 4, 3)),
     ("detect", (B, 4, 1)), ("detect", (B, 3, 2)), ("attack", (B, 3)), ("attack", (B, 4, 8))],
)
def test_every_wrong_action_shape_is_refused(group, shape):
    """The shapes of the report (one target logit short or over, a detect action of 3 or 1
    columns) and others: a ValueError naming the group, the expected and the received shape."""
    env = SwarmEnv("train-1", num_envs=B, seed=0)
    env.reset()
    expected = {"detect": (B, 4, 2), "attack": (B, 3, 8)}[group]
    actions = {"detect": torch.zeros(B, 4, 2), "attack": torch.zeros(B, 3, 8)}
    actions[group] = torch.zeros(shape)
    td = TensorDict({g: {"action": a} for g, a in actions.items()}, batch_size=[B])
    message = _assert_refused(env, td, ValueError, "SwarmEnv.step")
    assert message == f"SwarmEnv.step: ('{group}', 'action') has shape {shape}, expected {expected} (float32 on cpu)"


def test_a_short_attack_action_can_no_longer_aim_at_the_command_post():
    """(B, 3, 7) with its last logit high used to make every attack UAV shoot at the command post."""
    env = SwarmEnv("train-1", num_envs=B, seed=0)
    attack = torch.full((B, 3, 7), -1.0)
    attack[..., -1] = 1.0
    _assert_refused(env, _actions(env, attack=attack), ValueError, r"has shape \(4, 3, 7\), expected \(4, 3, 8\)")


def test_wrong_dtype_is_refused():
    env = SwarmEnv("train-1", num_envs=B, seed=0)
    td = _actions(env, detect=torch.zeros(B, 4, 2, dtype=torch.float64))
    _assert_refused(env, td, ValueError, r"\('detect', 'action'\) has torch.float64 on cpu, expected \(4, 4, 2\)")


@pytest.mark.parametrize("group", ["attack", "detect"])
def test_a_missing_action_names_its_group(group):
    env = SwarmEnv("train-1", num_envs=B, seed=0)
    td = _actions(env)
    del td[group, "action"]
    message = _assert_refused(env, td, KeyError, f"has no \\('{group}', 'action'\\) for group '{group}'")
    assert "expected float32" in message


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("group, uav, column", [("detect", 2, 0), ("attack", 1, 7), ("attack", 0, 1)])
def test_non_finite_actions_are_refused_and_nothing_is_poisoned(value, group, uav, column):
    """A NaN (or inf) in one UAV's turn rate, acceleration or target logit is refused with the
    battle, the UAV and the column; the env then goes on, and no NaN appears in any state field,
    observation, reward or outcome."""
    env = SwarmEnv("train-1", num_envs=B, seed=0)
    td = _actions(env)
    action = td[group, "action"].clone()
    action[1, uav, column] = value
    td[group, "action"] = action
    message = _assert_refused(env, td, ValueError, "NaN or infinite")
    assert f"at battle 1, {group}_{uav}, column {column}" in message
    policy = random_policy(0)
    out = env.rollout(30, policy=policy, auto_reset=False, tensordict=env.reset())
    for key, leaf in out.items(True, True):
        if leaf.is_floating_point():
            assert torch.isfinite(leaf).all(), key
    for key, field in env.battle_state._tensordict.items():
        if field.is_floating_point():
            assert torch.isfinite(field).all(), key


def test_huge_finite_actions_are_clipped_not_refused():
    """Finite values outside [-1, 1] are clipped, even where their sum overflows float32 (the
    quick finiteness check then takes the exact one)."""
    env = SwarmEnv("train-1", num_envs=B, seed=0)
    td = _actions(env, detect=torch.full((B, 4, 2), 3e38), attack=torch.full((B, 3, 8), -3e38))
    out = env.step(td)["next"]
    assert torch.isfinite(out["detect", "observation"]).all()
    assert (env.battle_state.uav_last_action[..., :2] == torch.tensor([1.0, 1.0] * 4 + [-1.0, -1.0] * 3).view(7, 2)).all()


def test_set_state_refuses_a_snapshot_with_nan():
    env = SwarmEnv("train-1", num_envs=B, seed=0)
    env.reset()
    snap = env.get_state()
    position = snap["battle_state"]["keys"].index(["uav_pos"])
    snap["battle_state"]["values"][position][0, 3, 0] = float("nan")
    with pytest.raises(ValueError, match=r"battle_state\['uav_pos'\] holds NaN or infinite values"):
        env.set_state(snap)


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_seed_at_construction_equals_set_seed(name):
    """``SwarmEnv(name, seed=11)`` and an env built with another seed then ``set_seed(11)`` give
    the same rollout (layouts, blue's doctrine, weapon outcomes), on every scenario; another
    seed gives another one."""
    def rollout(seed, reseed=None):
        env = SwarmEnv(name, num_envs=B, seed=seed)
        if reseed is not None:
            env.set_seed(reseed)
        return env.rollout(110, policy=env.scripted_action, break_when_any_done=False)

    built, reseeded, other = rollout(11), rollout(3, reseed=11), rollout(12)
    assert (built == reseeded).all()
    assert not (built == other).all()  # the seed matters: blue's doctrine is random everywhere
    if name == "random":
        assert not torch.equal(built["state"][:, 0], other["state"][:, 0])  # and so are the layouts
