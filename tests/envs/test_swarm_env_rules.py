"""The rules of SPEC §1 enforced by :class:`uavswarm.envs.SwarmEnv`, checked through its TorchRL face.

Each test builds a battle situation by editing ``env.battle_state`` after a reset, steps the env
with explicit actions, and reads the results from the output tensordict (and the state). The
pure-function checks of the same rules live in ``tests/scenario``; these make sure the env wires
them correctly (action decoding, masks, rewards, episode outcomes).

Layout of ``train-1`` used below: command post (200, 130), airport (215, 100), fire units
(176, 142), (177, 118), (188, 152).
"""

import math

import pytest
import torch

from uavswarm.envs import SwarmEnv
from uavswarm.scenario import N_FIRE_UNITS, OBS_DIM
from uavswarm.scenario.observe import FIRE_UNIT_DIM

CP = (200.0, 130.0)
AIRPORT = (215.0, 100.0)
FU = ((176.0, 142.0), (177.0, 118.0), (188.0, 152.0))
SURE_KILL = dict(hit_prob=1.0, kill_prob_high=1.0, kill_prob_low=1.0)
FU_BLOCK = slice(OBS_DIM - N_FIRE_UNITS * FIRE_UNIT_DIM, OBS_DIM)  # fire-unit part of an observation


def make_env(batch=1, seed=0, scenario="train-1", **overrides):
    env = SwarmEnv(scenario, num_envs=batch, seed=seed, **overrides)
    env.reset()
    return env


def set_state(env, **fields):
    """Replace battle-state fields (values broadcast to the field's shape)."""
    state = env.battle_state
    for key, value in fields.items():
        current = getattr(state, key)
        setattr(state, key, torch.as_tensor(value, dtype=current.dtype).expand_as(current).clone())


def far_positions():
    """All 7 UAVs far (> 100 km) from every blue object."""
    return torch.tensor([[20.0, 20.0 + 5 * i] for i in range(7)])


def step(env, turn=0.0, accel=0.0, choice=0):
    """One env step with the same (or given per-battle) actions; returns the ``"next"`` tensordict."""
    b = env.num_envs
    turn = torch.as_tensor(turn, dtype=torch.float32).expand(b, 7).clone()
    accel = torch.as_tensor(accel, dtype=torch.float32).expand(b, 7).clone()
    choice = torch.as_tensor(choice, dtype=torch.long).expand(b, 3).clone()
    return env.step(env.encode_actions(turn, accel, choice))["next"]


def fire_unit_obs(out):
    """``(B, 7, F, FIRE_UNIT_DIM)``: every UAV's view of the fire units (known, x, y, R, M, destroyed)."""
    obs = torch.cat((out["detect", "observation"], out["attack", "observation"]), 1)
    return obs[..., FU_BLOCK].reshape(*obs.shape[:2], N_FIRE_UNITS, FIRE_UNIT_DIM)


def rewards(out):
    """``(B, 7)`` rewards, detect UAVs first."""
    return torch.cat((out["detect", "reward"], out["attack", "reward"]), 1).squeeze(-1)


def attacker_at(env, dist, target, *, others_dead=True, speed=0.1):
    """Attack UAV 0 placed so that after its move (east at ``speed``) it is ``dist`` km west of ``target``."""
    b = env.num_envs
    dist = torch.as_tensor(dist, dtype=torch.float32).expand(b)
    pos = far_positions().expand(b, 7, 2).clone()
    pos[:, 4, 0] = target[0] - dist - speed * env.scenario.dt
    pos[:, 4, 1] = target[1]
    alive = torch.ones(b, 7, dtype=torch.bool)
    if others_dead:
        alive[:, 5:] = False
    set_state(env, uav_pos=pos, uav_heading=0.0, uav_speed=speed, uav_alive=alive)


def test_radar_off_means_no_launch_and_no_red_knowledge():
    """With blue's radars kept off, red flying over the fire units never learns of them, cannot shoot
    them, and no SAM is launched; the same situation with radar_on_prob=1 does reveal and launch."""
    results = {}
    for p in (0.0, 1.0):
        env = make_env(batch=4, radar_on_prob=p, reaction_delay=0, fire_prob=1.0)
        pos = torch.tensor([[FU[0][0] - 3.0 + i, FU[0][1] + 2.0] for i in range(7)])
        set_state(env, uav_pos=pos, uav_speed=0.1)
        known, launched, fired = False, False, False
        for _ in range(6):
            out = step(env, turn=1.0, choice=1)  # circle next to fire unit 0, aiming at it
            known |= bool(fire_unit_obs(out).abs().sum() > 0) or bool(env.battle_state.fire_unit_known.any())
            launched |= bool(env.battle_state.missile_active.any() | (env.battle_state.sam_launched > 0).any())
            fired |= bool((env.battle_state.red_shot_target > 0).any())
        results[p] = (known, launched, fired, env.battle_state.radar_on.any().item())
    assert results[0.0] == (False, False, False, False)
    assert results[1.0] == (True, True, True, True)


