"""The four replay arms of Fig. 8–9: each builds the configured objects, and TD errors from a
MADDPG loss step reach the prioritized samplers through ``update_tensordict_priority``."""

from __future__ import annotations

import pytest
import torch
from tests.maddpg.maddpg_synthetic import GROUPS, STATE_DIM, action_specs, make_batch
from torchrl.data.replay_buffers import PrioritizedSampler, RandomSampler, RoundRobinWriter

from uavswarm.config import ConfigError
from uavswarm.maddpg.config import REPLAY_ARMS, MADDPGConfig, RecipeConfig, ReplayConfig
from uavswarm.maddpg.learner import MADDPGLearner
from uavswarm.maddpg.replay_factory import TEAM_REWARD_KEY, add_team_reward, make_replay_buffer
from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler, RewardTDReplayBuffer


def _filled(arm: str, n: int = 200, capacity: int = 1000, **overrides):
    rb = make_replay_buffer(ReplayConfig.arm(arm, capacity=capacity, **overrides), batch_size=32,
                            generator=torch.Generator().manual_seed(0))
    data = add_team_reward(make_batch(n, seed=1))
    rb.extend(data)
    return rb


@pytest.mark.parametrize(
    "arm, sampler_cls, writer_cls",
    [
        ("rtd+forgetting", RewardTDPrioritizedSampler, ForgettingWriter),
        ("rtd+fifo", RewardTDPrioritizedSampler, RoundRobinWriter),
        ("per", PrioritizedSampler, RoundRobinWriter),
        ("uniform", RandomSampler, RoundRobinWriter),
    ],
)
def test_each_arm_is_the_object_configured(arm, sampler_cls, writer_cls):
    """The sampler and writer classes are exactly those named by the arm; parameters arrive."""
    cfg = ReplayConfig.arm(arm, capacity=500, rho=0.3, psi=7, alpha=0.5)
    rb = make_replay_buffer(cfg, batch_size=16)
    assert type(rb.sampler) is sampler_cls
    assert type(rb.writer) is writer_cls
    assert rb.storage.max_size == 500
    if sampler_cls is RewardTDPrioritizedSampler:
        assert isinstance(rb, RewardTDReplayBuffer)
        assert (rb.sampler.rho, rb.sampler.psi, rb.sampler.eta) == (0.3, 7, 1.0)
        assert rb.sampler.reward_keys == [TEAM_REWARD_KEY]
    if sampler_cls is PrioritizedSampler:
        assert rb.sampler._alpha == 0.5
    if writer_cls is ForgettingWriter:
        rb.extend(add_team_reward(make_batch(4)))  # binding happens at the buffer's init
        assert rb.writer.sampler is rb.sampler


def test_default_recipe_is_rtd_with_forgetting():
    """The paper's method is the default arm (Table 3 values)."""
    cfg = RecipeConfig().replay
    assert (cfg.sampler, cfg.writer) == REPLAY_ARMS["rtd+forgetting"]
    assert (cfg.rho, cfg.eta, cfg.eps, cfg.psi, cfg.capacity) == (0.4, 1.0, 1e-4, 10, 100_000)
    assert ReplayConfig.arm("per").alpha == 0.6


def test_forgetting_writer_with_per_is_rejected():
    with pytest.raises(ConfigError, match="writer='forgetting' needs sampler='rtd'"):
        ReplayConfig(sampler="per", writer="forgetting")


def test_team_reward_sums_all_uavs():
    """The Reward-TD rank reads the step's reward summed over every UAV of both groups."""
    td = add_team_reward(make_batch(8))
    expected = td["next", "detect", "reward"].sum((-2, -1)) + td["next", "attack", "reward"].sum((-2, -1))
    torch.testing.assert_close(td[TEAM_REWARD_KEY], expected.unsqueeze(-1))


@pytest.mark.parametrize("arm", ["rtd+forgetting", "rtd+fifo", "per"])
def test_td_errors_from_a_loss_step_reach_the_prioritized_sampler(arm):
    """After learner.update + update_tensordict_priority, the sampled items' priorities are
    exactly the loss's ``|δ|`` (reduced per transition) and other items are untouched."""
    torch.manual_seed(0)
    learner = MADDPGLearner(GROUPS, STATE_DIM, action_specs(), maddpg=MADDPGConfig())
    rb = _filled(arm)
    batch = rb.sample()
    index = batch["index"].clone()
    learner.update(batch)
    assert batch["td_error"].shape == (32,)
    rb.update_tensordict_priority(batch)
    uniq, last = _last_occurrence(index)
    td_err = batch["td_error"][last]
    if arm == "per":
        expected = (td_err + rb.sampler._eps) ** rb.sampler._alpha
        got = torch.as_tensor(rb.sampler._sum_tree[uniq.numpy()])
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
        untouched = torch.ones(200, dtype=torch.bool)
        untouched[uniq] = False
        others = torch.as_tensor(rb.sampler._sum_tree[torch.nonzero(untouched).squeeze(-1).numpy()])
        assert torch.allclose(others, torch.full_like(others, others[0]))  # max-priority default
    else:
        p_t = rb.sampler.priorities()["td"]
        torch.testing.assert_close(p_t[uniq], td_err + rb.sampler.eps, rtol=1e-5, atol=1e-6)


def test_uniform_arm_ignores_priority_updates():
    """Uniform replay accepts the same call path (no-op), so the loop code is arm-agnostic."""
    rb = _filled("uniform")
    batch = rb.sample()
    batch["td_error"] = torch.rand(32)
    rb.update_tensordict_priority(batch)  # must not raise
    assert rb.sample().batch_size == (32,)


def test_per_returns_importance_weights():
    """PER with β returns a root ``priority_weight`` (B,) that the loss consumes."""
    rb = _filled("per")
    batch = rb.sample()
    assert batch["priority_weight"].shape == (32,)
    assert (batch["priority_weight"] > 0).all()


def _last_occurrence(index: torch.Tensor):
    """Unique indices and, for each, the position of its last occurrence (later writes win)."""
    uniq = torch.unique(index)
    last = torch.stack([torch.nonzero(index == u).max() for u in uniq])
    return uniq, last
