"""Rendering of the battle (:mod:`uavswarm.envs.render`): frames, what they show, GIFs.

Pixel checks use a layout built for them: three fire units far apart in the north, the
strategic targets in the south-east, so each mark can be read at its own map point through
:meth:`BattleRenderer.map_to_pixel` without other marks on top.
"""

import imageio.v3 as iio
import numpy as np
import pytest
import torch
from matplotlib.colors import to_rgb

from uavswarm.envs import SwarmEnv
from uavswarm.envs.render import (
    COLORS,
    BattleRenderer,
    EpisodeRecorder,
    battle_outcome,
    record_episode,
    render_battle,
    save_gif,
)
from uavswarm.scenario import BattleConstants, battle_step, initial_state, n_random, scenario_config

FU = ((60.0, 200.0), (120.0, 200.0), (180.0, 200.0))
CP = (200.0, 70.0)
AIRPORT = (150.0, 40.0)
SIZE = (480, 480)


@pytest.fixture(scope="module")
def const():
    cfg = scenario_config("train-1", fire_units=FU, command_post=CP, airport=AIRPORT)
    return BattleConstants.from_config(cfg)


@pytest.fixture(scope="module")
def renderer():
    return BattleRenderer(SIZE)


def state_with(const, batch=1, **fields):
    state = initial_state(const, batch)
    for key, value in fields.items():
        current = getattr(state, key)
        setattr(state, key, torch.as_tensor(value, dtype=current.dtype).expand_as(current).clone())
    return state


def pixel(renderer, frame, x, y, r=1):
    """Mean RGB in [0, 1] of the (2r+1)² pixels around map point (x, y) km."""
    row, col = renderer.map_to_pixel(x, y)
    return frame[row - r : row + r + 1, col - r : col + r + 1].reshape(-1, 3).mean(0) / 255.0


def redness(renderer, frame, x, y, r=1):
    """Largest red-minus-blue of the pixels around (x, y): thin anti-aliased red lines show in it."""
    row, col = renderer.map_to_pixel(x, y)
    patch = frame[row - r : row + r + 1, col - r : col + r + 1].reshape(-1, 3).astype(float) / 255.0
    return float((patch[:, 0] - patch[:, 2]).max())


def close_to(rgb, color, tol=0.12):
    return float(np.abs(np.asarray(rgb) - np.asarray(to_rgb(color))).max()) < tol


def test_frame_shape_dtype_and_index(const):
    """A frame is (height, width, 3) uint8 for any size, and ``index`` picks the battle."""
    state = initial_state(const, 3)
    frame = render_battle(state, const, index=2, size=(320, 240))
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    state.uav_pos[1, :, 0] += 60.0  # only battle 1 moves
    assert np.array_equal(render_battle(state, const, index=0), render_battle(state, const, index=2))
    assert not np.array_equal(render_battle(state, const, index=0), render_battle(state, const, index=1))
    with pytest.raises(IndexError, match="index=3"):
        render_battle(state, const, index=3)
    with pytest.raises(ValueError, match="size"):
        BattleRenderer((10, 10))


def test_unbatched_state_renders_like_batched(const, renderer):
    """A single battle (``batch_size=[]``) renders exactly like the same battle in a batch."""
    state = initial_state(const, 2)
    assert np.array_equal(renderer.render(state, const, index=1), renderer.render(state[1], const))


def test_frames_change_between_steps_and_are_reproducible(const, renderer):
    """Stepping the battle changes the frame; rendering the same state twice gives the same frame."""
    state = initial_state(const, 1)
    before = renderer.render(state, const)
    assert np.array_equal(before, renderer.render(state, const))
    turn, accel = torch.zeros(1, 7), torch.ones(1, 7)
    for _ in range(3):
        state, _ = battle_step(state, const, turn, accel, torch.zeros(1, 3, dtype=torch.long),
                               torch.rand(1, n_random(const)))
    after = renderer.render(state, const)
    changed = (before != after).any(-1).mean()
    assert 0.001 < changed < 0.5  # UAVs and text moved; the map itself did not