def test_radar_never_switches_off():
    """Over scripted battles that provoke the radars (and destroy some), radar_on only ever turns on."""
    env = make_env(batch=64, seed=1)
    prev = env.battle_state.radar_on.clone()
    destroyed_seen = False
    for _ in range(90):
        env.step(env.scripted_action())
        now = env.battle_state.radar_on
        assert not (prev & ~now).any()
        destroyed_seen |= bool(env.battle_state.radar_destroyed.any())
        prev = now.clone()
    assert prev.any() and destroyed_seen


def test_destroyed_radar_makes_unit_inoperable_and_kills_its_missiles():
    """An ARM kill on fire unit 0 removes its SAMs in flight at once and it never launches again;
    fire unit 1's SAM keeps flying. Red sees the unit as destroyed and no longer emitting."""
    env = make_env(batch=1, **SURE_KILL)
    attacker_at(env, 10.0, FU[0], others_dead=False)
    pos = env.battle_state.uav_pos.clone()
    pos[:, 0] = torch.tensor([FU[0][0] - 25.0, FU[0][1]])  # a detect UAV the SAMs pursue
    set_state(env, uav_pos=pos, uav_speed=0.1)
    active = torch.zeros(1, 3, env.scenario.sam_max_in_flight, dtype=torch.bool)
    active[0, 0, :2] = True
    active[0, 1, 0] = True
    set_state(env, radar_on=[True, True, False], radar_on_steps=5, fire_unit_alerted=True,
              fire_unit_known=[True, False, False], missile_active=active, missile_target=0,
              missile_pos=torch.tensor(FU).view(1, 3, 1, 2).expand(1, 3, env.scenario.sam_max_in_flight, 2))
    out = step(env, choice=[1, 0, 0])
    state = env.battle_state
    assert state.radar_destroyed.tolist() == [[True, False, False]]
    assert not state.missile_active[0, 0].any() and state.missile_active[0, 1, 0]
    view = fire_unit_obs(out)[0, :, 0]  # every UAV's view of fire unit 0
    assert torch.all(view[:, 0] == 1) and torch.all(view[:, 3] == 0) and torch.all(view[:, 5] == 1)
    for _ in range(8):
        step(env, turn=0.3)
        assert env.battle_state.sam_launched[0, 0] == 0 and not env.battle_state.missile_active[0, 0].any()


def test_shooting_range_is_30_km():
    """A sure-kill ATG at the command post from 29.9 km wins the battle; from 30.1 km nothing is fired."""
    env = make_env(batch=2, **SURE_KILL)
    attacker_at(env, [29.9, 30.1], CP)
    out = step(env, choice=4)
    assert out["episode", "win"].squeeze(-1).tolist() == [1.0, 0.0]
    assert out["terminated"].squeeze(-1).tolist() == [True, False]
    assert env.battle_state.atg_left[:, 0].tolist() == [3, 4]


def test_arm_only_against_emitting_radar():
    """A located, emitting radar takes an ARM (not an ATG); the command post never takes an ARM, so
    an attack UAV with ARMs but no ATG left cannot shoot it."""
    env = make_env(batch=2, **SURE_KILL)
    attacker_at(env, 20.0, FU[0])
    set_state(env, radar_on=[True, False, False], radar_on_steps=1, fire_unit_known=[True, False, False])
    step(env, choice=1)
    assert env.battle_state.arm_left[:, 0].tolist() == [3, 3]
    assert env.battle_state.atg_left[:, 0].tolist() == [4, 4]
    assert env.battle_state.radar_destroyed[:, 0].all()

    env = make_env(batch=1, **SURE_KILL)
    attacker_at(env, 10.0, CP)
    set_state(env, atg_left=0, radar_on=True, radar_on_steps=1, fire_unit_known=True)
    out = step(env, choice=4)
    assert env.battle_state.arm_left[0, 0] == 4 and not env.battle_state.command_post_destroyed.any()
    assert out["episode", "win"].item() == 0.0


