"""Red's picture of the fire units: radar off ⇒ unknown; emitting within range ⇒ known by all."""

import torch

from tests.scenario.scenario_helpers import far_red, make_state, step, uniforms
from uavswarm.scenario import observe
from uavswarm.scenario.observe import FIRE_UNIT_DIM, OBS_DIM


def _near_fire_unit_0(const, dist, uav=0):
    """Red far away except UAV ``uav``, placed ``dist`` km west of fire unit 0 (after a step at v_min)."""
    pos = far_red(const)
    fu0 = const.fire_units[0]
    # the UAV flies 1 km east during the step (v_min = 0.1 km/s, dt = 10 s), so start 1 km further west
    pos[0, uav] = fu0 - torch.tensor([dist + 1.0, 0.0])
    return pos


def test_radar_off_means_no_red_knowledge(const):
    """A UAV right next to a fire unit whose radar is off learns nothing about it."""
    state = make_state(const, uav_pos=_near_fire_unit_0(const, 2.0), uav_speed=0.1)
    u = uniforms(const, radar=1.0)  # blue keeps its radar off
    for _ in range(3):
        state, _ = step(state, const, accel=-1.0, u=u)
    assert not state.fire_unit_known.any()
    fu_block = observe(state, const)[0, :, OBS_DIM - 3 * FIRE_UNIT_DIM :]
    assert (fu_block == 0).all()


def test_detect_uav_range_is_10_km(const):
    """An emitting fire unit is located by a detect UAV at 9.5 km but not at 10.5 km."""
    for dist, expected in ((9.5, True), (10.5, False)):
        state = make_state(const, uav_pos=_near_fire_unit_0(const, dist), uav_speed=0.1,
                           radar_on=[True, False, False])
        state, _ = step(state, const, accel=-1.0, u=uniforms(const, radar=1.0))
        assert state.fire_unit_known[0, 0].item() is expected


def test_attack_uav_range_is_35_km(const):
    """An emitting fire unit is located by an attack UAV at 34.5 km but not at 35.5 km."""
    for dist, expected in ((34.5, True), (35.5, False)):
        state = make_state(const, uav_pos=_near_fire_unit_0(const, dist, uav=5), uav_speed=0.1,
                           radar_on=[True, False, False])
        state, _ = step(state, const, accel=-1.0, u=uniforms(const, radar=1.0, fire=1.0))
        assert state.fire_unit_known[0, 0].item() is expected


def test_detection_is_shared_by_all_red_uavs(const):
    """What detect UAV 0 locates appears in every live UAV's observation, however far it is."""
    state = make_state(const, uav_pos=_near_fire_unit_0(const, 5.0), uav_speed=0.1,
                       radar_on=[True, False, False])
    state, _ = step(state, const, accel=-1.0, u=uniforms(const, radar=1.0, fire=1.0))
    obs = observe(state, const)[0]  # (U, OBS_DIM)
    fu0 = obs[:, OBS_DIM - 3 * FIRE_UNIT_DIM : OBS_DIM - 2 * FIRE_UNIT_DIM]  # (U, 6)
    assert (fu0[:, 0] == 1).all(), "every UAV must see fire unit 0 as known"
    assert torch.allclose(fu0[:, 1:3], (const.fire_units[0] / 240.0).expand(7, 2))
    assert (fu0[:, 3] == 1).all()  # emitting
    far = (state.uav_pos[0, 1:] - const.fire_units[0]).norm(dim=-1)
    assert (far > 35.0).all(), "the other UAVs really are out of their own range"


def test_knowledge_persists(const):
    """A located fire unit stays known after the locating UAV leaves its range."""
    state = make_state(const, uav_pos=_near_fire_unit_0(const, 5.0), uav_speed=0.1,
                       radar_on=[True, False, False])
    state, _ = step(state, const, accel=-1.0, u=uniforms(const, radar=1.0, fire=1.0))
    state.uav_pos = far_red(const)
    state, _ = step(state, const, u=uniforms(const, radar=1.0, fire=1.0))
    assert state.fire_unit_known[0, 0]
