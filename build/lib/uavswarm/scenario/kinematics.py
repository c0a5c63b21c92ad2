"""UAV kinematics of eq. 8–9: a unicycle with speed, turn-rate, acceleration and map limits.

The first stage of :func:`uavswarm.scenario.battle_step`: normalized actions in ``[-1, 1]``
become angular velocity ``ϖ = a_0·ϖ_max`` and acceleration ``u = a_1·u_max``; heading and speed
are integrated first and the position moves with the new values (semi-implicit Euler over
``dt``). Eq. 9's box ``0 ≤ x, y ≤ map_size`` and ``v_min ≤ v ≤ v_max`` are enforced by clamping;
the heading range is the circle, kept in ``[-π, π)``. Destroyed UAVs do not move.
"""

from __future__ import annotations

import math

import torch

from uavswarm.scenario.ops import stack_last

__all__ = ["move_uavs", "wrap_angle"]


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """``angle`` wrapped into ``[-π, π)``.

    Examples:
        >>> round(wrap_angle(torch.tensor(3 * math.pi / 2)).item(), 4)
        -1.5708
    """
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def move_uavs(
    pos: torch.Tensor,
    heading: torch.Tensor,
    speed: torch.Tensor,
    alive: torch.Tensor,
    turn: torch.Tensor,
    accel: torch.Tensor,
    *,
    dt: float,
    max_turn_rate: float,
    max_accel: float,
    v_min: float,
    v_max: float,
    map_size: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One step of eq. 8 under the limits of eq. 9.

    Args:
        pos: ``(B, U, 2)`` km.
        heading: ``(B, U)`` rad.
        speed: ``(B, U)`` km/s.
        alive: ``(B, U)`` bool; dead UAVs keep their pose.
        turn: ``(B, U)`` normalized angular velocity, clipped to ``[-1, 1]``.
        accel: ``(B, U)`` normalized acceleration, clipped to ``[-1, 1]``.
        dt, max_turn_rate, max_accel, v_min, v_max, map_size: see
            :class:`~uavswarm.scenario.ScenarioConfig`.

    Returns:
        new ``pos (B, U, 2)``, ``heading (B, U)``, ``speed (B, U)``.

    Examples:
        >>> p, h, v = move_uavs(torch.zeros(1, 1, 2) + 10, torch.zeros(1, 1), torch.full((1, 1), 0.2),
        ...     torch.ones(1, 1, dtype=torch.bool), torch.zeros(1, 1), torch.zeros(1, 1), dt=10.0,
        ...     max_turn_rate=0.04, max_accel=0.005, v_min=0.1, v_max=0.25, map_size=240.0)
        >>> p.tolist()
        [[[12.0, 10.0]]]
    """
    new_heading = wrap_angle(heading + turn.clamp(-1.0, 1.0) * (max_turn_rate * dt))
    new_speed = (speed + accel.clamp(-1.0, 1.0) * (max_accel * dt)).clamp(v_min, v_max)
    travel = new_speed * dt  # (B, U); the products at (B, U) size, then stacked (no broadcast)
    step = stack_last((travel * new_heading.cos(), travel * new_heading.sin()))
    new_pos = (pos + step).clamp(0.0, map_size)  # (B, U, 2)
    keep = ~alive
    new_pos = torch.where(keep.unsqueeze(-1), pos, new_pos)  # (B, U, 2)
    new_heading = torch.where(keep, heading, new_heading)
    new_speed = torch.where(keep, speed, new_speed)
    return new_pos, new_heading, new_speed
