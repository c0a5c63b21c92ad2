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
