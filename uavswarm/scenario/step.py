"""One step of ``B`` battles: the pure functions of this package composed in the rule order.

Order within a step (all battles at once, no loop over battles or UAVs):

1. red moves (eq. 8–9, :mod:`~uavswarm.scenario.kinematics`);
2. red senses: emitting radars within a live UAV's range join the shared picture
   (:mod:`~uavswarm.scenario.sensing`);
3. attack UAVs fire ARM/ATG at the selected targets (:func:`~uavswarm.scenario.weapons.red_fire`);
4. blue's early warning and radar-on timing (:mod:`~uavswarm.scenario.blue`);
5. SAMs in flight advance, self-destruct if their radar was destroyed (also in step 3) or
   guidance is lost, and kill on impact (:func:`~uavswarm.scenario.weapons.advance_sam_missiles`);
6. blue launches new salvos (:func:`~uavswarm.scenario.weapons.launch_sam_missiles`);
7. rewards (Table 2, :mod:`~uavswarm.scenario.rewards`) and the end of the battle: red wins
   iff the command post is destroyed (terminated); the battle also terminates, lost, once red
   cannot win any more (no live attack UAV with an ATG left); else it is truncated after
   ``max_steps``.

All randomness comes from one ``(B, N_RANDOM)`` tensor of uniforms the caller draws, so a step
is a deterministic function of its inputs (tests set the uniforms by hand). With
``record_events=True`` the step also reports what happened in it (:mod:`~uavswarm.scenario.events`),
from the same intermediate results; the battle itself is the same either way.
"""

from __future__ import annotations

import math

import torch

from uavswarm.scenario.blue import blue_doctrine
from uavswarm.scenario.events import battle_events
from uavswarm.scenario.config import N_ATTACK, N_DETECT, N_FIRE_UNITS, N_TARGETS, N_UAV
from uavswarm.scenario.kinematics import move_uavs
from uavswarm.scenario.ops import mask_zero, stack_last
from uavswarm.scenario.rewards import distance_shaping, shaping_distance, team_event_reward, uav_rewards
from uavswarm.scenario.sensing import blue_alert, pairwise_distance, update_red_knowledge
from uavswarm.scenario.state import BattleConstants, BattleState, state_from_fields
from uavswarm.scenario.weapons import advance_sam_missiles, launch_sam_missiles, red_fire, shot_hits

__all__ = ["battle_step", "random_layout", "n_random"]


def random_layout(const: BattleConstants) -> dict[str, slice]:
    """Column slices of the per-step uniform tensor, by use.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig
        >>> random_layout(BattleConstants.from_config(ScenarioConfig()))["red_fire"]
        slice(0, 3, None)
    """
    F, S, U = N_FIRE_UNITS, const.cfg.sam_max_in_flight, N_UAV
    sizes = {"red_fire": N_ATTACK, "radar": F, "fire": F, "salvo": F, "target": F * U, "sam_kill": F * S}
    out, start = {}, 0
    for key, n in sizes.items():
        out[key] = slice(start, start + n)
        start += n
    return out


def n_random(const: BattleConstants) -> int:
    """Number of uniforms one battle consumes per step.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig
        >>> n_random(BattleConstants.from_config(ScenarioConfig()))
        45
    """
    return random_layout(const)["sam_kill"].stop