@pytest.mark.parametrize("target", ["command_post", "radar"])
def test_hit_and_kill_probabilities(target):
    """P(destroy) per shot = hit 0.8 × kill 0.75 in the high-kill zone (≤ 15 km) and 0.8 × 0.55 beyond
    it, for ATG at the command post and ARM at a radar (2000 seeded shots each, 4.5σ binomial bound)."""
    n = 2000
    env = make_env(batch=2 * n, seed=7)
    dist = torch.cat((torch.full((n,), 10.0), torch.full((n,), 22.0)))
    if target == "command_post":
        attacker_at(env, dist, CP)
        step(env, choice=4)
        destroyed = env.battle_state.command_post_destroyed.float()
    else:
        attacker_at(env, dist, FU[0])
        set_state(env, radar_on=[True, False, False], radar_on_steps=1, fire_unit_known=[True, False, False])
        step(env, choice=1)
        assert (env.battle_state.arm_left[:, 0] == 3).all()
        destroyed = env.battle_state.radar_destroyed[:, 0].float()
    for rate, p in ((destroyed[:n].mean().item(), 0.8 * 0.75), (destroyed[n:].mean().item(), 0.8 * 0.55)):
        assert abs(rate - p) < 4.5 * math.sqrt(p * (1 - p) / n)


def test_detection_is_shared_by_all_red_uavs():
    """A detect UAV locating an emitting radar puts it (known, true position, emitting) into the
    observation of every live red UAV at once, including attack UAVs 150 km away."""
    env = make_env(batch=1, alert_range=1.0)  # keep blue's own timing out of the way
    pos = far_positions().unsqueeze(0).clone()
    pos[0, 0] = torch.tensor([FU[0][0] - 6.0, FU[0][1]])
    set_state(env, uav_pos=pos, uav_speed=0.1, radar_on=[True, False, False], radar_on_steps=3)
    out = step(env)
    view = fire_unit_obs(out)[0]  # (7, F, 6)
    size = env.scenario.map_size
    assert torch.all(view[:, 0, 0] == 1) and torch.all(view[:, 0, 3] == 1)
    torch.testing.assert_close(view[:, 0, 1:3], torch.tensor(FU[0]).div(size).expand(7, 2))
    assert torch.all(view[:, 1:] == 0)  # the silent units stay unknown
    d_attack = (env.battle_state.uav_pos[0, 4:] - torch.tensor(FU[0])).norm(dim=-1)
    assert (d_attack > 100).all()


def test_command_post_destroyed_iff_red_wins():
    """Destroying the airport and all three radars in one step is no win and does not end the battle;
    destroying the command post wins and terminates it (episode win = 1, +10 +5 reward)."""
    env = make_env(batch=2, shaping_lambda=0.0, **SURE_KILL)
    pos = far_positions().expand(2, 7, 2).clone()
    pos[0, 4] = torch.tensor([FU[0][0] - 9.0, FU[0][1]])
    pos[0, 5] = torch.tensor([FU[1][0] - 9.0, FU[1][1]])
    pos[0, 6] = torch.tensor([FU[2][0] - 9.0, FU[2][1]])
    pos[1, 4] = torch.tensor([CP[0] - 10.0, CP[1]])
    set_state(env, uav_pos=pos, uav_speed=0.1, uav_heading=math.pi / 2, radar_on=True, radar_on_steps=0,
              fire_unit_known=True, sam_left=0)
    out = step(env, choice=torch.tensor([[1, 2, 3], [4, 0, 0]]))
    state = env.battle_state
    assert state.radar_destroyed[0].all() and not state.command_post_destroyed[0]
    assert out["episode", "win"].squeeze(-1).tolist() == [0.0, 1.0]
    assert out["terminated"].squeeze(-1).tolist() == [False, True]
    assert out["episode", "radars_destroyed"][0].item() == 3.0
    assert torch.all(rewards(out)[0] == 6.0) and torch.all(rewards(out)[1] == 15.0)
    # The airport alone is no win either.
    env = make_env(batch=1, shaping_lambda=0.0, **SURE_KILL)
    attacker_at(env, 10.0, AIRPORT)
    out = step(env, choice=5)
    assert env.battle_state.airport_destroyed.item() and out["episode", "win"].item() == 0.0
    assert not out["done"].item() and torch.all(rewards(out)[:, :5] == 3.0)


