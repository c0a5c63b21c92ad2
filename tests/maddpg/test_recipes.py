"""MADDPG recipes: every file in recipes/ loads into the intended config, and bad values are
one-line errors naming the key, raised before any work starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from uavswarm.config import ConfigError
from uavswarm.maddpg.config import DEFAULT_RECIPE, PAPER_RECIPE, REPLAY_ARMS, RecipeConfig, load_recipe
from uavswarm.maddpg.trainer import arm_name

RECIPES = Path(__file__).resolve().parents[2] / "recipes"


@pytest.mark.parametrize(
    "file, arm",
    [
        ("maddpg_rper_forget.toml", "rtd+forgetting"),
        ("maddpg_rper_fifo.toml", "rtd+fifo"),
        ("maddpg_per.toml", "per"),
        ("maddpg_uniform.toml", "uniform"),
    ],
)
def test_arm_recipes_differ_only_in_replay(file, arm):
    """The four Fig. 8–9 arms: same loop and learner (Table 3), only the replay arm differs."""
    cfg = load_recipe(RECIPES / file)
    assert (cfg.replay.sampler, cfg.replay.writer) == REPLAY_ARMS[arm]
    assert arm_name(cfg) == arm
    default = load_recipe(RECIPES / "maddpg_rper_forget.toml")
    for table in ("train", "maddpg", "network", "exploration"):
        assert getattr(cfg, table) == getattr(default, table), table
    assert cfg.replay.capacity == 100_000
    if arm == "per":
        assert cfg.replay.alpha == 0.6


def test_paper_recipe_holds_table3():
    assert PAPER_RECIPE == "maddpg_rper_forget.toml"
    cfg = load_recipe(RECIPES / PAPER_RECIPE)
    m = cfg.maddpg
    assert (m.gamma, m.actor_lr, m.critic_lr, m.tau, m.minibatch_size) == (0.95, 1e-4, 5e-4, 0.01, 32)
    assert cfg.train.frames_per_batch == 1024
    assert len(cfg.network.hidden) == 3
    assert cfg == RecipeConfig.from_dict({"name": cfg.name, "description": cfg.description, **{
        k: v for k, v in cfg.to_dict().items() if k not in ("name", "description")}})
    # the file states every Table 3 default explicitly and equal to the code's defaults
    assert cfg.maddpg == RecipeConfig().maddpg and cfg.replay == RecipeConfig().replay


def test_ego_recipe_is_the_default_plus_its_four_options():
    """maddpg_rper_forget_ego.toml changes exactly the keys its header names, nothing else."""
    ego = load_recipe(RECIPES / "maddpg_rper_forget_ego.toml")
    default = load_recipe(RECIPES / "maddpg_rper_forget.toml")
    assert ego.network == default.network.replace(target_head="straight_through", egocentric=True)
    assert ego.exploration == default.exploration.replace(target_flip=0.3)
    assert ego.maddpg == default.maddpg.replace(actor_preact_l2=0.01)
    for table in ("train", "replay", "logger", "eval"):
        assert getattr(ego, table) == getattr(default, table), table


def test_ego_greedy_recipe_is_the_ego_recipe_plus_greedy_envs():
    ego = load_recipe(RECIPES / "maddpg_rper_forget_ego.toml")
    greedy = load_recipe(RECIPES / "maddpg_rper_forget_ego_greedy.toml")
    assert greedy.exploration == ego.exploration.replace(greedy_envs=0.25)
    assert greedy.replace(name=ego.name, description=ego.description, exploration=ego.exploration) == ego


def test_ego_gated_recipe_is_the_ego_greedy_recipe_plus_its_five_options():
    greedy = load_recipe(RECIPES / "maddpg_rper_forget_ego_greedy.toml")
    gated = load_recipe(RECIPES / "maddpg_rper_forget_ego_gated.toml")
    assert gated.network == greedy.network.replace(num_critics=2)
    assert gated.replay == greedy.replay.replace(rtd_beta=1.0)
    assert gated.maddpg == greedy.maddpg.replace(n_step=16)
    assert gated.train == greedy.train.replace(eval_every=2, eval_seed=2026, revert_margin=15.0, gate_actor_lr=3e-6)
    assert gated.train.eval_seed != gated.eval.seed  # the gate does not select on the final battles
    for table in ("exploration", "logger", "eval"):
        assert getattr(gated, table) == getattr(greedy, table), table


def test_population_recipe_is_the_gated_recipe_plus_its_population():
    gated = load_recipe(RECIPES / "maddpg_rper_forget_ego_gated.toml")
    population = load_recipe(RECIPES / "maddpg_rper_forget_ego_population.toml")
    assert population.train == gated.train.replace(gate_population=4, gate_sigma=3e-4)
    for table in ("network", "maddpg", "exploration", "replay", "logger", "eval"):
        assert getattr(population, table) == getattr(gated, table), table


def test_champion_recipe_is_the_gated_recipe_with_the_champion_gate():
    gated = load_recipe(RECIPES / "maddpg_rper_forget_ego_gated.toml")
    champion = load_recipe(RECIPES / "maddpg_rper_forget_ego_champion.toml")
    assert champion.train == gated.train.replace(gate_rule="champion", revert_margin=5.0, eval_every=4, eval_battles=256,
                                                     gate_actor_lr=1e-7, gate_lr_factor=2.0)
    for table in ("maddpg", "network", "exploration", "replay", "eval"):
        assert getattr(champion, table) == getattr(gated, table), table


def test_paired_recipe_is_the_gated_recipe_with_the_paired_gate():
    gated = load_recipe(RECIPES / "maddpg_rper_forget_ego_gated.toml")
    paired = load_recipe(RECIPES / "maddpg_rper_forget_ego_paired.toml")
    assert paired.train == gated.train.replace(gate_rule="paired", revert_margin=5.0)
    for table in ("maddpg", "network", "exploration", "replay", "logger", "eval"):
        assert getattr(paired, table) == getattr(gated, table), table


def test_line_recipe_is_the_gated_recipe_with_the_line_search_gate():
    gated = load_recipe(RECIPES / "maddpg_rper_forget_ego_gated.toml")
    line = load_recipe(RECIPES / "maddpg_rper_forget_ego_line.toml")
    assert line.train == gated.train.replace(gate_rule="line", gate_snapshots=(1, 4, 16, 64), gate_actor_lr=None)
    for table in ("maddpg", "network", "exploration", "replay", "logger", "eval"):
        assert getattr(line, table) == getattr(gated, table), table


def test_every_maddpg_recipe_file_loads():
    files = sorted(RECIPES.glob("maddpg*.toml"))
    assert len(files) >= 5
    for f in files:
        assert load_recipe(f).name == f.stem


@pytest.mark.parametrize(
    "text, message",
    [
        ("[train]\nnum_env = 64\n", "unknown key 'num_env' in bad.train"),
        ("[maddpg]\ngamma = \"0.95\"\n", "bad.maddpg: gamma='0.95' has type str, expected float"),
        ("[maddpg]\ntau = 1.5\n", "bad.maddpg: tau=1.5 is out of range: must be <= 1.0"),
        ("[replay]\nrho = -0.1\n", "bad.replay: rho=-0.1 is out of range: must be >= 0.0"),
        ("[replay]\nsampler = \"prioritized\"\n", "bad.replay: sampler='prioritized' is not one of"),
        ("[replay]\nsampler = \"per\"\n", "writer='forgetting' needs sampler='rtd'"),
        ("[train]\nscenario = \"train-9\"\n", "bad.train: scenario='train-9' is not one of"),
        ("[train]\nnum_envs = 48\nframes_per_batch = 1024\n", "frames_per_batch=1024 must be a multiple of num_envs=48"),
        ("[network]\nhidden = [64, 0, 64]\n", "bad.network: hidden=0 is out of range"),
        ("[logger]\nbackend = \"tensorboard\"\n", "bad.logger: backend='tensorboard' is not one of"),
        ("[eval]\nscenarios = [\"test-3\"]\n", "bad.eval: scenarios='test-3' is not one of"),
        ("[replay]\ncapacity = 16\n", "replay.capacity=16 is smaller than maddpg.minibatch_size=32"),
        ("learning_rate = 0.1\n", "unknown key 'learning_rate' in bad"),
        ("[train\n", "not valid TOML"),
    ],
)
def test_bad_recipe_values_are_one_line_errors_naming_the_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_recipe(path)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_missing_recipe_file():
    with pytest.raises(ConfigError, match="does not exist"):
        load_recipe("recipes/nope.toml")


def test_default_recipe_is_the_gated_recipe_on_the_papers_replay():
    """The recipe examples/maddpg.py and benchmarks/learning_maddpg.py run by default: the
    paper's replay arm and Table 3 learning rates, critic lr and sizes (the options are the
    chain of tests above), and the same file in both scripts."""
    from tests.scripts import load_script

    assert DEFAULT_RECIPE == "maddpg_rper_forget_ego_gated.toml"
    cfg = load_recipe(RECIPES / DEFAULT_RECIPE)
    paper = load_recipe(RECIPES / PAPER_RECIPE)
    assert arm_name(cfg) == arm_name(paper) == "rtd+forgetting"
    assert cfg.maddpg.replace(actor_preact_l2=0.0, n_step=1) == paper.maddpg
    assert load_script("examples/maddpg.py").DEFAULT_RECIPE.name == DEFAULT_RECIPE
    bench = load_script("benchmarks/learning_maddpg.py").build_parser().parse_args([])
    assert Path(bench.recipe).name == DEFAULT_RECIPE
