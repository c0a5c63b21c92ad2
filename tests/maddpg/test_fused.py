"""The fused MADDPG loss against the reference path through the DDPGLoss modules.

The fused path (``uavswarm.maddpg.fused``) must be the same function as the reference: the
same losses, TD errors and gradients to float rounding (``atol = 1e-6`` relative to values of
order 1; most configurations agree bit for bit), for every network option, with the module's
own and with functional parameters, and after optimiser steps and checkpoint loads. These
tests also pin the per-UAV termination at death and the batched ``MultiAgentMLP``.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from tests.maddpg.maddpg_synthetic import GROUPS, STATE_DIM, action_specs, make_batch
from torchrl.modules import MultiAgentMLP

from uavswarm.maddpg.config import MADDPGConfig, NetworkConfig, load_recipe
from uavswarm.maddpg.fused import FusedMADDPGLoss, mask_dead_next_value, masked_mean
from uavswarm.maddpg.learner import MADDPGLearner
from uavswarm.maddpg.losses import MADDPGLoss
from uavswarm.maddpg.models import BatchedMultiAgentMLP, build_actor, build_critic
from uavswarm.maddpg.nstep import STEPS_KEY

TOL = dict(rtol=1e-5, atol=1e-6)


def make_learner(seed: int = 0, network: NetworkConfig | None = None, **cfg) -> MADDPGLearner:
    torch.manual_seed(seed)
    return MADDPGLearner(GROUPS, STATE_DIM, action_specs(), maddpg=MADDPGConfig(**cfg), network=network)


def rich_batch(batch: int = 32, seed: int = 0) -> TensorDict:
    """A synthetic minibatch with dead UAVs, deaths at s', terminations, k-step counts and IS weights."""
    td = make_batch(batch, seed)
    g = torch.Generator().manual_seed(seed + 100)
    for group, spec in GROUPS.items():
        n = spec.n_agents
        alive = torch.rand(batch, n, 1, generator=g) > 0.2
        td[group, "alive"] = alive
        td["next", group, "alive"] = alive & (torch.rand(batch, n, 1, generator=g) > 0.2)
        terminated = (torch.rand(batch, 1, 1, generator=g) > 0.8).expand(batch, n, 1).clone()
        td["next", group, "terminated"] = terminated
        td["next", group, "done"] = terminated.clone()
        td[group, STEPS_KEY] = torch.randint(1, 17, (batch, 1, 1), generator=g).expand(batch, n, 1).clone()
    td["priority_weight"] = torch.rand(batch, generator=g) + 0.5
    return td


def both_paths(learner: MADDPGLearner, td: TensorDict, params=None):
    """(fused, reference) outputs, batches and gradients w.r.t. the learner's parameters."""
    loss = learner.loss_module
    fused = loss.fused_loss
    assert isinstance(fused, FusedMADDPGLoss)
    leaves = list(learner.params().values(True, True))
    results = []
    for use_fused in (True, False):
        loss.fused_loss = fused if use_fused else None
        batch = td.clone()
        torch.manual_seed(7)  # the same target-smoothing noise on both paths
        out = loss(batch, params=params)
        grads = torch.autograd.grad(out["loss"], leaves, allow_unused=True)
        results.append((out.detach(), batch, grads))
    loss.fused_loss = fused
    return results


def assert_same(fused, reference):
    (out_f, batch_f, grads_f), (out_r, batch_r, grads_r) = fused, reference
    assert set(out_f.keys()) == set(out_r.keys())
    for key in out_r.keys():
        torch.testing.assert_close(out_f[key], out_r[key], **TOL)
    torch.testing.assert_close(batch_f["td_error"], batch_r["td_error"], **TOL)
    for group in GROUPS:
        torch.testing.assert_close(batch_f[group, "td_error"], batch_r[group, "td_error"], **TOL)
    for gf, gr in zip(grads_f, grads_r):
        assert (gf is None) == (gr is None)
        if gr is not None:
            torch.testing.assert_close(gf, gr, **TOL)


NETWORKS = {
    "paper": NetworkConfig(),
    "twin critics": NetworkConfig(num_critics=2),
    "straight-through head": NetworkConfig(target_head="straight_through"),
    "shared parameters": NetworkConfig(share_actor_params=True, share_critic_params=True, num_critics=2),
    "other widths": NetworkConfig(hidden=(16, 8)),
}
OPTIONS = {
    "paper": {},
    "TD3 smoothing + pre-activation penalty": dict(target_noise=0.2, actor_preact_l2=0.01),
    "l1, mean priorities": dict(loss_function="smooth_l1", td_error_reduction="mean"),
}


@pytest.mark.parametrize("net", list(NETWORKS))
@pytest.mark.parametrize("opt", list(OPTIONS))
def test_fused_equals_reference(net, opt):
    """Every network option and loss option: the same losses, |δ| and gradients on both paths."""
    learner = make_learner(network=NETWORKS[net], **OPTIONS[opt])
    assert_same(*both_paths(learner, rich_batch()))


