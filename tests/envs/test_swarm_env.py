"""The TorchRL contract of :class:`uavswarm.envs.SwarmEnv` (``docs/interfaces.md``): specs, keys,
construction errors, partial resets, seeding, devices, scenarios and the task distribution."""

import io

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from uavswarm.config import ConfigError
from uavswarm.envs import EPISODE_KEYS, SwarmEnv
from uavswarm.scenario import OBS_DIM, SCENARIO_NAMES, STATE_DIM, scenario_config

from tests.envs.env_helpers import env_and_torchrl_merge_twin, random_policy


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_check_env_specs_every_scenario(name):
    """Every named scenario passes TorchRL's check_env_specs (rollout data match the declared specs)."""
    env = SwarmEnv(name, num_envs=3, seed=0)
    check_env_specs(env, seed=0)


def test_keys_shapes_and_group_map():
    """Nested group keys with the shapes of docs/interfaces.md; observations normalized into [-1, 1]."""
    b = 5
    env = SwarmEnv("train-2", num_envs=b, seed=0)
    assert env.batch_size == torch.Size([b])
    assert env.group_map == {"detect": [f"detect_{i}" for i in range(4)], "attack": [f"attack_{i}" for i in range(3)]}
    td = env.rollout(30, policy=random_policy(0))
    nxt = td["next"]
    for group, n, adim in (("detect", 4, 2), ("attack", 3, 8)):
        assert td[group, "action"].shape == (b, 30, n, adim)
        assert nxt[group, "observation"].shape == (b, 30, n, OBS_DIM)
        assert nxt[group, "observation"].dtype == torch.float32
        assert nxt[group, "reward"].shape == (b, 30, n, 1)
        for key in ("done", "terminated", "alive"):
            assert nxt[group, key].shape == (b, 30, n, 1) and nxt[group, key].dtype == torch.bool
        assert nxt[group, "observation"].abs().max() <= 1.0 + 1e-6
    assert nxt["state"].shape == (b, 30, STATE_DIM)
    for key in ("done", "terminated", "truncated"):
        assert nxt[key].shape == (b, 30, 1)
    assert set(nxt["episode"].keys()) == set(EPISODE_KEYS)
    assert env.action_spec["attack", "action"].space.low.min() == -1.0
    # group done flags repeat the battle's
    assert torch.equal(nxt["detect", "done"], nxt["done"].unsqueeze(-2).expand(b, 30, 4, 1))


def test_truncation_after_max_steps():
    """A battle nobody wins ends truncated (not terminated) after exactly max_steps steps."""
    env = SwarmEnv("train-1", num_envs=2, seed=0, max_steps=12)
    td = env.rollout(12, policy=random_policy(1))
    assert not td["next", "done"][:, :11].any()
    assert td["next", "truncated"][:, 11].all() and not td["next", "terminated"][:, 11].any()


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(hit_rate=0.9), "hit_rate"),
        (dict(hit_prob=1.5), "hit_prob"),
        (dict(max_steps=0), "max_steps"),
        (dict(dt="10"), "dt"),
        (dict(scenario="train-3"), "train-3"),
        (dict(num_envs=0), "num_envs"),
        (dict(seed=1.5), "seed"),
    ],
)
def test_bad_configuration_is_a_one_line_error(kwargs, needle):
    """Unknown keys, wrong types and out-of-range values raise ConfigError with one line naming the key."""
    with pytest.raises(ConfigError) as err:
        SwarmEnv(**kwargs)
    message = str(err.value)
    assert needle in message and "\n" not in message