def test_strategic_targets_drawn_differently_when_destroyed(const, renderer):
    """Command post and airport are blue while intact and grey/black (crossed out) once destroyed."""
    intact = renderer.render(state_with(const), const)
    ruined = renderer.render(state_with(const, command_post_destroyed=True, airport_destroyed=True), const)
    for x, y in (CP, AIRPORT):
        assert close_to(pixel(renderer, intact, x, y), COLORS["blue"])
        rgb = pixel(renderer, ruined, x, y)
        assert not close_to(rgb, COLORS["blue"], tol=0.25)
        assert np.ptp(rgb) < 0.1  # grey or black: no hue left


def test_fire_unit_radar_states_drawn_differently(const, renderer):
    """Silent, emitting and destroyed radars differ at the unit and inside the radar ring.

    FU0 silent, FU1 emitting, FU2 destroyed: the unit mark is blue for the first two and
    grey/black for the destroyed one; the band between the SAM ring (35 km) and the radar ring
    (40 km) is shaded blue only for the emitting radar.
    """
    state = state_with(const, radar_on=[False, True, True], radar_destroyed=[False, False, True])
    frame = renderer.render(state, const)
    background = to_rgb(COLORS["background"])
    marks = [pixel(renderer, frame, x, y, r=0) for x, y in FU]
    assert close_to(marks[0], COLORS["blue"]) and close_to(marks[1], COLORS["blue"])
    assert not close_to(marks[2], COLORS["blue"], tol=0.25)
    band = [pixel(renderer, frame, x, y - 37.5) for x, y in FU]
    assert close_to(band[0], background, tol=0.03)
    assert close_to(band[2], background, tol=0.03)
    darkening = np.asarray(background) - band[1]  # a blue wash darkens red more than blue
    assert darkening[0] > 0.03 and darkening[0] > darkening[2] + 0.03


def test_uav_alive_and_destroyed_drawn_differently(const, renderer):
    """A live attack UAV is its group colour at its position; a destroyed one is a grey cross."""
    pos = initial_state(const, 1).uav_pos.clone()
    pos[0, 4] = torch.tensor([100.0, 120.0])
    alive = renderer.render(state_with(const, uav_pos=pos), const)
    dead_mask = torch.ones(1, 7, dtype=torch.bool)
    dead_mask[0, 4] = False
    dead = renderer.render(state_with(const, uav_pos=pos, uav_alive=dead_mask), const)
    assert close_to(pixel(renderer, alive, 100.0, 120.0), COLORS["attack"])
    rgb = pixel(renderer, dead, 100.0, 120.0)
    assert not close_to(rgb, COLORS["attack"], tol=0.25) and np.ptp(rgb) < 0.1


def test_sam_missiles_and_red_shots_are_drawn(const, renderer):
    """SAMs in flight are blue dots at their position; an ATG shot is an orange line to its target."""
    plain = state_with(const)
    active = torch.zeros(1, 3, const.cfg.sam_max_in_flight, dtype=torch.bool)
    active[0, 1, 0] = True
    mpos = plain.missile_pos.clone()
    mpos[0, 1, 0] = torch.tensor([130.0, 150.0])
    pos = plain.uav_pos.clone()
    pos[0, 5] = torch.tensor([170.0, 70.0])  # attack_1, 30 km west of the command post
    shot = torch.tensor([[0, 4, 0]])  # attack_1 fired at the command post
    state = state_with(const, missile_active=active, missile_pos=mpos, uav_pos=pos, red_shot_target=shot)
    frame = renderer.render(state, const)
    empty = renderer.render(state_with(const, uav_pos=pos), const)
    assert close_to(pixel(renderer, frame, 130.0, 150.0, r=0), COLORS["sam"], tol=0.15)
    assert close_to(pixel(renderer, empty, 130.0, 150.0), COLORS["background"], tol=0.03)
    mid = (185.0, 70.0)
    assert close_to(pixel(renderer, frame, *mid, r=0), COLORS["atg"], tol=0.15)
    assert not close_to(pixel(renderer, empty, *mid, r=0), COLORS["atg"], tol=0.3)


def test_tracks_from_history(const, renderer):
    """With a history the UAV's path is drawn; without one the same map point stays empty."""
    state = initial_state(const, 1)
    pos = state.uav_pos.clone()
    pos[0, 4] = torch.tensor([100.0, 160.0])
    state.uav_pos = pos
    track = pos[0].expand(20, 7, 2).clone()
    track[:, 4, 1] = torch.linspace(80.0, 155.0, 20)  # attack_0 flew north along x = 100
    with_track = renderer.render(state, const, history=track)
    without = renderer.render(state, const)
    assert close_to(pixel(renderer, without, 100.0, 100.0, r=0), COLORS["background"], tol=0.03)
    assert redness(renderer, with_track, 100.0, 100.0) > redness(renderer, without, 100.0, 100.0) + 0.15
    with pytest.raises(ValueError, match="shape"):
        renderer.render(state, const, history=np.zeros((5, 3, 2)))


