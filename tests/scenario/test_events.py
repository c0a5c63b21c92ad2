"""The event record of battle_step (uavswarm.scenario.events): it says who fired what at whom and
with which result, what each SAM did, and what destroyed each UAV and blue object, in agreement
with the state; asking for it changes nothing of the battle."""

import json

import torch

from tests.scenario.scenario_helpers import far_red, make_state, step, uniforms
from uavswarm.scenario import BattleConstants, ScenarioConfig, battle_step, initial_state, n_random
from uavswarm.scenario.events import EVENT_KEYS, SAM_OUTCOMES, describe_events, no_events


def _texts(events, index=0):
    return [e["text"] for e in describe_events(events, index)]


def _arm_kill_setup(const):
    """attack_0 10 km west of emitting, located fire unit 0 after the step; detect_0 the target of
    two SAMs of unit 0 in flight and of one SAM of unit 1 (as in test_weapons)."""
    pos = far_red(const)
    fu = const.fire_units
    pos[0, 4] = fu[0] - torch.tensor([11.0, 0.0])
    pos[0, 0] = fu[0] - torch.tensor([21.0, 0.0])
    state = make_state(
        const, uav_pos=pos, uav_speed=0.1, radar_on=True, radar_on_steps=5, fire_unit_alerted=True,
        fire_unit_known=[True, False, False],
        missile_active=[[True, True, False, False], [True, False, False, False], [False] * 4],
        missile_pos=fu[:, None, :].expand(3, 4, 2) - torch.tensor([5.0, 0.0]),
    )
    return state


def test_arm_shot_and_what_became_of_the_sams(const):
    """A sure ARM kill on fire unit 0: the shot, the unit's destruction and its cause, and its two
    SAMs self-destructing for that reason, while unit 1's SAM flies on."""
    state = _arm_kill_setup(const)
    u = uniforms(const, fill=0.99, red_fire=0.0, fire=0.0)
    new, out = step(state, const, accel=-1.0, choice=[1, 0, 0], u=u, record_events=True)
    ev = out["events"]
    assert ev["shot_target"][0].tolist() == [1, 0, 0] and ev["shot_weapon"][0].tolist() == [1, 0, 0]
    assert ev["shot_hit"][0].tolist() == [True, False, False] and ev["shot_kill"][0].tolist() == [True, False, False]
    assert abs(ev["shot_distance"][0, 0].item() - 10.0) < 1e-3
    assert ev["fire_unit_destroyed_by"][0].tolist() == [0, -1, -1]
    assert ev["sam_outcome"][0, 0].tolist() == [SAM_OUTCOMES.index("radar_destroyed")] * 2 + [0, 0]
    assert ev["sam_outcome"][0, 1].tolist() == [SAM_OUTCOMES.index("in_flight"), 0, 0, 0]
    assert ev["sam_target"][0, 0].tolist() == [0, 0, -1, -1]
    assert ev["uav_destroyed_by"][0].tolist() == [-1] * 7
    texts = _texts(ev)
    assert "attack_0 fires an ARM at fire_unit_0 from 10.0 km: hit, destroyed" in texts
    assert "fire_unit_0 is destroyed by an ARM of attack_0" in texts
    assert texts.count("a SAM of fire_unit_0 aimed at detect_0 self-destructs: its radar is destroyed") == 2
    assert texts.index("attack_0 fires an ARM at fire_unit_0 from 10.0 km: hit, destroyed") < texts.index(
        "a SAM of fire_unit_0 aimed at detect_0 self-destructs: its radar is destroyed")


def test_hit_and_kill_come_from_the_one_uniform(const):
    """u < hit_prob hits, u < hit_prob * kill_prob destroys (0.8 and 0.8 * 0.75 = 0.6 here)."""
    for u_shot, hit, kill, result in [(0.3, True, True, "hit, destroyed"), (0.7, True, False, "hit, not destroyed"),
                                      (0.9, False, False, "missed")]:
        state = _arm_kill_setup(const)
        u = uniforms(const, fill=0.99, red_fire=u_shot)
        new, out = step(state, const, accel=-1.0, choice=[1, 0, 0], u=u, record_events=True)
        ev = out["events"]
        assert ev["shot_hit"][0, 0].item() is hit and ev["shot_kill"][0, 0].item() is kill
        assert new.radar_destroyed[0, 0].item() is kill
        assert f"attack_0 fires an ARM at fire_unit_0 from 10.0 km: {result}" in _texts(ev)


def test_sam_kill_names_its_fire_unit(const):
    """A SAM of fire unit 2 within reach of detect_1 kills it: the UAV's cause is unit 2."""
    pos = far_red(const)
    fu = const.fire_units
    pos[0, 1] = fu[2] - torch.tensor([20.0, 0.0])
    state = make_state(const, uav_pos=pos, uav_speed=0.1, radar_on=True, radar_on_steps=5,
                       missile_active=[[False] * 4, [False] * 4, [False, False, True, False]],
                       missile_pos=fu[:, None, :].expand(3, 4, 2) - torch.tensor([18.0, 0.0]))
    state.missile_target[0, 2, 2] = 1
    new, out = step(state, const, accel=-1.0, u=uniforms(const, fill=0.99, sam_kill=0.0), record_events=True)
    ev = out["events"]
    assert not new.uav_alive[0, 1]
    assert ev["uav_destroyed_by"][0].tolist() == [-1, 2, -1, -1, -1, -1, -1]
    assert ev["sam_outcome"][0, 2, 2].item() == SAM_OUTCOMES.index("kill")
    texts = _texts(ev)
    assert "a SAM of fire_unit_2 hits detect_1 and destroys it" in texts
    assert "detect_1 is destroyed by a SAM of fire_unit_2" in texts