def test_partial_reset_leaves_other_battles_untouched():
    """Resetting battles 0 and 2 through "_reset" restarts exactly those; 1 and 3 keep their state,
    their observation and their running episode return."""
    env = SwarmEnv("random", num_envs=4, seed=3)
    td = env.reset()
    policy = random_policy(2)
    for i in range(15):
        if i == 14:  # a dead UAV everywhere, so that an in-place reset would show in "alive"
            alive = env.battle_state.uav_alive.clone()
            alive[:, 0] = False
            env.battle_state.uav_alive = alive
        td = env.step(policy(td))["next"]
    before = env.battle_state.clone()
    ret_before = td["episode", "return"].clone()
    last_step, last_step_values = td.copy(), td.clone()  # same tensors / a deep copy
    mask = torch.tensor([True, False, True, False])
    td.set("_reset", mask.unsqueeze(-1))
    out = env.reset(td)
    # the reset wrote nothing into tensors an earlier step returned (a rollout keeps those)
    assert (last_step == last_step_values).all()
    after = env.battle_state
    keep = ~mask
    for key in before.to_dict():
        assert torch.equal(getattr(before, key)[keep], getattr(after, key)[keep]), key
    assert (after.step[mask] == 0).all() and (before.step[keep] == 15).all()
    assert not after.radar_on[mask].any()
    assert torch.equal(out["attack", "observation"][keep], td["attack", "observation"][keep])
    assert torch.equal(out["episode", "return"][keep], ret_before[keep])
    assert (out["episode", "return"][mask] == 0).all()
    # the random scenario re-draws the layout of the reset battles only
    assert not torch.equal(before.fire_unit_pos[mask], after.fire_unit_pos[mask])


@pytest.mark.parametrize("tamper", [None, "observation", "state"])
def test_partial_reset_observations_equal_a_full_observation(tamper):
    """A partial reset observes only the reset battles and copies the other rows from the last
    step; the result must equal observing the whole new state, also when the last output or a
    state field was changed in place in between (then the copy is not used). Checked on
    ``_reset``, the env's own output: TorchRL's ``reset(td)`` then takes the rows of the battles
    not reset from ``td``."""
    from uavswarm.scenario import observe_and_state

    env = SwarmEnv("random", num_envs=5, seed=4)
    td = env.reset()
    policy = random_policy(5)
    for _ in range(12):
        td = env.step(policy(td))["next"]
    if tamper == "observation":
        td["attack", "observation"].mul_(0.5)  # the env's own tensor, changed in place
    elif tamper == "state":
        env.battle_state.uav_pos.add_(3.0)  # every battle moves: all observations change
    mask = torch.tensor([False, True, False, False, True])
    td.set("_reset", mask.unsqueeze(-1))
    out = env._reset(td)
    obs, gstate = observe_and_state(env.battle_state, env.const)
    assert torch.equal(out["state"], gstate)
    assert torch.equal(torch.cat((out["detect", "observation"], out["attack", "observation"]), 1), obs)


@pytest.mark.parametrize("tamper", [None, "observation", "replaced"])
def test_auto_reset_merge_equals_torchrl_merge(tamper):
    """``step_and_maybe_reset`` gives the same tensordicts as TorchRL's own row-by-row merge of
    partial resets (``EnvBase._reset_proc_data``), both when the env skips that merge (the input
    is its unmodified last output) and when the input was changed in place or replaced, where it
    must fall back to it. Breaking the skip (e.g. not zeroing the actions of reset rows, or not
    checking identity) fails here."""
    # a seed whose battles end at varied steps
    env, ref, skipped = env_and_torchrl_merge_twin(scenario="random", num_envs=64, seed=7)
    td, td_ref = env.reset(), ref.reset()
    partial = 0
    for i in range(320):
        torch.manual_seed(i)
        td = env.rand_action(td)
        torch.manual_seed(i)
        td_ref = ref.rand_action(td_ref)
        out, td = env.step_and_maybe_reset(td) if not tamper else (env.step(td), None)
        out_ref, td_ref = ref.step_and_maybe_reset(td_ref) if not tamper else (ref.step(td_ref), None)
        if tamper:
            from torchrl.envs.utils import step_mdp

            td, td_ref = step_mdp(out, exclude_action=False), step_mdp(out_ref, exclude_action=False)
            if tamper == "observation":
                td["attack", "observation"].mul_(0.5)
                td_ref["attack", "observation"].mul_(0.5)
            else:
                td["state"] = td["state"] + 0.25
                td_ref["state"] = td_ref["state"] + 0.25
            td, td_ref = env.maybe_reset(td), ref.maybe_reset(td_ref)
        done = out["next", "done"].squeeze(-1)
        partial += bool(done.any() and not done.all())
        assert (out == out_ref).all(), i
        assert set(td.keys(True, True)) == set(td_ref.keys(True, True))
        assert (td == td_ref).all(), i
    assert partial >= 5
    if tamper:  # an observation written in place already stops the copy in _reset itself
        assert all(s is None for s in skipped) and (tamper == "observation" or skipped)
    else:
        assert sum(s is not None for s in skipped) >= 5


