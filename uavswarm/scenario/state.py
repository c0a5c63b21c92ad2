"""The battle state as one batched ``@tensorclass``, and the tensor form of the constants.

Every function of :mod:`uavswarm.scenario` maps a :class:`BattleState` (batch first) to a new
one; :class:`uavswarm.envs.SwarmEnv` holds the current one as ``env.battle_state`` and the
renderer and PettingZoo adapter read it. Units: km, km/s, rad, steps. ``B`` is the number of
battles, ``U = 7`` red UAVs ordered ``detect_0..detect_3, attack_0..attack_2`` (so
``uav_*[:, :4]`` are the detect UAVs and ``uav_*[:, 4:]`` the attack UAVs), ``F = 3`` fire units,
``S = sam_max_in_flight`` missile slots per fire unit.

Fields of :class:`BattleState`:

- ``uav_pos`` float ``(B, U, 2)`` km; ``uav_heading`` float ``(B, U)`` rad in ``[-π, π)``,
  0 = east, counter-clockwise; ``uav_speed`` float ``(B, U)`` km/s;
  ``uav_alive`` bool ``(B, U)`` — destroyed UAVs keep their last pose and are masked.
- ``uav_last_action`` float ``(B, U, 3)``: previous ``(ϖ/ϖ_max, u/u_max, M/5)`` with ``M`` the
  selected target number (0 = hold fire; detect UAVs always 0) — the ``a_j^{t-1}`` of §3.3.1.
- ``arm_left``, ``atg_left`` int64 ``(B, 3)``: missiles left per attack UAV;
  ``attack_reload`` int64 ``(B, 3)``: steps until it may launch again.
- ``fire_unit_pos`` float ``(B, F, 2)`` km (fixed within a battle).
- ``radar_on`` bool ``(B, F)``: the guidance radar was switched on (never switches off);
  ``radar_destroyed`` bool ``(B, F)``: destroyed, the unit is inoperable. A radar *emits* iff
  ``radar_on & ~radar_destroyed``.
- ``radar_on_steps`` int64 ``(B, F)``: steps since radar-on (for the reaction delay).
- ``fire_unit_alerted`` bool ``(B, F)``: blue's early warning has cued the unit.
- ``fire_unit_known`` bool ``(B, F)``: red has located the unit (shared by all red UAVs).
- ``sam_left`` int64 ``(B, F)``: SAM missiles left; ``sam_launched`` int64 ``(B, F)``: missiles
  the unit launched in the last step (the ``M_k^{t-1}`` of §3.3.1).
- ``missile_pos`` float ``(B, F, S, 2)`` km, ``missile_target`` int64 ``(B, F, S)`` (UAV index),
  ``missile_active`` bool ``(B, F, S)``, ``missile_age`` int64 ``(B, F, S)`` steps: blue SAM
  missiles in flight, slot ``s`` of fire unit ``f``.
- ``command_post_pos``, ``airport_pos`` float ``(B, 2)`` km; ``command_post_destroyed``,
  ``airport_destroyed`` bool ``(B,)``.
- ``red_shot_target`` int64 ``(B, 3)``: what each attack UAV fired at in the last step
  (index into :data:`~uavswarm.scenario.config.TARGET_NAMES`, 0 = nothing);
  ``red_shot_kill`` bool ``(B, 3)``: that shot destroyed its target.
- ``step`` int64 ``(B,)``: steps since reset.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from tensordict import TensorDict, tensorclass

from uavswarm.scenario.config import N_ATTACK, N_DETECT, N_FIRE_UNITS, N_UAV, ScenarioConfig

__all__ = ["BattleState", "BattleConstants", "initial_state", "draw_layout", "sample_layout"]


@tensorclass
class BattleState:
    """The full state of ``B`` battles; see the module docstring for every field and unit.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, BattleConstants, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> state = initial_state(const, 2)
        >>> state.uav_pos.shape, state.radar_on.any().item()
        (torch.Size([2, 7, 2]), False)
    """

    uav_pos: torch.Tensor
    uav_heading: torch.Tensor
    uav_speed: torch.Tensor
    uav_alive: torch.Tensor
    uav_last_action: torch.Tensor
    arm_left: torch.Tensor
    atg_left: torch.Tensor
    attack_reload: torch.Tensor
    fire_unit_pos: torch.Tensor
    radar_on: torch.Tensor
    radar_destroyed: torch.Tensor
    radar_on_steps: torch.Tensor
    fire_unit_alerted: torch.Tensor
    fire_unit_known: torch.Tensor
    sam_left: torch.Tensor
    sam_launched: torch.Tensor
    missile_pos: torch.Tensor
    missile_target: torch.Tensor
    missile_active: torch.Tensor
    missile_age: torch.Tensor
    command_post_pos: torch.Tensor
    airport_pos: torch.Tensor
    command_post_destroyed: torch.Tensor
    airport_destroyed: torch.Tensor
    red_shot_target: torch.Tensor
    red_shot_kill: torch.Tensor
    step: torch.Tensor

    @property
    def radar_emitting(self) -> torch.Tensor:
        """bool ``(B, F)``: radar on and not destroyed (what ARMs can home on)."""
        return self.radar_on & ~self.radar_destroyed


@dataclasses.dataclass
class BattleConstants:
    """A :class:`ScenarioConfig` turned into the numbers and small tensors the step uses.

    Built once per environment (on its device) so the step allocates no constants.

    Args:
        cfg: the scenario config.
        device: where the tensors live.

    Examples:
        >>> const = BattleConstants.from_config(ScenarioConfig(), device="cpu")
        >>> const.uav_range.tolist()
        [10.0, 10.0, 10.0, 10.0, 35.0, 35.0, 35.0]
    """

    cfg: ScenarioConfig
    device: torch.device
    uav_range: torch.Tensor  # (U,) detection range of each UAV
    is_attack: torch.Tensor  # (U,) bool
    red_start: torch.Tensor  # (U, 2)
    command_post: torch.Tensor  # (2,)
    airport: torch.Tensor  # (2,)
    fire_units: torch.Tensor  # (F, 2)
    other_index: torch.Tensor  # (U, U-1) indices j != i, ascending
    other_feature_index: torch.Tensor  # (U·(U-1)·9,) flat feature indices of the others of each UAV
    other_pair_index: torch.Tensor  # (U·(U-1),) flat (i, j) indices into a (U, U) table, j != i
    self_index: torch.Tensor  # (U·(U-1),) the i of each of those pairs
    observer_range: torch.Tensor  # (U·(U-1),) detection range of that i
    # cfg.layouts as tensors, (L, 2), (L, 2), (L, F, 2); None without a layout set
    layout_command_post: torch.Tensor | None = None
    layout_airport: torch.Tensor | None = None
    layout_fire_units: torch.Tensor | None = None

    @classmethod
    def from_config(cls, cfg: ScenarioConfig, device: torch.device | str = "cpu") -> "BattleConstants":
        device = torch.device(device)
        f32 = dict(dtype=torch.float32, device=device)
        uav_range = torch.tensor([cfg.detect_uav_range] * N_DETECT + [cfg.attack_uav_range] * N_ATTACK, **f32)
        is_attack = torch.tensor([False] * N_DETECT + [True] * N_ATTACK, device=device)
        red_start = torch.tensor(list(cfg.red_detect_start) + list(cfg.red_attack_start), **f32)
        other = torch.tensor([[j for j in range(N_UAV) if j != i] for i in range(N_UAV)], device=device)
        layouts = {}
        if cfg.layouts:
            layouts = dict(
                layout_command_post=torch.tensor([cp for cp, _, _ in cfg.layouts], **f32),
                layout_airport=torch.tensor([ap for _, ap, _ in cfg.layouts], **f32),
                layout_fire_units=torch.tensor([fu for _, _, fu in cfg.layouts], **f32),
            )
        return cls(
            cfg=cfg,
            device=device,
            uav_range=uav_range,
            is_attack=is_attack,
            red_start=red_start,
            command_post=torch.tensor(cfg.command_post, **f32),
            airport=torch.tensor(cfg.airport, **f32),
            fire_units=torch.tensor(cfg.fire_units, **f32),
            other_index=other,
            # 9 = OTHER_DIM of uavswarm.scenario.observe (not imported: observe imports this module)
            other_feature_index=(other.unsqueeze(-1) * 9 + torch.arange(9, device=device)).reshape(-1),
            other_pair_index=(torch.arange(N_UAV, device=device).unsqueeze(-1) * N_UAV + other).reshape(-1),
            self_index=torch.arange(N_UAV, device=device).repeat_interleave(N_UAV - 1),
            observer_range=uav_range.repeat_interleave(N_UAV - 1),
            **layouts,
        )


def _uniform(lo_hi: tuple[float, float], u: torch.Tensor) -> torch.Tensor:
    return lo_hi[0] + (lo_hi[1] - lo_hi[0]) * u


def sample_layout(
    cfg: ScenarioConfig,
    batch: int,
    generator: torch.Generator | None = None,
    device: torch.device | str = "cpu",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``batch`` draws of blue's layout from the task distribution of ``cfg``.

    Command post uniform in the box ``random_command_post_x × random_command_post_y``; the
    airport at a uniform distance in ``random_airport_dist`` from it, at a uniform bearing; each
    fire unit at a uniform distance in ``random_fire_unit_dist`` at a bearing uniform in the
    half-plane facing red (west, ``π ± π/2``) so the SAMs screen the command post; everything
    clamped into the map. Uses ``4 + 2F`` uniforms per battle from ``generator``.

    Args:
        cfg: the scenario config (its ``random_*`` bounds are used whatever ``randomize_layout``).
        batch: number of layouts.
        generator: the random generator (on ``device``).
        device: where the tensors are made.

    Returns:
        ``command_post (batch, 2)``, ``airport (batch, 2)``, ``fire_units (batch, F, 2)``.

    Examples:
        >>> cp, ap, fu = sample_layout(ScenarioConfig(), 5, torch.Generator().manual_seed(0))
        >>> fu.shape
        torch.Size([5, 3, 2])
    """
    u = torch.rand((batch, 4 + 2 * N_FIRE_UNITS), generator=generator, device=device)
    cp = torch.stack([_uniform(cfg.random_command_post_x, u[:, 0]), _uniform(cfg.random_command_post_y, u[:, 1])], -1)
    ap_dist = _uniform(cfg.random_airport_dist, u[:, 2])
    ap_bearing = 2 * math.pi * u[:, 3]
    ap = cp + ap_dist[:, None] * torch.stack([ap_bearing.cos(), ap_bearing.sin()], -1)
    fu_dist = _uniform(cfg.random_fire_unit_dist, u[:, 4 : 4 + N_FIRE_UNITS])  # (B, F)
    fu_bearing = math.pi + (u[:, 4 + N_FIRE_UNITS :] - 0.5) * math.pi  # (B, F)
    fu = cp[:, None] + fu_dist[..., None] * torch.stack([fu_bearing.cos(), fu_bearing.sin()], -1)
    size = cfg.map_size
    return cp.clamp(0, size), ap.clamp(0, size), fu.clamp(0, size)


