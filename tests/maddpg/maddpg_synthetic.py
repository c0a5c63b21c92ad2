"""Synthetic joint transitions with the env contract's keys and shapes (docs/interfaces.md)."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from uavswarm.maddpg.models import GroupSpec

GROUPS = {"detect": GroupSpec(4, 10, 2), "attack": GroupSpec(3, 12, 6)}
STATE_DIM = 20


def make_batch(batch: int = 32, seed: int = 0, groups=GROUPS, state_dim: int = STATE_DIM) -> TensorDict:
    """A random joint minibatch: root obs/action/state, and reward/done/terminated under next."""
    g = torch.Generator().manual_seed(seed)

    def group_td(spec: GroupSpec, nxt: bool) -> TensorDict:
        n = spec.n_agents
        d = {
            "observation": torch.randn(batch, n, spec.obs_dim, generator=g),
            "alive": torch.ones(batch, n, 1, dtype=torch.bool),
        }
        if nxt:
            d["reward"] = torch.randn(batch, n, 1, generator=g)
            d["done"] = torch.zeros(batch, n, 1, dtype=torch.bool)
            d["terminated"] = torch.zeros(batch, n, 1, dtype=torch.bool)
        else:
            d["action"] = torch.rand(batch, n, spec.action_dim, generator=g) * 2 - 1
        return TensorDict(d, [batch, n])

    nxt = TensorDict(
        {"state": torch.randn(batch, state_dim, generator=g), **{k: group_td(s, True) for k, s in groups.items()}},
        [batch],
    )
    return TensorDict(
        {"state": torch.randn(batch, state_dim, generator=g), **{k: group_td(s, False) for k, s in groups.items()}, "next": nxt},
        [batch],
    )


def action_specs(groups=GROUPS):
    return {k: Bounded(-1, 1, (s.n_agents, s.action_dim)) for k, s in groups.items()}