def test_partial_reset_leaving_out_a_done_battle_keeps_its_flags():
    """A reset whose "_reset" leaves out a battle that is done: TorchRL's merge keeps that row of
    the input, done flags included, and so does the env's shortcut (it must not apply there)."""
    env = SwarmEnv("train-1", num_envs=4, seed=0, max_steps=3)
    td = env.reset()
    for _ in range(3):
        td = env.step(env.rand_action(td))["next"]
    assert td["done"].all()  # every battle truncated
    td.set("_reset", torch.tensor([[True], [False], [True], [False]]))
    out = env.reset(td)
    assert out["done"].squeeze(-1).tolist() == [False, True, False, True]
    assert out["attack", "done"][:, 0, 0].tolist() == [False, True, False, True]


def test_rand_action_is_uniform_over_the_action_spec():
    """rand_action draws uniform actions in [-1, 1) of the spec's shapes from torch's global
    generator: in the spec, mean ≈ 0 and variance ≈ 1/3, reproducible under manual_seed, and
    written into a given tensordict."""
    env = SwarmEnv(num_envs=512, seed=0)
    torch.manual_seed(7)
    a = env.rand_action()
    torch.manual_seed(7)
    b = env.rand_action()
    assert env.full_action_spec.is_in(a)
    for group, dim in (("detect", 2), ("attack", 8)):
        x = a[group, "action"]
        assert x.shape == (512, 4 if group == "detect" else 3, dim)
        assert torch.equal(x, b[group, "action"])
        assert -1.0 <= x.min() and x.max() < 1.0
        assert abs(x.mean().item()) < 0.02 and abs(x.var().item() - 1 / 3) < 0.02
    td = env.reset()
    assert env.rand_action(td) is td and ("attack", "action") in td.keys(True)


def test_group_reset_keys_are_honoured():
    """A collector-style reset carrying only (group, "_reset") entries resets the same battles."""
    env = SwarmEnv("train-1", num_envs=3, seed=0)
    env.reset()
    for _ in range(5):
        env.step(env.scripted_action())
    reset = torch.tensor([False, True, False]).view(3, 1, 1)
    td = TensorDict({("detect", "_reset"): reset.expand(3, 4, 1), ("attack", "_reset"): reset.expand(3, 3, 1)}, [3])
    env.reset(td)
    assert env.battle_state.step.tolist() == [5, 0, 5]


def test_same_seed_same_rollout():
    """Same seed and policy ⇒ identical rollouts (random layouts, blue's dice, weapon outcomes);
    set_seed restores the sequence; another seed gives another battle."""
    def roll(env, seed):
        env.set_seed(seed)
        return env.rollout(60, policy=random_policy(4), break_when_any_done=False)

    env_a = SwarmEnv("random", num_envs=6, seed=0)
    env_b = SwarmEnv("random", num_envs=6, seed=123)
    a, b = roll(env_a, 9), roll(env_b, 9)
    assert (a == b).all()
    c = roll(env_a, 9)
    assert (a == c).all()
    d = roll(env_a, 10)
    assert not torch.equal(a["state"], d["state"])


def test_seed_in_constructor_is_deterministic():
    """SwarmEnv(seed=s) alone fixes the first layouts and the whole scripted rollout."""
    a = SwarmEnv("random", num_envs=4, seed=5)
    b = SwarmEnv("random", num_envs=4, seed=5)
    ra = a.rollout(80, policy=a.scripted_action)
    rb = b.rollout(80, policy=b.scripted_action)
    assert (ra == rb).all()


def test_random_scenario_redraws_layouts_within_bounds():
    """Scenario "random": every battle gets its own layout at every reset, inside the documented bounds
    (command post in its box, fire units 18–28 km from it on the side facing red)."""
    env = SwarmEnv("random", num_envs=256, seed=0)
    cfg = env.scenario
    env.reset()
    first = env.battle_state.fire_unit_pos.clone()
    env.reset()
    second = env.battle_state.fire_unit_pos
    assert not torch.equal(first, second)
    assert (first[1:] != first[:1]).any(-1).any(-1).all()  # battles differ from each other
    cp = env.battle_state.command_post_pos
    assert (cp[:, 0] >= cfg.random_command_post_x[0]).all() and (cp[:, 0] <= cfg.random_command_post_x[1]).all()
    assert (cp[:, 1] >= cfg.random_command_post_y[0]).all() and (cp[:, 1] <= cfg.random_command_post_y[1]).all()
    rel = second - cp.unsqueeze(1)
    dist = rel.norm(dim=-1)
    inside = (second > 0).all(-1) & (second < cfg.map_size).all(-1)  # not clamped at the map edge
    lo, hi = cfg.random_fire_unit_dist
    assert ((dist[inside] >= lo - 1e-4) & (dist[inside] <= hi + 1e-4)).all()
    assert (rel[..., 0][inside] <= 1e-4).all()  # west of the command post, towards red


