"""Actors, centralized critics and MADDPG losses on synthetic contract-shaped batches."""

from __future__ import annotations

import pytest
import torch
from tests.maddpg.maddpg_synthetic import GROUPS, STATE_DIM, action_specs, make_batch

from uavswarm.maddpg.config import MADDPGConfig
from uavswarm.maddpg.learner import MADDPGLearner
from uavswarm.maddpg.models import GroupSpec, build_actor, build_critic


def make_learner(seed: int = 0, **cfg) -> MADDPGLearner:
    torch.manual_seed(seed)
    return MADDPGLearner(GROUPS, STATE_DIM, action_specs(), maddpg=MADDPGConfig(**cfg))


def test_actor_shapes_and_box():
    """Actors read only their group's observation and emit actions inside [-1, 1]."""
    actor = build_actor("attack", GroupSpec(3, 12, 6))
    assert actor.in_keys == [("attack", "observation")]
    td = make_batch(64)
    out = actor(td.select(("attack", "observation")))
    action = out["attack", "action"]
    assert action.shape == (64, 3, 6)
    assert action.abs().max() <= 1.0
    # Different UAVs have different networks (share_params=False): same input, different output.
    same_obs = torch.randn(1, 1, 12).expand(1, 3, 12)
    a = actor.module(same_obs)
    assert not torch.allclose(a[0, 0], a[0, 1])


def test_critic_sees_all_uavs_actions():
    """dQ_detect / d(attack actions) and dQ_attack / d(detect actions) are non-zero (eq. 10)."""
    torch.manual_seed(0)
    critics = {g: build_critic(g, GROUPS, STATE_DIM) for g in GROUPS}
    td = make_batch(8)
    for g, other in (("detect", "attack"), ("attack", "detect")):
        x = td.clone()
        other_action = x[other, "action"].clone().requires_grad_(True)
        x[other, "action"] = other_action
        q = critics[g](x)[g, "state_action_value"]  # (B, n_g, 1)
        (grad,) = torch.autograd.grad(q.sum(), other_action)
        assert grad.abs().sum() > 0
        # every attack/detect UAV's action column matters to this group's critic
        assert (grad.abs().sum(dim=(0, 2)) > 0).all()


def test_losses_finite_and_decreasing_on_fixed_batch():
    """On one fixed batch, the critic loss falls by >10x and the actor loss (−Q) falls."""
    learner = make_learner()
    fixed = make_batch(64)
    first = learner.update(fixed.clone())
    for _ in range(150):
        last = learner.update(fixed.clone())
    for key in ("loss_value", "loss_actor", "loss"):
        assert torch.isfinite(last[key])
    assert last["loss_value"] < first["loss_value"] / 10
    assert last["loss_actor"] < first["loss_actor"]


def test_target_networks_move_by_tau():
    """After one update, every target tensor equals (1-τ)·old_target + τ·new_online."""
    tau = 0.01
    learner = make_learner(tau=tau)
    for g, loss in learner.loss_module.group_losses.items():
        # Make targets differ from online params so the check is not trivially satisfied.
        loss.target_actor_network_params.apply(lambda t: t.data.add_(0.5))
        loss.target_value_network_params.apply(lambda t: t.data.add_(-0.5))
    old = {
        g: (l.target_actor_network_params.clone(), l.target_value_network_params.clone())
        for g, l in learner.loss_module.group_losses.items()
    }
    learner.update(make_batch())
    for g, loss in learner.loss_module.group_losses.items():
        for new_target, old_target, online in (
            (loss.target_actor_network_params, old[g][0], loss.actor_network_params),
            (loss.target_value_network_params, old[g][1], loss.value_network_params),
        ):
            expected = old_target.data * (1 - tau) + online.data * tau
            for key, value in new_target.items(True, True):
                torch.testing.assert_close(value.data, expected[key], rtol=0, atol=1e-6)


def test_critic_target_uses_target_actors_of_all_groups():
    """The detect critic's TD target changes with the attack *target* actor, not the online one."""
    learner = make_learner()
    detect_loss = learner.loss_module.group_losses["detect"]
    attack_loss = learner.loss_module.group_losses["attack"]
    td = make_batch(16)
    base = detect_loss.target_next_value(td.clone())
    # Perturbing the online attack actor leaves the target unchanged...
    with torch.no_grad():
        for p in learner.actors["attack"].parameters():
            p.add_(1.0)
    torch.testing.assert_close(detect_loss.target_next_value(td.clone()), base)
    # ...perturbing the attack target actor changes it.
    attack_loss.target_actor_network_params.apply(lambda t: t.data.add_(1.0))
    assert not torch.allclose(detect_loss.target_next_value(td.clone()), base)


