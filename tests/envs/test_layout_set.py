"""A layout set: several fixed blue layouts in one env, one drawn per battle at its own reset.

Multi-scenario training (the MADDPG baseline on train-1 + train-2) relies on it: battles run to
their own end, a reset draws the next battle's layout, and no transition joins two layouts.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, TransformedEnv

from uavswarm.config import ConfigError
from uavswarm.envs import SwarmEnv
from uavswarm.scenario import N_FIRE_UNITS, N_UAV, ScenarioConfig, layout_set, scenario_config

NAMES = ("train-1", "train-2", "test-1")
# Columns of the global state (uavswarm.scenario.observe.global_state): fire units, command post, step.
FIRE_UNIT_XY = [N_UAV * 8 + 8 * f + c for f in range(N_FIRE_UNITS) for c in (0, 1)]
COMMAND_POST_XY = [N_UAV * 8 + N_FIRE_UNITS * 8, N_UAV * 8 + N_FIRE_UNITS * 8 + 1]
STEP = N_UAV * 8 + N_FIRE_UNITS * 8 + 6


def layout_index(command_post: torch.Tensor) -> torch.Tensor:
    """Which of NAMES each row's command post ``(..., 2)`` in km belongs to (-1: none)."""
    table = torch.tensor([scenario_config(n).command_post for n in NAMES])
    match = (command_post.unsqueeze(-2) - table).abs().amax(-1) < 1e-3  # (..., L)
    return torch.where(match.any(-1), match.float().argmax(-1), torch.tensor(-1))


def test_layout_set_collects_the_layouts_and_refuses_anything_else_that_differs():
    """layout_set keeps every setting of the first scenario, holds each layout once in order, and
    names the first field in which two scenarios differ beyond their layout."""
    cfg = layout_set(NAMES, max_steps=40)
    assert cfg.name == "train-1+train-2+test-1" and cfg.max_steps == 40 and not cfg.randomize_layout
    assert [cp for cp, _, _ in cfg.layouts] == [scenario_config(n).command_post for n in NAMES]
    assert cfg.layouts[2][2] == scenario_config("test-1").fire_units
    assert ScenarioConfig.from_dict(cfg.to_dict()) == cfg  # checkpoints carry it as plain data
    with pytest.raises(ConfigError, match=r"differs from 'train-1' in dt"):
        layout_set(["train-1", scenario_config("train-2", dt=5.0)])
    with pytest.raises(ConfigError, match="no fixed layout"):
        layout_set(["train-1", "random"])
    with pytest.raises(ConfigError, match="at least one scenario"):
        layout_set([])
    with pytest.raises(ConfigError, match="exclude each other"):
        cfg.replace(randomize_layout=True)
    with pytest.raises(ConfigError, match=r"layouts\[0\] must hold 3 fire units"):
        cfg.replace(layouts=(((200.0, 130.0), (215.0, 100.0), ((176.0, 142.0),)),))
    with pytest.raises(ConfigError, match=r"layouts\[0\] point \(300.0, 130.0\) lies outside"):
        cfg.replace(layouts=(((300.0, 130.0), (215.0, 100.0), cfg.fire_units),))


def test_resets_draw_layouts_uniformly_from_the_set_and_partial_resets_only_redraw_their_battles():
    """A full reset gives each of 3 layouts to ~1/3 of 3000 battles; a partial reset redraws only
    the battles it resets, again uniformly, and leaves the others' layouts as they were; the draws
    follow the env's seed."""
    env = SwarmEnv(layout_set(NAMES), num_envs=3000, seed=0)
    env.reset()
    first = layout_index(env.battle_state.command_post_pos)
    assert (first >= 0).all()
    counts = torch.bincount(first, minlength=3)
    sigma = (3000 * (1 / 3) * (2 / 3)) ** 0.5
    assert ((counts - 1000).abs() < 5 * sigma).all(), counts
    # every battle's fire units are those of its command post's layout
    fu = torch.tensor([scenario_config(n).fire_units for n in NAMES])[first]
    assert torch.equal(env.battle_state.fire_unit_pos, fu)

    mask = torch.zeros(3000, dtype=torch.bool)
    mask[::2] = True
    env.reset(TensorDict({"_reset": mask.unsqueeze(-1)}, batch_size=[3000]))
    after = layout_index(env.battle_state.command_post_pos)
    assert torch.equal(after[~mask], first[~mask])
    redrawn = torch.bincount(after[mask], minlength=3)
    sigma = (1500 * (1 / 3) * (2 / 3)) ** 0.5
    assert ((redrawn - 500).abs() < 5 * sigma).all(), redrawn
    assert not torch.equal(after[mask], first[mask])  # a fresh draw, not the old layouts

    same, other = SwarmEnv(layout_set(NAMES), num_envs=3000, seed=0), SwarmEnv(layout_set(NAMES), num_envs=3000, seed=1)
    same.reset(), other.reset()
    assert torch.equal(layout_index(same.battle_state.command_post_pos), first)
    assert not torch.equal(layout_index(other.battle_state.command_post_pos), first)


def test_collected_battles_keep_their_layout_run_to_their_end_and_never_join_two_layouts():
    """Through a TorchRL collector (auto partial resets): every transition's state and next state
    are of one layout, each battle keeps its layout from its first step (is_init, step 0) to its
    end, ends only by its own done (truncation at max_steps here), and the next battle of that env
    starts with is_init set; the layouts of the battles started are drawn from the whole set."""
    max_steps, num_envs, per_env = 12, 8, 40
    env = TransformedEnv(SwarmEnv(layout_set(NAMES, max_steps=max_steps), num_envs=num_envs, seed=3), InitTracker())
    collector = Collector(env, None, frames_per_batch=num_envs * per_env, total_frames=num_envs * per_env)
    data = next(iter(collector))  # (num_envs, per_env)
    collector.shutdown()
    state, next_state = data["state"], data["next", "state"]
    scale = 240.0
    here = layout_index(state[..., COMMAND_POST_XY] * scale)
    there = layout_index(next_state[..., COMMAND_POST_XY] * scale)
    assert (here >= 0).all() and torch.equal(here, there)
    assert torch.equal(state[..., FIRE_UNIT_XY], next_state[..., FIRE_UNIT_XY])

    step = (state[..., STEP] * max_steps).round().long()
    is_init = data["is_init"].squeeze(-1)
    assert torch.equal(is_init, step == 0)  # is_init exactly on each battle's first step
    done = data["next", "done"].squeeze(-1)
    truncated = data["next", "truncated"].squeeze(-1)
    terminated = data["next", "terminated"].squeeze(-1)
    assert torch.equal(done, truncated | terminated)
    assert (step[truncated] == max_steps - 1).all()  # truncation only after max_steps steps
    # within an env: a step not done continues the same battle (state, layout and step counter)
    cont = ~done[:, :-1]
    assert torch.equal(state[:, 1:][cont], next_state[:, :-1][cont])
    assert torch.equal(step[:, 1:][cont], step[:, :-1][cont] + 1)
    assert torch.equal(here[:, 1:][cont], here[:, :-1][cont])
    assert is_init[:, 1:][done[:, :-1]].all()  # each new battle starts fresh, OU noise reset
    assert done.sum() >= num_envs * (per_env // max_steps)  # every battle ran its full length
    started = here[is_init]
    assert set(started.tolist()) == {0, 1, 2}
