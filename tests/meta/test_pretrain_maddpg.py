"""The MADDPG baseline's training on several scenarios plays whole battles, one layout each."""

from __future__ import annotations

import pytest
import torch

from uavswarm.envs import SwarmEnv
from uavswarm.meta import MetaRecipeConfig, pretrain_maddpg
from uavswarm.scenario import observe_and_state, scenario_config

MAX_STEPS = 25


def tiny_recipe(**tables) -> MetaRecipeConfig:
    """2 battles per collection of 10 steps each, tiny networks: seconds (``tables`` update its tables)."""
    base = {
        "max_steps": MAX_STEPS,
        "meta_test": {"num_envs": 2, "frames_per_batch": 20, "warmup_frames": 20},
        "maddpg": {"updates_per_batch": 1, "minibatch_size": 16},
        "network": {"hidden": [16, 16, 16]},
        "replay": {"capacity": 1000, "sampler": "uniform", "writer": "fifo"},
        "meta_train": {"progress_bar": False},
    }
    for name, table in tables.items():
        base[name] = {**base.get(name, {}), **table}
    return MetaRecipeConfig.from_dict(base)


@pytest.fixture
def recorded_steps(monkeypatch):
    """Every env step of the run: what the policy acted on, and the battles it was applied to."""
    records = []
    step = SwarmEnv._step

    def spy(self, tensordict):
        state = self.battle_state
        record = {
            "step": state.step.clone(),
            "command_post": state.command_post_pos.clone(),
            "acted_on": tensordict.get("state").clone(),
            "battle": observe_and_state(state, self.const)[1],
            "is_init": tensordict.get("is_init").reshape(-1).clone(),
        }
        out = step(self, tensordict)
        record["done"] = out.get("done").reshape(-1).clone()
        records.append(record)
        return out

    monkeypatch.setattr(SwarmEnv, "_step", spy)
    return records


def test_every_battle_runs_to_its_end_on_one_layout_with_no_transition_across_battles(recorded_steps):
    """pretrain_maddpg on train-1 + train-2: the policy always acts on the battle the env steps (no
    transition joins one battle's state to another's next state), a battle restarts only after
    its own done and then with is_init set (OU noise reset), every battle keeps its layout, runs
    its full max_steps, and both training layouts are played."""
    frames = 2 * 3 * MAX_STEPS  # three battle lengths per env
    xi, trainer = pretrain_maddpg(tiny_recipe(), ("train-1", "train-2"), frames=frames, seed=0)
    assert trainer.frames >= frames and set(xi) == {"actor", "critic"}
    assert len(recorded_steps) >= 3 * MAX_STEPS
    previous = None
    for record in recorded_steps:
        assert torch.equal(record["acted_on"], record["battle"])  # state and next state of one battle
        fresh = record["step"] == 0
        assert torch.equal(record["is_init"], fresh)
        if previous is not None:
            # a battle starts only where the last one ended; otherwise it goes on, on its layout
            assert torch.equal(fresh, previous["done"])
            going_on = ~fresh
            assert torch.equal(record["step"][going_on], previous["step"][going_on] + 1)
            assert torch.equal(record["command_post"][going_on], previous["command_post"][going_on])
        previous = record
    steps = torch.stack([r["step"] for r in recorded_steps])  # (T, B)
    done = torch.stack([r["done"] for r in recorded_steps])
    assert steps.max() == MAX_STEPS - 1 and (steps[done] == MAX_STEPS - 1).all()  # full length, truncated
    layouts = {tuple(cp) for r in recorded_steps for cp in r["command_post"][r["step"] == 0].tolist()}
    assert layouts == {scenario_config("train-1").command_post, scenario_config("train-2").command_post}
    assert trainer.env.base_env.scenario.name == "train-1+train-2"


def test_switch_every_is_deprecated_and_ignored():
    """The old switch_every argument still binds, warns that it is ignored, and the run is the same."""
    with pytest.warns(DeprecationWarning, match="switch_every"):
        xi_old, _ = pretrain_maddpg(tiny_recipe(), ("train-1", "train-2"), frames=40, seed=0, switch_every=20)
    xi_new, _ = pretrain_maddpg(tiny_recipe(), ("train-1", "train-2"), frames=40, seed=0)
    for part in ("actor", "critic"):
        for group, state in xi_new[part].items():
            for key, value in state.items():
                assert torch.equal(xi_old[part][group][key], value), (part, group, key)