def battle_step(
    state: BattleState,
    const: BattleConstants,
    turn: torch.Tensor,
    accel: torch.Tensor,
    target_choice: torch.Tensor,
    uniforms: torch.Tensor,
    *,
    record_events: bool = False,
) -> tuple[BattleState, dict[str, torch.Tensor]]:
    """Advance ``B`` battles by one step.

    Args:
        state: the current state (not modified).
        const: the battle constants.
        turn: ``(B, U)`` normalized angular velocity, clipped to ``[-1, 1]``; must be finite
            (a NaN would stay in the UAV's pose; :class:`~uavswarm.envs.SwarmEnv` refuses
            non-finite actions before calling this).
        accel: ``(B, U)`` normalized acceleration, clipped to ``[-1, 1]``; finite likewise.
        target_choice: ``(B, A)`` int64 target numbers of the attack UAVs (``TARGET_NAMES``).
        uniforms: ``(B, n_random(const))`` uniforms in ``[0, 1)``.
        record_events: also return the step's event record under ``"events"`` (a dict of
            :data:`~uavswarm.scenario.events.EVENT_KEYS` tensors; see
            :func:`~uavswarm.scenario.events.battle_events`). Off, nothing extra is computed.

    Returns:
        the new state and a dict of per-step outcomes: ``reward (B, U)``, ``team_reward (B,)``,
        ``shaping (B, U)``, ``terminated``, ``truncated``, ``win`` ``(B,)`` bool, and the events
        ``command_post_destroyed_now``, ``airport_destroyed_now`` (bool), ``radars_destroyed_now``,
        ``detect_lost_now``, ``attack_lost_now`` (int64), all ``(B,)``, and ``alive_before (B, U)``
        bool, who was alive at the start of the step (who gets a reward); with
        ``record_events``, also ``events``.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> s = initial_state(const, 4)
        >>> s2, out = battle_step(s, const, torch.zeros(4, 7), torch.zeros(4, 7),
        ...     torch.zeros(4, 3, dtype=torch.long), torch.rand(4, n_random(const)))
        >>> s2.step.tolist(), out["reward"].shape
        ([1, 1, 1, 1], torch.Size([4, 7]))
    """
    cfg = const.cfg
    b = state.uav_pos.shape[0]
    cols = random_layout(const)
    alive0 = state.uav_alive
    fu_pos = state.fire_unit_pos
    radar_destroyed0 = state.radar_destroyed

    # 1. kinematics
    pos, heading, speed = move_uavs(
        state.uav_pos, state.uav_heading, state.uav_speed, alive0, turn, accel,
        dt=cfg.dt, max_turn_rate=cfg.max_turn_rate, max_accel=cfg.max_accel,
        v_min=cfg.v_min, v_max=cfg.v_max, map_size=cfg.map_size,
    )
    # stored (B, F, U): the reductions over UAVs (sensing, alert, blue's targeting) then run
    # over contiguous memory; uav_fu_dist is the same data seen as (B, U, F). The distances of
    # the positions before the move (for the shaping term) come from the same call.
    pos_both = torch.cat((state.uav_pos, pos), 1)  # (B, 2U, 2): before, after
    fu_both_dist = pairwise_distance(fu_pos, pos_both)  # (B, F, 2U)
    fu_uav_dist = fu_both_dist[:, :, N_UAV:]  # (B, F, U), after the move
    uav_fu_dist = fu_uav_dist.transpose(1, 2)  # (B, U, F) view

    # 2. shared red picture (radars emitting since the last step)
    radar_on0 = state.radar_on
    known = update_red_knowledge(
        state.fire_unit_known, radar_on0 & ~radar_destroyed0, uav_fu_dist, alive0, const.uav_range
    )

    # 3. red fire
    shots = red_fire(
        target_choice, pos[:, N_DETECT:], alive0[:, N_DETECT:], state.arm_left, state.atg_left,
        state.attack_reload, fu_pos, known, radar_on0, radar_destroyed0, state.command_post_pos, state.airport_pos,
        state.command_post_destroyed, state.airport_destroyed, uniforms[:, cols["red_fire"]],
        shoot_range=cfg.shoot_range, high_kill_range=cfg.high_kill_range, hit_prob=cfg.hit_prob,
        kill_prob_high=cfg.kill_prob_high, kill_prob_low=cfg.kill_prob_low,
        reload_steps=cfg.red_reload_steps,
    )
    radar_destroyed = shots["radar_destroyed"]

    # 4. blue early warning and radar timing; 5. SAMs in flight; 6. new launches
    alerted = blue_alert(state.fire_unit_alerted, uav_fu_dist, alive0, cfg.alert_range)
    flights = advance_sam_missiles(
        state.missile_pos, state.missile_target, state.missile_active, state.missile_age,
        radar_destroyed, fu_pos, pos, alive0, uniforms[:, cols["sam_kill"]].view(b, N_FIRE_UNITS, -1),
        step_length=cfg.sam_speed * cfg.dt, kill_prob=cfg.sam_kill_prob, radar_range=cfg.radar_range,
        max_age=max(1, math.ceil(cfg.sam_max_flight / cfg.dt)), fu_uav_dist=fu_uav_dist,
    )
    alive = alive0 & ~flights["uav_killed"]
    blue = blue_doctrine(
        radar_on0, radar_destroyed, state.radar_on_steps, alerted, state.sam_left,
        flights["missile_active"], fu_uav_dist, alive,
        uniforms[:, cols["radar"]], uniforms[:, cols["fire"]], uniforms[:, cols["salvo"]],
        uniforms[:, cols["target"]].view(b, N_FIRE_UNITS, N_UAV),
        radar_on_prob=cfg.radar_on_prob, reaction_delay=cfg.reaction_delay, fire_prob=cfg.fire_prob,
        salvo_max=cfg.salvo_max, engage_range=min(cfg.sam_range, cfg.radar_range),
    )
    n_launch = blue["n_launch"]
    m_pos, m_target, m_active, m_age = launch_sam_missiles(
        n_launch, blue["target"], fu_pos, flights["missile_pos"], state.missile_target,
        flights["missile_active"], flights["missile_age"],
    )

    # 7. outcome and rewards
    cp_now = shots["command_post_destroyed"] & ~state.command_post_destroyed
    ap_now = shots["airport_destroyed"] & ~state.airport_destroyed
    radars_now = (radar_destroyed & ~radar_destroyed0).long().sum(-1)
    lost = alive0 & ~alive
    detect_lost = lost[:, :N_DETECT].long().sum(-1)
    attack_lost = lost[:, N_DETECT:].long().sum(-1)
    win = cp_now
    can_still_win = (alive[:, N_DETECT:] & (shots["atg_left"] > 0)).any(-1)
    terminated = shots["command_post_destroyed"] | ~can_still_win
    step = state.step + 1
    truncated = (step >= cfg.max_steps) & ~terminated
    could_win_before = (alive0[:, N_DETECT:] & (state.atg_left > 0)).any(-1)
    done_before = state.command_post_destroyed | ~could_win_before | (state.step >= cfg.max_steps)
    loss = (terminated | truncated) & ~win & ~done_before
    team = team_event_reward(
        win, loss, cp_now, ap_now, radars_now, detect_lost, attack_lost,
        reward_win=cfg.reward_win, reward_loss=cfg.reward_loss, reward_command_post=cfg.reward_command_post,
        reward_airport=cfg.reward_airport, reward_radar=cfg.reward_radar,
        reward_detect_lost=cfg.reward_detect_lost, reward_attack_lost=cfg.reward_attack_lost,
    )
    targets_counted = ~radar_destroyed0
    # before and after the move in one pass, to the same target set
    d_both = shaping_distance(pos_both, fu_pos, targets_counted, state.command_post_pos, fu_both_dist.transpose(1, 2))
    shaping = torch.where(
        alive0, distance_shaping(d_both[:, :N_UAV], d_both[:, N_UAV:], cfg.shaping_lambda), 0.0
    )
    reward = uav_rewards(team, shaping, alive0)

    # (ϖ/ϖ_max, u/u_max, M/5) of this step, zeros for UAVs dead at its start; columns masked
    # (a select, never a product) at (B, U) size before the stack (a broadcast over the
    # trailing 3 is slower on CPU)
    choice_col = torch.zeros((b, N_UAV), device=pos.device)
    choice_col[:, N_DETECT:] = target_choice.float() / (N_TARGETS - 1)
    last_action = stack_last(
        (mask_zero(alive0, turn.clamp(-1.0, 1.0)), mask_zero(alive0, accel.clamp(-1.0, 1.0)),
         mask_zero(alive0, choice_col))
    )

    new_state = state_from_fields(
        uav_pos=pos, uav_heading=heading, uav_speed=speed, uav_alive=alive, uav_last_action=last_action,
        arm_left=shots["arm_left"], atg_left=shots["atg_left"], attack_reload=shots["reload"], fire_unit_pos=fu_pos,
        radar_on=blue["radar_on"], radar_destroyed=radar_destroyed, radar_on_steps=blue["radar_on_steps"],
        fire_unit_alerted=alerted, fire_unit_known=known,
        sam_left=state.sam_left - n_launch, sam_launched=n_launch,
        missile_pos=m_pos, missile_target=m_target, missile_active=m_active, missile_age=m_age,
        command_post_pos=state.command_post_pos, airport_pos=state.airport_pos,
        command_post_destroyed=shots["command_post_destroyed"], airport_destroyed=shots["airport_destroyed"],
        red_shot_target=shots["shot_target"], red_shot_kill=shots["shot_kill"], step=step,
        batch_size=state.batch_size, device=state.device,
    )
    outcome = {
        "reward": reward, "team_reward": team, "shaping": shaping, "terminated": terminated,
        "truncated": truncated, "win": win, "command_post_destroyed_now": cp_now,
        "airport_destroyed_now": ap_now, "radars_destroyed_now": radars_now,
        "detect_lost_now": detect_lost, "attack_lost_now": attack_lost, "alive_before": alive0,
    }
    if record_events:
        outcome["events"] = battle_events(
            shots=shots, hit=shot_hits(shots["fired"], uniforms[:, cols["red_fire"]], cfg.hit_prob),
            known_before=state.fire_unit_known, known=known, alerted_before=state.fire_unit_alerted,
            alerted=alerted, radar_on_before=radar_on0, radar_on=blue["radar_on"], radar_destroyed=radar_destroyed,
            missile_active_before=state.missile_active, missile_target_before=state.missile_target,
            flights=flights, n_launch=n_launch, launch_target=blue["target"],
        )
    return new_state, outcome
