"""Common random numbers across blocks of battles (SwarmEnv.random_blocks)."""

from __future__ import annotations

import pytest
import torch

from uavswarm.config import ConfigError
from uavswarm.envs import SwarmEnv
from uavswarm.maddpg.evaluation import METRICS, evaluate, scripted_policy_module


def _outcomes(env, battles):
    result = evaluate(scripted_policy_module, env=env, num_battles=battles, seed=5)
    return torch.stack([result.per_battle[m].float() for m in METRICS], -1)


@pytest.mark.parametrize("scenario", ["train-1", "random"])
def test_one_policy_meets_the_same_battles_in_every_block(scenario):
    """The scripted doctrine in 3 blocks of 8: the same outcomes battle by battle in every block,
    while without blocks those 24 battles differ."""
    paired = _outcomes(SwarmEnv(scenario, num_envs=24, seed=0, random_blocks=3), 24).reshape(3, 8, -1)
    assert torch.equal(paired[0], paired[1]) and torch.equal(paired[0], paired[2])
    plain = _outcomes(SwarmEnv(scenario, num_envs=24, seed=0), 24).reshape(3, 8, -1)
    assert not (torch.equal(plain[0], plain[1]) and torch.equal(plain[0], plain[2]))


def test_blocks_share_initial_battles_and_uniforms_but_not_partial_resets():
    env = SwarmEnv("random", num_envs=6, seed=3, random_blocks=2)
    env.reset()
    pos = env.battle_state.command_post_pos
    assert torch.equal(pos[:3], pos[3:]) and not torch.equal(pos[0], pos[1])
    td = env.reset()
    td["_reset"] = torch.tensor([True, False, False, False, False, False]).unsqueeze(-1)
    env.reset(td)  # battle 0 alone: a fresh draw, no longer the twin of battle 3
    assert not torch.equal(env.battle_state.command_post_pos[0], env.battle_state.command_post_pos[3])


def test_one_block_is_the_plain_env():
    a, b = SwarmEnv("train-1", num_envs=8, seed=1), SwarmEnv("train-1", num_envs=8, seed=1, random_blocks=1)
    torch.manual_seed(0)
    ra = a.rollout(30)
    torch.manual_seed(0)
    rb = b.rollout(30)
    assert torch.equal(ra["next", "state"], rb["next", "state"])


def test_random_blocks_is_validated_and_settable():
    with pytest.raises(ConfigError, match="random_blocks=3 must be a positive divisor of num_envs=4"):
        SwarmEnv("train-1", num_envs=4, random_blocks=3)
    for bad in (0, -2, 2.0, True):
        with pytest.raises(ConfigError, match="random_blocks"):
            SwarmEnv("train-1", num_envs=4, random_blocks=bad)
    env = SwarmEnv("train-1", num_envs=4, seed=0)
    env.random_blocks = 4
    assert env.random_blocks == 4
    out = _outcomes(env, 4)
    assert all(torch.equal(out[0], out[i]) for i in range(4))
