"""Observations of §3.3.1 (fixed size, padded, masked, normalized) and the global state.

Each red UAV ``i`` observes (all positions divided by ``map_size``, speeds by ``v_max``):

- own block (9): ``x, y, cos φ, sin φ, v, arm_left/arm_per_uav, atg_left/atg_per_uav,
  alive, step/max_steps`` (ammunition is 0 for detect UAVs);
- strategic targets (6): ``x, y, destroyed`` of the command post, then of the airport (red
  knows them beforehand, §3.1);
- the 6 other UAVs ``j ≠ i`` in index order (6 × 9): ``visible, x_j, y_j, cos φ_j, sin φ_j,
  v_j, a_j^{t-1}`` with ``a^{t-1} = (ϖ/ϖ_max, u/u_max, M/5)``; ``visible`` is 1 when ``j`` is
  alive and within ``i``'s detection range, and the block is all zeros otherwise;
- the 3 fire units (3 × 6): ``known, x_k, y_k, R_k^{t-1}, M_k^{t-1}/salvo_max, destroyed``
  from the shared red picture; all zeros for a unit red has not located.

A destroyed UAV's observation is all zeros (its ``alive`` mask is the separate key). The global
state (for centralized critics) holds everything, including what red has not located.
"""

from __future__ import annotations

import torch

from uavswarm.scenario.config import N_ATTACK, N_DETECT, N_FIRE_UNITS, N_UAV
from uavswarm.scenario.state import BattleConstants, BattleState

__all__ = ["observe", "global_state", "OWN_DIM", "OTHER_DIM", "FIRE_UNIT_DIM", "OBS_DIM", "STATE_DIM"]

OWN_DIM = 9
STRATEGIC_DIM = 6
OTHER_DIM = 9
FIRE_UNIT_DIM = 6
OBS_DIM = OWN_DIM + STRATEGIC_DIM + (N_UAV - 1) * OTHER_DIM + N_FIRE_UNITS * FIRE_UNIT_DIM
UAV_STATE_DIM = 8
FIRE_UNIT_STATE_DIM = 8
STATE_DIM = N_UAV * UAV_STATE_DIM + N_FIRE_UNITS * FIRE_UNIT_STATE_DIM + STRATEGIC_DIM + 1


def _uav_kinematic_features(state: BattleState, scale: float, v_max: float) -> torch.Tensor:
    heading = state.uav_heading
    return torch.cat(
        (state.uav_pos * scale, heading.cos().unsqueeze(-1), heading.sin().unsqueeze(-1),
         (state.uav_speed / v_max).unsqueeze(-1)),
        -1,
    )  # (B, U, 5)


def _ammo(state: BattleState, const: BattleConstants) -> torch.Tensor:
    cfg = const.cfg
    b = state.uav_pos.shape[0]
    ammo = torch.zeros((b, N_UAV, 2), device=state.uav_pos.device)
    ammo[:, N_DETECT:, 0] = state.arm_left / max(cfg.arm_per_uav, 1)
    ammo[:, N_DETECT:, 1] = state.atg_left / max(cfg.atg_per_uav, 1)
    return ammo  # (B, U, 2)


def _strategic(state: BattleState, scale: float) -> torch.Tensor:
    return torch.cat(
        (state.command_post_pos * scale, state.command_post_destroyed.float().unsqueeze(-1),
         state.airport_pos * scale, state.airport_destroyed.float().unsqueeze(-1)),
        -1,
    )  # (B, 6)


def _drop_self(full: torch.Tensor, lower: torch.Tensor) -> torch.Tensor:
    """``(B, U, U, ...)`` pairwise values → ``(B, U, U-1, ...)`` without ``j = i`` (``j`` ascending).

    Entry ``k`` of row ``i`` is column ``k`` for ``k < i`` and column ``k + 1`` otherwise; one
    broadcast ``where`` does it, much faster on CPU than advanced indexing.
    """
    return torch.where(lower, full[:, :, :-1], full[:, :, 1:])