def test_recorder_tracks_follow_the_states(const):
    """EpisodeRecorder feeds its states as history: the track start appears once the UAVs moved."""
    rec = EpisodeRecorder(const, size=SIZE)
    state = initial_state(const, 1)
    start = tuple(state.uav_pos[0, 5].tolist())  # attack_1 at (10, 120)
    turn, accel = torch.zeros(1, 7), torch.ones(1, 7)
    rec.record(state)
    for _ in range(12):
        state, _ = battle_step(state, const, turn, accel, torch.zeros(1, 3, dtype=torch.long),
                               torch.rand(1, n_random(const)))
        rec.record(state)
    assert len(rec.frames) == len(rec.states) == 13
    probe = (start[0] + 6.0, start[1])  # on the flown path, behind the UAV's triangle
    no_history = BattleRenderer(SIZE)
    plain = no_history.render(state, const)
    assert redness(no_history, rec.frames[-1], *probe) > redness(no_history, plain, *probe) + 0.1
    rec.record(initial_state(const, 1))  # step went back: a new episode starts
    assert len(rec.states) == 1 and len(rec.frames) == 1


def test_outcome_in_title(const):
    """battle_outcome follows the battle's rules: command post destroyed ⇒ red wins, etc."""
    assert battle_outcome(state_with(const), const) == "in progress"
    assert battle_outcome(state_with(const, command_post_destroyed=True), const) == "red wins"
    assert battle_outcome(state_with(const, atg_left=[0, 0, 0]), const) == "blue wins"
    assert battle_outcome(state_with(const, step=const.cfg.max_steps), const) == "blue wins"


def test_save_gif_frame_count_and_errors(tmp_path):
    """save_gif writes every frame (distinct frames) and rejects mismatched or empty input."""
    frames = [np.full((16, 24, 3), 40 * k, np.uint8) for k in range(5)]
    path = save_gif(frames, tmp_path / "sub" / "x.gif", fps=5)
    read = iio.imread(path, index=None)
    assert read.shape == (5, 16, 24, 3)
    assert np.abs(read[3].astype(int) - 120).max() <= 2
    with pytest.raises(ValueError, match="at least one"):
        save_gif([], tmp_path / "y.gif")
    with pytest.raises(ValueError, match="frame 1"):
        save_gif([frames[0], np.zeros((8, 8, 3), np.uint8)], tmp_path / "y.gif")


def test_env_render_and_record_episode(tmp_path):
    """SwarmEnv.render gives a frame; record_episode writes one GIF frame per state until done."""
    env = SwarmEnv("train-1", num_envs=2, seed=0, max_steps=10)
    env.reset()
    frame = env.render(index=1)
    assert frame.shape == (640, 640, 3) and frame.dtype == np.uint8
    path = record_episode(env, None, tmp_path / "random.gif", index=1, size=(200, 200), hold_last=0)
    read = iio.imread(path, index=None)
    assert read.shape == (11, 200, 200, 3)  # the reset and 10 steps (truncated at max_steps)
    path = record_episode(env, env.scripted_action, tmp_path / "short.gif", max_steps=4, size=(200, 200),
                          hold_last=0)
    assert iio.imread(path, index=None).shape[0] == 5
    with pytest.raises(TypeError, match="battle_state"):
        record_episode(object(), None, tmp_path / "no.gif")


def test_random_battle_example_writes_a_gif(tmp_path, capsys):
    """examples/random_battle.py runs a short scripted battle, prints its outcome, writes the GIF."""
    from tests.scripts import load_script

    module = load_script("examples/random_battle.py")
    out = tmp_path / "battle.gif"
    outcome = module.main(["--policy", "scripted", "--max-steps", "3", "--size", "128", "--output", str(out)])
    assert out.exists() and iio.imread(out, index=None).shape[1:] == (128, 128, 3)
    assert outcome["detect_alive"] == 4.0 and outcome["win"] == 0.0  # 3 steps: still far from blue
    assert f"wrote {out}" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        module.main(["--max-steps", "0"])