def _sam_hit(env, victims):
    """A SAM of fire unit 0 sitting on each UAV in ``victims`` (sure kill, next step)."""
    s = env.scenario.sam_max_in_flight
    active = torch.zeros(1, 3, s, dtype=torch.bool)
    target = torch.zeros(1, 3, s, dtype=torch.long)
    mpos = torch.zeros(1, 3, s, 2)
    pos = env.battle_state.uav_pos
    for k, v in enumerate(victims):
        active[0, 0, k] = True
        target[0, 0, k] = v
        mpos[0, 0, k] = pos[0, v] + 0.5
    set_state(env, missile_active=active, missile_target=target, missile_pos=mpos, radar_on=[True, False, False])


def test_table2_event_rewards_exactly():
    """Each live UAV gets exactly: detect UAV lost −0.5, attack UAV lost −1, radar +2, airport +3,
    command post +5 (+10 win), loss at the end as configured; a UAV dead before the step gets 0."""
    lam0 = dict(shaping_lambda=0.0, sam_kill_prob=1.0)
    # detect UAV 1 and attack UAV 6 shot down in the same step (SAM guidance needs them in radar range)
    env = make_env(**lam0)
    pos = far_positions().unsqueeze(0).clone()
    pos[0, 1] = torch.tensor([FU[0][0] - 30.0, FU[0][1]])
    pos[0, 6] = torch.tensor([FU[0][0] - 32.0, FU[0][1] + 5.0])
    set_state(env, uav_pos=pos, uav_speed=0.1, uav_heading=math.pi / 2, sam_left=0)
    _sam_hit(env, [1, 6])
    out = step(env)
    assert env.battle_state.uav_alive[0].tolist() == [True, False, True, True, True, True, False]
    assert torch.all(rewards(out) == -1.5)
    assert out["detect", "alive"][0, 1].item() is False
    out = step(env)  # nothing happens: the dead get 0, the live get 0
    assert torch.all(rewards(out) == 0.0)

    # two radars (+2 each) and the airport (+3) at once: 7, for the live UAVs only
    env = make_env(**lam0, **SURE_KILL)
    pos = far_positions().unsqueeze(0).clone()
    pos[0, 4] = torch.tensor([FU[0][0] - 9.0, FU[0][1]])
    pos[0, 5] = torch.tensor([FU[1][0] - 9.0, FU[1][1]])
    pos[0, 6] = torch.tensor([AIRPORT[0] - 9.0, AIRPORT[1]])
    alive = torch.ones(1, 7, dtype=torch.bool)
    alive[0, 2] = False
    set_state(env, uav_pos=pos, uav_speed=0.1, uav_heading=math.pi / 2, uav_alive=alive, radar_on=True,
              radar_on_steps=0, fire_unit_known=True, sam_left=0)
    out = step(env, choice=[1, 2, 5])
    expected = torch.full((1, 7), 7.0)
    expected[0, 2] = 0.0
    assert torch.equal(rewards(out), expected)

    # a loss (truncation without the command post) pays reward_loss once, at the last step
    env = make_env(max_steps=3, reward_loss=-4.0, **lam0)
    set_state(env, uav_pos=far_positions(), uav_heading=math.pi / 2, uav_speed=0.1)
    got = [rewards(step(env))[0, 0].item() for _ in range(3)]
    assert got == [0.0, 0.0, -4.0]


def test_table2_distance_shaping_exactly():
    """With every event term silent, a UAV flying straight at its nearest fire unit earns λ·v·dt and
    one flying straight away −λ·v·dt (potential difference of the distance d_i, λ = 0.01 per km)."""
    env = make_env()
    cfg = env.scenario
    pos = torch.tensor([[50.0, FU[0][1]]] * 7).unsqueeze(0)
    heading = torch.tensor([[0.0, math.pi, 0.0, math.pi, 0.0, math.pi, 0.0]])
    set_state(env, uav_pos=pos, uav_heading=heading, uav_speed=0.2)
    r = rewards(step(env))[0]
    gain = cfg.shaping_lambda * 0.2 * cfg.dt
    torch.testing.assert_close(r, torch.tensor([gain, -gain] * 3 + [gain]), atol=1e-5, rtol=0)
    assert cfg.shaping_lambda == 0.01