def test_fused_equals_reference_with_functional_params():
    """Adapted (non-leaf) parameters ξ' of the meta-trainer: same losses and gradients on both paths."""
    learner = make_learner(network=NetworkConfig(num_critics=2))
    base = learner.params().apply(lambda p: p.detach().clone().requires_grad_(True))
    adapted = base.apply(lambda p: p - 0.05 * torch.ones_like(p))
    fused = learner.loss_module.fused_loss
    results = []
    for path in (fused, None):
        learner.loss_module.fused_loss = path
        out = learner.loss(rich_batch(), params=adapted)
        results.append((out.detach(), torch.autograd.grad(out["loss"], list(base.values(True, True)))))
    learner.loss_module.fused_loss = fused
    (out_f, grads_f), (out_r, grads_r) = results
    assert not torch.allclose(out_f["loss"], learner.loss(rich_batch())["loss"])  # ξ' is not ξ
    for key in out_r.keys():
        torch.testing.assert_close(out_f[key], out_r[key], **TOL)
    for gf, gr in zip(grads_f, grads_r):
        torch.testing.assert_close(gf, gr, **TOL)


def test_fused_follows_updates_and_loads():
    """After optimiser steps, soft updates and a checkpoint load the fused path still reads the live parameters."""
    learner = make_learner(network=NetworkConfig(num_critics=2))
    other = make_learner(seed=3, network=NetworkConfig(num_critics=2))
    for _ in range(5):
        learner.update(rich_batch(seed=1))
    assert_same(*both_paths(learner, rich_batch(seed=2)))
    learner.load_full_state_dict(other.full_state_dict())
    assert_same(*both_paths(learner, rich_batch(seed=2)))
    ref = other.loss(rich_batch(seed=2))
    torch.testing.assert_close(learner.loss(rich_batch(seed=2))["loss"], ref["loss"], **TOL)


def test_fused_equals_reference_on_the_default_recipe():
    """The default recipe's networks (egocentric, twin, straight-through, 16-step) on real SwarmEnv transitions."""
    from uavswarm.maddpg.trainer import MADDPGTrainer

    recipe = load_recipe("recipes/maddpg_rper_forget_ego_gated.toml")
    recipe = recipe.replace(train=recipe.train.replace(
        num_envs=4, frames_per_batch=256, eval_every=0, revert_margin=None, gate_actor_lr=None, progress_bar=False))
    trainer = MADDPGTrainer(recipe)
    trainer.collect()
    batch = trainer.replay_buffer.sample()
    assert (batch["detect", STEPS_KEY] > 1).any() and "priority_weight" in batch.keys()
    assert_same(*both_paths(trainer.learner, batch))