def observe(state: BattleState, const: BattleConstants, uav_uav_dist: torch.Tensor | None = None) -> torch.Tensor:
    """Every red UAV's observation, ``(B, U, OBS_DIM)`` float32 (layout in the module docstring).

    Written block by block into one preallocated tensor (the step's largest output), with the
    masks applied per block, so no full-size temporary is made.

    Args:
        state: the battle state.
        const: the battle constants.
        uav_uav_dist: optional precomputed ``(B, U, U)`` distances.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> observe(initial_state(const, 2), const).shape
        torch.Size([2, 7, 87])
    """
    cfg = const.cfg
    scale = 1.0 / cfg.map_size
    b = state.uav_pos.shape[0]
    alive = state.uav_alive  # (B, U)
    alive_f = alive.unsqueeze(-1).to(torch.float32)  # (B, U, 1)
    obs = torch.empty((b, N_UAV, OBS_DIM), device=state.uav_pos.device)

    # own block (9) and strategic targets (6), zero for the dead
    kin = _uav_kinematic_features(state, scale, cfg.v_max)  # (B, U, 5)
    torch.mul(kin, alive_f, out=obs[..., 0:5])
    torch.mul(_ammo(state, const), alive_f, out=obs[..., 5:7])
    obs[..., 7:8] = alive_f
    torch.mul((state.step.to(torch.float32) / cfg.max_steps).view(b, 1, 1), alive_f, out=obs[..., 8:9])
    torch.mul(_strategic(state, scale).unsqueeze(1), alive_f, out=obs[..., OWN_DIM : OWN_DIM + STRATEGIC_DIM])

    # the other UAVs: visible iff both alive and j within i's detection range
    if uav_uav_dist is None:
        uav_uav_dist = torch.cdist(state.uav_pos, state.uav_pos, compute_mode="donot_use_mm_for_euclid_dist")  # (B, i, j)
    visible = (uav_uav_dist <= const.uav_range.view(1, N_UAV, 1)) & alive.unsqueeze(1) & alive.unsqueeze(2)
    visible = _drop_self(visible, const.lower_other)  # (B, U, U-1)
    feat = torch.cat((torch.ones_like(alive_f), kin, state.uav_last_action), -1)  # (B, U, 9): 1, kin, a^{t-1}
    others = obs[..., OWN_DIM + STRATEGIC_DIM : OWN_DIM + STRATEGIC_DIM + (N_UAV - 1) * OTHER_DIM]
    # rows j != i of every i at once: one index_select over the flattened (U·9) features
    gathered = torch.index_select(feat.reshape(b, N_UAV * OTHER_DIM), 1, const.other_feature_index)
    torch.mul(gathered.view(b, N_UAV, N_UAV - 1, OTHER_DIM), visible.unsqueeze(-1),
              out=others.view(b, N_UAV, N_UAV - 1, OTHER_DIM))

    # the fire units from the shared red picture, all zeros for unknown units (and dead observers)
    known = state.fire_unit_known
    fu = torch.cat(
        (known.float().unsqueeze(-1), state.fire_unit_pos * scale,
         state.radar_emitting.float().unsqueeze(-1),
         (state.sam_launched.float() / cfg.salvo_max).unsqueeze(-1),
         state.radar_destroyed.float().unsqueeze(-1)),
        -1,
    ) * known.unsqueeze(-1)  # (B, F, 6)
    fu = fu.reshape(b, 1, N_FIRE_UNITS * FIRE_UNIT_DIM)
    torch.mul(fu, alive_f, out=obs[..., OBS_DIM - N_FIRE_UNITS * FIRE_UNIT_DIM :])
    return obs


def global_state(state: BattleState, const: BattleConstants) -> torch.Tensor:
    """The full battle state as one flat vector per battle, ``(B, STATE_DIM)`` float32.

    Per UAV ``x, y, cos φ, sin φ, v, alive, arm, atg`` (8 × 7); per fire unit ``x, y, radar_on,
    destroyed, known, alerted, sam_left/sam_missiles, missiles in flight/S`` (8 × 3); the 6
    strategic features; ``step/max_steps``.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> global_state(initial_state(const, 2), const).shape
        torch.Size([2, 87])
    """
    cfg = const.cfg
    scale = 1.0 / cfg.map_size
    b = state.uav_pos.shape[0]
    uav = torch.cat(
        (_uav_kinematic_features(state, scale, cfg.v_max), state.uav_alive.float().unsqueeze(-1),
         _ammo(state, const)),
        -1,
    )  # (B, U, 8)
    fu = torch.stack(
        (state.fire_unit_pos[..., 0] * scale, state.fire_unit_pos[..., 1] * scale,
         state.radar_on.float(), state.radar_destroyed.float(), state.fire_unit_known.float(),
         state.fire_unit_alerted.float(), state.sam_left.float() / max(cfg.sam_missiles, 1),
         state.missile_active.float().mean(-1)),
        -1,
    )  # (B, F, 8)
    step_frac = (state.step.float() / cfg.max_steps).unsqueeze(-1)
    return torch.cat((uav.reshape(b, -1), fu.reshape(b, -1), _strategic(state, scale), step_frac), -1)
