"""TD3 options of the MADDPG learner: twin critics, target policy smoothing, policy delay."""

from __future__ import annotations

import pytest
import torch
from tests.maddpg.maddpg_synthetic import GROUPS, STATE_DIM, action_specs, make_batch

from uavswarm.config import ConfigError
from uavswarm.maddpg.config import MADDPGConfig, NetworkConfig
from uavswarm.maddpg.learner import MADDPGLearner
from uavswarm.maddpg.models import build_critic


def make_learner(seed: int = 0, num_critics: int = 1, **cfg) -> MADDPGLearner:
    torch.manual_seed(seed)
    return MADDPGLearner(
        GROUPS, STATE_DIM, action_specs(), maddpg=MADDPGConfig(**cfg), network=NetworkConfig(num_critics=num_critics)
    )


def test_twin_critic_has_two_independent_columns():
    """num_critics=2 gives (B, n, 2) values from two networks with separate parameters."""
    torch.manual_seed(0)
    critic = build_critic("attack", GROUPS, STATE_DIM, NetworkConfig(num_critics=2))
    q = critic(make_batch(8))["attack", "state_action_value"]
    assert q.shape == (8, 3, 2)
    assert not torch.allclose(q[..., 0], q[..., 1])
    single = build_critic("attack", GROUPS, STATE_DIM)
    assert sum(p.numel() for p in critic.parameters()) == 2 * sum(p.numel() for p in single.parameters())


def test_twin_target_is_the_smaller_target_critic():
    """The TD target reads min(Q'_1, Q'_2) of the target critics, column by column."""
    learner = make_learner(num_critics=2)
    loss = learner.loss_module.group_losses["detect"]
    td = make_batch(16)
    next_td = loss.next_target_actions(td)
    with torch.no_grad(), loss.target_value_network_params.to_module(loss.value_network):
        both = loss.value_network(next_td.copy())["detect", "state_action_value"]
    assert both.shape == (16, 4, 2)
    assert (both[..., 0] != both[..., 1]).all()
    torch.testing.assert_close(loss.target_next_value(td, next_td), both.amin(-1, keepdim=True))


def test_twin_critics_both_regress_and_actor_reads_the_first():
    """Each critic gets a gradient from loss_value; loss_actor is -Q_1 (Q_2 does not enter)."""
    learner = make_learner(num_critics=2)
    td = make_batch(16)
    out = learner.loss(td.clone())
    nets = learner.critics["detect"][1].module.nets
    for net in nets:
        grads = torch.autograd.grad(out["loss_value_detect"], list(net.parameters()), retain_graph=True)
        assert sum(g.abs().sum() for g in grads) > 0
    # Shifting the second critic's output layer leaves the actor loss unchanged.
    with torch.no_grad():
        list(nets[1].parameters())[-1].add_(5.0)
    torch.testing.assert_close(learner.loss(td.clone())["loss_actor_detect"], out["loss_actor_detect"])
    # ...but it changes the critics' regression loss.
    assert not torch.allclose(learner.loss(td.clone())["loss_value_detect"], out["loss_value_detect"])


def test_target_smoothing_noise_is_clipped_and_boxed():
    """target_noise adds Gaussian noise within ±clip to every target action, kept inside [-1, 1]."""
    clean = make_learner()
    noisy = make_learner(target_noise=0.3, target_noise_clip=0.1)
    noisy.load_state_dict(clean.state_dict())
    td = make_batch(256)
    a = clean.loss_module.group_losses["detect"].next_target_actions(td)
    torch.manual_seed(1)
    b = noisy.loss_module.group_losses["detect"].next_target_actions(td)
    for g in GROUPS:
        diff = b[g, "action"] - a[g, "action"]
        inside = a[g, "action"].abs() < 0.9  # away from the box edge the full noise shows
        assert diff.abs().max() <= 0.1 + 1e-6
        assert diff[inside].abs().mean() > 0.05  # σ = 0.3 clipped at 0.1: mostly at the clip
        assert b[g, "action"].abs().max() <= 1.0
    # without noise the targets are the target actors' own actions, deterministically
    again = clean.loss_module.group_losses["detect"].next_target_actions(td)
    for g in GROUPS:
        torch.testing.assert_close(again[g, "action"], a[g, "action"])


