"""The comparison's arms: one learner for all, domain-randomized and from-scratch starts, the report's numbers."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from uavswarm.maddpg.config import RecipeConfig, load_recipe
from uavswarm.meta import MetaRecipeConfig, meta_test, pretrain_maddpg
from uavswarm.meta.compare import (
    ARMS,
    compare,
    comparison_markdown,
    first_reaching,
    learner_config,
    with_learner,
)
from uavswarm.meta.config import load_meta_recipe
from uavswarm.meta.stats import t_ppf, welch_t_test

ROOT = Path(__file__).parents[2]


def tiny_recipe() -> MetaRecipeConfig:
    return MetaRecipeConfig.from_dict({
        "max_steps": 25,
        "meta_test": {"num_envs": 4, "frames_per_batch": 40, "warmup_frames": 40, "eval_battles": 2},
        "maddpg": {"updates_per_batch": 1, "minibatch_size": 16},
        "network": {"hidden": [16, 16, 16]},
        "replay": {"capacity": 1000, "sampler": "uniform", "writer": "fifo"},
        "meta_train": {"progress_bar": False},
    })


@pytest.mark.parametrize("name", ["mw_maddpg_default", "maml_maddpg_default"])
def test_default_meta_recipes_use_the_default_maddpg_learner(name):
    """The *_default meta recipes' [maddpg], [network], [exploration], [replay] are the default MADDPG recipe's."""
    meta = load_meta_recipe(ROOT / "recipes" / f"{name}.toml")
    default = load_recipe(ROOT / "recipes" / "maddpg_rper_forget_ego_gated.toml")
    assert learner_config(meta) == learner_config(default)
    assert meta.network.num_critics == 2 and meta.maddpg.n_step == 16 and meta.network.egocentric
    assert meta.meta_test.anneal_fraction == 0.5 and meta.meta_test.revert_margin is None


def test_mw_and_maml_default_recipes_differ_only_in_the_weighting():
    mw = load_meta_recipe(ROOT / "recipes" / "mw_maddpg_default.toml")
    maml = load_meta_recipe(ROOT / "recipes" / "maml_maddpg_default.toml")
    assert mw.method == "mw-maddpg" and maml.method == "maml-maddpg"
    assert maml.replace(name=mw.name, description=mw.description, meta=maml.meta.replace(weighting="meta")) == mw


def test_with_learner_copies_exactly_the_learner_tables():
    source = RecipeConfig.from_dict({"network": {"num_critics": 2, "hidden": [8, 8]}, "maddpg": {"n_step": 4},
                                     "exploration": {"target_flip": 0.3}, "replay": {"capacity": 500}})
    meta = MetaRecipeConfig.from_dict({"tasks": {"num_envs": 4, "support_frames": 40, "query_frames": 40,
                                                 "batch_size": 32}})
    out = with_learner(meta, source)
    assert learner_config(out) == learner_config(source)
    assert out.tasks == meta.tasks and out.meta == meta.meta and out.meta_test == meta.meta_test
    with pytest.raises(TypeError, match="has no \\[maddpg\\] table"):
        learner_config(meta.tasks)


def test_domain_randomized_pretraining_draws_a_layout_per_battle():
    """dr-maddpg: plain MADDPG on the `random` task distribution; the battles of one batch differ in layout,
    and a battle that starts anew gets a new one."""
    recipe = tiny_recipe()
    xi, trainer = pretrain_maddpg(recipe, ("random",), frames=80, seed=0)
    base = trainer.env.base_env
    assert base.scenario.randomize_layout and trainer.frames == 80
    posts = base.battle_state.command_post_pos
    assert len({tuple(p.tolist()) for p in posts}) == posts.shape[0]  # every battle its own layout
    assert set(xi) == {"actor", "critic"}


def test_from_scratch_starts_from_the_seeded_fresh_learner():
    """scratch: no initialization; the cold start is a fresh learner's, the same for the same seed."""
    recipe = tiny_recipe()
    a = meta_test(None, recipe, "test-1", frames=0, seed=3)
    b = meta_test(None, recipe, "test-1", frames=0, seed=3)
    c = meta_test(None, recipe, "test-1", frames=40, seed=4)
    sa = a.trainer.learner.actors.state_dict()
    assert all(torch.equal(v, b.trainer.learner.actors.state_dict()[k]) for k, v in sa.items())
    assert a.before.as_dict() == b.before.as_dict()
    assert c.frames == 40 and c.trainer.learner.num_updates == 1