def test_kinematic_limits():
    """Under arbitrary (even out-of-spec) actions: v_min ≤ v ≤ v_max, |Δφ| ≤ ϖ_max·dt, |Δv| ≤ u_max·dt,
    the UAVs stay on the 240 km map, and each step moves a UAV by at most v·dt."""
    env = make_env(batch=32, seed=3)
    cfg = env.scenario
    gen = torch.Generator().manual_seed(0)
    for _ in range(40):
        before = env.battle_state.clone()
        turn = torch.rand(32, 7, generator=gen) * 6 - 3
        accel = torch.rand(32, 7, generator=gen) * 6 - 3
        env.step(env.encode_actions(turn, accel, torch.zeros(32, 3, dtype=torch.long)))
        after = env.battle_state
        live = before.uav_alive
        dphi = torch.remainder(after.uav_heading - before.uav_heading + math.pi, 2 * math.pi) - math.pi
        assert (dphi[live].abs() <= cfg.max_turn_rate * cfg.dt + 1e-5).all()
        assert ((after.uav_speed - before.uav_speed)[live].abs() <= cfg.max_accel * cfg.dt + 1e-6).all()
        assert (after.uav_speed >= cfg.v_min - 1e-6).all() and (after.uav_speed <= cfg.v_max + 1e-6).all()
        assert (after.uav_pos >= 0).all() and (after.uav_pos <= cfg.map_size).all()
        moved = (after.uav_pos - before.uav_pos).norm(dim=-1)
        assert (moved <= after.uav_speed * cfg.dt + 1e-4).all()
        assert (after.uav_heading >= -math.pi).all() and (after.uav_heading < math.pi).all()


def test_destroyed_uavs_are_masked_and_inert():
    """A destroyed UAV: alive=False, zero observation and reward, invisible to the others, does not move,
    and its actions change nothing (a dead attack UAV 'firing' at the command post in range does nothing)."""
    outs, states = [], []
    for dead_turn, dead_choice in ((0.0, 0), (1.0, 4)):
        env = make_env(seed=5, **SURE_KILL)
        attacker_at(env, 10.0, CP, others_dead=False)
        pos = env.battle_state.uav_pos.clone()
        pos[0, 6] = torch.tensor([CP[0] - 10.0, CP[1] + 1.0])  # next to a live attack UAV
        alive = torch.ones(1, 7, dtype=torch.bool)
        alive[0, 1] = alive[0, 6] = False
        set_state(env, uav_pos=pos, uav_alive=alive)
        turn = torch.zeros(1, 7)
        turn[0, [1, 6]] = dead_turn
        choice = torch.tensor([[0, 0, dead_choice]])
        out = step(env, turn=turn, choice=choice)
        outs.append(out)
        states.append(env.battle_state)
    a, b = outs
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key
    assert torch.equal(states[0].uav_pos, states[1].uav_pos)
    out = a
    assert not states[0].command_post_destroyed.any()
    assert out["detect", "alive"][0, 1].item() is False and out["attack", "alive"][0, 2].item() is False
    assert torch.all(out["detect", "observation"][0, 1] == 0) and torch.all(out["attack", "observation"][0, 2] == 0)
    assert out["detect", "reward"][0, 1].item() == 0.0 and out["attack", "reward"][0, 2].item() == 0.0
    # attack UAV 0 (index 4) sees no one in the dead UAV 6's slot (its 6th other, block 5)
    obs = out["attack", "observation"][0, 0]
    other6 = obs[15 + 5 * 9 : 15 + 6 * 9]
    assert torch.all(other6 == 0)


def test_episode_outcomes_add_up_to_table2():
    """At the end of each scripted battle (λ = 0), the episode return equals Table 2 applied to the
    reported outcomes: 10·win + 5·CP + 3·airport + 2·radars − 0.5·detect lost − 1·attack lost."""
    env = make_env(batch=64, seed=11, shaping_lambda=0.0)
    td = env.rollout(env.scenario.max_steps, policy=env.scripted_action, break_when_any_done=False)
    nxt = td["next"]
    first_done = nxt["done"].squeeze(-1).float().cumsum(1) == 1
    first_done &= nxt["done"].squeeze(-1)
    ep = nxt["episode"][first_done]
    assert ep.batch_size[0] == 64
    table2 = (10 * ep["win"] + 5 * ep["command_post_destroyed"] + 3 * ep["airport_destroyed"]
              + 2 * ep["radars_destroyed"] - 0.5 * (4 - ep["detect_alive"]) - (3 - ep["attack_alive"]))
    torch.testing.assert_close(ep["return"], table2)
    assert torch.equal(ep["win"], ep["command_post_destroyed"])
    assert 0 < ep["win"].mean() < 1