def draw_layout(
    const: BattleConstants, batch: int, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Blue's layout for ``batch`` battles: the fixed one, or a draw of the task distribution.

    With ``randomize_layout=True`` every battle gets its own :func:`sample_layout` draw; with a
    layout set (``cfg.layouts``, see :func:`~uavswarm.scenario.config.layout_set`) every battle
    gets one of the set's layouts, uniformly (one ``randint`` per battle from ``generator``);
    otherwise the config's fixed positions are repeated.

    Args:
        const: the battle constants.
        batch: number of battles.
        generator: the random generator (on ``const.device``).

    Returns:
        ``command_post (batch, 2)``, ``airport (batch, 2)``, ``fire_units (batch, F, 2)``.

    Examples:
        >>> const = BattleConstants.from_config(ScenarioConfig(randomize_layout=True))
        >>> cp, ap, fu = draw_layout(const, 5, torch.Generator().manual_seed(0))
        >>> fu.shape
        torch.Size([5, 3, 2])
    """
    if const.layout_command_post is not None:
        pick = torch.randint(len(const.layout_command_post), (batch,), generator=generator, device=const.device)
        return const.layout_command_post[pick], const.layout_airport[pick], const.layout_fire_units[pick]
    if not const.cfg.randomize_layout:
        return (
            const.command_post.expand(batch, 2).clone(),
            const.airport.expand(batch, 2).clone(),
            const.fire_units.expand(batch, N_FIRE_UNITS, 2).clone(),
        )
    return sample_layout(const.cfg, batch, generator, const.device)


def state_from_fields(*, batch_size: torch.Size, device: torch.device, **fields: torch.Tensor) -> BattleState:
    """A :class:`BattleState` of ``fields`` that already have their final shape, dtype and device.

    The hot paths (the step, partial resets) build states with it: it skips the per-field
    validation of the tensorclass constructor (about 0.15 ms a step at 4096 battles).
    """
    return BattleState._from_tensordict(TensorDict._new_unsafe(fields, batch_size=batch_size, device=device))


def initial_state(
    const: BattleConstants, batch: int, generator: torch.Generator | None = None
) -> BattleState:
    """The state at the start of ``batch`` battles (red at its start, all radars off).

    Args:
        const: the battle constants.
        batch: number of battles.
        generator: random generator for the task distribution's layouts.

    Examples:
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> initial_state(const, 3).arm_left.tolist()[0]
        [4, 4, 4]
    """
    cfg, dev = const.cfg, const.device
    cp, ap, fu = draw_layout(const, batch, generator)
    slots = cfg.sam_max_in_flight
    zeros_l = lambda *s: torch.zeros((batch, *s), dtype=torch.long, device=dev)  # noqa: E731
    false = lambda *s: torch.zeros((batch, *s), dtype=torch.bool, device=dev)  # noqa: E731
    return BattleState(
        uav_pos=const.red_start.expand(batch, N_UAV, 2).clone(),
        uav_heading=torch.full((batch, N_UAV), cfg.start_heading, device=dev),
        uav_speed=torch.full((batch, N_UAV), cfg.start_speed, device=dev),
        uav_alive=torch.ones((batch, N_UAV), dtype=torch.bool, device=dev),
        uav_last_action=torch.zeros((batch, N_UAV, 3), device=dev),
        arm_left=torch.full((batch, N_ATTACK), cfg.arm_per_uav, dtype=torch.long, device=dev),
        atg_left=torch.full((batch, N_ATTACK), cfg.atg_per_uav, dtype=torch.long, device=dev),
        attack_reload=torch.zeros((batch, N_ATTACK), dtype=torch.long, device=dev),
        fire_unit_pos=fu,
        radar_on=false(N_FIRE_UNITS),
        radar_destroyed=false(N_FIRE_UNITS),
        radar_on_steps=zeros_l(N_FIRE_UNITS),
        fire_unit_alerted=false(N_FIRE_UNITS),
        fire_unit_known=false(N_FIRE_UNITS),
        sam_left=torch.full((batch, N_FIRE_UNITS), cfg.sam_missiles, dtype=torch.long, device=dev),
        sam_launched=zeros_l(N_FIRE_UNITS),
        missile_pos=fu[:, :, None, :].expand(batch, N_FIRE_UNITS, slots, 2).clone(),
        missile_target=zeros_l(N_FIRE_UNITS, slots),
        missile_active=false(N_FIRE_UNITS, slots),
        missile_age=zeros_l(N_FIRE_UNITS, slots),
        command_post_pos=cp,
        airport_pos=ap,
        command_post_destroyed=false(),
        airport_destroyed=false(),
        red_shot_target=zeros_l(N_ATTACK),
        red_shot_kill=false(N_ATTACK),
        step=zeros_l(),
        batch_size=[batch],
        device=dev,
    )
