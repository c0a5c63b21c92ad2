"""The PettingZoo face of the battle, :class:`uavswarm.envs.SwarmParallelEnv`.

It must pass PettingZoo's own API test, follow the agent life cycle PettingZoo expects (a
destroyed UAV is terminated once, then leaves ``agents``), be a view of one ``SwarmEnv``
battle (not a second simulation) and be reproducible under ``reset(seed=...)``.
"""

import warnings

import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test

from uavswarm.config import ConfigError
from uavswarm.envs import SwarmEnv, SwarmParallelEnv
from uavswarm.scenario import OBS_DIM, STATE_DIM, global_state

AGENTS = ["detect_0", "detect_1", "detect_2", "detect_3", "attack_0", "attack_1", "attack_2"]


def scripted_actions(env: SwarmParallelEnv) -> dict[str, np.ndarray]:
    """The scripted red doctrine's actions, split per live agent."""
    td = env.env.scripted_action()
    out = {}
    for group, names in env.env.group_map.items():
        action = td[group, "action"][0].numpy()
        out.update({name: action[i] for i, name in enumerate(names) if name in env.agents})
    return out


def test_parallel_api_test_passes_without_warnings():
    """PettingZoo's parallel_api_test passes over full episodes and raises no API warnings."""
    env = SwarmParallelEnv("train-1", seed=0, max_steps=60)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=80)
    messages = [str(w.message) for w in caught if "pettingzoo" in (w.filename or "") or "agent" in str(w.message)]
    assert messages == []


def test_spaces_come_from_the_env_specs():
    """Per-agent Box spaces: obs (OBS_DIM,), actions in [-1, 1] of (2,) / (8,), state (STATE_DIM,)."""
    env = SwarmParallelEnv("train-1", seed=0)
    assert env.possible_agents == AGENTS
    for agent in AGENTS:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        assert env.observation_space(agent).shape == (OBS_DIM,)
        space = env.action_space(agent)
        assert space.shape == ((2,) if agent.startswith("detect") else (8,))
        assert np.all(space.low == -1.0) and np.all(space.high == 1.0) and space.dtype == np.float32
    assert env.state_space.shape == (STATE_DIM,)
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(infos) == set(AGENTS)
    for agent in AGENTS:
        assert env.observation_space(agent).contains(obs[agent])
    assert env.state_space.contains(env.state())
    with pytest.raises(KeyError, match="unknown agent"):
        env.action_space("tank_0")


def test_is_a_view_of_one_swarm_env_battle():
    """Observations, rewards and the global state are those of the wrapped SwarmEnv(num_envs=1)."""
    env = SwarmParallelEnv("train-1", seed=1)
    obs, _ = env.reset(seed=1)
    assert isinstance(env.env, SwarmEnv) and env.env.num_envs == 1
    actions = {a: env.action_space(a).sample() for a in env.agents}
    obs, rewards, *_ = env.step(actions)
    state = env.env.battle_state
    np.testing.assert_array_equal(env.state(), global_state(state, env.env.const)[0].numpy())
    last = env.env.battle_state.uav_last_action[0]  # (7, 3): the actions the battle received
    for i, agent in enumerate(AGENTS):
        np.testing.assert_allclose(last[i, :2].numpy(), np.clip(actions[agent][:2], -1, 1), atol=1e-6)
    with pytest.raises(ConfigError, match="num_envs=1"):
        SwarmParallelEnv(env=SwarmEnv(num_envs=2))


def test_seeded_reset_is_deterministic():
    """Same seed and actions ⇒ same rollout; another seed ⇒ another random layout."""

    def rollout(seed, steps=25):
        env = SwarmParallelEnv("random", seed=123)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        trace = [env.state()]
        for _ in range(steps):
            if not env.agents:
                break
            actions = {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents}
            obs, rewards, terms, truncs, _ = env.step(actions)
            trace.append(env.state())
            trace.append(np.array([rewards[a] for a in sorted(rewards)]))
        return trace

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_full_episode_terminates_and_lost_uavs_leave():
    """A scripted battle ends with no agents left; each UAV lost is terminated once and then gone."""
    env = SwarmParallelEnv("train-1", seed=0)
    env.reset(seed=0)
    lost_seen = set()
    steps = 0
    while env.agents:
        live = list(env.agents)
        obs, rewards, terms, truncs, infos = env.step(scripted_actions(env))
        steps += 1
        assert set(obs) == set(rewards) == set(terms) == set(truncs) == set(infos) == set(live)
        alive = env.env.battle_state.uav_alive[0].tolist()
        for agent in live:
            i = AGENTS.index(agent)
            assert infos[agent]["alive"] == alive[i]
            if not alive[i]:
                assert terms[agent] and agent not in env.agents
                lost_seen.add(agent)
            if not (terms[agent] or truncs[agent]):
                assert agent in env.agents
        assert steps <= env.env.const.cfg.max_steps
    assert lost_seen, "the scripted doctrine loses detect UAVs to the SAMs in train-1"
    final = next(iter(infos.values()))
    assert final["win"] == 1.0 and final["command_post_destroyed"] == 1.0
    assert all(terms.values())  # won: the battle terminated
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_truncation_at_max_steps():
    """Flying away from blue for max_steps truncates every surviving agent (not terminated)."""
    env = SwarmParallelEnv("train-1", seed=0, max_steps=5)
    env.reset()
    for _ in range(5):
        actions = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents}
        _, _, terms, truncs, _ = env.step(actions)
    assert all(truncs.values()) and not any(terms.values()) and env.agents == []


def test_render_modes():
    """rgb_array gives a frame with tracks; no render_mode gives None; other modes are refused."""
    env = SwarmParallelEnv("train-1", seed=0, render_mode="rgb_array", render_size=(240, 240))
    env.reset()
    first = env.render()
    for _ in range(3):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    frame = env.render()
    assert frame.shape == (240, 240, 3) and frame.dtype == np.uint8 and not np.array_equal(first, frame)
    assert len(env._states) == 4
    quiet = SwarmParallelEnv("train-1", seed=0)
    quiet.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert quiet.render() is None
    with pytest.raises(ConfigError, match="render_mode"):
        SwarmParallelEnv(render_mode="human")


def test_bad_actions_are_rejected():
    """Wrong action shapes and unknown agent names give clear errors; out-of-box values are clipped."""
    env = SwarmParallelEnv("train-1", seed=0)
    env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.step({"detect_0": np.zeros(3, np.float32)})
    with pytest.raises(KeyError, match="unknown agent"):
        env.step({"ghost": np.zeros(2, np.float32)})
    env.step({"detect_0": np.array([5.0, -5.0], np.float32)})
    assert torch.equal(env.env.battle_state.uav_last_action[0, 0, :2], torch.tensor([1.0, -1.0]))


def test_torchrl_pettingzoo_wrapper_round_trip():
    """TorchRL's PettingZooWrapper accepts it: groups by UAV kind, specs consistent, rollout to done."""
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TorchRL warns that it was tested with another PettingZoo version
        env = PettingZooWrapper(SwarmParallelEnv("train-1", seed=0, max_steps=6), use_mask=True)
    assert env.group_map == {"detect": AGENTS[:4], "attack": AGENTS[4:]}
    check_env_specs(env)
    td = env.rollout(10, break_when_any_done=True)
    assert td.batch_size == (6,) and bool(td["next", "truncated"][-1])
    assert td["next", "attack", "info", "alive"].shape == (6, 3)
