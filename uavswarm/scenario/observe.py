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

:func:`observe_and_state` builds both in one pass (what the env's step uses). On CPU that is
one C loop over the battles (:mod:`uavswarm.scenario.native`, ≈ 4× faster at 4096 battles);
:func:`observe_and_state_torch` is the same in PyTorch, the reference the kernel is tested
against bit for bit and the path on other devices. There each block is built small and
contiguous, already masked (dead UAVs, invisible UAVs, unlocated fire units; every mask a
select, never a product, so no NaN or inf of a masked value can come through),
and the wide observation tensor is written once, by one ``cat``; on CPU a strided write into
it touches all of its cache lines, and broadcasting over the tiny trailing dimensions of these
tensors costs more than the arithmetic.
"""

from __future__ import annotations

import torch

from uavswarm.scenario.config import N_DETECT, N_FIRE_UNITS, N_UAV
from uavswarm.scenario.native import available as native_available
from uavswarm.scenario.native import native_observe_and_state
from uavswarm.scenario.ops import float_mask, mask_zero, stack_last
from uavswarm.scenario.state import BattleConstants, BattleState

__all__ = ["observe", "global_state", "observe_and_state", "observe_and_state_torch", "OWN_DIM", "OTHER_DIM", "FIRE_UNIT_DIM", "OBS_DIM", "STATE_DIM"]

OWN_DIM = 9
STRATEGIC_DIM = 6
OTHER_DIM = 9
FIRE_UNIT_DIM = 6
OBS_DIM = OWN_DIM + STRATEGIC_DIM + (N_UAV - 1) * OTHER_DIM + N_FIRE_UNITS * FIRE_UNIT_DIM
UAV_STATE_DIM = 8
FIRE_UNIT_STATE_DIM = 8
STATE_DIM = N_UAV * UAV_STATE_DIM + N_FIRE_UNITS * FIRE_UNIT_STATE_DIM + STRATEGIC_DIM + 1


def _strategic(state: BattleState, scale: float) -> torch.Tensor:
    return torch.cat(
        (state.command_post_pos * scale, float_mask(state.command_post_destroyed).unsqueeze(-1),
         state.airport_pos * scale, float_mask(state.airport_destroyed).unsqueeze(-1)),
        -1,
    )  # (B, 6)


def observe_and_state(state: BattleState, const: BattleConstants) -> tuple[torch.Tensor, torch.Tensor]:
    """Every red UAV's observation ``(B, U, OBS_DIM)`` and the global state ``(B, STATE_DIM)``.

    Layouts in the module docstring and in :func:`global_state`. On CPU the C kernel of
    :mod:`uavswarm.scenario.native` computes them, bit for bit as the PyTorch code below
    (:func:`observe_and_state_torch`), which runs on other devices and where the kernel is not
    built or disabled (``UAVSWARM_NATIVE=0``).

    Args:
        state: the battle state.
        const: the battle constants.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> obs, gstate = observe_and_state(initial_state(const, 2), const)
        >>> obs.shape, gstate.shape
        (torch.Size([2, 7, 87]), torch.Size([2, 87]))
    """
    if state.uav_pos.device.type == "cpu" and native_available():
        heading = state.uav_heading
        out = native_observe_and_state(state, const, torch.cos(heading), torch.sin(heading))
        if out is not None:
            return out
    return observe_and_state_torch(state, const)


def observe_and_state_torch(state: BattleState, const: BattleConstants) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`observe_and_state` in PyTorch ops only: the reference, and the path off CPU.

    Args:
        state: the battle state.
        const: the battle constants.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> s = initial_state(const, 2)
        >>> all(torch.equal(a, b) for a, b in zip(observe_and_state_torch(s, const), observe_and_state(s, const)))
        True
    """
    cfg = const.cfg
    scale = 1.0 / cfg.map_size
    b = state.uav_pos.shape[0]
    dev = state.uav_pos.device
    f32 = torch.float32
    alive_f = float_mask(state.uav_alive)  # (B, U); float: index_select on bool is several times slower
    alive_col = state.uav_alive.unsqueeze(-1)  # (B, U, 1) bool

    # per-UAV feature table (B, U, 9): 1, x, y, cos φ, sin φ, v, a^{t-1} (the "other UAV" block
    # before masking; its columns 1-5 also start the own block). Small and contiguous: every
    # block is built at its own size and written into the observation by one final cat, since
    # each strided write into the wide (B, U, 87) tensor touches all of its cache lines.
    feat = torch.empty((b, N_UAV, OTHER_DIM), device=dev)
    feat[..., 0] = 1.0
    torch.mul(state.uav_pos, scale, out=feat[..., 1:3])
    heading = state.uav_heading
    torch.cos(heading, out=feat[..., 3])
    torch.sin(heading, out=feat[..., 4])
    torch.mul(state.uav_speed, 1.0 / cfg.v_max, out=feat[..., 5])
    feat[..., 6:9] = state.uav_last_action

    # own block (9): x, y, cos φ, sin φ, v, ARM, ATG, alive, step, then the strategic targets
    # (6); built as one (B, U, 15) block, all zeros for a destroyed UAV
    own = torch.empty((b, N_UAV, OWN_DIM + STRATEGIC_DIM), device=dev)
    own[..., 0:5] = feat[..., 1:6]
    own[:, :N_DETECT, 5:7] = 0.0
    torch.mul(state.arm_left, 1.0 / max(cfg.arm_per_uav, 1), out=own[:, N_DETECT:, 5])
    torch.mul(state.atg_left, 1.0 / max(cfg.atg_per_uav, 1), out=own[:, N_DETECT:, 6])
    own[..., 7] = 1.0  # alive (masked below)
    step_frac = state.step.to(f32).mul_(1.0 / cfg.max_steps)  # (B,)
    own[..., 8] = step_frac.unsqueeze(1)
    strategic = _strategic(state, scale)  # (B, 6)
    own[..., OWN_DIM:] = strategic.unsqueeze(1)
    # every mask is a select (mask_zero), never a product: a NaN or an inf in a masked value
    # must not come through as NaN (bit for bit the product for finite values)
    own = mask_zero(alive_col, own)

    # the other UAVs j != i, visible iff both alive and j within i's detection range
    dist = torch.cdist(state.uav_pos, state.uav_pos, compute_mode="donot_use_mm_for_euclid_dist")
    dist = torch.index_select(dist.view(b, N_UAV * N_UAV), 1, const.other_pair_index)  # (B, U·(U-1))
    # compared straight into a float tensor: several times faster on CPU than a bool result
    visible = torch.le(dist, const.observer_range, out=torch.empty_like(dist))  # (B, U·(U-1)) 0/1
    visible *= torch.index_select(alive_f, 1, const.other_index.view(-1))
    visible *= torch.index_select(alive_f, 1, const.self_index)
    # whole 9-float rows (much cheaper than selecting single columns), masked by the selection
    # itself: rows b·U + j of the table, or of its signed zeros (mask_zero's values) where j is
    # hidden, in one index_select; faster than any elementwise select over the (B, 42, 9) block
    n_rows = b * N_UAV
    table = feat.view(n_rows, OTHER_DIM)
    table = torch.cat((table, torch.copysign(torch.zeros((), device=dev), table)), 0)  # (2·B·U, 9)
    row = torch.arange(0, n_rows, N_UAV, device=dev).unsqueeze(1) + const.other_index.view(-1)  # (B, U·(U-1))
    row += (visible == 0.0).to(torch.int64).mul_(n_rows)
    others = torch.index_select(table, 0, row.view(-1))  # (B·U·(U-1), 9)

    # the fire units from the shared red picture, all zeros for units red has not located
    known = state.fire_unit_known
    fu = torch.empty((b, N_FIRE_UNITS, FIRE_UNIT_DIM), device=dev)
    fu[..., 0] = 1.0
    torch.mul(state.fire_unit_pos, scale, out=fu[..., 1:3])
    fu[..., 3] = float_mask(state.radar_emitting)
    torch.mul(state.sam_launched, 1.0 / cfg.salvo_max, out=fu[..., 4])
    fu[..., 5] = float_mask(state.radar_destroyed)
    fu = mask_zero(known.unsqueeze(-1), fu)
    fu_rows = mask_zero(alive_col, fu.view(b, 1, N_FIRE_UNITS * FIRE_UNIT_DIM))  # (B, U, 18)

    obs = torch.cat((own, others.view(b, N_UAV, -1), fu_rows), -1)  # (B, U, OBS_DIM)

    # global state: per UAV its own 8 observation columns (x, y, cos, sin, v, ARM, ATG, alive;
    # all zeros once destroyed), per fire unit 8 columns, strategic targets, step
    fu_state = stack_last(
        (state.fire_unit_pos[..., 0] * scale, state.fire_unit_pos[..., 1] * scale,
         float_mask(state.radar_on), float_mask(state.radar_destroyed),
         float_mask(known), float_mask(state.fire_unit_alerted),
         state.sam_left.to(f32) / max(cfg.sam_missiles, 1),
         float_mask(state.missile_active).mean(-1)),
    )  # (B, F, 8)
    gstate = torch.cat(
        (own[..., 0:UAV_STATE_DIM].reshape(b, N_UAV * UAV_STATE_DIM), fu_state.view(b, -1), strategic,
         step_frac.unsqueeze(-1)),
        -1,
    )
    return obs, gstate


def observe(state: BattleState, const: BattleConstants) -> torch.Tensor:
    """Every red UAV's observation, ``(B, U, OBS_DIM)`` float32 (layout in the module docstring).

    Args:
        state: the battle state.
        const: the battle constants.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> observe(initial_state(const, 2), const).shape
        torch.Size([2, 7, 87])
    """
    return observe_and_state(state, const)[0]


def global_state(state: BattleState, const: BattleConstants) -> torch.Tensor:
    """The full battle state as one flat vector per battle, ``(B, STATE_DIM)`` float32.

    Per UAV ``x, y, cos φ, sin φ, v, arm, atg, alive`` (8 × 7, the first 8 observation
    columns; all zeros for a destroyed UAV); per fire unit ``x, y, radar_on, destroyed, known,
    alerted, sam_left/sam_missiles, missiles in flight/S`` (8 × 3, including what red has not
    located); the 6 strategic features; ``step/max_steps``.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> global_state(initial_state(const, 2), const).shape
        torch.Size([2, 87])
    """
    return observe_and_state(state, const)[1]