def test_policy_delay_steps_actors_and_targets_every_kth_update():
    """policy_delay=2: update 1 moves only the critics; update 2 moves actors and target networks."""
    learner = make_learner(policy_delay=2)

    def snap():
        return (
            torch.cat([p.detach().flatten().clone() for p in learner.actors.parameters()]),
            torch.cat([p.detach().flatten().clone() for p in learner.critics.parameters()]),
            learner.loss_module.group_losses["attack"].target_value_network_params.clone(),
        )

    actor0, critic0, target0 = snap()
    learner.update(make_batch(32))
    actor1, critic1, target1 = snap()
    torch.testing.assert_close(actor1, actor0)
    assert not torch.allclose(critic1, critic0)
    assert (target1 == target0).all()
    assert all(p.grad is None for p in learner.actors.parameters())  # no actor backward on critic-only steps
    plain = make_learner(policy_delay=1)  # same init, same batch: the critic step is the same
    plain.update(make_batch(32))
    torch.testing.assert_close(torch.cat([p.detach().flatten() for p in plain.critics.parameters()]), critic1)
    learner.update(make_batch(32))
    actor2, critic2, target2 = snap()
    assert not torch.allclose(actor2, actor1)
    assert not (target2 == target1).all()
    assert learner.num_updates == 2


def test_td3_learner_fits_a_fixed_batch():
    """With all three options on, the critic loss still falls by >10x on a fixed batch."""
    learner = make_learner(num_critics=2, target_noise=0.2, policy_delay=2)
    fixed = make_batch(64)
    first = learner.update(fixed.clone())
    for _ in range(150):
        last = learner.update(fixed.clone())
    assert torch.isfinite(last["loss"])
    assert last["loss_value"] < first["loss_value"] / 10


@pytest.mark.parametrize(
    "section, key, value",
    [("network", "num_critics", 3), ("network", "num_critics", 0), ("maddpg", "policy_delay", 0),
     ("maddpg", "target_noise", -0.1), ("maddpg", "target_noise_clip", -1.0),
     ("maddpg", "actor_preact_l2", -0.01), ("exploration", "target_flip", 1.5),
     ("network", "egocentric", "yes")],
)
def test_bad_td3_values_are_refused(section, key, value):
    from uavswarm.maddpg.config import ExplorationConfig

    cls = {"network": NetworkConfig, "maddpg": MADDPGConfig, "exploration": ExplorationConfig}[section]
    with pytest.raises(ConfigError, match=key):
        cls(**{key: value})


# ---------------------------------------------------------------- discrete target choice


def test_straight_through_head_forward_is_the_argmax_and_backward_the_softmax():
    """Forward: ±1 one-hot of the argmax (motion through tanh); backward: d(2·softmax − 1)."""
    from uavswarm.maddpg.models import MotionTargetHead

    head = MotionTargetHead(2)
    x = torch.tensor([[0.3, -0.2, 0.1, 1.5, -0.4, 0.0]], requires_grad=True)
    y = head(x)
    torch.testing.assert_close(y[0, :2], torch.tanh(x[0, :2]).detach())
    assert y[0, 2:].tolist() == [-1.0, 1.0, -1.0, -1.0]
    w = torch.tensor([0.0, 0.0, 1.0, -2.0, 0.5, 3.0])
    (grad,) = torch.autograd.grad((y * w).sum(), x)
    logits = x.detach()[0, 2:].requires_grad_(True)
    (ref,) = torch.autograd.grad(((2 * torch.softmax(logits, -1) - 1) * w[2:]).sum(), logits)
    torch.testing.assert_close(grad[0, 2:], ref)


def test_target_head_only_on_groups_with_target_columns():
    """straight_through changes the attack actor's output layer and leaves the detect actor tanh."""
    from uavswarm.maddpg.models import MotionTargetHead, build_actor

    cfg = NetworkConfig(target_head="straight_through")
    attack = build_actor("attack", GROUPS["attack"], cfg)
    detect = build_actor("detect", GROUPS["detect"], cfg)
    assert isinstance(attack.module[1], MotionTargetHead)
    assert isinstance(detect.module[1], torch.nn.Tanh)
    out = attack(make_batch(16))["attack", "action"][..., 2:]
    assert ((out == 1).sum(-1) == 1).all() and ((out == -1).sum(-1) == out.shape[-1] - 1).all()
    with pytest.raises(ConfigError, match="target_head"):
        NetworkConfig(target_head="gumbel")