def test_sample_task_pins_one_layout():
    """scenario_config("random").sample_task(g) is a fixed-layout task: reproducible from the generator,
    the same for every battle and every reset of an env built on it; set_scenario switches tasks."""
    base = scenario_config("random")
    task = base.sample_task(torch.Generator().manual_seed(4))
    assert task == base.sample_task(torch.Generator().manual_seed(4))
    assert task != base.sample_task(torch.Generator().manual_seed(5))
    assert not task.randomize_layout
    env = SwarmEnv(task, num_envs=8, seed=0)
    assert env.scenario is task
    for _ in range(2):
        env.reset()
        torch.testing.assert_close(env.battle_state.fire_unit_pos, torch.tensor(task.fire_units).expand(8, 3, 2))
        torch.testing.assert_close(env.battle_state.command_post_pos, torch.tensor(task.command_post).expand(8, 2))
    other = base.sample_task(torch.Generator().manual_seed(6))
    env.set_scenario(other)
    env.reset()
    torch.testing.assert_close(env.battle_state.airport_pos, torch.tensor(other.airport).expand(8, 2))
    # overrides on a config object work as on a name
    assert SwarmEnv(task, max_steps=40).scenario.max_steps == 40


def test_set_scenario_restarts_every_battle_under_the_new_rules():
    """set_scenario applies at once to every battle, even when the state's shapes change
    (another number of SAM guidance channels), and the env keeps passing its specs."""
    env = SwarmEnv("train-1", num_envs=3, seed=0)
    env.rollout(5, policy=env.scripted_action)
    env.set_scenario("test-2", sam_max_in_flight=2)
    assert env.battle_state.missile_active.shape == (3, 3, 2) and (env.battle_state.step == 0).all()
    torch.testing.assert_close(env.battle_state.command_post_pos, torch.tensor([[185.0, 50.0]] * 3))
    td = env.rollout(5, policy=env.scripted_action)
    assert td["next", "state"].shape == (3, 5, STATE_DIM)
    check_env_specs(env, seed=0)


def test_named_scenarios_differ_in_blue_layout_only():
    """The four named scenarios share the red start and every rule number; they differ in the
    command post and SAM positions."""
    cfgs = [scenario_config(n) for n in ("train-1", "train-2", "test-1", "test-2")]
    layouts = {(c.command_post, c.fire_units) for c in cfgs}
    assert len(layouts) == 4
    assert len({c.red_detect_start + c.red_attack_start for c in cfgs}) == 1
    strip = lambda c: c.replace(name="x", command_post=(0.0, 0.0), airport=(0.0, 0.0),  # noqa: E731
                                fire_units=((0.0, 0.0),) * 3)
    assert len({repr(strip(c)) for c in cfgs}) == 1


def test_device_cpu_honoured():
    """Every output tensor lives on the requested device (cpu)."""
    env = SwarmEnv("train-1", num_envs=2, device="cpu", seed=0)
    td = env.rollout(5)
    assert all(v.device == torch.device("cpu") for v in td.values(True, True))
    assert env.battle_state.uav_pos.device == torch.device("cpu")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_device_cuda_honoured():
    """On CUDA, state, generator and outputs are on the GPU and check_env_specs passes."""
    env = SwarmEnv("random", num_envs=4, device="cuda", seed=0)
    check_env_specs(env)
    td = env.rollout(20, policy=env.scripted_action)
    assert all(v.device.type == "cuda" for v in td.values(True, True))
    assert env.battle_state.uav_pos.device.type == "cuda"


def test_scripted_beats_random():
    """The battle is winnable but not trivial: over 128 train-1 battles the scripted doctrine wins
    most, random actions almost never (the measured rates are in docs/environment.md)."""
    env = SwarmEnv("train-1", num_envs=128, seed=0)
    n = env.scenario.max_steps
    wins = {}
    for name, policy in (("scripted", env.scripted_action), ("random", random_policy(0))):
        env.set_seed(0)
        td = env.rollout(n, policy=policy, break_when_any_done=False)
        done = td["next", "done"].squeeze(-1)
        first = done & (done.long().cumsum(1) == 1)  # each battle's first end (all end by step n)
        assert first.sum() == 128
        wins[name] = td["next", "episode", "win"][first].mean().item()
    assert wins["scripted"] > 0.5 and wins["random"] < 0.1


