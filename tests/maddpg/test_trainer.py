"""The off-policy loop (``MADDPGTrainer``) on small SwarmEnv battles: a seconds-long smoke run,
TD errors reaching the sampler inside the loop, logging, and exact resume after an interrupt."""

from __future__ import annotations

import csv
import importlib.abc
import importlib.util
import sys

import pytest
import torch
from torchrl.data.replay_buffers import PrioritizedSampler, RandomSampler

from uavswarm.checkpoint import CheckpointError
from uavswarm.envs import SwarmEnv
from uavswarm.maddpg.config import RecipeConfig
from uavswarm.maddpg.trainer import MADDPGTrainer, make_logger
from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler

MAX_STEPS = 12  # short battles so that episodes end inside a test


def small_recipe(**replay) -> RecipeConfig:
    return RecipeConfig.from_dict(
        {
            "name": "test",
            "train": {"num_envs": 4, "frames_per_batch": 32, "total_frames": 192, "warmup_frames": 32,
                      "eval_every": 0, "checkpoint_every": 2, "keep_checkpoints": 5, "progress_bar": False},
            "maddpg": {"updates_per_batch": 3},
            "network": {"hidden": [16, 16, 16]},
            "replay": {"capacity": 4096, **replay},
        }
    )


def env_fn(num_envs: int, seed: int):
    return SwarmEnv("train-1", num_envs=num_envs, seed=seed, max_steps=MAX_STEPS)


def test_smoke_training_run_logs_and_learns_something(tmp_path):
    """A short run: counters add up, every update sends TD errors to the Reward-TD sampler,
    the CSV logger holds finite losses, success rate and frames/s, networks changed."""
    recipe = small_recipe()
    recipe = recipe.replace(train=recipe.train.replace(eval_every=3, eval_battles=8))
    trainer = MADDPGTrainer(recipe, output_dir=tmp_path, env_fn=env_fn)
    before = {k: v.clone() for k, v in trainer.learner.actors.state_dict().items()}
    metrics = trainer.train(progress=False)
    assert trainer.frames == 192 and trainer.iterations == 6
    assert trainer.learner.num_updates == 6 * 3  # warmup = first batch, then every batch
    assert len(trainer.replay_buffer) == 192
    assert trainer.episodes == 192 // MAX_STEPS  # 4 envs × 48 steps / 12 steps per battle
    for key in ("loss/loss_value", "loss/loss_actor", "time/frames_per_s", "train/success_rate"):
        assert key in metrics and torch.isfinite(torch.tensor(metrics[key]))
    # TD priorities of sampled items moved away from the "new item" default
    p_td = trainer.replay_buffer.sampler.priorities()["td"][:192]
    assert p_td.unique().numel() > 10
    after = trainer.learner.actors.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    rows = list(csv.reader(open(tmp_path / "scalars" / "loss" / "loss_value.csv")))
    assert len(rows) == 6 and all(torch.isfinite(torch.tensor(float(r[1]))) for r in rows)
    assert (tmp_path / "scalars" / "train" / "success_rate.csv").is_file()
    evals = list(csv.reader(open(tmp_path / "scalars" / "eval" / "success_rate.csv")))
    assert [int(r[0]) for r in evals] == [96, 192]  # every 3 iterations, at step = frames
    assert 0.0 <= metrics["eval/success_rate"] <= 100.0 and "eval/reward_std" in metrics
    assert (tmp_path / "checkpoints" / "LATEST").is_file()


@pytest.mark.parametrize(
    "replay, sampler_cls, writer_name",
    [
        ({}, RewardTDPrioritizedSampler, "ForgettingWriter"),
        ({"writer": "fifo"}, RewardTDPrioritizedSampler, "RoundRobinWriter"),
        ({"sampler": "per", "writer": "fifo"}, PrioritizedSampler, "RoundRobinWriter"),
        ({"sampler": "uniform", "writer": "fifo"}, RandomSampler, "RoundRobinWriter"),
    ],
)
def test_trainer_uses_the_configured_replay_arm(replay, sampler_cls, writer_name):
    trainer = MADDPGTrainer(small_recipe(**replay), env_fn=env_fn)
    assert type(trainer.replay_buffer.sampler) is sampler_cls
    assert type(trainer.replay_buffer.writer).__name__ == writer_name
    trainer.collect(32)
    out = trainer.train_step()
    assert torch.isfinite(out["loss"])
    if isinstance(trainer.replay_buffer.writer, ForgettingWriter):
        assert trainer.replay_buffer.writer.sampler is trainer.replay_buffer.sampler


