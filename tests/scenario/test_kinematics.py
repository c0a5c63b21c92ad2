"""Eq. 8–9: unicycle kinematics under speed, turn-rate, acceleration and map limits."""

import math

import torch

from uavswarm.scenario.kinematics import move_uavs, wrap_angle

KW = dict(dt=10.0, max_turn_rate=0.04, max_accel=0.005, v_min=0.1, v_max=0.25, map_size=240.0)


def _random_move(n=2000, seed=0):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(n, 7, 2, generator=g) * 240
    heading = wrap_angle(torch.rand(n, 7, generator=g) * 10)
    speed = 0.1 + 0.15 * torch.rand(n, 7, generator=g)
    alive = torch.rand(n, 7, generator=g) < 0.8
    turn = torch.rand(n, 7, generator=g) * 6 - 3  # deliberately beyond [-1, 1]
    accel = torch.rand(n, 7, generator=g) * 6 - 3
    return pos, heading, speed, alive, turn, accel


def test_limits_hold_for_any_action():
    """Speed stays in [v_min, v_max], heading in [-π, π), position in the box, |Δφ| ≤ ϖ_max·dt, |Δv| ≤ u_max·dt."""
    pos, heading, speed, alive, turn, accel = _random_move()
    p, h, v = move_uavs(pos, heading, speed, alive, turn, accel, **KW)
    assert (v >= 0.1 - 1e-6).all() and (v <= 0.25 + 1e-6).all()
    assert (h >= -math.pi).all() and (h < math.pi).all()
    assert (p >= 0).all() and (p <= 240).all()
    assert (wrap_angle(h - heading).abs() <= 0.4 + 1e-5).all()
    assert ((v - speed).abs() <= 0.05 + 1e-6).all()
    moved = (p - pos).norm(dim=-1)
    assert (moved <= 0.25 * 10 + 1e-4).all()


def test_unicycle_step_matches_eq8():
    """Interior UAV: heading and speed integrate the actions, then x += v cos φ dt, y += v sin φ dt."""
    pos = torch.tensor([[[100.0, 100.0]]])
    p, h, v = move_uavs(pos, torch.zeros(1, 1), torch.full((1, 1), 0.2), torch.ones(1, 1, dtype=torch.bool),
                        torch.full((1, 1), 0.5), torch.full((1, 1), -0.4), **KW)
    assert torch.allclose(h, torch.tensor([[0.2]]))
    assert torch.allclose(v, torch.tensor([[0.18]]))
    expected = pos + 0.18 * 10 * torch.tensor([math.cos(0.2), math.sin(0.2)])
    assert torch.allclose(p, expected, atol=1e-5)


def test_dead_uavs_do_not_move():
    """A destroyed UAV keeps position, heading and speed whatever its action."""
    pos, heading, speed, alive, turn, accel = _random_move()
    p, h, v = move_uavs(pos, heading, speed, alive, turn, accel, **KW)
    dead = ~alive
    assert torch.equal(p[dead], pos[dead]) and torch.equal(h[dead], heading[dead]) and torch.equal(v[dead], speed[dead])


def test_box_clamps_at_the_edge():
    """A UAV flying out of the map stops on its border (eq. 9's 0 ≤ x ≤ x_max)."""
    pos = torch.tensor([[[239.0, 1.0]]])
    p, _, _ = move_uavs(pos, torch.full((1, 1), -math.pi / 4), torch.full((1, 1), 0.25),
                        torch.ones(1, 1, dtype=torch.bool), torch.zeros(1, 1), torch.zeros(1, 1), **KW)
    assert p[0, 0, 0].item() == 240.0 and p[0, 0, 1].item() == 0.0
