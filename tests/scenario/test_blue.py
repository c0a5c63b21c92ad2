"""Blue's SAM doctrine: radar-on timing, no launch with radar off, radar never off, salvos."""

import torch

from tests.scenario.scenario_helpers import far_red, make_state, step, uniforms
from uavswarm.scenario import BattleConstants, ScenarioConfig, battle_step, initial_state, n_random


def _one_uav_near(const, dist=20.0):
    pos = far_red(const)
    pos[0, 0] = const.fire_units[0] - torch.tensor([dist + 1.0, 0.0])
    return pos


def test_radar_off_means_no_launch(const):
    """A cued unit with a UAV in range and every dice roll favourable launches nothing while its radar is off."""
    state = make_state(const, uav_pos=_one_uav_near(const), uav_speed=0.1, fire_unit_alerted=True)
    u = uniforms(const, fill=0.0, radar=1.0)  # fire/salvo/target dice all "yes"; radar stays off
    for _ in range(5):
        state, _ = step(state, const, accel=-1.0, u=u)
        assert not state.missile_active.any() and (state.sam_launched == 0).all()
    assert (state.sam_left == const.cfg.sam_missiles).all()


def test_radar_on_unit_launches(const):
    """The same situation with the radar on (and the reaction delay passed) does launch: the rule above is real."""
    state = make_state(const, uav_pos=_one_uav_near(const), uav_speed=0.1, fire_unit_alerted=True,
                       radar_on=[True, False, False], radar_on_steps=5)
    state, _ = step(state, const, accel=-1.0, u=uniforms(const, fill=0.0, radar=1.0, salvo=0.99))
    assert state.sam_launched[0].tolist() == [2, 0, 0]
    assert state.missile_active[0, 0].sum().item() == 2
    assert (state.missile_target[0, 0][state.missile_active[0, 0]] == 0).all()


def test_reaction_delay(const):
    """A radar switched on this step cannot launch before ``reaction_delay`` further steps."""
    state = make_state(const, uav_pos=_one_uav_near(const), uav_speed=0.1, fire_unit_alerted=True)
    state, _ = step(state, const, accel=-1.0, u=uniforms(const, fill=0.0))
    assert state.radar_on[0, 0] and state.sam_launched[0, 0] == 0
    state, _ = step(state, const, accel=-1.0, u=uniforms(const, fill=0.0))
    assert state.sam_launched[0, 0] > 0


def test_radar_never_switches_off():
    """Over random battles, once a radar is on it is on at every later step (destroyed or not)."""
    const = BattleConstants.from_config(ScenarioConfig(name="t"))
    g = torch.Generator().manual_seed(1)
    b = 256
    state = initial_state(const, b)
    # drive everyone straight at the command post so that radars switch on and get destroyed
    switched = torch.zeros(b, 3, dtype=torch.bool)
    for _ in range(90):
        turn = torch.zeros(b, 7)
        choice = torch.randint(0, 6, (b, 3), generator=g)
        new, _ = battle_step(state, const, turn, torch.ones(b, 7), choice, torch.rand(b, n_random(const), generator=g))
        assert (new.radar_on | ~state.radar_on).all(), "a radar switched off"
        switched |= new.radar_on
        state = new
    assert switched.any(), "the test must exercise radars that are on"


def test_no_alert_no_radar(const):
    """Blue never switches a radar on while no live red UAV has come within the alert range."""
    state = make_state(const, uav_pos=far_red(const))
    state, _ = step(state, const, u=uniforms(const, fill=0.0))
    assert not state.radar_on.any() and not state.fire_unit_alerted.any()


def test_salvo_size_and_target_are_random_among_valid():
    """Salvo sizes are uniform on 1..salvo_max and targets only UAVs inside the engagement range."""
    const = BattleConstants.from_config(ScenarioConfig(name="t"))
    b = 4000
    pos = far_red(const, b)
    fu0 = const.fire_units[0]
    pos[:, 0] = fu0 - torch.tensor([21.0, 0.0])  # in range after the step
    pos[:, 1] = fu0 - torch.tensor([22.0, 2.0])  # in range
    pos[:, 2] = fu0 - torch.tensor([60.0, 0.0])  # out of range
    state = initial_state(const, b)
    state.uav_pos, state.uav_speed = pos, torch.full((b, 7), 0.1)
    state.radar_on = torch.tensor([True, False, False]).expand(b, 3).clone()
    state.radar_on_steps = torch.full((b, 3), 5)
    state.fire_unit_alerted = torch.ones(b, 3, dtype=torch.bool)
    u = torch.rand(b, n_random(const), generator=torch.Generator().manual_seed(0))
    new, _ = battle_step(state, const, torch.zeros(b, 7), -torch.ones(b, 7), torch.zeros(b, 3, dtype=torch.long), u)
    n = new.sam_launched[:, 0]
    fired = n > 0
    assert abs(fired.float().mean().item() - const.cfg.fire_prob) < 0.03
    assert set(n[fired].tolist()) == {1, 2}
    assert abs((n[fired] == 2).float().mean().item() - 0.5) < 0.04
    targets = new.missile_target[:, 0][new.missile_active[:, 0]]
    assert set(targets.tolist()) == {0, 1}
    assert abs((targets == 0).float().mean().item() - 0.5) < 0.04
