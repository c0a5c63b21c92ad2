"""Rewards of Table 2: episodic, event-based and distance-based terms, each a function.

The team terms (win +10, loss 0, command post +5, airport +3, each radar +2, each detect UAV
lost −0.5, each attack UAV lost −1) are summed per battle and given to every red UAV that was
alive at the start of the step (the swarm is cooperative: one UAV's kill is everyone's gain,
one UAV's loss everyone's cost). The distance term of Table 2 uses ``d_i``, the distance of UAV
``i`` to its nearest fire unit; to *reward closing in* it is used in potential-difference form
``λ·(d_i^{t-1} − d_i^t)`` (positive when approaching, telescoping to ``λ·(d_i^0 − d_i^T)`` over a
battle, so it cannot be farmed by circling). Both distances are taken to the same set of
targets — the fire units not destroyed at the start of the step, or the command post once all
are destroyed — so a kill does not make the nearest distance jump. UAVs dead at the start of a
step get reward 0.
"""

from __future__ import annotations

import torch

from uavswarm.scenario.ops import amin_short, float_mask

__all__ = ["team_event_reward", "shaping_distance", "distance_shaping", "uav_rewards"]


def team_event_reward(
    win: torch.Tensor,
    loss: torch.Tensor,
    command_post_destroyed_now: torch.Tensor,
    airport_destroyed_now: torch.Tensor,
    radars_destroyed_now: torch.Tensor,
    detect_lost_now: torch.Tensor,
    attack_lost_now: torch.Tensor,
    *,
    reward_win: float = 10.0,
    reward_loss: float = 0.0,
    reward_command_post: float = 5.0,
    reward_airport: float = 3.0,
    reward_radar: float = 2.0,
    reward_detect_lost: float = -0.5,
    reward_attack_lost: float = -1.0,
) -> torch.Tensor:
    """The episodic + event-based part of Table 2 for one step, per battle.

    Args:
        win, loss, command_post_destroyed_now, airport_destroyed_now: ``(B,)`` bool events of
            this step (``loss``: the battle ended this step without the command post destroyed).
        radars_destroyed_now, detect_lost_now, attack_lost_now: ``(B,)`` counts of this step.
        reward_*: Table 2 weights.

    Returns:
        ``(B,)`` float32.

    Examples:
        >>> t, f = torch.tensor([True]), torch.tensor([False])
        >>> team_event_reward(t, f, t, f, torch.tensor([1]), torch.tensor([2]), torch.tensor([0])).item()
        16.0
    """
    return (
        reward_win * float_mask(win)
        + reward_loss * float_mask(loss)
        + reward_command_post * float_mask(command_post_destroyed_now)
        + reward_airport * float_mask(airport_destroyed_now)
        + reward_radar * radars_destroyed_now.float()
        + reward_detect_lost * detect_lost_now.float()
        + reward_attack_lost * attack_lost_now.float()
    )


def shaping_distance(
    uav_pos: torch.Tensor,
    fire_unit_pos: torch.Tensor,
    fire_unit_counts: torch.Tensor,
    command_post_pos: torch.Tensor,
    uav_fu_dist: torch.Tensor | None = None,
) -> torch.Tensor:
    """``d_i``: distance of each UAV to the nearest counted fire unit, else to the command post.

    Args:
        uav_pos: ``(B, U, 2)``; fire_unit_pos: ``(B, F, 2)`` (``U`` may be any number of points:
            the step passes the positions before and after the move together).
        fire_unit_counts: ``(B, F)`` bool, the fire units in the target set.
        command_post_pos: ``(B, 2)``, used where no fire unit counts.
        uav_fu_dist: optional precomputed ``(B, U, F)`` UAV-to-fire-unit distances.

    Returns:
        ``(B, U)`` km.

    Examples:
        >>> shaping_distance(torch.zeros(1, 1, 2), torch.tensor([[[3.0, 4.0]]]), torch.tensor([[True]]),
        ...     torch.tensor([[0.0, 1.0]])).item()
        5.0
    """
    if uav_fu_dist is None:
        uav_fu_dist = torch.cdist(uav_pos, fire_unit_pos, compute_mode="donot_use_mm_for_euclid_dist")  # (B, U, F)
    # units outside the target set get a huge distance (cheaper than a broadcast where on CPU);
    # reduced over F in the (B, F, U) layout, where the step stores its distances contiguously
    fu_uav_dist = uav_fu_dist.transpose(1, 2)  # (B, F, U)
    penalty = (~fire_unit_counts).to(fu_uav_dist.dtype).mul_(1e9).unsqueeze(-1)  # (B, F, 1)
    d_fu = amin_short(fu_uav_dist + penalty, 1)
    d_cp = torch.hypot(uav_pos[..., 0] - command_post_pos[:, 0:1], uav_pos[..., 1] - command_post_pos[:, 1:2])  # (B, U)
    return torch.where(fire_unit_counts.any(-1, keepdim=True), d_fu, d_cp)


def distance_shaping(d_before: torch.Tensor, d_after: torch.Tensor, shaping_lambda: float) -> torch.Tensor:
    """Table 2's distance term in potential-difference form, ``λ·(d^{t-1} − d^t)``.

    Examples:
        >>> round(distance_shaping(torch.tensor([10.0]), torch.tensor([7.5]), 0.01).item(), 6)
        0.025
    """
    return shaping_lambda * (d_before - d_after)


def uav_rewards(team: torch.Tensor, shaping: torch.Tensor, alive_before: torch.Tensor) -> torch.Tensor:
    """Per-UAV reward: team term plus own shaping, 0 for UAVs dead at the start of the step.

    Args:
        team: ``(B,)``; shaping: ``(B, U)``; alive_before: ``(B, U)`` bool.

    Returns:
        ``(B, U)`` float32.

    Examples:
        >>> uav_rewards(torch.tensor([2.0]), torch.tensor([[0.1, 0.1]]), torch.tensor([[True, False]])).tolist()
        [[2.0999999046325684, 0.0]]
    """
    return torch.where(alive_before, team.unsqueeze(-1) + shaping, 0.0)