def test_render_reports_missing_renderer_clearly(monkeypatch):
    """env.render() delegates to uavswarm.envs.render.render_battle; if that is unavailable the
    error says so (and an out-of-range battle index is an IndexError)."""
    import sys

    env = SwarmEnv(num_envs=2, seed=0)
    with pytest.raises(IndexError):
        env.render(index=2)
    monkeypatch.setitem(sys.modules, "uavswarm.envs.render", None)
    with pytest.raises(ImportError, match="render_battle"):
        env.render()


def test_policy_gradients_stay_out_of_the_battle():
    """A policy with parameters, rolled out with autograd on: no output of the env (state,
    observations, rewards, episode return) carries the policy's graph, so nothing grows per step."""
    from tensordict.nn import TensorDictModule

    env = SwarmEnv("train-1", num_envs=3, seed=0)
    lin = torch.nn.Linear(OBS_DIM, 8)
    policy = TensorDictModule(
        lambda od, oa: (torch.tanh(lin(od))[..., :2], torch.tanh(lin(oa))),
        in_keys=[("detect", "observation"), ("attack", "observation")],
        out_keys=[("detect", "action"), ("attack", "action")],
    )
    with torch.enable_grad():
        out = env.rollout(5, policy=policy, break_when_any_done=False)
    assert out["detect", "action"].requires_grad  # the policy's own output keeps its graph
    leaves = out.exclude(("detect", "action"), ("attack", "action"))
    assert not any(t.requires_grad for t in leaves.values(include_nested=True, leaves_only=True))
    assert not env.battle_state.uav_pos.requires_grad and not env._episode_return.requires_grad


def test_get_state_set_state_continues_the_same_battles():
    env = SwarmEnv("random", num_envs=3, seed=4)
    env.rollout(7, policy=random_policy(0))
    snap = env.get_state()

    def go_on(td):
        return env.rollout(9, policy=random_policy(1), auto_reset=False, tensordict=td, break_when_any_done=False)

    first = go_on(env.set_state(snap))
    again = go_on(env.set_state(snap))
    assert (first["next", "state"] == again["next", "state"]).all()
    assert (first["next", "episode", "return"] == again["next", "episode", "return"]).all()
    assert not (first["next", "state"][:, 0] == first["next", "state"][:, -1]).all()  # it moved
    # the snapshot is a copy, untouched by later steps, and survives a weights_only round trip
    buf = io.BytesIO()
    torch.save(snap, buf)
    buf.seek(0)
    third = go_on(env.set_state(torch.load(buf, weights_only=True)))
    assert (first["next", "state"] == third["next", "state"]).all()


def test_set_state_rejects_other_batch_and_malformed_snapshots():
    snap = SwarmEnv("train-1", num_envs=2, seed=0).get_state()
    env = SwarmEnv("train-1", num_envs=3, seed=0)
    with pytest.raises(ValueError, match="holds \\(2,\\) battles"):
        env.set_state(snap)
    with pytest.raises(ValueError, match="get_state"):
        env.set_state({"battle_state": snap["battle_state"]})


def test_collector_reset_restarts_the_battles():
    """TorchRL's Collector.reset() copies the env's reset output in place into its buffers:
    every output entry must be writable (no expanded views), and the battles start over."""
    from torchrl.collectors import Collector

    env = SwarmEnv("train-1", num_envs=4, seed=0)
    collector = Collector(env, random_policy(0), frames_per_batch=16, total_frames=-1)
    batches = iter(collector)
    first = next(batches)
    assert (env.battle_state.step == 4).all()
    env.set_scenario("train-2")  # a task switch, as a curriculum or meta-trainer would do
    collector.reset()
    second = next(batches)
    assert (second["next", "state"].shape == first["next", "state"].shape)
    assert (env.battle_state.step == 4).all()  # 4 steps into the *new* battles, not 8
    cp = torch.tensor(scenario_config("train-2").command_post)
    assert (env.battle_state.command_post_pos == cp).all()
    collector.shutdown()
