"""ARM/ATG rules (range, ARM only vs emitting radars, hit × kill zones) and SAMs in flight."""

import math

import torch

from tests.scenario.scenario_helpers import far_red, make_state, step, uniforms
from uavswarm.scenario.weapons import advance_sam_missiles, red_fire

KW = dict(shoot_range=30.0, high_kill_range=15.0, hit_prob=0.8, kill_prob_high=0.75, kill_prob_low=0.55)


def _fire(choice, dist, *, b=1, known=True, radar_on=True, arm=4, atg=4, u=None, reload=0):
    """One attack UAV at ``dist`` km west of target ``choice`` (fire units and CP laid out far apart)."""
    fu = torch.tensor([[100.0, 100.0], [100.0, 200.0], [200.0, 200.0]]).expand(b, 3, 2)
    cp, ap = torch.tensor([[200.0, 50.0]]).expand(b, 2), torch.tensor([[50.0, 200.0]]).expand(b, 2)
    targets = {1: fu[0, 0], 2: fu[0, 1], 3: fu[0, 2], 4: cp[0], 5: ap[0]}
    pos = (targets[choice] - torch.tensor([dist, 0.0])).expand(b, 1, 2)
    full = lambda v, dt=torch.long: torch.full((b, 1), v, dtype=dt)  # noqa: E731
    flag = lambda v: torch.full((b, 3), v, dtype=torch.bool)  # noqa: E731
    if u is None:
        u = torch.zeros(b, 1)
    return red_fire(full(choice), pos, full(True, torch.bool), full(arm), full(atg), full(reload), fu,
                    flag(known), flag(radar_on), flag(False), cp, ap, torch.zeros(b, dtype=torch.bool),
                    torch.zeros(b, dtype=torch.bool), u, **KW)


def test_shooting_range_is_30_km():
    """A sure-kill shot at 29.9 km destroys the target; at 30.1 km nothing is fired."""
    for choice in (1, 4, 5):
        inside, outside = _fire(choice, 29.9), _fire(choice, 30.1)
        assert inside["fired"].item() and inside["shot_kill"].item()
        assert not outside["fired"].item() and not outside["shot_kill"].item()
        assert outside["arm_left"].item() == 4 and outside["atg_left"].item() == 4
    assert _fire(4, 29.9)["command_post_destroyed"].item()
    assert _fire(5, 29.9)["airport_destroyed"].item()


def test_arm_only_against_emitting_radar():
    """ARMs fly only at emitting radars: a (hypothetically) known silent unit gets no ARM; without ATGs no shot."""
    silent = _fire(1, 10.0, radar_on=False, atg=0)
    assert not silent["fired"].item() and silent["arm_left"].item() == 4
    silent_atg = _fire(1, 10.0, radar_on=False)
    assert silent_atg["fired"].item() and not silent_atg["used_arm"].item() and silent_atg["arm_left"].item() == 4
    emitting = _fire(1, 10.0)
    assert emitting["used_arm"].item() and emitting["arm_left"].item() == 3 and emitting["atg_left"].item() == 4
    assert emitting["radar_destroyed"][0].tolist() == [True, False, False]


def test_atg_against_ground_targets_and_fallback():
    """The command post and airport take ATGs (never ARMs); a fire unit takes an ATG once the ARMs are spent."""
    for choice in (4, 5):
        out = _fire(choice, 10.0)
        assert out["fired"].item() and not out["used_arm"].item() and out["atg_left"].item() == 3
    out = _fire(1, 10.0, arm=0)
    assert out["fired"].item() and not out["used_arm"].item() and out["atg_left"].item() == 3
    assert not _fire(4, 10.0, atg=0)["fired"].item()


def test_unknown_fire_unit_cannot_be_targeted():
    """A fire unit red has not located cannot be shot at, even in range and emitting."""
    assert not _fire(1, 10.0, known=False)["fired"].item()


def test_hold_fire_and_reload():
    """Choice 0 never fires; a reloading UAV does not fire and counts its reload down."""
    assert not _fire(4, 10.0, u=torch.zeros(1, 1)).get("fired").item() is False  # sanity: choice 4 fires
    out = red_fire(torch.zeros(1, 1, dtype=torch.long), torch.zeros(1, 1, 2), torch.ones(1, 1, dtype=torch.bool),
                   torch.full((1, 1), 4), torch.full((1, 1), 4), torch.zeros(1, 1, dtype=torch.long),
                   torch.zeros(1, 3, 2), torch.ones(1, 3, dtype=torch.bool), torch.ones(1, 3, dtype=torch.bool),
                   torch.zeros(1, 3, dtype=torch.bool), torch.zeros(1, 2), torch.zeros(1, 2),
                   torch.zeros(1, dtype=torch.bool), torch.zeros(1, dtype=torch.bool), torch.zeros(1, 1), **KW)
    assert not out["fired"].item() and not out["command_post_destroyed"].item()
    reloading = _fire(4, 10.0, reload=2)
    assert not reloading["fired"].item() and reloading["reload"].item() == 1
    assert _fire(4, 10.0)["reload"].item() == 0  # default reload_steps=0 in the pure call