def test_target_flip_rate_follows_prob_times_eps_and_is_off_in_evaluation():
    """A UAV's choice is re-drawn uniformly with probability prob·eps; deterministic mode leaves it."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from uavswarm.maddpg.config import ExplorationConfig
    from uavswarm.maddpg.exploration import GroupOUNoise, TargetChoiceNoise

    ou = GroupOUNoise(action_specs()["attack"], "attack", ExplorationConfig(eps_init=0.5, eps_end=0.5))
    flip = TargetChoiceNoise("attack", 0.8, ou)
    n, k = 20000, GROUPS["attack"].action_dim - 2
    action = torch.full((n, 3, 2 + k), -1.0)
    action[..., 2] = 1.0  # everyone chooses target 0
    action[..., :2] = 0.25
    td = TensorDict({"attack": TensorDict({"action": action.clone()}, [n, 3])}, [n])
    torch.manual_seed(0)
    out = flip(td.clone())["attack", "action"]
    torch.testing.assert_close(out[..., :2], action[..., :2])
    moved = (out[..., 2:].argmax(-1) != 0).float().mean().item()
    # P(choice changes) = p·eps·(k−1)/k
    expected = 0.8 * 0.5 * (k - 1) / k
    assert abs(moved - expected) < 4 * (expected * (1 - expected) / (3 * n)) ** 0.5
    counts = torch.bincount(out[..., 2:].argmax(-1).flatten(), minlength=k)[1:].float()
    assert (counts / counts.mean() - 1).abs().max() < 0.1  # uniform over the other targets
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(flip(td.clone())["attack", "action"], action)


def test_exploration_policy_gets_flips_only_when_asked():
    from uavswarm.maddpg.config import ExplorationConfig
    from uavswarm.maddpg.exploration import TargetChoiceNoise

    def flips(learner):
        return [m for m in learner.exploration_policy.module if isinstance(m, TargetChoiceNoise)]

    assert flips(make_learner()) == []
    torch.manual_seed(0)
    learner = MADDPGLearner(GROUPS, STATE_DIM, action_specs(), exploration=ExplorationConfig(target_flip=0.3))
    assert [m.group for m in flips(learner)] == ["attack"]


def test_greedy_envs_play_the_first_rows_noise_free_on_a_real_collection():
    """exploration.greedy_envs = 0.25 of 8 battles: rows 0-1 get exactly the deterministic actions
    (no OU noise, no target flip), the other rows are perturbed, and evaluation stays noise-free."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from uavswarm.envs import SwarmEnv
    from uavswarm.maddpg.config import ExplorationConfig

    env = SwarmEnv("train-1", num_envs=8, seed=0)
    torch.manual_seed(0)
    cfg = ExplorationConfig(greedy_envs=0.25, target_flip=1.0, sigma=0.5)
    learner = MADDPGLearner.from_env(env, network=NetworkConfig(target_head="straight_through"), exploration=cfg)
    td = env.reset()
    for _ in range(5):  # a few steps, so the OU process is away from its reset value
        clean = learner.policy(td.clone())
        with set_exploration_type(ExplorationType.RANDOM):
            noisy = learner.exploration_policy(td.clone())
        for group in ("detect", "attack"):
            a, b = clean[group, "action"], noisy[group, "action"]
            torch.testing.assert_close(b[:2], a[:2])
            assert (b[2:] - a[2:]).abs().amax(dim=(-1, -2)).min() > 0
        td = env.step(noisy)["next"]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(learner.exploration_policy(td.clone())["detect", "action"],
                                   learner.policy(td.clone())["detect", "action"])
    with pytest.raises(ConfigError, match="greedy_envs=1.5 is out of range"):
        ExplorationConfig(greedy_envs=1.5)


