"""The shared config mechanism (uavswarm.config) refuses NaN and infinite floats in every config,
with the one-line error of any other out-of-range value, so a NaN can never slip past a range
check (every comparison with NaN is false) into a battle or a training run."""

import dataclasses
import math

import pytest

from uavswarm.config import Config, ConfigError, check_range, load_toml
from uavswarm.envs import SwarmEnv
from uavswarm.maddpg.config import RecipeConfig
from uavswarm.meta.config import MetaRecipeConfig
from uavswarm.scenario import ScenarioConfig, scenario_config

NAN, INF = float("nan"), float("inf")


def _float_fields(cls) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if f.type in ("float", float)]


@pytest.mark.parametrize("key", _float_fields(ScenarioConfig))
@pytest.mark.parametrize("value", [NAN, INF, -INF])
def test_every_float_of_the_scenario_refuses_nan_and_inf(key, value):
    """No float setting of the battle accepts NaN or ±inf (none of them means anything there)."""
    with pytest.raises(ConfigError) as err:
        scenario_config("train-1", **{key: value})
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"{key}={value!r} is out of range: must be ")


@pytest.mark.parametrize("key", ["command_post", "airport", "random_airport_dist"])
def test_points_and_ranges_refuse_nan(key):
    """Floats inside tuples (positions, distance ranges) are checked too."""
    with pytest.raises(ConfigError, match=rf"^{key}=\(nan, 1\.0\) is out of range: must be numbers, not NaN$"):
        scenario_config("train-1", **{key: (NAN, 1.0)})
    with pytest.raises(ConfigError, match=rf"^{key}=\(1\.0, inf\) is out of range: must be finite numbers$"):
        scenario_config("train-1", **{key: (1.0, INF)})


def test_the_env_refuses_the_settings_of_the_report():
    """``hit_prob=nan`` (red would never kill) and ``dt=nan`` (the first step would fail deep
    inside) are refused when the env is built."""
    with pytest.raises(ConfigError, match=r"^hit_prob=nan is out of range: must be a number, not NaN$"):
        SwarmEnv("train-1", hit_prob=NAN)
    with pytest.raises(ConfigError, match=r"^dt=nan is out of range"):
        SwarmEnv("train-1", dt=NAN)
    with pytest.raises(ConfigError, match=r"^dt=inf is out of range: must be finite$"):
        SwarmEnv("train-1", dt=INF)


def test_check_range_refuses_nan_whatever_the_bounds():
    check_range("x", 0.5, 0.0, 1.0)
    for bounds in [(0.0, 1.0), (None, None), (0.0, None)]:
        with pytest.raises(ConfigError, match=r"^x=nan is out of range: must be a number, not NaN$"):
            check_range("x", NAN, *bounds)


def test_recipe_configs_get_the_check_from_the_mechanism(tmp_path):
    """The MADDPG and meta recipes refuse NaN and inf through from_dict and TOML files alike."""
    with pytest.raises(ConfigError, match=r"^RecipeConfig\.maddpg: gamma=nan is out of range"):
        RecipeConfig.from_dict({"maddpg": {"gamma": NAN}})
    with pytest.raises(ConfigError, match=r"^RecipeConfig\.maddpg: actor_lr=inf is out of range: must be finite$"):
        RecipeConfig.from_dict({"maddpg": {"actor_lr": INF}})
    recipe = tmp_path / "bad.toml"
    recipe.write_text("[meta_train]\nseed = 1\n[meta]\nmeta_lr = nan\n")
    with pytest.raises(ConfigError, match=r"^bad\.meta: meta_lr=nan is out of range"):
        load_toml(recipe, MetaRecipeConfig)


def test_a_config_may_allow_infinity_where_it_means_no_limit():
    @dataclasses.dataclass
    class ClipCfg(Config):
        infinite_ok = frozenset({"max_norm"})
        max_norm: float = math.inf
        lr: float = 1e-3

    assert ClipCfg().max_norm == math.inf
    with pytest.raises(ConfigError, match=r"^max_norm=nan is out of range: must be a number, not NaN$"):
        ClipCfg(max_norm=NAN)
    with pytest.raises(ConfigError, match=r"^lr=inf is out of range: must be finite$"):
        ClipCfg(lr=INF)
