"""The C observation kernel (uavswarm.scenario.native) gives the PyTorch reference's bits."""

import os
import shutil
import subprocess
import sys

import pytest
import torch

from uavswarm.envs import SwarmEnv
from uavswarm.scenario import BattleConstants, ScenarioConfig, battle_step, initial_state, n_random, native, scenario_config
from uavswarm.scenario.config import N_ATTACK, N_TARGETS, N_UAV
from uavswarm.scenario.observe import OBS_DIM, OTHER_DIM, OWN_DIM, STRATEGIC_DIM, observe_and_state, observe_and_state_torch

needs_kernel = pytest.mark.skipif(not native.available(), reason=f"C kernel not built: {native.build_error()}")


def _bits(t: torch.Tensor) -> torch.Tensor:
    return t.contiguous().view(torch.int32)


def _assert_same(state, const):
    ref = observe_and_state_torch(state, const)
    got = native.native_observe_and_state(state, const, state.uav_heading.cos(), state.uav_heading.sin())
    assert got is not None
    for r, g in zip(ref, got):
        assert g.shape == r.shape and g.dtype == r.dtype and g.is_contiguous()
        assert torch.equal(_bits(g), _bits(r))  # bit for bit: -0.0 and +0.0 told apart


def _random_states(cfg: ScenarioConfig, batch=256, steps=160, every=8, seed=0):
    """States along a random-action rollout (battles that end are not restarted: dead UAVs,
    destroyed radars and finished battles are part of the sample)."""
    const = BattleConstants.from_config(cfg)
    g = torch.Generator().manual_seed(seed)
    state = initial_state(const, batch, g)
    out = [state]
    for t in range(steps):
        turn = torch.rand((batch, N_UAV), generator=g) * 2 - 1
        accel = torch.rand((batch, N_UAV), generator=g) * 2 - 1
        choice = torch.randint(0, N_TARGETS, (batch, N_ATTACK), generator=g)
        state, _ = battle_step(state, const, turn, accel, choice, torch.rand((batch, n_random(const)), generator=g))
        if t % every == 0:
            out.append(state)
    return const, out