def test_update_is_the_same_step_on_both_paths():
    """Ten updates on both paths leave the same parameters (fused Adam's rounding aside)."""
    a, b = make_learner(network=NetworkConfig(num_critics=2)), make_learner(network=NetworkConfig(num_critics=2))
    b.loss_module.fused_loss = None
    for seed in range(10):
        a.update(rich_batch(seed=seed))
        b.update(rich_batch(seed=seed))
    for (key, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        torch.testing.assert_close(pa, pb, rtol=1e-4, atol=1e-5, msg=key)


def test_networks_the_fused_path_does_not_know_run_the_reference():
    """A critic that is not build_critic's keeps the reference path (and still trains); fused=False forces it."""

    class Concat(torch.nn.Module):
        def forward(self, state, detect, attack):
            x = torch.cat([state, detect.flatten(-2), attack.flatten(-2)], -1)
            return x.unsqueeze(-2).expand(*x.shape[:-1], detect.shape[-2], x.shape[-1])

    torch.manual_seed(0)
    actors = {g: build_actor(g, s) for g, s in GROUPS.items()}
    critics = {g: build_critic(g, GROUPS, STATE_DIM) for g in GROUPS}
    dim = STATE_DIM + sum(s.n_agents * s.action_dim for s in GROUPS.values())
    critics["detect"] = TensorDictSequential(
        TensorDictModule(Concat(), ["state", ("detect", "action"), ("attack", "action")], [("detect", "x")]),
        TensorDictModule(torch.nn.Linear(dim, 1), [("detect", "x")], [("detect", "state_action_value")]),
    )
    loss = MADDPGLoss(actors, critics)
    assert loss.fused_loss is None
    assert torch.isfinite(loss(make_batch())["loss"])
    plain = MADDPGLoss({g: build_actor(g, s) for g, s in GROUPS.items()},
                       {g: build_critic(g, GROUPS, STATE_DIM) for g in GROUPS}, fused=False)
    assert plain.fused_loss is None


@pytest.mark.parametrize("fused", [True, False])
def test_death_is_terminal_for_the_uav_that_dies(fused):
    """A UAV alive at s and destroyed at s' (battle going on) gets y_i = r_i: no bootstrap from Q'_i."""
    learner = make_learner()
    if not fused:
        learner.loss_module.fused_loss = None
    td = make_batch(8)
    td["next", "detect", "alive"] = torch.ones(8, 4, 1, dtype=torch.bool)
    td["next", "detect", "alive"][:, 1] = False  # detect UAV 1 dies in every transition
    td["next", "attack", "alive"] = torch.ones(8, 3, 1, dtype=torch.bool)
    with torch.no_grad():
        learner.loss_module.group_losses["detect"].target_value_network_params.apply(lambda t: t.data.add_(0.3))
    learner.loss(td)
    detect = learner.loss_module.group_losses["detect"]
    q = detect.value_network(td.select(*detect.value_network.in_keys).clone())["detect", "state_action_value"]
    reward = td["next", "detect", "reward"]
    # |δ| of the dying UAV is |Q_1(s, a) - r_1| exactly; a living one's is not
    torch.testing.assert_close(td["detect", "td_error"][:, 1], (q[:, 1] - reward[:, 1]).abs(), **TOL)
    assert not torch.allclose(td["detect", "td_error"][:, 0], (q[:, 0] - reward[:, 0]).abs(), atol=1e-3)


def test_masked_mean_and_dead_next_value():
    """masked_mean is TorchRL's masked/weighted mean, 0 (not NaN) with no valid UAV; dead UAVs' Q' is selected away."""
    loss = torch.tensor([[1.0, 3.0], [5.0, float("nan")]])
    mask = torch.tensor([[True, True], [True, False]])
    w = torch.tensor([[1.0, 1.0], [2.0, 2.0]])
    assert masked_mean(loss, mask, None) == 3.0
    assert masked_mean(loss, mask, w) == (1 + 3 + 10) / 4
    assert masked_mean(loss, torch.zeros_like(mask), w) == 0.0
    assert masked_mean(loss[:1], None, None) == 2.0
    q = torch.tensor([[[float("inf")], [2.0]]])
    assert mask_dead_next_value(q, torch.tensor([[[False], [True]]])).flatten().tolist() == [0.0, 2.0]


@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("lead", [(), (5,), (2, 3), (0,)])
def test_batched_multiagent_mlp_is_torchrl_mlp(shared, lead):
    """BatchedMultiAgentMLP gives TorchRL MultiAgentMLP's outputs and gradients with the same state-dict keys."""
    torch.manual_seed(0)
    kw = dict(n_agent_inputs=6, n_agent_outputs=3, n_agents=4, centralized=False, share_params=shared, num_cells=[8, 8])
    ours = BatchedMultiAgentMLP(**kw)
    torch.manual_seed(0)
    theirs = MultiAgentMLP(**kw)
    assert list(ours.state_dict()) == list(theirs.state_dict())
    theirs.load_state_dict(ours.state_dict())
    x = torch.randn(*lead, 4, 6)
    torch.testing.assert_close(ours(x), theirs(x), **TOL)
    if x.numel():
        ours(x).square().sum().backward()
        theirs(x).square().sum().backward()
        for p, q in zip(ours.parameters(), theirs.parameters()):
            torch.testing.assert_close(p.grad, q.grad, **TOL)
    with pytest.raises(ValueError, match="shape"):
        ours(torch.randn(2, 3, 6))


def test_groups_with_different_options_take_the_reference_path():
    """The fused math assumes one set of loss options for every group; when a group's differs
    the loss returns the reference path's result instead."""
    learner = make_learner(network=NetworkConfig(num_critics=2), actor_preact_l2=0.01)
    learner.loss_module.group_losses["attack"].actor_preact_l2 = 0.5
    assert not learner.loss_module.fused_loss.uniform()
    fused, reference = both_paths(learner, rich_batch())
    for key in reference[0].keys():
        assert torch.equal(fused[0][key], reference[0][key]), key


def test_target_critics_are_seated_in_the_stacked_bank():
    """The banked target critics are views of one stacked tensor per layer, so soft updates and
    loads (in place) reach the fused path without a copy; a soft update made before the first
    fused call (its leaves taken before the re-seating) is not lost."""
    learner = make_learner(network=NetworkConfig(num_critics=2))
    learner.loss_module.update_targets()  # keeps the target leaves before any fused call
    learner.update(rich_batch(seed=1))  # first fused call: the targets are re-seated
    fused = learner.loss_module.fused_loss
    stacked = fused._own["target_critic_prepared"]
    group = learner.loss_module.group_losses["detect"]
    first_w = next(v for k, v in group.target_value_network_params.items(True, True) if k[-1] == "weight")
    assert first_w.untyped_storage().data_ptr() == stacked[0][0].untyped_storage().data_ptr()
    before = stacked[0][0].clone()
    for _ in range(3):
        learner.update(rich_batch(seed=2))  # each soft update moves the stack
    assert not torch.equal(before, stacked[0][0])
    assert_same(*both_paths(learner, rich_batch(seed=3)))


def test_straight_through_head_without_gradient_is_the_same_function():
    """Under no_grad (targets, collection, evaluation) the head skips the softmax its forward
    value never depends on: bit for bit the output with autograd on."""
    from uavswarm.maddpg.models import MotionTargetHead

    head = MotionTargetHead(2)
    x = torch.randn(500, 3, 8, generator=torch.Generator().manual_seed(0)) * 3
    with torch.no_grad():
        fast = head(x)
    slow = head(x.clone().requires_grad_(True))
    assert slow.requires_grad and torch.equal(fast, slow.detach())
