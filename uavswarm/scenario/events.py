"""What happened in one step of the battle: the optional event record, as tensors and as text.

:func:`~uavswarm.scenario.battle_step` computes the record only when asked
(``record_events=True``; :class:`uavswarm.envs.SwarmEnv` passes its ``record_events`` flag), from
the intermediate results of its own rules, so a battle without the record does no extra work.
The record is a dict of batch-first tensors, one entry per key of :data:`EVENT_KEYS`: who fired
what at whom and with which result, which radars switched on, what each SAM in the air did, and
what destroyed each UAV, fire unit and strategic target this step. :func:`describe_events` turns
one battle's record into plain dicts with a readable ``text``, the lines of the after-action
log that :func:`uavswarm.envs.record_episode` writes beside its GIF. Key meanings:
``docs/environment.md`` ("Event record").
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from uavswarm.scenario.config import N_ATTACK, N_DETECT, N_FIRE_UNITS, N_TARGETS, N_UAV, TARGET_NAMES

__all__ = [
    "EVENT_KEYS", "WEAPON_NAMES", "SAM_OUTCOMES", "UAV_NAMES", "FIRE_UNIT_NAMES",
    "battle_events", "no_events", "event_shape", "describe_events",
]

#: ``shot_weapon`` values.
WEAPON_NAMES = ("none", "ARM", "ATG")
#: ``sam_outcome`` values, for the SAM a slot held at the start of the step.
SAM_OUTCOMES = (
    "none",  # the slot was empty
    "in_flight",  # guided on, still flying
    "kill",  # reached its target and destroyed it
    "survived",  # reached its target, which survived
    "radar_destroyed",  # self-destructed: its fire unit's radar is destroyed
    "guidance_lost",  # self-destructed: its target was already destroyed or left the radar's cover
    "flight_time_over",  # self-destructed after sam_max_flight seconds
)
UAV_NAMES = tuple(f"detect_{i}" for i in range(N_DETECT)) + tuple(f"attack_{i}" for i in range(N_ATTACK))
FIRE_UNIT_NAMES = TARGET_NAMES[1 : 1 + N_FIRE_UNITS]

#: name -> (dtype, trailing shape after ``(B,)``; ``"S"`` is ``sam_max_in_flight``, the value
#: of a battle or slot where nothing happened).
EVENT_KEYS: dict[str, tuple[torch.dtype, tuple, float | int | bool]] = {
    "shot_target": (torch.int64, (N_ATTACK,), 0),
    "shot_weapon": (torch.int64, (N_ATTACK,), 0),
    "shot_distance": (torch.float32, (N_ATTACK,), 0.0),
    "shot_hit": (torch.bool, (N_ATTACK,), False),
    "shot_kill": (torch.bool, (N_ATTACK,), False),
    "fire_unit_located": (torch.bool, (N_FIRE_UNITS,), False),
    "fire_unit_alerted": (torch.bool, (N_FIRE_UNITS,), False),
    "radar_switched_on": (torch.bool, (N_FIRE_UNITS,), False),
    "sam_launched": (torch.int64, (N_FIRE_UNITS,), 0),
    "sam_launch_target": (torch.int64, (N_FIRE_UNITS,), -1),
    "sam_target": (torch.int64, (N_FIRE_UNITS, "S"), -1),
    "sam_outcome": (torch.int64, (N_FIRE_UNITS, "S"), 0),
    "uav_destroyed_by": (torch.int64, (N_UAV,), -1),
    "fire_unit_destroyed_by": (torch.int64, (N_FIRE_UNITS,), -1),
    "command_post_destroyed_by": (torch.int64, (), -1),
    "airport_destroyed_by": (torch.int64, (), -1),
}


def event_shape(key: str, n_slots: int) -> tuple[int, ...]:
    """The trailing shape of ``key`` (after the batch) with ``n_slots`` SAM slots per fire unit.

    Examples:
        >>> event_shape("sam_outcome", 4)
        (3, 4)
    """
    return tuple(n_slots if n == "S" else n for n in EVENT_KEYS[key][1])


def no_events(batch: int, n_slots: int, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """The record of ``batch`` battles in which nothing happened (what a reset reports).

    Examples:
        >>> no_events(2, 4)["sam_target"].shape
        torch.Size([2, 3, 4])
    """
    return {
        key: torch.full((batch, *event_shape(key, n_slots)), empty, dtype=dtype, device=device)
        for key, (dtype, _, empty) in EVENT_KEYS.items()
    }


def _first_index(hits: torch.Tensor, dim: int) -> torch.Tensor:
    """The first index along ``dim`` where the bool ``hits`` is true, ``-1`` where none is."""
    first = hits.to(torch.uint8).argmax(dim)  # argmax returns the first of equal maxima
    return torch.where(hits.any(dim), first, -1)


def battle_events(
    *,
    shots: Mapping[str, torch.Tensor],
    hit: torch.Tensor,
    known_before: torch.Tensor,
    known: torch.Tensor,
    alerted_before: torch.Tensor,
    alerted: torch.Tensor,
    radar_on_before: torch.Tensor,
    radar_on: torch.Tensor,
    radar_destroyed: torch.Tensor,
    missile_active_before: torch.Tensor,
    missile_target_before: torch.Tensor,
    flights: Mapping[str, torch.Tensor],
    n_launch: torch.Tensor,
    launch_target: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """The event record of one step, from the intermediate results of :func:`battle_step`.

    Args:
        shots: the dict of :func:`~uavswarm.scenario.weapons.red_fire`.
        hit: ``(B, A)`` bool, which shots hit (:func:`~uavswarm.scenario.weapons.shot_hits`).
        known_before, known: ``(B, F)`` bool, red's picture before and after this step's sensing.
        alerted_before, alerted: ``(B, F)`` bool, blue's early warning before and after.
        radar_on_before, radar_on: ``(B, F)`` bool, before and after this step's switch-ons.
        radar_destroyed: ``(B, F)`` bool after red's fire (what the SAMs in flight saw).
        missile_active_before, missile_target_before: ``(B, F, S)``, the slots at the start.
        flights: the dict of :func:`~uavswarm.scenario.weapons.advance_sam_missiles`.
        n_launch, launch_target: ``(B, F)`` int64, blue's new salvos and their UAV.

    Returns:
        ``{key: tensor}`` for every key of :data:`EVENT_KEYS`.

    Examples:
        >>> from uavswarm.scenario import ScenarioConfig, BattleConstants, initial_state, battle_step, n_random
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> s = initial_state(const, 2)
        >>> _, out = battle_step(s, const, torch.zeros(2, 7), torch.zeros(2, 7), torch.zeros(2, 3, dtype=torch.long),
        ...                      torch.rand(2, n_random(const)), record_events=True)
        >>> sorted(out["events"]) == sorted(EVENT_KEYS), out["events"]["uav_destroyed_by"].tolist()[0]
        (True, [-1, -1, -1, -1, -1, -1, -1])
    """
    fired = shots["fired"]
    kill = shots["shot_kill"]
    shot_target = shots["shot_target"]

    # SAMs that were in the air at the start of the step: what became of each
    guided, impact, sam_kill = flights["guided"], flights["impact"], flights["kill"]
    self_destruct = torch.where(radar_destroyed.unsqueeze(-1), 4, 5)  # unguided: why
    flying_on = torch.where(flights["missile_active"], 1, 6)
    outcome = torch.where(guided, torch.where(impact, torch.where(sam_kill, 2, 3), flying_on), self_destruct)
    outcome = torch.where(missile_active_before, outcome, 0)

    # who destroyed what: the first shooter (lowest index) whose shot killed it
    b, f, s = missile_target_before.shape
    killed_by_unit = torch.zeros((b, f, N_UAV), dtype=torch.float32, device=fired.device).scatter_add_(
        2, missile_target_before, sam_kill.to(torch.float32)
    ) > 0  # (B, F, U)
    targets = torch.arange(N_TARGETS, device=fired.device)
    killed_by_shooter = (shot_target.unsqueeze(-1) == targets) & kill.unsqueeze(-1)  # (B, A, T)
    target_destroyed_by = _first_index(killed_by_shooter, 1)  # (B, T)

    return {
        "shot_target": shot_target,
        "shot_weapon": torch.where(shots["used_arm"], 1, torch.where(fired, 2, 0)),
        "shot_distance": torch.where(fired, shots["distance"], 0.0),
        "shot_hit": hit,
        "shot_kill": kill,
        "fire_unit_located": known & ~known_before,
        "fire_unit_alerted": alerted & ~alerted_before,
        "radar_switched_on": radar_on & ~radar_on_before,
        "sam_launched": n_launch,
        "sam_launch_target": torch.where(n_launch > 0, launch_target, -1),
        "sam_target": torch.where(missile_active_before, missile_target_before, -1),
        "sam_outcome": outcome,
        "uav_destroyed_by": _first_index(killed_by_unit, 1),
        "fire_unit_destroyed_by": target_destroyed_by[:, 1 : 1 + N_FIRE_UNITS],
        "command_post_destroyed_by": target_destroyed_by[:, 1 + N_FIRE_UNITS],
        "airport_destroyed_by": target_destroyed_by[:, 2 + N_FIRE_UNITS],
    }


def describe_events(events: Mapping[str, torch.Tensor], index: int = 0, *, step: int | None = None) -> list[dict]:
    """Battle ``index`` of an event record as plain dicts, in the rule order of the step.

    Each dict has ``"type"`` (``located``, ``shot``, ``alerted``, ``radar_on``, ``sam``,
    ``sam_launch``, ``destroyed``), the names involved (``detect_0``..``attack_2``,
    ``fire_unit_0``..``fire_unit_2``, ``command_post``, ``airport``), numbers where they apply,
    ``"step"`` when given and a readable ``"text"``. SAMs still guided on are not listed (only
    launches and how each SAM ended).

    Args:
        events: the record, e.g. ``td["next", "events"]`` of a :class:`~uavswarm.envs.SwarmEnv`
            built with ``record_events=True``, or ``battle_step(..., record_events=True)[1]["events"]``.
        index: which battle of the batch.
        step: the step the record belongs to (copied into every dict).

    Returns:
        a list of JSON-serializable dicts (empty when nothing happened).

    Examples:
        >>> ev = no_events(1, 4)
        >>> ev["radar_switched_on"][0, 2] = True
        >>> [e["text"] for e in describe_events(ev, step=7)]
        ['fire_unit_2 switches its radar on']
    """
    one = {key: events[key][index].detach().cpu().tolist() for key in EVENT_KEYS}
    out: list[dict] = []

    def add(kind: str, text: str, **fields) -> None:
        entry = {"step": step} if step is not None else {}
        entry.update(type=kind, **fields, text=text)
        out.append(entry)

    for k in range(N_FIRE_UNITS):
        if one["fire_unit_located"][k]:
            add("located", f"red locates {FIRE_UNIT_NAMES[k]}", fire_unit=FIRE_UNIT_NAMES[k])
    for a in range(N_ATTACK):
        target = one["shot_target"][a]
        if target == 0:
            continue
        shooter, weapon, name = UAV_NAMES[N_DETECT + a], WEAPON_NAMES[one["shot_weapon"][a]], TARGET_NAMES[target]
        hit, kill, dist = bool(one["shot_hit"][a]), bool(one["shot_kill"][a]), round(one["shot_distance"][a], 2)
        result = "hit, destroyed" if kill else ("hit, not destroyed" if hit else "missed")
        add("shot", f"{shooter} fires an {weapon} at {name} from {dist:.1f} km: {result}", shooter=shooter,
            weapon=weapon, target=name, distance_km=dist, hit=hit, kill=kill)
    destroyed = [(FIRE_UNIT_NAMES[k], one["fire_unit_destroyed_by"][k]) for k in range(N_FIRE_UNITS)]
    destroyed += [("command_post", one["command_post_destroyed_by"]), ("airport", one["airport_destroyed_by"])]
    for name, shooter in destroyed:
        if shooter >= 0:
            weapon = WEAPON_NAMES[one["shot_weapon"][shooter]]
            add("destroyed", f"{name} is destroyed by an {weapon} of {UAV_NAMES[N_DETECT + shooter]}",
                target=name, by=UAV_NAMES[N_DETECT + shooter], weapon=weapon)
    for k in range(N_FIRE_UNITS):
        if one["fire_unit_alerted"][k]:
            add("alerted", f"{FIRE_UNIT_NAMES[k]} is cued by early warning", fire_unit=FIRE_UNIT_NAMES[k])
    for k in range(N_FIRE_UNITS):
        if one["radar_switched_on"][k]:
            add("radar_on", f"{FIRE_UNIT_NAMES[k]} switches its radar on", fire_unit=FIRE_UNIT_NAMES[k])
    sentences = {
        "kill": "hits {t} and destroys it", "survived": "hits {t}, which survives",
        "radar_destroyed": "aimed at {t} self-destructs: its radar is destroyed",
        "guidance_lost": "aimed at {t} self-destructs: guidance lost",
        "flight_time_over": "aimed at {t} self-destructs: flight time over",
    }
    for k in range(N_FIRE_UNITS):
        for slot, code in enumerate(one["sam_outcome"][k]):
            outcome = SAM_OUTCOMES[code]
            if outcome in ("none", "in_flight"):
                continue
            target = UAV_NAMES[one["sam_target"][k][slot]]
            add("sam", f"a SAM of {FIRE_UNIT_NAMES[k]} " + sentences[outcome].format(t=target),
                fire_unit=FIRE_UNIT_NAMES[k], slot=slot, target=target, outcome=outcome)
    for i, unit in enumerate(one["uav_destroyed_by"]):
        if unit >= 0:
            add("destroyed", f"{UAV_NAMES[i]} is destroyed by a SAM of {FIRE_UNIT_NAMES[unit]}",
                target=UAV_NAMES[i], by=FIRE_UNIT_NAMES[unit], weapon="SAM")
    for k in range(N_FIRE_UNITS):
        n = one["sam_launched"][k]
        if n > 0:
            target = UAV_NAMES[one["sam_launch_target"][k]]
            add("sam_launch", f"{FIRE_UNIT_NAMES[k]} launches {n} SAM{'s' if n > 1 else ''} at {target}",
                fire_unit=FIRE_UNIT_NAMES[k], missiles=n, target=target)
    return out
