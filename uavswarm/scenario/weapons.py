"""Weapons: red ARM/ATG shots, blue SAM launches into missile slots, SAMs in flight.

Red (§3.1.3): an attack UAV fires at most one missile per step (and then reloads for
``red_reload_steps`` steps) at the target its action
selects (Table 1's ``M_i``; 0 = hold fire). The shot needs a live UAV, a live target within the
30 km shooting range that red knows (fire units must be located; the command post and airport
are known from the start), and a missile of the right kind: an **ARM** only against an emitting
guidance radar, an **ATG** against any ground target (a located fire unit once the ARMs are
spent, the command post, the airport). A shot destroys its target with probability
``hit_prob × kill_prob``: ``kill_prob_high`` when fired from within ``high_kill_range``
(default 15 km, half the shooting range: the high-kill zone), else ``kill_prob_low``. One
uniform ``u`` per shot decides both: it hits iff ``u < hit_prob`` and destroys iff
``u < hit_prob × kill_prob`` (so every kill is a hit, and a hit kills with ``kill_prob``). Red
missiles are resolved in the step they are fired (ground targets do not move, and at Mach 3 a
30 km flight takes about one 10 s step). Destroying a fire unit destroys its radar.

Blue SAMs fly as point masses pursuing their target at ``sam_speed``; a SAM needs its fire
unit's radar alive and the target inside radar range for guidance, otherwise it
self-destructs; reaching the target it kills with ``sam_kill_prob``; it self-destructs after
``sam_max_flight`` seconds.
"""

from __future__ import annotations

import torch

from uavswarm.scenario.ops import float_mask
from uavswarm.scenario.sensing import vector_length

__all__ = ["red_fire", "shot_hits", "launch_sam_missiles", "advance_sam_missiles"]


def red_fire(
    choice: torch.Tensor,
    attack_pos: torch.Tensor,
    attack_alive: torch.Tensor,
    arm_left: torch.Tensor,
    atg_left: torch.Tensor,
    reload: torch.Tensor,
    fire_unit_pos: torch.Tensor,
    fire_unit_known: torch.Tensor,
    radar_on: torch.Tensor,
    radar_destroyed: torch.Tensor,
    command_post_pos: torch.Tensor,
    airport_pos: torch.Tensor,
    command_post_destroyed: torch.Tensor,
    airport_destroyed: torch.Tensor,
    u: torch.Tensor,
    *,
    shoot_range: float,
    high_kill_range: float,
    hit_prob: float,
    kill_prob_high: float,
    kill_prob_low: float,
    reload_steps: int = 0,
) -> dict[str, torch.Tensor]:
    """Resolve the attack UAVs' shots of one step.

    Args:
        choice: ``(B, A)`` int64 target numbers, index into ``TARGET_NAMES``
            (0 hold, 1–3 fire units, 4 command post, 5 airport).
        attack_pos: ``(B, A, 2)`` km; attack_alive: ``(B, A)`` bool.
        arm_left, atg_left: ``(B, A)`` int64 missiles left.
        reload: ``(B, A)`` int64 steps until the UAV may launch again (0 = ready).
        fire_unit_pos: ``(B, F, 2)``; fire_unit_known, radar_on, radar_destroyed: ``(B, F)`` bool.
        command_post_pos, airport_pos: ``(B, 2)``; command_post_destroyed, airport_destroyed: ``(B,)``.
        u: ``(B, A)`` uniforms in ``[0, 1)`` deciding the outcome of each shot.
        shoot_range, high_kill_range, hit_prob, kill_prob_high, kill_prob_low: see
            :class:`~uavswarm.scenario.ScenarioConfig`.
        reload_steps: steps a UAV must wait after a launch (``red_reload_steps``).

    Returns:
        dict with ``radar_destroyed (B, F)``, ``command_post_destroyed (B,)``,
        ``airport_destroyed (B,)``, ``arm_left``, ``atg_left``, ``reload`` ``(B, A)``, ``fired (B, A)`` bool,
        ``used_arm (B, A)`` bool, ``shot_target (B, A)`` (choice where fired, else 0),
        ``shot_kill (B, A)`` bool, ``distance (B, A)`` km from each UAV to its chosen target.

    Examples:
        >>> B, A, F = 1, 1, 3
        >>> out = red_fire(torch.tensor([[4]]), torch.tensor([[[100.0, 100.0]]]), torch.ones(B, A, dtype=torch.bool),
        ...     torch.full((B, A), 4), torch.full((B, A), 4), torch.zeros(B, A, dtype=torch.long), torch.zeros(B, F, 2), torch.zeros(B, F, dtype=torch.bool),
        ...     torch.zeros(B, F, dtype=torch.bool), torch.zeros(B, F, dtype=torch.bool), torch.tensor([[110.0, 100.0]]),
        ...     torch.zeros(B, 2), torch.zeros(B, dtype=torch.bool), torch.zeros(B, dtype=torch.bool), torch.zeros(B, A),
        ...     shoot_range=30.0, high_kill_range=15.0, hit_prob=0.8, kill_prob_high=0.75, kill_prob_low=0.55)
        >>> out["command_post_destroyed"].item(), out["atg_left"].item()
        (True, 3)
    """
    n_fu = fire_unit_pos.shape[1]
    targets = torch.cat(  # (B, 1 + F + 2, 2); slot 0 ("hold") is a placeholder
        (command_post_pos.unsqueeze(1), fire_unit_pos, command_post_pos.unsqueeze(1), airport_pos.unsqueeze(1)), 1
    )
    target_alive = torch.cat(  # (B, 1 + F + 2)
        (
            torch.zeros_like(command_post_destroyed).unsqueeze(1),
            fire_unit_known & ~radar_destroyed,
            ~command_post_destroyed.unsqueeze(1),
            ~airport_destroyed.unsqueeze(1),
        ),
        1,
    )
    aim = targets.gather(1, choice.unsqueeze(-1).expand(*choice.shape, 2))  # (B, A, 2)
    dist = vector_length(aim - attack_pos)  # (B, A)
    valid = target_alive.gather(1, choice) & attack_alive & (dist <= shoot_range) & (reload <= 0)
    at_fire_unit = (choice >= 1) & (choice <= n_fu)
    fu_index = (choice - 1).clamp(0, n_fu - 1)
    emitting = (radar_on & ~radar_destroyed).gather(1, fu_index) & at_fire_unit  # (B, A)
    used_arm = valid & emitting & (arm_left > 0)
    used_atg = valid & ~used_arm & (atg_left > 0)
    fired = used_arm | used_atg
    p_kill = hit_prob * torch.where(dist <= high_kill_range, kill_prob_high, kill_prob_low)
    kill = fired & (u < p_kill)  # (B, A)
    hits = torch.zeros_like(target_alive, dtype=torch.float32).scatter_add_(1, choice, float_mask(kill)) > 0  # (B, T)
    return {
        "radar_destroyed": radar_destroyed | hits[:, 1 : 1 + n_fu],
        "command_post_destroyed": command_post_destroyed | hits[:, 1 + n_fu],
        "airport_destroyed": airport_destroyed | hits[:, 2 + n_fu],
        "arm_left": arm_left - used_arm.long(),
        "atg_left": atg_left - used_atg.long(),
        "reload": torch.where(fired, reload_steps, (reload - 1).clamp_min(0)),
        "fired": fired,
        "used_arm": used_arm,
        "shot_target": torch.where(fired, choice, 0),
        "shot_kill": kill,
        "distance": dist,
    }


