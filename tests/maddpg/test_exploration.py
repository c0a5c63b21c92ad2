"""OU exploration per group (``uavswarm.maddpg.exploration``) inside a TorchRL collector:
per-group process state, reset at battle starts, autocorrelated noise, annealing, noise-free
deterministic mode."""

from __future__ import annotations

import torch
from tests.maddpg.maddpg_synthetic import GROUPS, STATE_DIM, action_specs, make_contract_env
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uavswarm.maddpg.config import ExplorationConfig
from uavswarm.maddpg.learner import MADDPGLearner


def _learner(**cfg):
    torch.manual_seed(0)
    return MADDPGLearner(GROUPS, STATE_DIM, action_specs(), exploration=ExplorationConfig(**cfg))


def test_ou_state_per_group_reset_at_battle_start_and_autocorrelated():
    """The collector carries each group's OU state; it restarts from 0 where ``is_init``;
    consecutive noises of one UAV are positively correlated (θ = 0.15, dt = 1)."""
    learner = _learner(annealing_frames=0)
    env = TransformedEnv(make_contract_env(num_envs=8, episode_len=20), InitTracker())
    collector = Collector(env, learner.exploration_policy, frames_per_batch=8 * 40, total_frames=-1)
    batch = collector.rollout()  # (8, 40)
    for g, spec in GROUPS.items():
        noise = batch[f"_ou_prev_noise_{g}"]  # (8, 40, n, A): noise after this step
        assert noise.shape == (8, 40, spec.n_agents, spec.action_dim)
        steps = batch[f"_ou_steps_{g}"].reshape(8, 40, -1)[..., 0]
        # battle starts at t = 0 and t = 20: the step counter restarts
        assert (steps[:, 0] == 1).all() and (steps[:, 20] == 1).all() and (steps[:, 19] == 20).all()
        x, y = noise[:, 1:20].flatten(), noise[:, 2:21].flatten()  # consecutive, same battle
        corr = torch.corrcoef(torch.stack([x, y]))[0, 1]
        assert corr > 0.6
        # applied noise = action - deterministic action
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            clean = learner.policy(batch.select(*learner.policy.in_keys).clone())
        diff = batch[g, "action"] - clean[g, "action"]
        assert diff.abs().mean() > 0.05
    # the two groups' processes are independent tensors of their own shapes
    assert batch["_ou_prev_noise_detect"].shape[-2:] != batch["_ou_prev_noise_attack"].shape[-2:]


def test_noise_scale_anneals_and_deterministic_mode_is_noise_free():
    learner = _learner(eps_init=1.0, eps_end=0.1, annealing_frames=1000)
    noise = learner.noises["detect"]
    learner.step_exploration(500)
    assert float(noise.eps) == torch.tensor(0.55).item()
    learner.step_exploration(10_000)
    assert float(noise.eps) == torch.tensor(0.1).item()
    env = TransformedEnv(make_contract_env(num_envs=4), InitTracker())
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a = learner.exploration_policy(td.clone())
        b = learner.policy(td.clone())
    for g in GROUPS:
        torch.testing.assert_close(a[g, "action"], b[g, "action"])


def _joint_policy_pair(recipe_name="maddpg_rper_forget_ego_gated.toml"):
    """A learner of a recipe on a 6-battle SwarmEnv, its JointPolicy and the module-by-module twin."""
    from pathlib import Path

    from tensordict.nn import TensorDictSequential

    from uavswarm.envs import SwarmEnv
    from uavswarm.maddpg.config import load_recipe

    recipe = load_recipe(Path(__file__).resolve().parents[2] / "recipes" / recipe_name)
    env = TransformedEnv(SwarmEnv("train-1", num_envs=6, seed=3, max_steps=12), InitTracker())
    torch.manual_seed(0)
    learner = MADDPGLearner.from_env(env, maddpg=recipe.maddpg, network=recipe.network, exploration=recipe.exploration)
    return env, learner, TensorDictSequential(*learner.exploration_policy.module)


def test_joint_policy_is_bitwise_the_module_sequence_through_battle_resets():
    """The fused forward of the collector's policy (ego inputs, OU noise with its process keys,
    greedy battles, target flips) gives exactly the outputs and random draws of its modules run
    one by one, over 30 steps with battles ending and restarting; noise-free mode too."""
    env, learner, slow = _joint_policy_pair()
    fast = learner.exploration_policy
    assert type(fast).__name__ == "JointPolicy" and fast.fast and learner.policy.fast
    td = env.reset()
    with torch.no_grad():
        for step in range(30):
            torch.manual_seed(step)
            a = fast(td.clone())
            torch.manual_seed(step)
            b = slow(td.clone())
            assert set(a.keys(True, True)) == set(b.keys(True, True))
            for key in b.keys(True, True):
                assert torch.equal(a[key], b[key]), (step, key)
            td = env.step_and_maybe_reset(a)[1]
        assert env.base_env.battle_state.step.min() < 12  # battles restarted on the way
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            a, b = fast(td.clone()), slow(td.clone())
            for key in b.keys(True, True):
                assert torch.equal(a[key], b[key]), key
            assert "_ou_prev_noise_detect" not in a.keys() or torch.equal(a["_ou_prev_noise_detect"], td["_ou_prev_noise_detect"])


def test_joint_policy_sees_parameter_changes_and_falls_back_for_other_modules():
    """Optimizer steps, load_state_dict, .to() and parameters swapped in with to_module all act;
    a sequence with a module the program does not know runs module by module, with the same result."""
    from tensordict.nn import TensorDictModule

    from uavswarm.maddpg.exploration import JointPolicy

    env, learner, _ = _joint_policy_pair()
    policy = learner.policy
    td = env.reset()
    with torch.no_grad():
        before = policy(td.clone())["detect", "action"]
        for p in learner.actors["detect"].parameters():
            p.add_(0.05)
        after = policy(td.clone())["detect", "action"]
        assert not torch.equal(before, after)
        learner.actors["detect"].load_state_dict({k: v - 0.05 for k, v in learner.actors["detect"].state_dict().items()})
        assert torch.allclose(policy(td.clone())["detect", "action"], before, atol=1e-6)
    learner.to("cpu", dtype=torch.float64).to(torch.float32)  # new parameter tensors
    with torch.no_grad():
        assert torch.allclose(policy(td.clone())["detect", "action"], before, atol=1e-6)
    from tensordict import TensorDict

    zero = TensorDict.from_module(learner.actors["detect"]).detach().clone().zero_()
    old = zero.to_module(learner.actors["detect"], return_swap=True)  # swapped in, as the meta-trainer does
    with torch.no_grad():
        assert torch.equal(policy(td.clone())["detect", "action"], torch.zeros_like(before))
    old.to_module(learner.actors["detect"])
    with torch.no_grad():
        assert torch.allclose(policy(td.clone())["detect", "action"], before, atol=1e-6)
    scale = TensorDictModule(lambda a: a * 0.5, in_keys=[("detect", "action")], out_keys=[("detect", "action")])
    mixed = JointPolicy(*learner.actors.values(), scale)
    assert not mixed.fast
    with torch.no_grad():
        assert torch.allclose(mixed(td.clone())["detect", "action"], 0.5 * before, atol=1e-6)