def test_actor_preact_penalty_adds_lambda_mean_square_of_pre_tanh_motion():
    """loss_actor(λ) − loss_actor(0) = λ·mean(atanh(a_motion)²) per group."""
    base, reg = make_learner(), make_learner(actor_preact_l2=0.1)
    reg.load_state_dict(base.state_dict())
    td = make_batch(32)
    a, b = base.loss(td.clone()), reg.loss(td.clone())
    for g in GROUPS:
        x = td.clone()
        with torch.no_grad():
            motion = base.actors[g](x)[g, "action"][..., :2]
        expected = 0.1 * torch.atanh(motion).pow(2).mean()
        torch.testing.assert_close(b[f"loss_actor_{g}"] - a[f"loss_actor_{g}"], expected, rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(b[f"loss_value_{g}"], a[f"loss_value_{g}"])


# ---------------------------------------------------------------- egocentric geometry


def test_egocentric_features_are_bearing_and_distance_in_the_body_frame():
    from uavswarm.maddpg.models import egocentric_features

    pos = torch.tensor([0.5, 0.5])
    east = torch.tensor([1.0, 0.0])  # heading east
    targets = torch.tensor([[0.75, 0.5], [0.5, 0.75], [0.25, 0.5], [0.5, 0.25]])  # ahead, left, behind, right
    f = egocentric_features(pos, east, targets).view(4, 3)
    expected = torch.tensor([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [-1.0, 0.0, 1.0], [0.0, -1.0, 1.0]])
    torch.testing.assert_close(f, expected, atol=1e-6, rtol=0)
    north = torch.tensor([0.0, 1.0])  # the same targets, heading north: ahead is now "right"
    torch.testing.assert_close(egocentric_features(pos, north, targets).view(4, 3)[0], torch.tensor([0.0, -1.0, 1.0]), atol=1e-6, rtol=0)
    masked = egocentric_features(pos, east, targets, torch.tensor([1.0, 0.0, 1.0, 0.0])).view(4, 3)
    assert (masked[1] == 0).all() and (masked[3] == 0).all()


def test_actor_and_critic_egocentric_features_agree_on_a_real_battle():
    """The actor's features (from its observation) equal the critic head's (from the state)
    for the command post, the airport and every fire unit red has located."""
    from uavswarm.envs import SwarmEnv
    from uavswarm.maddpg.models import EGO_DIM, EgocentricObservation, JointStateAction
    from uavswarm.scenario import N_DETECT, N_UAV

    env = SwarmEnv("train-1", num_envs=8, seed=0)
    td = env.reset()
    for _ in range(150):  # the scripted doctrine flies in until red has located fire units
        td = env.step(td.update(env.scripted_action()))["next"]
        known = env.battle_state.fire_unit_known  # (B, F)
        if known.any() and not known.all():
            break
    assert known.any()
    for group, uavs in (("detect", range(N_DETECT)), ("attack", range(N_DETECT, N_UAV))):
        actor_f = EgocentricObservation()(td[group, "observation"])[..., -EGO_DIM:].unflatten(-1, (5, 3))
        head = JointStateAction(len(uavs), list(uavs))
        critic_f = head(td["state"], td["detect", "observation"][..., :2])[..., -EGO_DIM:].unflatten(-1, (5, 3))
        mask = torch.cat((torch.ones_like(known[:, :2]), known), -1)[:, None, :, None].expand_as(actor_f)
        torch.testing.assert_close(actor_f[mask], critic_f[mask], atol=1e-5, rtol=1e-5)
        assert (actor_f[~mask] == 0).all()


def test_egocentric_learner_builds_from_the_env_and_trains_a_step():
    from torchrl.envs.utils import step_mdp

    from uavswarm.envs import SwarmEnv
    from uavswarm.maddpg.models import EGO_DIM, EgocentricObservation

    env = SwarmEnv("train-1", num_envs=16, seed=0)
    torch.manual_seed(0)
    learner = MADDPGLearner.from_env(env, network=NetworkConfig(egocentric=True, target_head="straight_through"))
    assert isinstance(learner.actors["attack"].module[0], EgocentricObservation)
    td = learner.policy(env.reset())
    assert td["attack", "action"].shape[-1] == GROUPS_ENV_ATTACK_ACTION
    batch = env.step(td)
    nxt = learner.policy(step_mdp(batch).clone())
    batch.set("next", batch["next"].update(nxt.select(*[(g, "action") for g in ("detect", "attack")])))
    out = learner.update(batch)
    assert torch.isfinite(out["loss"])
    critic_in = learner.critics["attack"][0](batch.clone())["attack", "critic_input"]
    assert critic_in.shape[-1] == env.observation_spec["state"].shape[-1] + 4 * 2 + 3 * 8 + EGO_DIM


GROUPS_ENV_ATTACK_ACTION = 8