def test_per_arm_priorities_follow_td_errors_in_the_loop():
    """With TorchRL's PER, train_step leaves the sampled items at (|δ| + eps)^α."""
    trainer = MADDPGTrainer(small_recipe(sampler="per", writer="fifo"), env_fn=env_fn)
    trainer.collect(64)
    sampler = trainer.replay_buffer.sampler
    default = sampler._sum_tree[63]
    for _ in range(5):
        trainer.train_step()
    tree = torch.tensor([sampler._sum_tree[i] for i in range(64)])
    assert (tree != default).sum() >= 20


def _params(trainer):
    return {k: v.clone() for k, v in trainer.learner.state_dict().items()}


def test_resume_after_interrupt_continues_the_run_exactly(tmp_path):
    """Interrupt a run mid-iteration, resume from its last checkpoint and finish: networks,
    targets, optimisers, noise, buffer contents and priorities, counters, and the battles in
    flight equal those of an uninterrupted run, bit for bit."""
    full = MADDPGTrainer(small_recipe(), output_dir=tmp_path / "full", env_fn=env_fn)
    full.train(progress=False)

    crashed = MADDPGTrainer(small_recipe(), output_dir=tmp_path / "crash", env_fn=env_fn)
    calls = {"n": 0}
    real_step = crashed.train_step

    def dying_step():
        calls["n"] += 1
        if calls["n"] == 11:  # during iteration 4 (3 updates per iteration); last checkpoint: iteration 2
            raise KeyboardInterrupt
        return real_step()

    crashed.train_step = dying_step
    with pytest.raises(KeyboardInterrupt):
        crashed.train(progress=False)
    assert crashed.iterations == 3  # killed during iteration 4; last checkpoint: iteration 2

    resumed = MADDPGTrainer(small_recipe(), output_dir=tmp_path / "crash", env_fn=env_fn, resume=True)
    assert (resumed.frames, resumed.iterations) == (64, 2)
    resumed.train(progress=False)

    assert (resumed.frames, resumed.iterations, resumed.episodes) == (full.frames, full.iterations, full.episodes)
    assert resumed.learner.num_updates == full.learner.num_updates
    a, b = _params(full), _params(resumed)
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=0, atol=0, msg=k)
    opt_a = full.learner.actor_optimizer.state_dict()["state"]
    opt_b = resumed.learner.actor_optimizer.state_dict()["state"]
    for i in opt_a:
        torch.testing.assert_close(opt_b[i]["exp_avg"], opt_a[i]["exp_avg"], rtol=0, atol=0)
    sa, sb = full.replay_buffer.sampler.priorities(), resumed.replay_buffer.sampler.priorities()
    torch.testing.assert_close(sb["td"], sa["td"], rtol=0, atol=0)
    torch.testing.assert_close(full.replay_buffer.storage[:192]["state"], resumed.replay_buffer.storage[:192]["state"])
    torch.testing.assert_close(full.env.base_env.battle_state.uav_pos, resumed.env.base_env.battle_state.uav_pos)


def test_checkpoint_of_other_network_shape_is_refused(tmp_path):
    trainer = MADDPGTrainer(small_recipe(), output_dir=tmp_path, env_fn=env_fn)
    trainer.collect(32)
    path = trainer.save_checkpoint(tmp_path / "manual")
    wide = RecipeConfig.from_dict({**small_recipe().to_dict(), "network": {"hidden": [8, 8, 8]}})
    other = MADDPGTrainer(wide, env_fn=env_fn)
    with pytest.raises(CheckpointError, match="does not fit"):
        other.load_checkpoint(path)
    same = MADDPGTrainer(small_recipe(), env_fn=env_fn)
    same.load_checkpoint(path)
    assert same.frames == 32 and len(same.replay_buffer) == 32


