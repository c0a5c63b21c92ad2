"""The meta layer composes with TorchRL: a DDPGLoss is meta-trained directly through its own parameters."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate

from uavswarm.meta import MetaTrainer, adapt, params_of


class _QNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.mlp = MLP(in_features=4, out_features=1, num_cells=[8])

    def forward(self, observation, action):
        return self.mlp(torch.cat([observation, action], -1))


def _ddpg():
    torch.manual_seed(0)
    actor = TensorDictModule(
        nn.Sequential(MLP(in_features=3, out_features=1, num_cells=[8]), nn.Tanh()),
        in_keys=["observation"],
        out_keys=["action"],
    )
    critic = ValueOperator(_QNet(), in_keys=["observation", "action"], out_keys=["state_action_value"])
    loss = DDPGLoss(actor, critic, delay_actor=False, delay_value=True)
    SoftUpdate(loss, tau=0.01)
    return actor, loss


def _batch(seed, B=16):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(B, 3, generator=g),
            "action": torch.rand(B, 1, generator=g) * 2 - 1,
            "next": {
                "observation": torch.randn(B, 3, generator=g),
                "reward": torch.randn(B, 1, generator=g),
                "done": torch.zeros(B, 1, dtype=torch.bool),
                "terminated": torch.zeros(B, 1, dtype=torch.bool),
            },
        },
        [B],
    )


def _leaves(td):
    return {k: v.detach().clone() for k, v in td.items(include_nested=True, leaves_only=True)}


def test_ddpg_loss_adapts_functionally_and_keeps_its_semantics():
    """Adapting a DDPGLoss's params leaves ξ and targets alone; its actor loss never moves the critic."""
    _, loss = _ddpg()
    data = _batch(0)
    xi = params_of(loss)
    before = _leaves(xi)

    def support(params, batch, terms=("loss_actor", "loss_value")):
        with params.to_module(loss):
            out = loss(batch)
        return {k: out[k] for k in terms}

    adapted = adapt(xi, lambda p: support(p, data), lr=0.1)
    assert _leaves(params_of(loss)).keys() >= before.keys()
    assert all(torch.equal(params_of(loss).get(k).detach(), v) for k, v in before.items())
    moved = {k[0] for k, v in before.items() if not torch.equal(adapted.get(k).detach(), v)}
    assert moved == {"actor_network_params", "value_network_params"}  # targets do not adapt
    # TorchRL's DDPGLoss detaches the critic inside the actor loss: that stays true functionally.
    actor_only = adapt(xi, lambda p: support(p, data, ("loss_actor",)), lr=0.1)
    moved = {k[0] for k, v in before.items() if not torch.equal(actor_only.get(k).detach(), v)}
    assert moved == {"actor_network_params"}


@pytest.mark.parametrize("first_order", [False, True])
def test_meta_trainer_on_a_ddpg_loss_updates_the_policy_module(first_order):
    """MetaTrainer(loss_module, ...) steps the actor and critic in place; the actor used for collection moves with it."""
    actor, loss = _ddpg()
    policy_before = [p.detach().clone() for p in actor.parameters()]
    targets_before = _leaves(loss.target_value_network_params)

    def task_loss(params, batch):
        with params.to_module(loss):
            return loss(batch)

    trainer = MetaTrainer(loss, [_batch(1), _batch(2)], task_loss, task_loss, num_tasks=2, inner_lr=0.05, meta_lr=0.05, first_order=first_order)
    metrics = trainer.step()
    assert set(metrics) >= {"W_0", "W_1", "meta_loss", "query_loss_0"}
    assert all(not torch.equal(p.detach(), p0) for p, p0 in zip(actor.parameters(), policy_before))
    assert all(torch.equal(v, targets_before[k]) for k, v in _leaves(loss.target_value_network_params).items())