def test_actor_loss_only_trains_own_actor():
    """loss_actor_detect has zero gradient in attack actor and critic params (buffer actions)."""
    learner = make_learner()
    out = learner.loss(make_batch())
    attack_params = list(learner.actors["attack"].parameters()) + list(learner.critics["detect"].parameters())
    # the groups' critics may run as one batched call: keep the graph for the second gradient
    grads = torch.autograd.grad(out["loss_actor_detect"], attack_params, allow_unused=True, retain_graph=True)
    assert all(g is None or g.abs().sum() == 0 for g in grads)
    detect_grads = torch.autograd.grad(out["loss_actor_detect"], list(learner.actors["detect"].parameters()))
    assert sum(g.abs().sum() for g in detect_grads) > 0


def test_functional_params_match_and_differentiate():
    """loss(batch, params=learner.params()) equals loss(batch); adapted params get gradients."""
    learner = make_learner()
    td = make_batch()
    ref = learner.loss(td.clone())
    same = learner.loss(td.clone(), params=learner.params())
    for key in ("loss", "loss_actor", "loss_value"):
        torch.testing.assert_close(same[key], ref[key])
    leaf = learner.params().apply(lambda p: p.detach().clone().requires_grad_(True))
    adapted = leaf.apply(lambda p: p - 0.1 * torch.ones_like(p))  # non-leaf, like ξ - α∇L
    out = learner.loss(td.clone(), params=adapted)
    assert not torch.allclose(out["loss"], ref["loss"])
    out["loss"].backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in leaf.values(True, True))


def test_td_error_is_abs_delta_reduced_per_transition():
    """Root td_error is max over all UAVs of |Q - y|, and per-group td_error is |Q - y| per UAV."""
    learner = make_learner()
    td = make_batch(8)
    learner.loss(td)
    per_uav = torch.cat([td["detect", "td_error"].flatten(1), td["attack", "td_error"].flatten(1)], 1)
    assert (per_uav >= 0).all()
    torch.testing.assert_close(td["td_error"], per_uav.amax(1))
    # recompute |δ| for detect by hand
    loss = learner.loss_module.group_losses["detect"]
    with torch.no_grad():
        q = learner.critics["detect"](td.clone())["detect", "state_action_value"]
        y = td["next", "detect", "reward"] + 0.95 * loss.target_next_value(td)
    torch.testing.assert_close(td["detect", "td_error"], (q - y).abs())


def test_dead_uavs_are_masked():
    """A destroyed UAV's critic error does not enter the loss (mask from (group, "alive"))."""
    learner = make_learner()
    td = make_batch(16)
    td["detect", "alive"][:, 0] = False
    out_masked = learner.loss(td.clone())
    # Changing the dead UAV's reward must not change the loss.
    td2 = td.clone()
    td2["next", "detect", "reward"][:, 0] += 100.0
    out_changed = learner.loss(td2)
    torch.testing.assert_close(out_masked["loss_value_detect"], out_changed["loss_value_detect"])
    td3 = td.clone()
    td3["next", "detect", "reward"][:, 1] += 100.0
    assert learner.loss(td3)["loss_value_detect"] > out_masked["loss_value_detect"] * 10


def test_dead_uavs_do_not_set_priorities():
    """A destroyed UAV's |δ| is 0, so a huge error on it leaves the transition's priority alone."""
    learner = make_learner()
    td = make_batch(16)
    td["detect", "alive"][:, 0] = False
    a = td.clone()
    learner.loss(a)
    assert (a["detect", "td_error"][:, 0] == 0).all()
    b = td.clone()
    b["next", "detect", "reward"][:, 0] += 1e4
    learner.loss(b)
    torch.testing.assert_close(b["td_error"], a["td_error"])
    c = td.clone()
    c["next", "detect", "reward"][:, 1] += 1e4
    learner.loss(c)
    assert (c["td_error"] > 1e3).all()


def test_priority_weights_scale_losses():
    """With a root priority_weight, loss_value is the weighted mean of per-UAV errors."""
    learner = make_learner()
    td = make_batch(16)
    w = torch.zeros(16)
    w[:8] = 1.0
    out_w = learner.loss(td.clone().set("priority_weight", w))
    out_half = learner.loss(td[:8].clone())
    torch.testing.assert_close(out_w["loss_value"], out_half["loss_value"])
    with pytest.raises(ValueError):
        from uavswarm.maddpg.losses import MADDPGLoss

        MADDPGLoss(dict(learner.actors), dict(learner.critics), td_error_reduction="median")