def test_hit_and_kill_probabilities():
    """P(destroy) = 0.8·0.75 inside the 15 km high-kill zone and 0.8·0.55 beyond it (20,000 seeded shots each)."""
    b = 20000
    g = torch.Generator().manual_seed(0)
    for dist, p in ((5.0, 0.6), (15.0, 0.6), (15.5, 0.44), (29.0, 0.44)):
        for choice in (1, 4):
            out = _fire(choice, dist, b=b, u=torch.rand(b, 1, generator=g))
            assert out["fired"].all()
            rate = out["shot_kill"].float().mean().item()
            sigma = math.sqrt(p * (1 - p) / b)
            assert abs(rate - p) < 5 * sigma, (dist, choice, rate, p)


def test_sam_kill_probability():
    """A SAM reaching its target kills with sam_kill_prob (20,000 seeded impacts)."""
    b, p = 20000, 0.6
    g = torch.Generator().manual_seed(1)
    out = advance_sam_missiles(
        torch.zeros(b, 1, 1, 2), torch.zeros(b, 1, 1, dtype=torch.long), torch.ones(b, 1, 1, dtype=torch.bool),
        torch.zeros(b, 1, 1, dtype=torch.long), torch.zeros(b, 1, dtype=torch.bool), torch.zeros(b, 1, 2),
        torch.tensor([[[3.0, 4.0]]]).expand(b, 1, 2), torch.ones(b, 1, dtype=torch.bool),
        torch.rand(b, 1, 1, generator=g), step_length=10.0, kill_prob=p, radar_range=40.0, max_age=6)
    assert out["impact"].all() and not out["missile_active"].any()
    assert abs(out["uav_killed"].float().mean().item() - p) < 5 * math.sqrt(p * (1 - p) / b)


def test_sam_pursues_and_loses_guidance():
    """A SAM closes by sam_speed·dt per step; it self-destructs when the target leaves radar range or it ages out."""
    args = lambda tgt, age=0: (  # noqa: E731
        torch.zeros(1, 1, 1, 2), torch.zeros(1, 1, 1, dtype=torch.long), torch.ones(1, 1, 1, dtype=torch.bool),
        torch.full((1, 1, 1), age), torch.zeros(1, 1, dtype=torch.bool), torch.zeros(1, 1, 2),
        torch.tensor([[tgt]]), torch.ones(1, 1, dtype=torch.bool), torch.zeros(1, 1, 1))
    out = advance_sam_missiles(*args([30.0, 0.0]), step_length=10.0, kill_prob=0.6, radar_range=40.0, max_age=6)
    assert out["missile_active"].item() and torch.allclose(out["missile_pos"], torch.tensor([10.0, 0.0]))
    out = advance_sam_missiles(*args([41.0, 0.0]), step_length=10.0, kill_prob=0.6, radar_range=40.0, max_age=6)
    assert not out["missile_active"].item() and not out["uav_killed"].any()
    out = advance_sam_missiles(*args([30.0, 0.0], age=5), step_length=10.0, kill_prob=0.6, radar_range=40.0, max_age=6)
    assert not out["missile_active"].item()


def test_destroyed_radar_disables_unit_and_its_missiles(const):
    """An ARM kill on fire unit 0 makes its SAMs in flight vanish at once and the unit never launches again;
    fire unit 1's SAM keeps flying."""
    pos = far_red(const)
    fu = const.fire_units
    pos[0, 4] = fu[0] - torch.tensor([11.0, 0.0])  # attack_0: 10 km from unit 0 after the step
    pos[0, 0] = fu[0] - torch.tensor([21.0, 0.0])  # detect_0: in range of unit 0, the SAMs' target
    state = make_state(
        const, uav_pos=pos, uav_speed=0.1, radar_on=True, radar_on_steps=5, fire_unit_alerted=True,
        fire_unit_known=[True, False, False],
        missile_active=[[True, True, False, False], [True, False, False, False], [False] * 4],
        missile_pos=fu[:, None, :].expand(3, 4, 2) - torch.tensor([5.0, 0.0]),
    )
    state.missile_target[0, 1, 0] = 0
    u = uniforms(const, fill=0.99, red_fire=0.0, fire=0.0)  # ARM sure to kill; every unit wants to fire
    new, out = step(state, const, accel=-1.0, choice=[1, 0, 0], u=u)
    assert new.radar_destroyed[0].tolist() == [True, False, False]
    assert not new.missile_active[0, 0].any(), "missiles of the destroyed radar must self-destruct"
    assert new.missile_active[0, 1, 0], "other units' missiles are unaffected"
    assert new.sam_launched[0, 0] == 0
    assert out["radars_destroyed_now"].item() == 1
    for _ in range(5):
        new, _ = step(new, const, accel=-1.0, u=uniforms(const, fill=0.0))
        assert new.sam_launched[0, 0] == 0 and not new.missile_active[0, 0].any()
        assert new.sam_left[0, 0] == const.cfg.sam_missiles