def test_native_is_built_where_a_compiler_is():
    if native.enabled() and (os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")):
        assert native.available(), native.build_error()


@needs_kernel
@pytest.mark.parametrize(
    "cfg",
    [
        ScenarioConfig(),
        ScenarioConfig(sam_max_in_flight=3, salvo_max=3, sam_missiles=5, max_steps=150, map_size=260.0,
                       detect_uav_range=25.0, attack_uav_range=12.0, arm_per_uav=3, atg_per_uav=2),
        scenario_config("random").sample_task(torch.Generator().manual_seed(3)),
    ],
    ids=["train-1", "other-numbers", "sampled-task"],
)
def test_native_equals_torch_along_rollouts(cfg):
    const, states = _random_states(cfg)
    seen = {"dead": False, "hidden": False, "visible": False, "known": False, "destroyed": False, "missiles": False}
    for state in states:
        _assert_same(state, const)
        obs = observe_and_state_torch(state, const)[0]
        others = obs[..., OWN_DIM + STRATEGIC_DIM : OWN_DIM + STRATEGIC_DIM + (N_UAV - 1) * OTHER_DIM]
        flags = others.reshape(*obs.shape[:2], N_UAV - 1, OTHER_DIM)[..., 0]
        alive = state.uav_alive
        seen["dead"] |= bool((~alive).any())
        seen["visible"] |= bool((flags == 1).any())
        seen["hidden"] |= bool(((flags == 0) & alive.unsqueeze(-1)).any())
        seen["known"] |= bool(state.fire_unit_known.any())
        seen["destroyed"] |= bool(state.radar_destroyed.any())
        seen["missiles"] |= bool(state.missile_active.any())
    assert all(seen.values()), seen  # the sample covers every masking case


@needs_kernel
def test_native_at_the_detection_range_boundary(const):
    state = initial_state(const, 3)
    r = float(const.cfg.detect_uav_range)
    pos = torch.zeros(3, N_UAV, 2)
    pos[:, :, 0] = torch.arange(N_UAV) * 100.0  # all far apart
    pos[:, 1, 0] = pos[:, 0, 0] + torch.tensor([r, torch.nextafter(torch.tensor(r), torch.tensor(2 * r)).item(), r - 1e-3])
    state.uav_pos = pos
    _assert_same(state, const)
    obs = observe_and_state(state, const)[0]
    first_other = OWN_DIM + STRATEGIC_DIM  # detect_0's block of detect_1
    assert obs[:, 0, first_other].tolist() == [1.0, 0.0, 1.0]  # exactly at the range: visible


@needs_kernel
def test_native_copes_with_non_contiguous_fields(const):
    _, states = _random_states(ScenarioConfig(), batch=32, steps=30, every=30)
    state = states[-1]
    pos = torch.empty(32, 2, N_UAV).transpose(1, 2)
    pos.copy_(state.uav_pos)
    state.uav_pos = pos
    assert not state.uav_pos.is_contiguous()
    _assert_same(state, const)


@needs_kernel
def test_native_declines_other_dtypes_and_shapes(const):
    def declined(state, cos=None):
        h = state.uav_heading
        return native.native_observe_and_state(state, const, h.cos() if cos is None else cos, h.sin()) is None

    state = initial_state(const, 2)
    assert not declined(state)
    state.uav_pos = state.uav_pos.double()
    assert declined(state)
    state = initial_state(const, 2)
    assert declined(state, cos=state.uav_heading.cos()[:1])  # a wrong batch
    state = initial_state(const, 2)
    state.step = state.step.int()
    assert declined(state)
    state = initial_state(const, 2)
    state.uav_pos = state.uav_pos.requires_grad_()
    assert declined(state)  # gradients flow through the PyTorch path only
    wide = initial_state(const, 6).reshape(2, 3)  # two batch dimensions: the kernel reads one
    assert native.native_observe_and_state(wide, const, wide.uav_heading.cos(), wide.uav_heading.sin()) is None


def test_disabled_by_environment_variable(monkeypatch, const):
    monkeypatch.setenv("UAVSWARM_NATIVE", "0")
    state = initial_state(const, 4)
    assert not native.enabled() and not native.available()
    assert native.native_observe_and_state(state, const, state.uav_heading.cos(), state.uav_heading.sin()) is None
    for a, b in zip(observe_and_state(state, const), observe_and_state_torch(state, const)):
        assert torch.equal(a, b)


@needs_kernel
def test_env_rollouts_equal_with_and_without_kernel(monkeypatch):
    def rollout():
        env = SwarmEnv("random", num_envs=16, seed=5, max_steps=40)
        torch.manual_seed(0)
        return env.rollout(90, break_when_any_done=False)  # partial resets included

    with_kernel = rollout()
    monkeypatch.setenv("UAVSWARM_NATIVE", "0")
    without = rollout()
    assert bool(with_kernel["next", "done"].any())
    for key in with_kernel.keys(True, True):
        a, b = with_kernel.get(key), without.get(key)
        assert torch.equal(a.view(torch.int32) if a.dtype == torch.float32 else a,
                           b.view(torch.int32) if b.dtype == torch.float32 else b), key


def test_build_compiles_once_into_the_cache(monkeypatch, tmp_path):
    if not (os.environ.get("CC") or shutil.which("cc")):
        pytest.skip("no C compiler")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    native._build()
    (built,) = (tmp_path / "uavswarm").glob("native_observe-*.so")
    stamp = built.stat().st_mtime_ns
    native._build()
    assert built.stat().st_mtime_ns == stamp and len(list((tmp_path / "uavswarm").iterdir())) == 1


def test_build_falls_back_to_the_temporary_directory(monkeypatch, tmp_path):
    if not (os.environ.get("CC") or shutil.which("cc")):
        pytest.skip("no C compiler")
    cache, tmp = tmp_path / "cache", tmp_path / "tmp"
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache))
    monkeypatch.setattr(native.tempfile, "gettempdir", lambda: str(tmp))
    compile_ = native._compile

    def read_only_cache(command, target):  # what a read-only ~/.cache does (root is not stopped by modes)
        if cache in target.parents:
            raise PermissionError(13, "Permission denied", str(target.parent))
        compile_(command, target)

    monkeypatch.setattr(native, "_compile", read_only_cache)
    native._build()
    assert list(tmp.glob("uavswarm-*/native_observe-*.so")) and not cache.exists()
    native._build()  # found there next time: no second build
    assert len(list(tmp.glob("uavswarm-*/*"))) == 1


def test_build_failure_is_reported(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setenv("CC", shutil.which("false") or "false")
    with pytest.raises(RuntimeError, match="failed"):
        native._build()
    assert not list((tmp_path / "uavswarm").iterdir())  # no partial file left behind


def test_falls_back_to_torch_with_one_warning_when_the_build_fails(tmp_path):
    code = (
        "import warnings, torch\n"
        "from uavswarm.scenario import BattleConstants, ScenarioConfig, initial_state, native\n"
        "from uavswarm.scenario.observe import observe_and_state, observe_and_state_torch\n"
        "const = BattleConstants.from_config(ScenarioConfig()); s = initial_state(const, 3)\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    a = observe_and_state(s, const); observe_and_state(s, const)\n"
        "b = observe_and_state_torch(s, const)\n"
        "assert all(torch.equal(x, y) for x, y in zip(a, b))\n"
        "assert [str(x.message) for x in w if 'C observation kernel' in str(x.message)].__len__() == 1, w\n"
        "assert not native.available() and 'failed' in native.build_error()\n"
        "print('ok')\n"
    )
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path), "CC": shutil.which("false") or "false"}
    env.pop("UAVSWARM_NATIVE", None)
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]