class _BlockWandb(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """A ``sys.meta_path`` finder under which importing ``wandb`` fails, each attempt recorded.

    A probe (``importlib.util.find_spec``, as torchrl's logger module makes) is not an import
    and is not recorded; loading the module is, and raises ``ModuleNotFoundError``.
    """

    def __init__(self) -> None:
        self.attempts: list[str] = []

    def find_spec(self, name, path=None, target=None):
        if name == "wandb" or name.startswith("wandb."):
            return importlib.util.spec_from_loader(name, self)
        return None

    def create_module(self, spec):
        self.attempts.append(spec.name)
        raise ModuleNotFoundError(f"No module named {spec.name!r} (blocked by the test)", name=spec.name)

    def exec_module(self, module):  # never reached: create_module raises
        raise AssertionError("unreachable")


@pytest.fixture
def block_wandb(monkeypatch):
    """``import wandb`` fails for the test's duration (an imported wandb is taken out of
    ``sys.modules`` and put back afterwards), as on a machine without the package."""
    for name in [m for m in sys.modules if m == "wandb" or m.startswith("wandb.")]:
        monkeypatch.delitem(sys.modules, name)
    blocker = _BlockWandb()
    monkeypatch.setattr(sys, "meta_path", [blocker, *sys.meta_path])
    return blocker


def test_csv_default_never_imports_wandb(tmp_path, block_wandb):
    """The CSV default trains, logs and checkpoints without one attempt to import wandb (W&B is
    imported only when selected), and the ``none`` backend builds no logger."""
    trainer = MADDPGTrainer(small_recipe(), output_dir=tmp_path / "csv", env_fn=env_fn)
    trainer.train(frames=32, progress=False)
    assert (tmp_path / "csv" / "scalars" / "replay" / "size.csv").is_file()
    assert block_wandb.attempts == [] and "wandb" not in sys.modules
    assert make_logger(small_recipe().replace(logger=small_recipe().logger.replace(backend="none")), tmp_path) is None


def test_missing_wandb_is_a_clear_error(tmp_path, block_wandb):
    """Selecting W&B without the package is an ImportError naming the extra to install, raised
    before any run folder is made."""
    wandb_recipe = small_recipe().replace(logger=small_recipe().logger.replace(backend="wandb"))
    with pytest.raises(ImportError, match=r"pip install 'uavswarm\[wandb\]'"):
        make_logger(wandb_recipe, tmp_path / "wb")
    assert block_wandb.attempts == ["wandb"] and not (tmp_path / "wb").exists()


def test_wandb_backend_runs_offline_by_default(tmp_path, monkeypatch):
    """With the real package and no WANDB_MODE set, ``backend = "wandb"`` starts an offline run
    (``wandb_mode`` defaults to ``"offline"``: no network) in the run folder, under the recipe's
    run name, and writes its record file there."""
    pytest.importorskip("wandb")
    from uavswarm.maddpg.trainer import close_logger

    for name, value in {"WANDB_SILENT": "true", "WANDB_DIR": str(tmp_path / "wandb_dir"),
                        "WANDB_CACHE_DIR": str(tmp_path / "cache"), "WANDB_CONFIG_DIR": str(tmp_path / "config"),
                        "WANDB_DATA_DIR": str(tmp_path / "data")}.items():
        monkeypatch.setenv(name, value)
    # Offline must come from the recipe, not from the environment. (setenv first, so that the
    # WANDB_MODE torchrl's WandbLogger sets for the process is undone after the test.)
    monkeypatch.setenv("WANDB_MODE", "unset-by-the-test")
    monkeypatch.delenv("WANDB_MODE")
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    wandb_recipe = small_recipe().replace(logger=small_recipe().logger.replace(backend="wandb"))
    logger = make_logger(wandb_recipe, tmp_path / "wb")
    try:
        assert type(logger).__name__ == "WandbLogger" and logger.offline
        assert logger.experiment.offline and logger.experiment.name == "test-train-1-seed0"
        logger.log_scalar("loss/loss_value", 0.25, step=32)
    finally:
        close_logger(logger)
    (run_dir,) = (tmp_path / "wb" / "wandb").glob("offline-run-*")
    assert len(list(run_dir.glob("run-*.wandb"))) == 1


def test_best_policy_is_kept_from_the_best_evaluation_and_survives_a_checkpoint(tmp_path):
    """track_best keeps the actors of the highest (success, reward) evaluation; best_policy()
    acts with them (not with the current actors); the record round-trips through a checkpoint."""
    from uavswarm.maddpg.evaluation import summarize

    def result(success, reward):
        n = 4
        return summarize({"reward": torch.full((n,), reward), "success_rate": torch.full((n,), success),
                          "ruin_number": torch.zeros(n), "detect_alive": torch.zeros(n), "attack_alive": torch.zeros(n)})

    trainer = MADDPGTrainer(small_recipe(), output_dir=tmp_path, env_fn=env_fn)
    trainer.train(frames=32, progress=False)  # a stored batch, so that a checkpoint can be written
    obs = trainer.env.reset()
    assert trainer.best is None
    assert trainer.track_best(result(50.0, 1.0))
    kept = trainer.best_policy()(obs.clone())["attack", "action"]
    with torch.no_grad():  # the current actors move on...
        for p in trainer.learner.actors.parameters():
            p.add_(0.5)
    assert not trainer.track_best(result(50.0, 0.5))  # worse reward at equal success: not kept
    assert not trainer.track_best(result(25.0, 9.0))  # lower success: not kept
    torch.testing.assert_close(trainer.best_policy()(obs.clone())["attack", "action"], kept)
    current = trainer.policy(obs.clone())["attack", "action"]
    assert not torch.allclose(current, kept)
    assert trainer.best["success_rate"] == 50.0 and trainer.best["reward"] == 1.0
    trainer.save_checkpoint()
    resumed = MADDPGTrainer(small_recipe(), output_dir=tmp_path, env_fn=env_fn, resume=True)
    torch.testing.assert_close(resumed.best_policy()(obs.clone())["attack", "action"], kept)
    assert resumed.track_best(result(75.0, 0.0))  # a higher success replaces it
    torch.testing.assert_close(resumed.best_policy()(obs.clone())["attack", "action"],
                               resumed.policy(obs.clone())["attack", "action"])


def _result(success, reward=0.0, n=4):
    from uavswarm.maddpg.evaluation import summarize

    return summarize({"reward": torch.full((n,), reward), "success_rate": torch.full((n,), success),
                      "ruin_number": torch.zeros(n), "detect_alive": torch.zeros(n), "attack_alive": torch.zeros(n)})


def _gated_recipe(margin=10.0, eval_every=1000):
    r = small_recipe()
    return r.replace(train=r.train.replace(eval_every=eval_every, eval_seed=77, revert_margin=margin))


def test_revert_margin_is_validated():
    from uavswarm.config import ConfigError

    r = small_recipe()
    with pytest.raises(ConfigError, match="revert_margin=5.0 needs eval_every > 0"):
        r.train.replace(eval_every=0, revert_margin=5.0)
    with pytest.raises(ConfigError, match="revert_margin"):
        r.train.replace(eval_every=1, revert_margin=150.0)
    assert r.train.revert_margin is None  # off by default: the paper's loop


def _actor_side(trainer):
    """The learner's actor, target-actor and actor-optimizer tensors, copied."""
    sd = trainer.learner.state_dict()
    mods = {k: v.clone() for k, v in sd.items() if k.startswith("actors.") or ".target_actor_network_params." in k}
    return mods, trainer.learner.actor_optimizer.state_dict()["state"][0]["exp_avg"].clone()


def _acting_equals(trainer, actor_modules):
    acting = trainer._acting.state_dict()
    return all(torch.equal(v, actor_modules["actors." + k]) for k, v in acting.items())


def test_gate_accepts_within_the_margin_and_restores_the_incumbent_below_it(tmp_path):
    """The collector and `policy` act with the incumbent; a candidate within the margin of the
    best success rate becomes the incumbent, one further below is restored to it exactly
    (actors, target actors, actor optimizer state) while the critics keep their later training;
    the incumbent and the acting actors survive a checkpoint."""
    trainer = MADDPGTrainer(_gated_recipe(), output_dir=tmp_path, env_fn=env_fn)
    assert trainer.collector.policy is trainer.exploration_policy
    acting_params = {id(p) for p in trainer._acting.parameters()}
    assert acting_params <= {id(p) for p in trainer.exploration_policy.parameters()}
    assert not acting_params & {id(p) for p in trainer.learner.actors.parameters()}
    trainer.train(frames=64, progress=False)
    assert not _acting_equals(trainer, _actor_side(trainer)[0])  # the candidate trained, the acting copy did not
    assert not trainer.gate(_result(50.0))  # the first evaluation: accepted, and the best
    first, _ = _actor_side(trainer)
    assert _acting_equals(trainer, first)
    trainer.train(frames=64, progress=False)
    assert _acting_equals(trainer, first)  # between gates the incumbent acts unchanged
    assert not trainer.gate(_result(41.0))  # 9 points below the best: accepted
    incumbent, incumbent_opt = _actor_side(trainer)
    assert _acting_equals(trainer, incumbent) and not _acting_equals(trainer, first)
    critics_before = {k: v.clone() for k, v in trainer.learner.state_dict().items() if k.startswith("critics.")}
    trainer.train(frames=64, progress=False)
    moved = trainer.learner.state_dict()
    assert all(not torch.equal(critics_before[k], moved[k]) for k in critics_before if k.endswith("weight"))
    assert trainer.gate(_result(39.0))  # 11 points below: rejected, restored to the incumbent
    now, now_opt = _actor_side(trainer)
    for k, v in incumbent.items():
        assert torch.equal(now[k], v), k
    for k in critics_before:
        assert torch.equal(trainer.learner.state_dict()[k], moved[k]), k
    assert torch.equal(now_opt, incumbent_opt)
    assert _acting_equals(trainer, incumbent) and trainer.reverts == 1
    assert trainer.best["success_rate"] == 50.0
    obs = trainer.env.reset()
    torch.testing.assert_close(trainer.policy(obs.clone())["attack", "action"],
                               trainer.learner.policy(obs.clone())["attack", "action"])
    trainer.train(frames=32, progress=False)
    trainer.save_checkpoint()
    resumed = MADDPGTrainer(_gated_recipe(), output_dir=tmp_path, env_fn=env_fn, resume=True)
    assert resumed.reverts == 1 and _acting_equals(resumed, incumbent)
    assert resumed.gate(_result(0.0))
    for k, v in incumbent.items():
        assert torch.equal(resumed.learner.state_dict()[k], v), k


def test_train_gates_every_periodic_evaluation_on_its_own_seed(tmp_path):
    """train() evaluates the candidate every eval_every iterations on train.eval_seed and gates on the result."""
    trainer = MADDPGTrainer(_gated_recipe(margin=0.0, eval_every=1), output_dir=tmp_path, env_fn=env_fn)
    seeds, successes = [], iter([0.0, 50.0, 25.0, 60.0, 10.0, 10.0])
    evaluated = []

    def fake_evaluate(scenario=None, *, num_battles=None, seed=None, policy=None):
        seeds.append(seed)
        evaluated.append(policy)
        return _result(next(successes))

    trainer.evaluate = fake_evaluate
    for _ in range(6):  # one iteration each
        trainer.train(frames=32, progress=False)
    assert seeds == [77] * 6 and trainer.iterations == 6
    assert all(p is trainer.learner.policy for p in evaluated)  # the gate scores the candidate
    assert trainer.reverts == 3  # 25 < 50, and 10, 10 < 60: rejected; 0, 50, 60 accepted
    assert trainer.best["success_rate"] == 60.0
    rows = list(csv.reader(open(next((tmp_path).rglob("reverts.csv")))))
    assert [float(r[-1]) for r in rows][-1] == 3.0


def test_gate_actor_lr_is_validated():
    from uavswarm.config import ConfigError

    r = small_recipe()
    with pytest.raises(ConfigError, match="gate_actor_lr=1e-05 needs revert_margin"):
        r.train.replace(gate_actor_lr=1e-5)
    with pytest.raises(ConfigError, match="gate_actor_lr=0.0 is out of range"):
        r.train.replace(eval_every=1, revert_margin=5.0, gate_actor_lr=0.0)
    assert r.train.gate_actor_lr is None


def test_gate_actor_lr_takes_over_from_the_first_rejection_and_survives_restores_and_resume(tmp_path):
    """The actors keep maddpg.actor_lr while the gate accepts; from the first rejection on they
    step with train.gate_actor_lr, also after later restores (whose optimizer state was saved
    with the old rate) and after a resume; the step size really is the new one."""
    r = _gated_recipe()
    recipe = r.replace(train=r.train.replace(gate_actor_lr=1e-6))
    trainer = MADDPGTrainer(recipe, output_dir=tmp_path, env_fn=env_fn)
    lr = lambda t: [g["lr"] for g in t.learner.actor_optimizer.param_groups]  # noqa: E731
    base = recipe.maddpg.actor_lr
    trainer.train(frames=64, progress=False)
    assert not trainer.gate(_result(50.0)) and lr(trainer) == [base] * len(lr(trainer))
    trainer.train(frames=64, progress=False)
    assert not trainer.gate(_result(45.0)) and set(lr(trainer)) == {base}  # accepted: unchanged
    trainer.train(frames=64, progress=False)
    assert trainer.gate(_result(10.0)) and set(lr(trainer)) == {1e-6}  # rejected: restored at the small rate
    trainer.train(frames=64, progress=False)
    assert not trainer.gate(_result(48.0)) and set(lr(trainer)) == {1e-6}  # and it stays after an accept
    trainer.train(frames=64, progress=False)
    assert trainer.gate(_result(0.0)) and set(lr(trainer)) == {1e-6}
    # an actor step now moves each parameter by at most ~lr (Adam), far less than the base rate would
    before = {k: v.clone() for k, v in trainer.learner.actors.state_dict().items()}
    trainer.train_step()
    moved = max((v - before[k]).abs().max().item() for k, v in trainer.learner.actors.state_dict().items())
    assert 0 < moved < 20 * 1e-6
    trainer.save_checkpoint()
    resumed = MADDPGTrainer(recipe, output_dir=tmp_path, env_fn=env_fn, resume=True)
    assert set(lr(resumed)) == {1e-6}
    fresh = MADDPGTrainer(recipe, output_dir=tmp_path / "other", env_fn=env_fn)
    assert set(lr(fresh)) == {base}  # no rejection yet
