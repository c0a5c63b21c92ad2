"""Blue's scripted, randomized SAM doctrine (§3.1): radar timing, firing timing, salvo, target.

Blue's actions of Table 1 (radar state ``R_k`` and launches ``M_k``) are not learned: each step,
a fire unit cued by early warning (:func:`uavswarm.scenario.sensing.blue_alert`) and not yet
emitting switches its radar on with probability ``radar_on_prob`` (a random, geometric delay),
and the radar then stays on (§3.1.3). ``reaction_delay`` steps after radar-on, an operable
unit (radar on and not destroyed) with missiles left, a free guidance channel and at least one
live red UAV within ``min(sam_range, radar_range)`` fires with probability ``fire_prob``
(random timing) a salvo of 1..``salvo_max`` missiles (uniform, random number) at one of the
UAVs in range (uniform, random target). Each unit decides independently, so which unit fires
is random too. A unit with its radar off never launches.
"""

from __future__ import annotations

import torch

__all__ = ["blue_doctrine"]


def blue_doctrine(
    radar_on: torch.Tensor,
    radar_destroyed: torch.Tensor,
    radar_on_steps: torch.Tensor,
    alerted: torch.Tensor,
    sam_left: torch.Tensor,
    missile_active: torch.Tensor,
    fu_uav_dist: torch.Tensor,
    uav_alive: torch.Tensor,
    u_radar: torch.Tensor,
    u_fire: torch.Tensor,
    u_salvo: torch.Tensor,
    u_target: torch.Tensor,
    *,
    radar_on_prob: float,
    reaction_delay: int,
    fire_prob: float,
    salvo_max: int,
    engage_range: float,
) -> dict[str, torch.Tensor]:
    """Blue's decisions of one step.

    Args:
        radar_on, radar_destroyed, alerted: ``(B, F)`` bool.
        radar_on_steps: ``(B, F)`` int64 steps since radar-on.
        sam_left: ``(B, F)`` int64.
        missile_active: ``(B, F, S)`` bool (busy guidance channels).
        fu_uav_dist: ``(B, F, U)`` km; uav_alive: ``(B, U)`` bool.
        u_radar, u_fire, u_salvo: ``(B, F)`` uniforms; u_target: ``(B, F, U)`` uniforms.
        radar_on_prob, reaction_delay, fire_prob, salvo_max: see
            :class:`~uavswarm.scenario.ScenarioConfig`.
        engage_range: ``min(sam_range, radar_range)`` km.

    Returns:
        dict with ``radar_on``, ``radar_on_steps`` (after this step's switch-ons),
        ``n_launch (B, F)`` int64 and ``target (B, F)`` int64 UAV index.

    Examples:
        >>> F, U = 1, 1
        >>> out = blue_doctrine(torch.ones(1, F, dtype=torch.bool), torch.zeros(1, F, dtype=torch.bool),
        ...     torch.full((1, F), 3), torch.ones(1, F, dtype=torch.bool), torch.full((1, F), 6),
        ...     torch.zeros(1, F, 4, dtype=torch.bool), torch.full((1, F, U), 20.0), torch.ones(1, U, dtype=torch.bool),
        ...     torch.zeros(1, F), torch.zeros(1, F), torch.full((1, F), 0.99), torch.zeros(1, F, U),
        ...     radar_on_prob=0.35, reaction_delay=1, fire_prob=0.5, salvo_max=2, engage_range=35.0)
        >>> out["n_launch"].item()
        2
    """
    switch_on = alerted & ~radar_on & ~radar_destroyed & (u_radar < radar_on_prob)
    steps = torch.where(radar_on, radar_on_steps + 1, 0)
    radar_on = radar_on | switch_on
    in_range = (fu_uav_dist <= engage_range) & uav_alive.unsqueeze(1)  # (B, F, U)
    free_slots = (~missile_active).long().sum(-1)  # (B, F)
    ready = radar_on & ~radar_destroyed & (steps >= reaction_delay) & (sam_left > 0) & (free_slots > 0)
    fire = ready & in_range.any(-1) & (u_fire < fire_prob)
    salvo = (1 + (u_salvo * salvo_max).long()).clamp(max=salvo_max)
    n_launch = torch.minimum(torch.minimum(salvo, sam_left), free_slots) * fire.long()
    target = torch.where(in_range, u_target, -1.0).argmax(-1)  # uniform among UAVs in range
    return {"radar_on": radar_on, "radar_on_steps": steps, "n_launch": n_launch, "target": target}