def shot_hits(fired: torch.Tensor, u: torch.Tensor, hit_prob: float) -> torch.Tensor:
    """Which shots of :func:`red_fire` hit: ``fired & (u < hit_prob)``, with the same uniforms.

    A shot kills iff ``u < hit_prob × kill_prob``, so every kill is a hit; only the event
    record asks for the hits (the battle's outcome depends on the kills alone).

    Args:
        fired: ``(B, A)`` bool; u: the ``(B, A)`` uniforms given to :func:`red_fire`.
        hit_prob: see :class:`~uavswarm.scenario.ScenarioConfig`.

    Examples:
        >>> shot_hits(torch.tensor([[True, True, False]]), torch.tensor([[0.5, 0.9, 0.1]]), 0.8).tolist()
        [[True, False, False]]
    """
    return fired & (u < hit_prob)


def launch_sam_missiles(
    n_launch: torch.Tensor,
    target: torch.Tensor,
    fire_unit_pos: torch.Tensor,
    missile_pos: torch.Tensor,
    missile_target: torch.Tensor,
    missile_active: torch.Tensor,
    missile_age: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Put ``n_launch`` new SAMs per fire unit into its free slots, aimed at ``target``.

    Args:
        n_launch: ``(B, F)`` int64, missiles to launch (at most the free slots; the caller
            limits it by stock and doctrine).
        target: ``(B, F)`` int64 UAV index.
        fire_unit_pos: ``(B, F, 2)``.
        missile_pos ``(B, F, S, 2)``, missile_target ``(B, F, S)``, missile_active
            ``(B, F, S)``, missile_age ``(B, F, S)``: the slots.

    Returns:
        updated ``missile_pos, missile_target, missile_active, missile_age``.

    Examples:
        >>> pos, tgt, act, age = launch_sam_missiles(torch.tensor([[2]]), torch.tensor([[5]]), torch.zeros(1, 1, 2),
        ...     torch.ones(1, 1, 3, 2), torch.zeros(1, 1, 3, dtype=torch.long), torch.tensor([[[True, False, False]]]),
        ...     torch.zeros(1, 1, 3, dtype=torch.long))
        >>> act.tolist(), tgt.tolist()
        ([[[True, True, True]]], [[[0, 5, 5]]])
    """
    free = ~missile_active
    rank = free.long().cumsum(-1)  # (B, F, S): 1-based rank among free slots
    new = free & (rank <= n_launch.unsqueeze(-1))
    # per coordinate: a where broadcasting (B, F, S, 1) against (B, F, 1, 2) is ~2x slower on CPU
    launched_pos = torch.empty_like(missile_pos)
    for k in range(2):  # the x and y coordinates
        torch.where(new, fire_unit_pos[..., k : k + 1], missile_pos[..., k], out=launched_pos[..., k])
    missile_pos = launched_pos
    missile_target = torch.where(new, target.unsqueeze(-1), missile_target)
    missile_age = torch.where(new, 0, missile_age)
    return missile_pos, missile_target, missile_active | new, missile_age


def advance_sam_missiles(
    missile_pos: torch.Tensor,
    missile_target: torch.Tensor,
    missile_active: torch.Tensor,
    missile_age: torch.Tensor,
    radar_destroyed: torch.Tensor,
    fire_unit_pos: torch.Tensor,
    uav_pos: torch.Tensor,
    uav_alive: torch.Tensor,
    u: torch.Tensor,
    *,
    step_length: float,
    kill_prob: float,
    radar_range: float,
    max_age: int,
    fu_uav_dist: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Fly the SAMs in the air one step; resolve impacts and self-destructs.

    Args:
        missile_pos ``(B, F, S, 2)``, missile_target ``(B, F, S)``, missile_active ``(B, F, S)``,
            missile_age ``(B, F, S)``: the slots.
        radar_destroyed: ``(B, F)`` bool — a destroyed radar's missiles self-destruct.
        fire_unit_pos: ``(B, F, 2)``.
        uav_pos: ``(B, U, 2)``; uav_alive: ``(B, U)``.
        u: ``(B, F, S)`` uniforms deciding kills.
        step_length: km flown per step (``sam_speed · dt``).
        kill_prob: kill probability at impact.
        radar_range: guidance range (target farther from the unit ⇒ guidance lost).
        max_age: steps after which a SAM self-destructs.
        fu_uav_dist: optional precomputed ``(B, F, U)`` fire-unit-to-UAV distances (for the
            guidance check; computed from the positions when absent).

    Returns:
        dict with ``missile_pos``, ``missile_active``, ``missile_age``, ``uav_killed (B, U)``
        bool, ``impact (B, F, S)`` bool, ``guided (B, F, S)`` bool (active with guidance this
        step; the others self-destruct) and ``kill (B, F, S)`` bool (impacts that killed).

    Examples:
        >>> out = advance_sam_missiles(torch.zeros(1, 1, 1, 2), torch.zeros(1, 1, 1, dtype=torch.long),
        ...     torch.ones(1, 1, 1, dtype=torch.bool), torch.zeros(1, 1, 1, dtype=torch.long),
        ...     torch.zeros(1, 1, dtype=torch.bool), torch.zeros(1, 1, 2), torch.tensor([[[5.0, 0.0]]]),
        ...     torch.ones(1, 1, dtype=torch.bool), torch.zeros(1, 1, 1), step_length=10.0, kill_prob=0.6,
        ...     radar_range=40.0, max_age=6)
        >>> out["uav_killed"].item(), out["missile_active"].item()
        (True, False)
    """
    b, f, s = missile_target.shape
    flat_target = missile_target.reshape(b, f * s)
    target_pos = uav_pos.gather(1, flat_target.unsqueeze(-1).expand(b, f * s, 2)).view(b, f, s, 2)
    target_alive = uav_alive.gather(1, flat_target).view(b, f, s)
    if fu_uav_dist is None:
        in_cover = (target_pos - fire_unit_pos.unsqueeze(2)).pow(2).sum(-1) <= radar_range**2
    else:
        in_cover = fu_uav_dist.gather(2, missile_target) <= radar_range  # (B, F, S)
    guided = missile_active & ~radar_destroyed.unsqueeze(-1) & target_alive & in_cover
    to_target = target_pos - missile_pos  # (B, F, S, 2)
    dist = vector_length(to_target)
    impact = guided & (dist <= step_length)
    # fraction of the way to the target flown this step: all of it on impact, none unguided
    frac = torch.where(guided, torch.where(impact, 1.0, step_length / dist.clamp_min(1e-6)), 0.0)
    new_pos = missile_pos + to_target * frac.unsqueeze(-1)
    kill = impact & (u < kill_prob)
    uav_killed = torch.zeros_like(uav_alive, dtype=torch.float32).scatter_add_(
        1, flat_target, float_mask(kill.view(b, f * s))
    ) > 0
    age = missile_age + missile_active.long()
    active = guided & ~impact & (age < max_age)
    return {"missile_pos": new_pos, "missile_active": active, "missile_age": age,
            "uav_killed": uav_killed, "impact": impact, "guided": guided, "kill": kill}