def test_record_agrees_with_the_state_over_random_battles():
    """Over seeded random-action battles, every event matches the change of the state it explains,
    and the battle with the record is bit for bit the battle without it."""
    cfg = ScenarioConfig(randomize_layout=True)
    const = BattleConstants.from_config(cfg)
    b = 256
    g = torch.Generator().manual_seed(5)
    state = initial_state(const, b, g)
    counts = {"shots": 0, "sam_kills": 0, "radar_on": 0, "fire_units": 0}
    for _ in range(cfg.max_steps):
        turn = torch.rand((b, 7), generator=g) * 2 - 1
        accel = torch.rand((b, 7), generator=g) * 2 - 1
        choice = torch.randint(0, 6, (b, 3), generator=g)
        u = torch.rand((b, n_random(const)), generator=g)
        plain, plain_out = battle_step(state, const, turn, accel, choice, u)
        new, out = battle_step(state, const, turn, accel, choice, u, record_events=True)
        ev = out["events"]
        for key in plain._tensordict.keys():
            assert torch.equal(getattr(plain, key), getattr(new, key)), key
        assert set(plain_out) == set(out) - {"events"}
        assert set(ev) == set(EVENT_KEYS)

        fired = ev["shot_target"] > 0
        assert torch.equal(ev["shot_target"], new.red_shot_target) and torch.equal(ev["shot_kill"], new.red_shot_kill)
        assert torch.equal(ev["shot_weapon"] == 1, new.arm_left < state.arm_left)
        assert torch.equal(ev["shot_weapon"] == 2, new.atg_left < state.atg_left)
        assert not (ev["shot_kill"] & ~ev["shot_hit"]).any() and not (ev["shot_hit"] & ~fired).any()
        assert (ev["shot_distance"][fired] <= cfg.shoot_range).all() and (ev["shot_distance"][~fired] == 0).all()
        assert torch.equal(ev["uav_destroyed_by"] >= 0, state.uav_alive & ~new.uav_alive)
        assert torch.equal(ev["fire_unit_destroyed_by"] >= 0, new.radar_destroyed & ~state.radar_destroyed)
        assert torch.equal(ev["command_post_destroyed_by"] >= 0, new.command_post_destroyed & ~state.command_post_destroyed)
        assert torch.equal(ev["airport_destroyed_by"] >= 0, new.airport_destroyed & ~state.airport_destroyed)
        killers = ev["fire_unit_destroyed_by"]
        for k in range(3):  # the named shooter's shot killed that unit
            rows = (killers[:, k] >= 0).nonzero().squeeze(1)
            shooter = killers[rows, k]
            assert (ev["shot_target"][rows, shooter] == k + 1).all() and ev["shot_kill"][rows, shooter].all()
        assert torch.equal(ev["radar_switched_on"], new.radar_on & ~state.radar_on)
        assert torch.equal(ev["fire_unit_located"], new.fire_unit_known & ~state.fire_unit_known)
        assert torch.equal(ev["sam_launched"], new.sam_launched)
        assert torch.equal(ev["sam_launched"], state.sam_left - new.sam_left)
        flying = (ev["sam_outcome"] == SAM_OUTCOMES.index("in_flight")).sum(-1)
        assert torch.equal(flying + ev["sam_launched"], new.missile_active.sum(-1))
        assert torch.equal(ev["sam_outcome"] > 0, state.missile_active)
        kills = ev["sam_outcome"] == SAM_OUTCOMES.index("kill")
        for bi, k, s in kills.nonzero().tolist():  # every SAM kill took a UAV, and the cause is a killing unit
            target = ev["sam_target"][bi, k, s].item()
            unit = ev["uav_destroyed_by"][bi, target].item()
            assert unit >= 0 and (kills[bi, unit] & (ev["sam_target"][bi, unit] == target)).any()
        counts["shots"] += int(fired.sum())
        counts["sam_kills"] += int(kills.sum())
        counts["radar_on"] += int(ev["radar_switched_on"].sum())
        counts["fire_units"] += int((killers >= 0).sum())
        lines = [json.dumps(e) for i in range(0, b, 37) for e in describe_events(ev, i, step=int(new.step[i]))]
        assert all(json.loads(line)["text"] for line in lines)
        state = new
    assert all(n > 0 for n in counts.values()), counts  # every kind of event was exercised


def test_no_events_says_nothing():
    ev = no_events(3, 4)
    assert {k: tuple(v.shape) for k, v in ev.items()}["sam_outcome"] == (3, 3, 4)
    assert all(describe_events(ev, i) == [] for i in range(3))
