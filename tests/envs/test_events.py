"""SwarmEnv's optional event record: off by default (no key, no spec), on it sits under
``("events", k)`` of every output, matches the battle it describes, leaves the battle unchanged,
survives TorchRL's partial-reset merge, and reaches PettingZoo's infos and the after-action log
beside a GIF."""

import json

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from tests.envs.env_helpers import env_and_torchrl_merge_twin, random_policy
from uavswarm.config import ConfigError
from uavswarm.envs import SwarmEnv, SwarmParallelEnv, record_episode
from uavswarm.envs.render import event_log_path
from uavswarm.scenario import EVENT_KEYS


def test_off_by_default_and_specs_hold_when_on():
    plain = SwarmEnv("train-1", num_envs=3, seed=0)
    assert "events" not in plain.observation_spec.keys() and "events" not in plain.reset().keys()
    env = SwarmEnv("random", num_envs=3, seed=0, record_events=True)
    check_env_specs(env, seed=0)
    assert set(env.observation_spec["events"].keys()) == set(EVENT_KEYS)
    assert env.reset()["events", "sam_outcome"].shape == (3, 3, 4)
    with pytest.raises(ConfigError, match="record_events='yes' must be a bool"):
        SwarmEnv("train-1", record_events="yes")


def test_the_record_changes_nothing_of_the_battle_and_explains_it():
    """With and without the record the rollouts are equal; each step's destructions match the
    change of the ``alive`` flags and of the radar count they explain."""
    kw = dict(num_envs=16, seed=2)
    env, plain = SwarmEnv("train-1", record_events=True, **kw), SwarmEnv("train-1", **kw)
    td = env.rollout(160, policy=env.scripted_action, break_when_any_done=False)
    ref = plain.rollout(160, policy=plain.scripted_action, break_when_any_done=False)
    assert (td.exclude("events", ("next", "events")) == ref).all()
    ev = td["next", "events"]
    alive = torch.cat((td["detect", "alive"], td["attack", "alive"]), -2).squeeze(-1)
    alive_next = torch.cat((td["next", "detect", "alive"], td["next", "attack", "alive"]), -2).squeeze(-1)
    assert torch.equal(ev["uav_destroyed_by"] >= 0, alive & ~alive_next)
    radars = (td["next", "episode", "radars_destroyed"] - td["episode", "radars_destroyed"]).squeeze(-1)
    assert torch.equal(radars.long(), (ev["fire_unit_destroyed_by"] >= 0).sum(-1))
    won = (td["next", "episode", "win"] > 0).squeeze(-1) & (td["episode", "win"] == 0).squeeze(-1)
    assert torch.equal(won, ev["command_post_destroyed_by"] >= 0)
    assert (ev["shot_target"] > 0).any() and (ev["uav_destroyed_by"] >= 0).any() and won.any()


def test_partial_resets_keep_the_other_battles_events():
    """Through step_and_maybe_reset the events equal TorchRL's own row-by-row merge, the env's
    skip of that merge included; reset battles report nothing."""
    env, ref, skipped = env_and_torchrl_merge_twin(scenario="random", num_envs=64, seed=7, record_events=True)
    td, td_ref = env.reset(), ref.reset()
    partial = 0
    for i in range(320):
        torch.manual_seed(i)
        td = env.rand_action(td)
        torch.manual_seed(i)
        td_ref = ref.rand_action(td_ref)
        out, td = env.step_and_maybe_reset(td)
        out_ref, td_ref = ref.step_and_maybe_reset(td_ref)
        assert (out == out_ref).all() and (td == td_ref).all(), i
        done = out["next", "done"].squeeze(-1)
        if done.any() and not done.all():
            partial += 1
            kept = ~done
            assert torch.equal(td["events", "shot_target"][kept], out["next", "events", "shot_target"][kept])
            assert (td["events", "uav_destroyed_by"][done] == -1).all()
            assert (td["events", "sam_outcome"][done] == 0).all()
    assert partial >= 5 and any(s is not None for s in skipped)


def test_set_scenario_keeps_the_record_shape():
    env = SwarmEnv("train-1", num_envs=2, seed=0, record_events=True)
    env.set_scenario("test-1")
    with pytest.raises(ConfigError, match="sam_max_in_flight=3 differs from this env's 4"):
        env.set_scenario("train-1", sam_max_in_flight=3)


def _scripted_actions(pz):
    td = pz.env.scripted_action()
    actions = {}
    for agent in pz.agents:
        group, i = agent.rsplit("_", 1)
        actions[agent] = td[group, "action"][0, int(i)].numpy()
    return actions


def test_pettingzoo_passes_the_record_in_infos():
    pz = SwarmParallelEnv("train-1", seed=1, record_events=True)
    _, infos = pz.reset(seed=1)
    assert all(info["events"] == [] for info in infos.values())
    seen = []
    while pz.agents:
        *_, infos = pz.step(_scripted_actions(pz))
        lists = [info["events"] for info in infos.values()]
        assert all(events == lists[0] for events in lists)  # one battle: the same list for all
        seen += lists[0]
    json.dumps(seen)
    kinds = {e["type"] for e in seen}
    assert {"shot", "radar_on", "sam_launch", "destroyed"} <= kinds, kinds
    assert all(isinstance(e["text"], str) and e["step"] >= 1 for e in seen)
    assert "events" not in SwarmParallelEnv("train-1", seed=1).reset(seed=1)[1]["detect_0"]
    with pytest.raises(ValueError, match="action of detect_1 holds NaN or infinite values"):
        pz.reset(seed=1)
        pz.step({"detect_1": np.array([np.nan, 0.0], np.float32)})


def test_record_episode_writes_the_after_action_log(tmp_path):
    """Beside the GIF: one JSON line per event, in step order, ending with the outcome."""
    env = SwarmEnv("train-1", num_envs=1, seed=1, record_events=True)
    path, last = record_episode(env, env.scripted_action, tmp_path / "battle.gif", size=(96, 96), hold_last=0,
                                return_tensordict=True)
    log = event_log_path(path)
    assert log == tmp_path / "battle.events.jsonl" and log.exists()
    lines = [json.loads(line) for line in log.read_text().splitlines()]
    steps = [e["step"] for e in lines]
    assert steps == sorted(steps) and lines[-1]["type"] == "outcome"
    assert lines[-1]["outcome"] in ("red wins", "blue wins")
    assert lines[-1]["radars_destroyed"] == float(last["episode", "radars_destroyed"][0])
    shots = [e for e in lines if e["type"] == "shot"]
    assert shots and all(e["text"].startswith(f"{e['shooter']} fires an {e['weapon']} at {e['target']}") for e in shots)
    plain = SwarmEnv("train-1", num_envs=1, seed=1)
    record_episode(plain, None, tmp_path / "quiet.gif", max_steps=2, size=(96, 96), hold_last=0)
    assert not (tmp_path / "quiet.events.jsonl").exists()
    with pytest.raises(ValueError, match="event_log=True needs an env built with record_events=True"):
        record_episode(plain, None, tmp_path / "x.gif", max_steps=2, event_log=True)
    policy = random_policy(0)
    record_episode(env, policy, tmp_path / "off.gif", max_steps=2, size=(96, 96), hold_last=0, event_log=False)
    assert not (tmp_path / "off.events.jsonl").exists()
