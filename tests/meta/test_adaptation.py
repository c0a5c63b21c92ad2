"""The adaptation run (meta_test): exploration annealed within the budget, the gate's battles counted."""

from __future__ import annotations

import pytest

from tests.meta.test_pretrain_maddpg import MAX_STEPS, tiny_recipe
from uavswarm.config import ConfigError
from uavswarm.meta import MetaTestConfig, meta_test

def schedule(frames: int, anneal: int, start: float = 1.0, end: float = 0.1) -> float:
    return max(end, start - (start - end) * frames / anneal)


def test_noise_reaches_its_end_value_within_the_adaptation_budget():
    """anneal_fraction = 0.5 of 200 frames: eps falls linearly to eps_end by frame 100 and stays there;
    the recipe's own schedule (1e6 frames) would leave it at 1 - 0.9 * 200 / 1e6 ~ 1."""
    recipe = tiny_recipe()
    test = recipe.meta_test.replace(eval_every=1, eval_battles=2, anneal_fraction=0.5)
    res = meta_test(None, recipe, "test-1", frames=200, test=test, seed=0)
    assert res.frames == 200 and res.gate_frames == 0
    assert [f for f, _ in res.curve] == list(range(0, 201, 20))
    for (frames, _), eps in zip(res.curve, res.eps):
        assert eps == pytest.approx(schedule(frames, 100), abs=1e-6)
    assert res.eps[-1] == pytest.approx(0.1) and res.eps[5] == pytest.approx(0.1)
    assert len(res.wall_seconds) == len(res.curve) and res.wall_seconds == sorted(res.wall_seconds)

    old = meta_test(None, recipe, "test-1", frames=40, test=test.replace(anneal_fraction=None), seed=0)
    assert old.eps[-1] == pytest.approx(1.0 - 0.9 * 40 / 1_000_000)


def test_the_gates_evaluation_battles_are_adaptation_frames():
    """With the policy gate every env step of its evaluations counts against the budget and moves
    the eps schedule: fewer frames are collected, and eps follows collected + gate frames."""
    recipe = tiny_recipe()
    test = recipe.meta_test.replace(eval_every=1, eval_battles=2, anneal_fraction=0.5,
                                    revert_margin=10.0, gate_every=1, gate_battles=2)
    res = meta_test(None, recipe, "test-1", frames=200, test=test, seed=0)
    trainer = res.trainer
    assert trainer.recipe.train.revert_margin == 10.0 and trainer.recipe.train.eval_every == 1
    assert res.gate_frames > 0 and res.frames == trainer.frames + res.gate_frames >= 200
    assert trainer.frames < 200  # the gate's battles took part of the budget
    # one gate evaluation per collection, each a round of 2 battles of 1..MAX_STEPS steps
    collections = trainer.frames // 20
    assert 2 * collections <= res.gate_frames <= 2 * MAX_STEPS * collections
    assert res.gate_frames % 2 == 0
    for (frames, _), eps in zip(res.curve, res.eps):
        assert eps == pytest.approx(schedule(frames, 100), abs=1e-6)
    assert res.eps[-1] == pytest.approx(0.1)


def test_bad_adaptation_settings_fail_in_one_line():
    with pytest.raises(ConfigError, match="anneal_fraction=0.0 is out of range"):
        MetaTestConfig(anneal_fraction=0.0)
    with pytest.raises(ConfigError, match="gate_actor_lr=0.001 needs revert_margin"):
        MetaTestConfig(gate_actor_lr=1e-3)
    with pytest.raises(ConfigError, match=r"maddpg.n_step=16 is more than the 10 steps per battle of an adaptation batch"):
        tiny_recipe(maddpg={"n_step": 16})
