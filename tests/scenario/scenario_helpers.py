"""Helpers for the scenario tests: states built directly, uniforms set by hand.

(A plain module, not ``conftest``, so that ``import`` finds it unambiguously whatever other
test folders are collected; the ``const`` fixture lives in ``conftest.py``.)
"""

import torch

from uavswarm.scenario import battle_step, initial_state, n_random, random_layout


def make_state(const, batch=1, **fields):
    """A fresh state of ``batch`` battles with some fields replaced (tensors broadcast to batch)."""
    state = initial_state(const, batch)
    for key, value in fields.items():
        current = getattr(state, key)
        value = torch.as_tensor(value, dtype=current.dtype).expand_as(current).clone()
        setattr(state, key, value)
    return state


def uniforms(const, batch=1, fill=0.5, **cols):
    """A ``(batch, n_random)`` uniform tensor, ``fill`` everywhere and given values per use."""
    u = torch.full((batch, n_random(const)), fill)
    layout = random_layout(const)
    for key, value in cols.items():
        u[:, layout[key]] = torch.as_tensor(value, dtype=torch.float32)
    return u


def step(state, const, turn=0.0, accel=0.0, choice=0, u=None, **kwargs):
    b = state.batch_size[0]
    turn = torch.as_tensor(turn, dtype=torch.float32).expand(b, 7).clone()
    accel = torch.as_tensor(accel, dtype=torch.float32).expand(b, 7).clone()
    choice = torch.as_tensor(choice, dtype=torch.long).expand(b, 3).clone()
    if u is None:
        u = uniforms(const, b)
    return battle_step(state, const, turn, accel, choice, u, **kwargs)


def far_red(const, batch=1):
    """UAV positions far (> 100 km) from every blue object, facing east."""
    pos = torch.tensor([[20.0, 20.0 + 5 * i] for i in range(7)])
    return pos.expand(batch, 7, 2).clone()