def _unit(arm, seed, successes, rewards, walls=None, frames=(0, 64, 128)):
    curve = [(f, {"success_rate": (s, 0.0), "reward": (r, 0.0)}) for f, s, r in zip(frames, successes, rewards)]
    return {"method": arm, "seed": seed,
            "test": {"test-1": {"frames": frames[-1], "curve": curve, "wall_seconds": walls or [0.0, 60.0, 120.0]}}}


def test_compare_by_hand():
    """Means, t-based CIs, first crossings of 50 / 80 % and Welch's p, against hand-computed values."""
    units = [
        _unit("mw-maddpg", 0, [0, 55, 90], [0, 5, 9], walls=[0, 30, 90]),
        _unit("mw-maddpg", 1, [0, 20, 70], [0, 2, 7]),
        _unit("mw-maddpg", 2, [10, 85, 80], [1, 8, 8]),
        _unit("scratch", 0, [0, 0, 0], [0, 0, 1]),
        _unit("scratch", 1, [0, 0, 10], [0, 0, 2]),
        _unit("scratch", 2, [0, 0, 20], [0, 1, 0]),
    ]
    cmp = compare(units, ["test-1"])["test-1"]
    assert list(cmp) == ["mw-maddpg", "scratch"]
    mw, sc = cmp["mw-maddpg"], cmp["scratch"]
    assert mw["success"]["mean"] == 80.0
    assert mw["success"]["ci95"] == pytest.approx(t_ppf(0.975, 2) * 10.0 / math.sqrt(3))  # s = 10
    assert mw["cold_success"]["values"] == [0.0, 0.0, 10.0]
    # 50 %: seed 0 at 64 frames / 30 s, seed 1 at 128 / 120 s, seed 2 at 64 / 60 s
    assert mw["50"]["reached"] == 3 and mw["50"]["frames"]["values"] == [64.0, 128.0, 64.0]
    assert mw["50"]["minutes"]["values"] == [0.5, 2.0, 1.0]
    # 80 %: seed 0 at 128 frames, seed 2 at 64; seed 1 never
    assert mw["80"]["reached"] == 2 and mw["80"]["frames"]["values"] == [128.0, 64.0]
    assert sc["50"]["reached"] == 0 and sc["50"]["frames"]["mean"] is None
    t, df, p = welch_t_test([90, 70, 80], [0, 10, 20])
    assert sc["welch_success"] == {"t": t, "df": df, "p": p} and p < 0.01
    assert "welch_success" not in mw
    text = comparison_markdown(compare(units, ["test-1"]), {"mw-maddpg": {"test-1": {"success_rate": (78.76, 7.94),
                                                                                    "reward": (10.83, 1.53)}}})
    assert "| MW-MADDPG | 3 | 80.0 ± 24.8 |" in text and "78.76 ± 7.94" in text
    assert "not reached (0/3)" in text and "is significantly better (p < 0.05) than: from scratch" in text
    assert "MW-MADDPG (80.0 %) > from scratch (10.0 %)" in text


def test_report_says_when_mw_maddpg_does_not_win():
    units = [_unit("mw-maddpg", s, [0, 0, v], [0, 0, 0]) for s, v in enumerate([0, 10, 5])]
    units += [_unit("scratch", s, [0, 0, v], [0, 0, 0]) for s, v in enumerate([60, 70, 65])]
    text = comparison_markdown(compare(units, ["test-1"]))
    assert "MW-MADDPG does not beat: from scratch" in text
    assert "is significantly better (p < 0.05) than: none" in text


def test_first_reaching_and_arm_names():
    s = {"curve": [(0, {"success_rate": (50.0, 0.0)})], "wall_seconds": [0.0]}
    assert first_reaching(s, 50.0) == (0, 0.0)  # at or above counts
    assert ARMS == ("mw-maddpg", "maml-maddpg", "maddpg", "dr-maddpg", "scratch")
