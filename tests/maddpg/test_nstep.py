"""n-step transitions (maddpg.n_step): against a per-step reference, in the loss, in the trainer."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tests.maddpg.maddpg_synthetic import GROUPS, STATE_DIM, action_specs, make_batch

from uavswarm.config import ConfigError
from uavswarm.maddpg.config import MADDPGConfig, load_recipe
from uavswarm.maddpg.learner import MADDPGLearner
from uavswarm.maddpg.nstep import STEPS_KEY, n_step_transitions
from tests.scripts import ROOT


def _reference(reward, obs, done, n, gamma):
    """Per-transition loops: sum γ^j r_{t+j} until n steps, a done, or the batch end."""
    e, t_len = done.shape
    r_out, o_out, k_out = reward.clone(), obs.clone(), torch.empty(e, t_len, dtype=torch.long)
    for i in range(e):
        for t in range(t_len):
            acc, k = torch.zeros_like(reward[i, t]), 0
            while True:
                acc += gamma**k * reward[i, t + k]
                k += 1
                if done[i, t + k - 1] or k == n or t + k == t_len:
                    break
            r_out[i, t], o_out[i, t], k_out[i, t] = acc, obs[i, t + k - 1], k
    return r_out, o_out, k_out


@pytest.mark.parametrize("n", [2, 3, 5, 9])
def test_n_step_transitions_match_the_per_step_definition(n):
    g = torch.Generator().manual_seed(n)
    e, t_len, gamma = 3, 8, 0.9
    reward = torch.randn(e, t_len, 4, 1, generator=g)
    obs = torch.randn(e, t_len, 4, 5, generator=g)
    done = torch.rand(e, t_len, generator=g) < 0.25
    batch = TensorDict({"state": torch.zeros(e, t_len, 2),
                        "next": {"done": done.unsqueeze(-1), "g": {"reward": reward, "observation": obs}}}, [e, t_len])
    before = batch.clone()
    out = n_step_transitions(batch, n, gamma, ["g"])
    r_ref, o_ref, k_ref = _reference(reward, obs, done, n, gamma)
    torch.testing.assert_close(out["next", "g", "reward"], r_ref)
    torch.testing.assert_close(out["next", "g", "observation"], o_ref)
    assert torch.equal(out["g", STEPS_KEY], k_ref.view(e, t_len, 1, 1).expand(e, t_len, 4, 1))
    assert (batch == before).all()  # the collected batch is left as it was
    assert n_step_transitions(batch, 1, gamma, ["g"]) is batch


def test_loss_bootstraps_with_the_stored_discount():
    """With k stored per UAV, the critic target is r + γ^k (1 - terminated) Q'(s', μ'(o'))."""
    torch.manual_seed(0)
    learner = MADDPGLearner(GROUPS, STATE_DIM, action_specs(), maddpg=MADDPGConfig())
    td = make_batch(8)
    k = torch.randint(1, 9, (8, 1, 1))
    for g, spec in GROUPS.items():
        td.set((g, STEPS_KEY), k.expand(8, spec.n_agents, 1).clone())
    learner.loss(td)
    loss = learner.loss_module.group_losses["attack"]
    with torch.no_grad():
        q = learner.critics["attack"](td.clone())["attack", "state_action_value"]
        not_term = (~td["next", "attack", "terminated"]).float()
        y = td["next", "attack", "reward"] + 0.95 ** k.float() * not_term * loss.target_next_value(td)
    torch.testing.assert_close(td["attack", "td_error"], (q - y).abs())


def test_n_step_is_validated():
    with pytest.raises(ConfigError, match="n_step"):
        MADDPGConfig(n_step=0)
    # more steps than a collected batch holds per battle would silently act as that many
    from uavswarm.maddpg.config import RecipeConfig

    ok = {"train": {"num_envs": 64, "frames_per_batch": 1024}, "maddpg": {"n_step": 16}}
    assert RecipeConfig.from_dict(ok).maddpg.n_step == 16
    with pytest.raises(ConfigError, match=r"maddpg.n_step=17 is more than the 16 steps"):
        RecipeConfig.from_dict({**ok, "maddpg": {"n_step": 17}})


def test_trainer_stores_k_step_transitions():
    from uavswarm.maddpg.trainer import MADDPGTrainer

    recipe = load_recipe(ROOT / "recipes" / "maddpg_smoke.toml")
    recipe = recipe.replace(maddpg=recipe.maddpg.replace(n_step=3))
    trainer = MADDPGTrainer(recipe)
    data = trainer.collect()
    for g in ("detect", "attack"):
        steps = data[g, STEPS_KEY]
        assert set(torch.unique(steps).tolist()) <= {1, 2, 3}
        assert (steps > 1).any()  # some transitions span more than one step
    out = trainer.train_step() if trainer.ready_to_learn() else trainer.learner.update(trainer.replay_buffer.sample())
    assert torch.isfinite(out["loss_value"])
