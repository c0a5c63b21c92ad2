"""A scripted red doctrine: the reference showing that the battle can be won.

It uses only what red may know (own poses, the shared picture of located fire units, the
command post position) and follows the doctrine the paper describes in §3.1: the detect UAVs
fly ahead at full speed towards the command post to draw the guidance radars out (and the SAMs
onto themselves); the attack UAVs follow ``lag`` km behind the lead detect UAV, turn on the
nearest located, emitting fire unit and fire ARMs at it inside the shooting range; with no
located radar left they press on to the command post and fire ATGs at it. It is a baseline for
evaluation and a test of the environment, not a learned policy.
"""

from __future__ import annotations

import torch

from uavswarm.scenario.config import N_DETECT, N_FIRE_UNITS
from uavswarm.scenario.kinematics import wrap_angle
from uavswarm.scenario.state import BattleConstants, BattleState

__all__ = ["scripted_policy"]


def _steer(heading: torch.Tensor, pos: torch.Tensor, goal: torch.Tensor, gain: float) -> torch.Tensor:
    to_goal = goal - pos
    desired = torch.atan2(to_goal[..., 1], to_goal[..., 0])
    return (wrap_angle(desired - heading) / gain).clamp(-1.0, 1.0)


def scripted_policy(
    state: BattleState, const: BattleConstants, lag: float = 25.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Actions of the scripted red doctrine for ``B`` battles.

    Args:
        state: the battle state (only red-knowable fields are read).
        const: the battle constants.
        lag: km the attack UAVs stay behind the lead detect UAV until a radar is located.

    Returns:
        ``turn (B, U)``, ``accel (B, U)`` in ``[-1, 1]`` and ``target_choice (B, A)`` int64.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> turn, accel, choice = scripted_policy(initial_state(const, 2), const)
        >>> turn.shape, choice.shape
        (torch.Size([2, 7]), torch.Size([2, 3]))
    """
    cfg = const.cfg
    gain = cfg.max_turn_rate * cfg.dt
    pos, heading = state.uav_pos, state.uav_heading  # (B, U, 2), (B, U)
    cp = state.command_post_pos.unsqueeze(1)  # (B, 1, 2)
    turn = _steer(heading, pos, cp, gain)
    accel = torch.ones_like(turn)

    attack_pos = pos[:, N_DETECT:]  # (B, A, 2)
    threat = state.fire_unit_known & ~state.radar_destroyed  # (B, F)
    d_fu = (attack_pos.unsqueeze(2) - state.fire_unit_pos.unsqueeze(1)).pow(2).sum(-1).sqrt()  # (B, A, F)
    d_fu = torch.where(threat.unsqueeze(1), d_fu, float("inf"))
    nearest = d_fu.argmin(-1)  # (B, A)
    d_nearest = d_fu.gather(-1, nearest.unsqueeze(-1)).squeeze(-1)
    has_threat = threat.any(-1, keepdim=True)  # (B, 1)
    has_arm = state.arm_left > 0
    hunt = has_threat & has_arm  # (B, A)
    fu_goal = state.fire_unit_pos.gather(1, nearest.unsqueeze(-1).expand(*nearest.shape, 2))  # (B, A, 2)
    goal = torch.where(hunt.unsqueeze(-1), fu_goal, cp.expand_as(attack_pos))
    turn[:, N_DETECT:] = _steer(heading[:, N_DETECT:], attack_pos, goal, gain)

    # Hang back behind the lead detect UAV while blue's radars are still silent.
    d_cp = (pos - cp).pow(2).sum(-1).sqrt()  # (B, U)
    detect_alive = state.uav_alive[:, :N_DETECT]
    lead = torch.where(detect_alive, d_cp[:, :N_DETECT], float("inf")).amin(-1, keepdim=True)  # (B, 1)
    unexplored = ~(state.fire_unit_known | state.radar_destroyed).all(-1, keepdim=True)
    too_close = (d_cp[:, N_DETECT:] < lead + lag) & detect_alive.any(-1, keepdim=True) & ~has_threat & unexplored
    accel[:, N_DETECT:] = torch.where(too_close, -1.0, 1.0)

    in_range = d_nearest <= cfg.shoot_range
    choice = torch.zeros_like(nearest)
    choice = torch.where(hunt & in_range, nearest + 1, choice)
    cp_in_range = d_cp[:, N_DETECT:] <= cfg.shoot_range
    choice = torch.where(~(hunt & in_range) & cp_in_range & (state.atg_left > 0), N_FIRE_UNITS + 1, choice)
    return turn, accel, choice
