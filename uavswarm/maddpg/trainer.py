"""The MADDPG off-policy loop: collector → replay arm → learner, with logging and checkpoints.

:class:`MADDPGTrainer` turns a :class:`~uavswarm.maddpg.config.RecipeConfig` into a running
experiment (paper Algorithm 2): a TorchRL :class:`~torchrl.collectors.Collector` (TorchRL
0.14's name for ``SyncDataCollector``) steps ``num_envs`` parallel battles of one batched
:class:`~uavswarm.envs.SwarmEnv` with the OU-noisy joint policy; each collected batch of
``frames_per_batch`` transitions gets its team reward (the Reward-TD rank key) and goes into
the replay buffer of the recipe's arm (:mod:`~uavswarm.maddpg.replay_factory`);
``updates_per_batch`` gradient steps of :class:`~uavswarm.maddpg.learner.MADDPGLearner`
follow, each sending its TD errors back to the sampler with
``update_tensordict_priority``. Metrics go to a :mod:`torchrl.record.loggers` logger (CSV by
default; W&B only when selected, imported only then), progress to a tqdm bar, state to
atomic, code-free checkpoints (:mod:`uavswarm.checkpoint`).

The building blocks :meth:`MADDPGTrainer.collect` and :meth:`MADDPGTrainer.train_step` are
public so the meta-trainer can drive the same pieces in its own inner loop.

Checkpoints hold networks, target networks, optimisers, noise scales, OU process state,
the replay buffer (storage, sampler ranks/counts or sum trees, writer cursor), every RNG
(torch, numpy, Python, the buffer's and the env's generator), the battles in flight
(``env.battle_state``) and the collector's carried step, and the counters — so a resumed run
continues exactly where the interrupted one stopped.
"""

from __future__ import annotations

import collections
import copy
import functools
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, InitTracker, TransformedEnv

from uavswarm.checkpoint import (
    CheckpointError,
    CheckpointManager,
    get_rng_state,
    set_rng_state,
    tensordict_from_plain,
    tensordict_to_plain,
)
from uavswarm.config import ConfigError
from uavswarm.maddpg.config import RecipeConfig, TrainConfig
from uavswarm.maddpg.evaluation import EPISODE_KEYS, EvalResult, _base_env, episode_metrics, evaluate
from uavswarm.maddpg.exploration import JointPolicy
from uavswarm.maddpg.learner import MADDPGLearner
from uavswarm.maddpg.replay_factory import make_replay_buffer, stored_transitions

__all__ = ["MADDPGTrainer", "paired_improvement", "make_logger", "make_wandb_logger", "log_media", "close_logger", "arm_name",
           "ray_init_config", "ray_remote_config"]

_CHECKPOINT_VERSION = 1


def arm_name(recipe: RecipeConfig) -> str:
    """The replay arm of a recipe as named in Fig. 8–9 (``rtd+forgetting``, ``per``, ...)."""
    r = recipe.replay
    return r.sampler if r.sampler in ("per", "uniform") else f"{r.sampler}+{r.writer}"


def make_logger(recipe: RecipeConfig, output_dir: str | Path):
    """The recipe's :mod:`torchrl.record.loggers` logger writing under ``output_dir``.

    ``csv`` → ``CSVLogger`` (``<output_dir>/scalars/*.csv``); ``wandb`` →
    ``WandbLogger`` through :func:`make_wandb_logger` (offline unless ``wandb_mode="online"``,
    the recipe as the run's config; ``wandb`` is imported only here); ``none`` → ``None``.

    Args:
        recipe: the recipe (its ``[logger]`` table).
        output_dir: the run folder.

    Examples:
        >>> from uavswarm.maddpg.config import RecipeConfig
        >>> recipe = RecipeConfig.from_dict({"logger": {"backend": "none"}})
        >>> make_logger(recipe, "runs/x") is None
        True
    """
    cfg = recipe.logger
    output_dir = Path(output_dir)
    exp_name = cfg.exp_name or default_exp_name(recipe)
    if cfg.backend == "none":
        return None
    if cfg.backend == "csv":
        from torchrl.record.loggers import CSVLogger

        # CSVLogger writes <log_dir>/<exp_name>/scalars: make that the run folder itself.
        return CSVLogger(exp_name=output_dir.name, log_dir=str(output_dir.parent))
    return make_wandb_logger(exp_name, output_dir, project=cfg.wandb_project, online=cfg.wandb_mode == "online",
                             config=recipe.to_dict())


def make_wandb_logger(exp_name: str, save_dir: str | Path, *, project: str = "uavswarm", online: bool = False,
                      config: dict | None = None):
    """A torchrl ``WandbLogger`` for one run, offline unless ``online``.

    Offline, W&B writes the run under ``<save_dir>/wandb/offline-run-*/`` (the ``.wandb`` record
    file and ``files/media/``) and needs no network; ``wandb sync`` uploads it later. Each call
    starts a run of its own (``reinit="create_new"``): by default W&B would hand a second
    ``wandb.init`` of the same process the first, still active run, so that the runs of one
    script (``examples/mw_maddpg.py`` starts one per method, seed and test scenario) would all
    write into the first. End each with :func:`close_logger`.

    Args:
        exp_name: the run's name.
        save_dir: folder of the run's files.
        project: W&B project.
        online: sync to the W&B server as the run goes.
        config: the run's configuration (e.g. ``recipe.to_dict()``), shown by W&B beside it.

    Raises:
        ImportError: without the ``wandb`` package, naming the extra that brings it.

    Examples:
        >>> # logger = make_wandb_logger("maddpg-train-1-seed0", "runs/x")   # offline
        >>> # logger.log_scalar("loss/loss_value", 0.5, step=128); close_logger(logger)
    """
    try:
        import wandb  # noqa: F401  (only when asked for)
    except ImportError:
        raise ImportError(
            "logger.backend='wandb' needs the wandb package: pip install 'uavswarm[wandb]' (or use backend='csv')"
        ) from None
    from torchrl.record.loggers import WandbLogger

    kwargs = {} if config is None else {"config": config}
    return WandbLogger(exp_name=exp_name, save_dir=str(save_dir), project=project, offline=not online,
                       reinit="create_new", **kwargs)


def _is_wandb_logger(logger) -> bool:
    from torchrl.record.loggers.wandb import WandbLogger  # imports no wandb

    return isinstance(logger, WandbLogger)


def log_media(logger, name: str, path: str | Path, *, step: int | None = None) -> bool:
    """Log a written picture (PNG, JPEG) or animation (GIF) file as media, where the logger keeps media.

    A ``WandbLogger`` gets a ``wandb.Image`` or, for a GIF, a ``wandb.Video`` of the file under
    ``name`` (W&B copies it into the run's ``files/media/``); other loggers (CSV) and ``None``
    keep no media, the file itself stays in the run folder.

    Args:
        logger: a :mod:`torchrl.record.loggers` logger or ``None``.
        name: the media key, e.g. ``"media/battle"``.
        path: the file.
        step: the step to log it at (e.g. the frames trained).

    Returns:
        Whether the logger took the file.

    Examples:
        >>> log_media(None, "media/battle", "battle.gif")
        False
    """
    if logger is None or not _is_wandb_logger(logger):
        return False
    import wandb

    path = Path(path)
    if path.suffix.lower() == ".gif":
        media = wandb.Video(str(path), format="gif")
    elif path.suffix.lower() in (".png", ".jpg", ".jpeg"):
        media = wandb.Image(str(path))
    else:
        raise ValueError(f"log_media: {path} is not a PNG, JPEG or GIF file")
    logger.log_metrics({name: media}, step=step)
    return True


def close_logger(logger) -> None:
    """End a logger's run: a W&B run is finished (its files complete); other loggers need nothing.

    Args:
        logger: a :mod:`torchrl.record.loggers` logger or ``None``.

    Examples:
        >>> close_logger(None)
    """
    if logger is not None and _is_wandb_logger(logger):
        logger.experiment.finish()


def default_exp_name(recipe: RecipeConfig) -> str:
    """``<name>-<scenario>-seed<seed>``: the run folder name under ``logger.log_dir``."""
    return f"{recipe.name}-{recipe.train.scenario}-seed{recipe.train.seed}"


class MADDPGTrainer:
    """Train MADDPG on the swarm battle from one recipe.

    Args:
        recipe: the validated experiment config.

    Keyword Args:
        device: torch device of env, networks and buffer (default: ``recipe.train.device``).
        logger: a :mod:`torchrl.record.loggers` ``Logger`` to use instead of the recipe's;
            ``None`` builds the recipe's (needs ``output_dir`` for ``csv``/``wandb``).
        output_dir: run folder for logs and ``checkpoints/``; ``None`` = no files at all
            (no checkpoints, logger only if given).
        env_fn: ``env_fn(num_envs, seed) -> EnvBase`` builds the training and evaluation
            envs (default: ``SwarmEnv(recipe.train.scenario, ...)``); the meta-trainer passes
            one per task. The trainer adds TorchRL's ``InitTracker`` for the OU resets.
        resume: load the latest checkpoint of ``output_dir`` if there is one.

    Attributes:
        learner: the :class:`MADDPGLearner` (networks, targets, optimisers, noise).
        policy: deterministic joint policy (both groups' actions, no noise).
        exploration_policy: the policy with OU noise, run by the collector.
        replay_buffer: the recipe's replay arm.
        collector: the TorchRL collector over the batched env.
        frames, iterations, episodes: counters (``learner.num_updates`` counts updates).

    Examples:
        >>> # trainer = MADDPGTrainer(load_recipe("recipes/maddpg_rper_forget.toml"), output_dir="runs/x")
        >>> # trainer.train()                      # to recipe.train.total_frames
        >>> # evaluate(trainer.policy, "test-1")   # Table 4 metrics
    """

    def __init__(
        self,
        recipe: RecipeConfig,
        *,
        device: str | torch.device | None = None,
        logger=None,
        output_dir: str | Path | None = None,
        env_fn: Callable[[int, int], EnvBase] | None = None,
        resume: bool = False,
    ) -> None:
        if not isinstance(recipe, RecipeConfig):
            raise TypeError(f"recipe must be a RecipeConfig, got {type(recipe).__name__}")
        self.recipe = recipe
        tcfg = recipe.train
        self._ray_started = False  # whether this trainer called ray.init (and close() ray.shutdown)
        if tcfg.collector == "ray":
            _require_ray()  # before any work: a one-line ConfigError without the package
        self.device = torch.device(device if device is not None else tcfg.device)
        self.output_dir = Path(output_dir) if output_dir is not None else None
        # a module-level partial, not a bound method: the "process" and "ray" backends pickle it to their workers
        self._env_fn = env_fn or functools.partial(swarm_env, tcfg.scenario, str(self.device))
        torch.manual_seed(tcfg.seed)

        self.env = TransformedEnv(self._env_fn(tcfg.num_envs, tcfg.seed), InitTracker())
        self.learner = MADDPGLearner.from_env(
            self.env,
            maddpg=recipe.maddpg,
            network=recipe.network,
            exploration=recipe.exploration,
            device=self.device,
        )
        self.groups = list(self.learner.groups)
        self._buffer_rng = torch.Generator().manual_seed(tcfg.seed + 1)
        self.replay_buffer = make_replay_buffer(
            recipe.replay, batch_size=recipe.maddpg.minibatch_size, device=self.device, generator=self._buffer_rng
        )
        # With the policy gate (train.revert_margin) the collector and `policy` act with a copy
        # of the actors that only a gate evaluation updates (the incumbent, see `gate`); the
        # learner's own actors are the candidate the gradient steps train.
        self._acting = None
        #: the actor state (:meth:`MADDPGLearner.actor_state`) the gate last accepted, whose
        #: actors `_acting` holds (at first the initial actors); ``None`` without a gate
        self.incumbent: dict | None = None
        if tcfg.revert_margin is not None:
            self._acting = copy.deepcopy(self.learner.actors)
            self.incumbent = self.learner.actor_state()
            acting_policy = JointPolicy(*self._acting.values())
            noise_steps = list(self.learner.exploration_policy.module)[1:]  # shared noise state
            self._acting_policies = (acting_policy, JointPolicy(acting_policy, *noise_steps))
        if tcfg.collector in ("process", "ray"):
            # TorchRL's process backend (a MultiSyncCollector) or its Ray backend (a RayCollector
            # of Ray actors): each worker steps its own env of num_envs / num_collectors battles
            # with a copy of the policy, whose weights (and the noise scale, a buffer of it)
            # `collect` pushes to the workers before every batch
            per_worker = tcfg.num_envs // tcfg.num_collectors
            env_fns = [functools.partial(_collector_env, self._env_fn, per_worker, tcfg.seed + 1 + i)
                       for i in range(tcfg.num_collectors)]
            if tcfg.collector == "process":
                backend = dict(backend="process", total_frames=-1)
            else:  # the Ray backend counts down total_frames itself (-1 would end it at once)
                self._ray_started = _init_ray(tcfg)
                backend = dict(backend="ray", total_frames=sys.maxsize, collector_class=_RayWorkerCollector,
                               remote_configs=ray_remote_config(tcfg, self.device))
            try:
                self.collector = Collector(
                    env_fns,
                    self.exploration_policy,
                    num_collectors=tcfg.num_collectors,
                    sync=True,
                    frames_per_batch=tcfg.frames_per_batch,
                    device=self.device,
                    init_random_frames=tcfg.init_random_frames or None,
                    **backend,
                )
            except BaseException:
                self._shutdown_ray()
                raise
        else:
            self.collector = Collector(
                self.env,
                self.exploration_policy,
                frames_per_batch=tcfg.frames_per_batch,
                total_frames=-1,
                device=self.device,
                init_random_frames=tcfg.init_random_frames or None,
            )
        self._collector_iter = None
        self.frames = 0
        self.iterations = 0
        self.episodes = 0
        self._recent = collections.deque(maxlen=100)  # (return, win) of finished battles
        self._eval_env = None
        #: the best periodic evaluation so far and its actors (see :meth:`track_best`)
        self.best: dict | None = None
        #: how often the ``revert_margin`` gate restored the candidate to the incumbent (see :meth:`gate`)
        self.reverts = 0
        #: gate evaluations on fresh battles so far (with a population or the paired gate; the
        #: k-th plays on seed eval_seed + k), and how many made a perturbed copy the incumbent
        #: (see :meth:`population_gate`, :meth:`paired_gate`)
        self.population_gates = 0
        self.perturbed_accepted = 0
        self._last_incumbent_score = float("nan")
        #: the actors' learning rate the gate's verdicts set (``train.gate_lr_factor``; else ``None``)
        self.gate_lr: float | None = recipe.maddpg.actor_lr if tcfg.gate_lr_factor is not None else None
        self._population_env = None
        self._population_actors: list = []
        #: ``gate_rule = "line"``: updates since the last gate evaluation and the actor copies
        #: taken after ``train.gate_snapshots`` of them (see :meth:`line_gate`)
        self._gate_updates = 0
        self._snapshots: list[dict] = []
        #: line-search gates that adopted a copy (see :meth:`line_gate`)
        self.line_adopted = 0
        if logger is None and self.output_dir is not None:
            logger = make_logger(recipe, self.output_dir)
        self.logger = logger
        self.checkpoints = (
            CheckpointManager(self.output_dir / "checkpoints", keep=tcfg.keep_checkpoints)
            if self.output_dir is not None
            else None
        )
        if resume:
            if self.checkpoints is None:
                raise ValueError("resume=True needs an output_dir")
            checkpoint = self.checkpoints.latest_readable()  # skips unreadable ones, with a warning
            if checkpoint is not None:
                self.load_checkpoint(checkpoint)

    # ------------------------------------------------------------------ pieces
    def close(self) -> None:
        """Shut the collector down (the workers of the ``"process"`` and ``"ray"`` backends); idempotent.

        With ``"ray"`` the Ray actors are killed; where the trainer called ``ray.init`` itself
        (no Ray was running in the program), ``ray.shutdown()`` follows: a local Ray it
        started stops, a cluster joined through ``train.ray_address`` is left (it keeps
        running). A Ray the program started before stays as it is.

        Examples:
            >>> # trainer.train(); trainer.close()
        """
        if getattr(self, "_closed", False):
            return
        self._closed = True
        try:
            self.collector.shutdown()
        finally:
            self._shutdown_ray()

    def _shutdown_ray(self) -> None:
        if self._ray_started:
            import ray

            self._ray_started = False
            if ray.is_initialized():
                ray.shutdown()

    @property
    def policy(self):
        """The deterministic joint policy (writes both groups' actions; no exploration).

        With the policy gate (``train.revert_margin``) it is the incumbent, the policy the
        last gate evaluation accepted, not the candidate being trained
        (``trainer.learner.policy``).
        """
        return self.learner.policy if self._acting is None else self._acting_policies[0]

    @property
    def exploration_policy(self):
        """The OU-noisy joint policy the collector runs (on :attr:`policy`'s actors)."""
        return self.learner.exploration_policy if self._acting is None else self._acting_policies[1]

    def collect(self, n_frames: int | None = None) -> TensorDictBase:
        """Collect at least ``n_frames`` transitions with the exploration policy into the buffer.

        Runs whole collector batches (``frames_per_batch`` each; default one), adds the team
        reward, extends the replay buffer, anneals the OU noise and records the battles that
        ended (their ``("episode", ...)`` outcomes feed the training metrics).

        Args:
            n_frames: minimum number of env frames (battle steps) to collect.

        Returns:
            The stored transitions, flattened to batch ``(frames,)``.
        """
        per_batch = self.recipe.train.frames_per_batch
        n_batches = max(1, math.ceil((n_frames or per_batch) / per_batch))
        if self._collector_iter is None:
            self._collector_iter = iter(self.collector)
        stored = []
        workers = self.recipe.train.collector != "direct"
        for _ in range(n_batches):
            if workers:  # the workers act with the current policy and noise scale
                self.collector.update_policy_weights_()
            batch = next(self._collector_iter)  # (num_envs, T); (workers, battles per worker, T) from workers
            if batch.ndim == 3:
                batch = batch.reshape(-1, batch.shape[-1])
            flat = batch.reshape(-1)
            self._record_episodes(flat)
            m = self.recipe.maddpg
            data = stored_transitions(batch, self.groups, m.n_step, m.gamma)
            self.replay_buffer.extend(data)
            self.frames += flat.numel()
            self.learner.step_exploration(flat.numel())
            stored.append(data)
        return torch.cat(stored) if len(stored) > 1 else stored[0]

    def _record_episodes(self, flat: TensorDictBase) -> None:
        done = flat.get(("next", "done")).reshape(-1)
        if not done.any():
            return
        ended = flat.get(("next", "episode"))[done]
        metrics = episode_metrics(ended.select(*EPISODE_KEYS))
        for r, s in zip(metrics["reward"].tolist(), metrics["success_rate"].tolist()):
            self._recent.append((r, s))
        self.episodes += int(done.sum())

    def train_step(self) -> TensorDict:
        """One gradient step on a sampled minibatch, with TD errors sent back to the sampler.

        Returns:
            The detached loss scalars of :meth:`MADDPGLearner.update`.
        """
        batch = self.replay_buffer.sample()
        if not self.recipe.maddpg.use_is_weights and "priority_weight" in batch.keys():
            batch = batch.exclude("priority_weight")
        out = self.learner.update(batch)
        self.replay_buffer.update_tensordict_priority(batch)
        return out

    def ready_to_learn(self) -> bool:
        """Whether the buffer holds enough transitions for gradient steps (warmup)."""
        need = max(self.recipe.train.warmup_frames, self.recipe.maddpg.minibatch_size)
        return len(self.replay_buffer) >= need

    # ------------------------------------------------------------------ loop
    def train(self, frames: int | None = None, *, progress: bool = True) -> dict[str, float]:
        """Run the off-policy loop.

        Args:
            frames: train for this many *more* frames; ``None`` trains until the counter
                reaches ``recipe.train.total_frames`` (so a resumed run finishes its budget).
            progress: show a tqdm bar (also needs ``recipe.train.progress_bar``).

        Returns:
            The last logged metrics of the run.
        """
        tcfg = self.recipe.train
        target = tcfg.total_frames if frames is None else self.frames + int(frames)
        bar = None
        if progress and tcfg.progress_bar:
            from tqdm.auto import tqdm

            bar = tqdm(total=target, initial=min(self.frames, target), unit="frame", desc=self.recipe.name,
                       dynamic_ncols=True)
        last: dict[str, float] = {}
        try:
            while self.frames < target:
                t0 = time.perf_counter()
                self.collect(tcfg.frames_per_batch)
                t1 = time.perf_counter()
                losses = []
                if self.ready_to_learn():
                    for _ in range(self.recipe.maddpg.updates_per_batch):
                        losses.append(self.train_step())
                        if tcfg.gate_rule == "line":
                            self._gate_updates += 1
                            if self._gate_updates in tcfg.gate_snapshots:
                                self._snapshots.append(self.learner.actor_state())
                t2 = time.perf_counter()
                self.iterations += 1
                last = self._iteration_metrics(losses, t1 - t0, t2 - t1)
                if tcfg.eval_every and self.iterations % tcfg.eval_every == 0:
                    if tcfg.gate_rule in ("paired", "champion"):
                        result, reverted = self.paired_gate()
                    elif tcfg.gate_rule == "line":
                        result, reverted = self.line_gate()
                    elif tcfg.gate_population and self.reverts > 0:  # from the gate's first rejection on
                        result, reverted = self.population_gate()
                    else:  # the candidate: the learner's own actors (the same as `policy` without a gate)
                        result = self.evaluate(seed=tcfg.eval_seed, policy=self.learner.policy)
                        reverted = self.gate(result)
                    last.update(result.flat("eval/"))
                    if tcfg.revert_margin is not None:
                        last["eval/reverted"] = float(reverted)
                        last["eval/reverts"] = float(self.reverts)
                    if tcfg.gate_rule == "line":
                        last["eval/incumbent_success_rate"] = self._last_incumbent_score
                        last["eval/line_adopted"] = float(self.line_adopted)
                        last["eval/actor_lr"] = float(self.learner.actor_optimizer.param_groups[0]["lr"])
                    if tcfg.gate_rule in ("paired", "champion"):
                        last["eval/incumbent_success_rate"] = self._last_incumbent_score
                        last["eval/actor_lr"] = float(self.learner.actor_optimizer.param_groups[0]["lr"])
                    if tcfg.gate_population:
                        last["eval/perturbed_accepted"] = float(self.perturbed_accepted)
                        last["eval/incumbent_success_rate"] = self._last_incumbent_score
                        last["eval/actor_lr"] = float(self.learner.actor_optimizer.param_groups[0]["lr"])
                self._log(last)
                if bar is not None:
                    bar.update(min(self.frames, target) - bar.n)
                    bar.set_postfix(
                        success=f"{last.get('train/success_rate', float('nan')):.0f}%",
                        reward=f"{last.get('train/episode_reward', float('nan')):.1f}",
                        fps=f"{last['time/frames_per_s']:.0f}",
                    )
                if self.checkpoints is not None and tcfg.checkpoint_every and self.iterations % tcfg.checkpoint_every == 0:
                    self.save_checkpoint()
        finally:
            if bar is not None:
                bar.close()
        if self.checkpoints is not None and tcfg.checkpoint_every:
            self.save_checkpoint()
        return last

    def _iteration_metrics(self, losses: list[TensorDict], t_collect: float, t_train: float) -> dict[str, float]:
        m: dict[str, float] = {
            "frames": float(self.frames),
            "updates": float(self.learner.num_updates),
            "episodes": float(self.episodes),
            "time/frames_per_s": self.recipe.train.frames_per_batch / max(t_collect, 1e-9),
            "time/updates_per_s": (len(losses) / t_train) if losses and t_train > 0 else 0.0,
            "exploration/eps": float(next(iter(self.learner.noises.values())).eps),
            "replay/size": float(len(self.replay_buffer)),
        }
        if self._recent:
            rewards, wins = zip(*self._recent)
            m["train/episode_reward"] = sum(rewards) / len(rewards)
            m["train/success_rate"] = sum(wins) / len(wins)
        if losses:
            stacked = torch.stack([l.to_tensordict() for l in losses]).mean()  # noqa: E741
            for key, value in stacked.items():
                m[f"loss/{key}"] = float(value)
        return m

    def _log(self, metrics: dict[str, float]) -> None:
        if self.logger is None:
            return
        for key, value in metrics.items():
            if key != "frames":
                self.logger.log_scalar(key, value, step=self.frames)

    def evaluate(self, scenario=None, *, num_battles: int | None = None, seed: int | None = None,
                 policy=None) -> EvalResult:
        """Table 4 metrics of the current deterministic policy.

        Args:
            scenario: ``None`` evaluates on the training env's scenario (through ``env_fn``);
                a name or ``ScenarioConfig`` evaluates on that scenario's ``SwarmEnv``.
            num_battles: default ``recipe.train.eval_battles``.
            seed: default ``recipe.eval.seed``.
            policy: default :attr:`policy`.
        """
        n = num_battles or self.recipe.train.eval_battles
        seed = self.recipe.eval.seed if seed is None else seed
        policy = self.policy if policy is None else policy
        if scenario is not None:
            return evaluate(policy, scenario, num_battles=n, seed=seed, device=self.device,
                            num_envs=min(n, 256))
        if self._eval_env is None or self._eval_env.batch_size[0] != min(n, 256):
            self._eval_env = self._env_fn(min(n, 256), seed)
        return evaluate(policy, env=self._eval_env, num_battles=n, seed=seed)

    # ------------------------------------------------------------------ best policy
    def track_best(self, result: EvalResult) -> bool:
        """Keep a copy of the actors if ``result`` (an evaluation of the current policy) is the best so far.

        "Best" is the highest success rate, ties broken by mean reward. The periodic
        evaluations of :meth:`train` call this; so can a user's own evaluation loop.

        Args:
            result: the current policy's :class:`EvalResult`.

        Returns:
            Whether the current policy became the best one.
        """
        score = (float(result.success_rate.mean), float(result.reward.mean))
        if self.best is not None and score <= (self.best["success_rate"], self.best["reward"]):
            return False
        self.best = {
            "success_rate": score[0],
            "reward": score[1],
            "frames": self.frames,
            "actors": {g: {k: v.detach().clone() for k, v in a.state_dict().items()} for g, a in self.learner.actors.items()},
        }
        return True

    def gate(self, result: EvalResult) -> bool:
        """:meth:`track_best`, then the ``train.revert_margin`` gate on the candidate.

        ``result`` evaluates the candidate (the learner's actors). Within ``revert_margin``
        percentage points of the best success rate so far (or above it) the candidate is
        accepted: it becomes the incumbent, which :attr:`policy` and the collector act with
        until the next accepted one. Further below, it is rejected and restored to the
        incumbent: the actors, their target copies and the actor optimizer's state
        (:meth:`MADDPGLearner.actor_state`); the critics and the replay keep everything
        learned since. From the first rejection on, the actors step with
        ``train.gate_actor_lr`` when it is set. The periodic evaluations of :meth:`train`
        call this. Without a margin (the paper's loop) it only tracks the best policy.

        Args:
            result: an evaluation of the candidate, ``trainer.learner.policy``.

        Returns:
            Whether the candidate was rejected (and restored).

        Examples:
            >>> # rejected = trainer.gate(trainer.evaluate(seed=recipe.train.eval_seed, policy=trainer.learner.policy))
        """
        self.track_best(result)
        if self._acting is None:
            return False
        margin = self.recipe.train.revert_margin
        if float(result.success_rate.mean) >= self.best["success_rate"] - margin:
            self._set_incumbent(self.learner.actor_state())
            return False
        self.learner.load_actor_state(self.incumbent)
        self.reverts += 1
        self._apply_gate_actor_lr()
        return True

    def population_gate(self) -> tuple[EvalResult, bool]:
        """One gate evaluation with ``train.gate_population`` perturbed candidates beside the trained one.

        :meth:`train` calls it instead of :meth:`gate` from the gate's first rejection on:
        before that every candidate is accepted, and copies of an incumbent that wins
        nothing win nothing either, so the search for a first win keeps its full speed.
        The incumbent, the trained candidate (the learner's actors) and ``P`` copies of the
        incumbent with ``N(0, gate_sigma²)`` noise on their actor parameters play
        ``eval_battles`` noise-free battles each, in one batched env on the seed
        ``eval_seed + k`` of the ``k``-th such gate, the same battles for each of them
        (``SwarmEnv.random_blocks``; :mod:`uavswarm.maddpg.population`).
        The best perturbed copy becomes the incumbent — and the learner's actors, which
        train on from it — when it scores above both the incumbent and the trained
        candidate on those battles; otherwise :meth:`gate` decides on the trained candidate
        as without a population. The noise is drawn from a generator seeded by the run's
        seed and ``k``, so a resumed run draws the same candidates.

        Returns:
            ``(result, reverted)``: the trained candidate's evaluation and whether it was
            restored to the incumbent.

        Examples:
            >>> # result, reverted = trainer.population_gate()   # what train() calls with a population
        """
        from uavswarm.maddpg.population import evaluate_population, perturb_actor_state

        tcfg = self.recipe.train
        n, battles = tcfg.gate_population + 2, tcfg.eval_battles
        generator = torch.Generator().manual_seed(tcfg.seed * 1_000_003 + self.population_gates)
        perturbed = [perturb_actor_state(self.incumbent, tcfg.gate_sigma, generator) for _ in range(tcfg.gate_population)]
        states = [self.incumbent, self.learner.actor_state(), *perturbed]
        seed = (tcfg.eval_seed if tcfg.eval_seed is not None else self.recipe.eval.seed) + self.population_gates
        if self._population_env is None or self._population_env.batch_size[0] != n * battles:
            self._population_env = _paired_env(self._env_fn(n * battles, seed), n)
        results = evaluate_population(self.learner.actors, states, self._population_env, battles, seed,
                                      scratch=self._population_actors)
        self.population_gates += 1
        scores = [float(r.success_rate.mean) for r in results]
        self._last_incumbent_score = scores[0]
        if perturbed:
            best = max(range(len(perturbed)), key=lambda i: scores[2 + i])
            if scores[2 + best] > max(scores[0], scores[1]):
                self.learner.load_actor_state(perturbed[best])
                self.track_best(results[2 + best])
                self._set_incumbent(perturbed[best])
                self._apply_gate_actor_lr()
                self.perturbed_accepted += 1
                return results[1], False
        return results[1], self.gate(results[1])

    def paired_gate(self) -> tuple[EvalResult, bool]:
        """One gate evaluation under ``train.gate_rule = "paired"`` or ``"champion"``.

        The incumbent and the trained candidate (the learner's actors) play the same
        ``eval_battles`` noise-free battles each, in one batched env on the seed
        ``eval_seed + k`` of the ``k``-th gate evaluation (fresh battles every time), whose
        two blocks share their random numbers (:attr:`SwarmEnv.random_blocks
        <uavswarm.envs.SwarmEnv.random_blocks>`; an env from a user's ``env_fn`` without it
        gives each policy different battles of that seed).

        * ``"paired"``: the candidate becomes the incumbent when its success rate is at least
          the incumbent's minus ``revert_margin``; otherwise it is restored to the incumbent,
          as in :meth:`gate` (with ``train.gate_actor_lr`` from the first rejection on).
        * ``"champion"``: the incumbent is the champion, replaced only by a candidate that
          scores at least as high on those battles. A candidate below it but within
          ``revert_margin`` is neither adopted nor restored: the learner trains on from it
          while the collector keeps acting with the champion. Further below, it is restored
          to the champion. The reference is re-measured on fresh battles at every gate and
          never moves down by more than one noisy comparison at a time.

        :meth:`track_best` sees the candidate's result.

        Returns:
            ``(result, reverted)``: the candidate's evaluation and whether it was restored.

        Examples:
            >>> # result, reverted = trainer.paired_gate()   # what train() calls with gate_rule = "paired"
        """
        from uavswarm.maddpg.population import evaluate_population

        tcfg = self.recipe.train
        battles = tcfg.eval_battles
        seed = (tcfg.eval_seed if tcfg.eval_seed is not None else self.recipe.eval.seed) + self.population_gates
        candidate = self.learner.actor_state()
        if self._population_env is None or self._population_env.batch_size[0] != 2 * battles:
            self._population_env = _paired_env(self._env_fn(2 * battles, seed), 2)
        incumbent, trained = evaluate_population(self.learner.actors, [self.incumbent, candidate], self._population_env,
                                                 battles, seed, scratch=self._population_actors)
        self.population_gates += 1
        self._last_incumbent_score = float(incumbent.success_rate.mean)
        self.track_best(trained)
        score = float(trained.success_rate.mean)
        adopted = score >= self._last_incumbent_score - (tcfg.revert_margin if tcfg.gate_rule == "paired" else 0.0)
        if adopted or score >= self._last_incumbent_score - tcfg.revert_margin:
            if adopted:
                self._set_incumbent(candidate)
                self._step_gate_lr(tcfg.gate_lr_factor)
            return trained, False
        self.learner.load_actor_state(self.incumbent)
        self.reverts += 1
        self._step_gate_lr(None if tcfg.gate_lr_factor is None else 1.0 / tcfg.gate_lr_factor)
        self._apply_gate_actor_lr()
        return trained, True

    def line_gate(self) -> tuple[EvalResult, bool]:
        """One gate evaluation under ``train.gate_rule = "line"``: a line search along the critic's gradient.

        The critic's action gradient gives the direction, the battles choose how far to go
        along it. Since the last gate the learner copied its actors after each of
        ``train.gate_snapshots`` updates (:meth:`train` does); the incumbent and these
        copies play the same ``eval_battles`` fresh noise-free battles each, in one batched
        env on the seed ``eval_seed + k`` of the ``k``-th gate on fresh battles, with common
        random numbers (:attr:`SwarmEnv.random_blocks <uavswarm.envs.SwarmEnv.random_blocks>`).
        The copy that beats the incumbent by the largest margin in a paired test
        (:func:`paired_improvement`: success rate not lower, a per-battle reward gain that the
        spread across battles does not explain) becomes the incumbent, and the learner's
        actors (with their targets and optimizer state) are set to it; when none does, the
        learner's actors are restored to the incumbent. Before the incumbent wins any of the gate's battles there is
        nothing to protect: without a better copy the last copy becomes the incumbent and the
        learner trains on from it, as under the default gate. :meth:`track_best` sees the
        evaluation of the policy the learner goes on with. With ``train.gate_actor_lr`` the actors step at
        that rate from the first restore on (``docs/maddpg.md``, "The line-search gate").
        Without any copy yet (fewer updates than the first snapshot) the gate waits.

        Returns:
            ``(result, reverted)``: the evaluation of the last copy (the learner's actors
            before the gate's decision; the incumbent's when there is none) and whether the
            learner's actors were restored to the incumbent.

        Examples:
            >>> # result, reverted = trainer.line_gate()   # what train() calls with gate_rule = "line"
        """
        from uavswarm.maddpg.population import evaluate_population

        tcfg = self.recipe.train
        snapshots, self._snapshots, self._gate_updates = self._snapshots, [], 0
        if not snapshots:
            return self.evaluate(seed=tcfg.eval_seed, policy=self.policy), False
        n, battles = len(snapshots) + 1, tcfg.eval_battles
        seed = (tcfg.eval_seed if tcfg.eval_seed is not None else self.recipe.eval.seed) + self.population_gates
        if self._population_env is None or self._population_env.batch_size[0] != n * battles:
            self._population_env = _paired_env(self._env_fn(n * battles, seed), n)
        results = evaluate_population(self.learner.actors, [self.incumbent, *snapshots], self._population_env,
                                      battles, seed, scratch=self._population_actors)
        self.population_gates += 1
        self._last_incumbent_score = float(results[0].success_rate.mean)
        best = paired_improvement(results[0], results[1:])
        if best is not None:
            self.learner.load_actor_state(snapshots[best])
            self._set_incumbent(snapshots[best])
            self.track_best(results[1 + best])
            self.line_adopted += 1
            self._apply_gate_actor_lr()
            return results[-1], False
        if self._last_incumbent_score == 0:  # nothing won yet, nothing to protect: train on from the last copy
            self.learner.load_actor_state(snapshots[-1])
            self._set_incumbent(snapshots[-1])
            self.track_best(results[-1])
            return results[-1], False
        self.learner.load_actor_state(self.incumbent)
        self.track_best(results[0])  # the learner's actors are the incumbent again
        self.reverts += 1
        self._apply_gate_actor_lr()
        return results[-1], True

    def _step_gate_lr(self, factor: float | None) -> None:
        """``train.gate_lr_factor``: scale the actors' rate by ``factor`` within its bounds and apply it."""
        if factor is None or self.gate_lr is None:
            return
        tcfg, top = self.recipe.train, self.recipe.maddpg.actor_lr
        floor = tcfg.gate_actor_lr if tcfg.gate_actor_lr is not None else top / 1000
        self.gate_lr = min(top, max(floor, self.gate_lr * factor))
        self._apply_gate_actor_lr()

    def _apply_gate_actor_lr(self) -> None:
        """From the gate's first rejection on, step the actors with ``train.gate_actor_lr``
        (with ``train.gate_lr_factor``: always with the gate's current rate, :attr:`gate_lr`).

        Called after every restore, since the restored optimizer state carries the learning
        rate it was saved with.
        """
        lr = self.gate_lr if self.gate_lr is not None else self.recipe.train.gate_actor_lr
        if lr is not None and (self.reverts > 0 or self.gate_lr is not None):
            for group in self.learner.actor_optimizer.param_groups:
                group["lr"] = lr

    def _set_incumbent(self, state: dict) -> None:
        """Make ``state`` (an :meth:`MADDPGLearner.actor_state`) the incumbent the trainer acts with."""
        self.incumbent = state
        prefix = "actors."
        self._acting.load_state_dict({k[len(prefix):]: v for k, v in state["modules"].items() if k.startswith(prefix)})

    def best_policy(self):
        """A noise-free copy of the policy with the actors of the best evaluation (see :meth:`track_best`).

        The periodic evaluations select the policy; evaluate the returned one on a fresh seed
        (or another scenario) for an unbiased figure. Without any evaluation yet it is a copy
        of the current policy.

        Examples:
            >>> # policy = trainer.best_policy(); evaluate(policy, "train-1", seed=777)
        """
        policy = copy.deepcopy(self.learner.policy)
        if self.best is not None:
            for module, g in zip(policy.module, self.learner.actors):
                module.load_state_dict(self.best["actors"][g])
        return policy

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything but the replay buffer, as plain data (``weights_only``-loadable).

        With the ``"process"`` and ``"ray"`` collector backends the battles in flight live in the
        workers and are not saved (``collector``, ``carrier`` and ``env`` are ``None``).
        """
        direct = self.recipe.train.collector == "direct"
        return {
            "version": _CHECKPOINT_VERSION,
            "recipe": self.recipe.to_dict(),
            "learner": self.learner.full_state_dict(),
            "counters": {"frames": self.frames, "iterations": self.iterations, "episodes": self.episodes,
                         "reverts": self.reverts, "population_gates": self.population_gates,
                         "perturbed_accepted": self.perturbed_accepted, "gate_lr": self.gate_lr,
                         "line_adopted": self.line_adopted, "gate_updates": self._gate_updates},
            "gate_snapshots": self._snapshots,
            "recent_episodes": [list(x) for x in self._recent],
            "rng": get_rng_state(),
            "buffer_rng": self._buffer_rng.get_state(),
            "collector": {"frames": self.collector._frames, "iter": self.collector._iter} if direct else None,
            "carrier": tensordict_to_plain(self.collector._carrier) if direct else None,
            "env": _env_state(self.env) if direct else None,
            "best": self.best,
            "incumbent": self.incumbent,
        }

    def save_checkpoint(self, path: str | Path | None = None) -> Path:
        """Write a checkpoint atomically (default: ``<output_dir>/checkpoints/ckpt_<frames>``).

        Args:
            path: a folder of its own for this checkpoint (its parent keeps the ``LATEST``
                pointer), or ``None`` for the run's checkpoint folder.

        Returns:
            The published checkpoint folder.
        """
        if path is None:
            if self.checkpoints is None:
                raise ValueError("save_checkpoint() without a path needs an output_dir")
            return self.checkpoints.save(self.state_dict(), step=self.frames, buffer=self.replay_buffer)
        path = Path(path)
        return CheckpointManager(path.parent, keep=10**9).save(
            self.state_dict(), step=self.frames, buffer=self.replay_buffer, name=path.name
        )

    def load_checkpoint(self, path: str | Path) -> None:
        """Restore a checkpoint written by :meth:`save_checkpoint` (never runs code from it).

        Args:
            path: the checkpoint folder, or a run's ``checkpoints/`` folder (its latest).

        Raises:
            CheckpointError: missing/tampered files or a checkpoint of another recipe shape.
        """
        path = Path(path)
        if not (path / "state.pt").is_file() and (path / CheckpointManager.POINTER).is_file():
            path = CheckpointManager(path).latest()
        if path is None:
            raise CheckpointError("no checkpoint to load")
        mgr = CheckpointManager(path.parent)
        state = mgr.load(path, map_location=self.device)["state"]
        if not isinstance(state, dict) or state.get("version") != _CHECKPOINT_VERSION:
            raise CheckpointError(f"{str(path)!r} is not a MADDPG trainer checkpoint (version {_CHECKPOINT_VERSION})")
        try:
            self.learner.load_full_state_dict(state["learner"])
        except (RuntimeError, KeyError, ValueError) as err:
            first = (str(err).strip().splitlines() or [type(err).__name__])[-1]
            raise CheckpointError(f"checkpoint {str(path)!r} does not fit this recipe's networks: {first}") from None
        mgr.load(path, buffer=self.replay_buffer)
        self.frames = int(state["counters"]["frames"])
        self.iterations = int(state["counters"]["iterations"])
        self.episodes = int(state["counters"]["episodes"])
        self.reverts = int(state["counters"].get("reverts", 0))
        self.population_gates = int(state["counters"].get("population_gates", 0))
        self.perturbed_accepted = int(state["counters"].get("perturbed_accepted", 0))
        self.line_adopted = int(state["counters"].get("line_adopted", 0))
        self._gate_updates = int(state["counters"].get("gate_updates", 0))
        self._snapshots = list(state.get("gate_snapshots") or [])
        if self.gate_lr is not None and state["counters"].get("gate_lr") is not None:
            self.gate_lr = float(state["counters"]["gate_lr"])
        self._recent.clear()
        self._recent.extend(tuple(x) for x in state["recent_episodes"])
        set_rng_state(state["rng"])
        self._buffer_rng.set_state(state["buffer_rng"])
        if self.recipe.train.collector == "direct" and state["collector"] is not None:
            self.collector._frames = int(state["collector"]["frames"])
            self.collector._iter = int(state["collector"]["iter"])
            if state["env"] is not None and _load_env_state(self.env, state["env"]):
                self.collector._carrier = tensordict_from_plain(state["carrier"], device=self.device)
            else:
                self.collector.reset()  # battles in flight cannot be restored: start new ones
        # with the "process" and "ray" backends the workers keep their battles (a resumed run starts from
        # the workers' current ones: the learner, replay, counters and RNG are restored exactly)
        self._collector_iter = None
        self.best = state.get("best")
        if self._acting is not None:
            self._set_incumbent(state["incumbent"])
            self._apply_gate_actor_lr()


# ---------------------------------------------------------------------------- the line-search gate's test
#: One-sided 95 % normal quantile: the line-search gate's bar for a paired reward gain.
LINE_GATE_Z = 1.645


def paired_improvement(incumbent: EvalResult, candidates: Sequence[EvalResult], z: float = LINE_GATE_Z) -> int | None:
    """The line-search gate's verdict: the index of the candidate that beats ``incumbent``, or ``None``.

    All results must come from the same battles, battle ``i`` of each (common random numbers,
    :func:`~uavswarm.maddpg.population.evaluate_population`). A candidate qualifies when its
    success rate is at least the incumbent's and its mean per-battle reward gain
    ``d_i = r_i − r_i^incumbent`` passes a one-sided paired test, ``mean(d) > z · std(d) / √n``
    (the episode reward holds the win's +10 and the command post's +5, so it ranks battles
    won first). Of the qualifying candidates the one with the largest mean gain wins. A
    candidate that plays exactly as the incumbent (every ``d_i = 0``) never qualifies; one
    whose battles differ from the incumbent's in only ``k``, each by the same gain, passes
    from ``k = 3`` on (the statistic is about ``√k``); one that differs in many needs a gain
    that the spread across battles does not explain.

    Args:
        incumbent: the incumbent's evaluation.
        candidates: the candidates' evaluations on the same battles.
        z: the test's quantile (default :data:`LINE_GATE_Z`).

    Returns:
        The index into ``candidates``, or ``None`` when none qualifies.

    Examples:
        >>> from uavswarm.maddpg.evaluation import summarize, METRICS
        >>> def res(wins, reward):
        ...     t = {m: torch.zeros(len(wins)) for m in METRICS}
        ...     t.update(success_rate=torch.tensor(wins) * 100.0, reward=torch.tensor(reward))
        ...     return summarize(t)
        >>> inc = res([1., 0., 0., 0., 0., 1.], [15., 1., 1., 1., 1., 15.])
        >>> three = res([1., 1., 1., 1., 0., 1.], [15., 15., 15., 15., 1., 15.])  # 3 more battles won
        >>> one = res([1., 1., 0., 0., 0., 1.], [15., 15., 1., 1., 1., 15.])      # 1 more: could be luck
        >>> paired_improvement(inc, [one, three]), paired_improvement(inc, [one])
        (1, None)
        >>> paired_improvement(inc, [inc]) is None
        True
    """
    r0 = incumbent.per_battle["reward"].to(torch.float64)
    best, best_gain = None, 0.0
    for i, cand in enumerate(candidates):
        r = cand.per_battle["reward"].to(torch.float64)
        if r.shape != r0.shape:
            raise ValueError(f"candidate {i} played {r.numel()} battles, the incumbent {r0.numel()}: not the same battles")
        if cand.success_rate.mean < incumbent.success_rate.mean:
            continue
        d = r - r0
        gain = float(d.mean())
        if gain > z * float(d.std(unbiased=True) if d.numel() > 1 else 0.0) / math.sqrt(d.numel()) and gain > best_gain:
            best, best_gain = i, gain
    return best


# ---------------------------------------------------------------------------- env factories
def swarm_env(scenario: str, device: str, num_envs: int, seed: int) -> EnvBase:
    """The trainer's default env: ``SwarmEnv(scenario, num_envs=..., device=..., seed=...)``.

    A module-level function, so that ``functools.partial(swarm_env, scenario, device)`` pickles
    (the ``"process"`` and ``"ray"`` collector backends send it to their workers).

    Args:
        scenario: scenario name; device: torch device; num_envs: battles; seed: env seed.

    Examples:
        >>> swarm_env("train-1", "cpu", 2, 0).batch_size
        torch.Size([2])
    """
    from uavswarm.envs import SwarmEnv

    return SwarmEnv(scenario, num_envs=num_envs, device=device, seed=seed)


def _paired_env(env: EnvBase, blocks: int) -> EnvBase:
    """``env`` with common random numbers across ``blocks`` blocks of battles, where it has them.

    The gate's evaluations play several policies in one batched env, one block of battles
    each; a :class:`~uavswarm.envs.SwarmEnv` gives the blocks the same battles
    (:attr:`~uavswarm.envs.SwarmEnv.random_blocks`), so the policies' scores differ by their
    play alone. An env without that attribute (a user's ``env_fn``) is used as it is: its
    blocks are different battles of the same seed.
    """
    if hasattr(env, "random_blocks"):
        env.random_blocks = blocks
    return env


def _collector_env(env_fn: Callable[[int, int], EnvBase], num_envs: int, seed: int) -> EnvBase:
    """A collector worker's env: ``env_fn(num_envs, seed)`` with TorchRL's ``InitTracker``."""
    return TransformedEnv(env_fn(num_envs, seed), InitTracker())


# ---------------------------------------------------------------------------- the Ray backend
class _RayWorkerCollector(Collector):
    """TorchRL's ``Collector`` as a Ray actor, with a one-line ``repr``.

    Ray names an actor's log lines after its ``repr`` and prints that at the actor's start:
    ``Collector``'s own, of the env and the whole policy, would put a hundred lines per actor
    into the program's output.
    """

    def __repr__(self) -> str:
        return f"SwarmCollector(worker={self.worker_idx})"


def _require_ray(where: str = "train.collector") -> None:
    """A one-line ConfigError naming the key ``where`` when the ray package is missing."""
    try:
        import ray  # noqa: F401  (only with a "ray" collector)
    except ImportError:
        raise ConfigError(
            f"{where}='ray' needs the ray package: pip install 'uavswarm[distributed]' (or use collector 'process')"
        ) from None


def _init_ray(train: TrainConfig) -> bool:
    """``ray.init(**ray_init_config(train))`` unless Ray already runs in the program; whether it ran.

    A local Ray comes up on the loopback interface. Ray turns ``_node_ip_address="127.0.0.1"``
    into the machine's reachable address wherever it supports clusters (Linux) and binds its
    servers to that address; only with ``ray._private.ray_constants.ENABLE_RAY_CLUSTER`` off
    (what ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` gives at import) does it keep the loopback
    address, so both are set while ``ray.init`` starts the local Ray's processes.
    """
    import ray

    if ray.is_initialized():
        return False
    config = ray_init_config(train)
    if "address" in config:
        ray.init(**config)
        return True
    from ray._private import ray_constants

    var, saved_env, saved = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"), None
    try:
        saved = ray_constants.ENABLE_RAY_CLUSTER
        ray_constants.ENABLE_RAY_CLUSTER = False
        os.environ[var] = "0"  # the local Ray's processes, started by ray.init, inherit it
        ray.init(**config)
    finally:
        if saved is not None:
            ray_constants.ENABLE_RAY_CLUSTER = saved
        if saved_env is None:
            os.environ.pop(var, None)
        else:
            os.environ[var] = saved_env
    return True


def ray_init_config(train: TrainConfig) -> dict[str, Any]:
    """The ``ray.init`` arguments of the ``"ray"`` collector backend for a ``[train]`` table.

    With ``train.ray_address`` only that address (the cluster brings its own resources);
    otherwise a small local Ray: ``num_collectors`` CPUs (one per collector actor), no
    dashboard, its servers on the loopback address ``127.0.0.1``. The trainer calls
    ``ray.init`` with these only when Ray is not running yet in the program.

    Args:
        train: the recipe's ``[train]`` table.

    Returns:
        The keyword arguments for ``ray.init``.

    Examples:
        >>> from uavswarm.maddpg.config import TrainConfig
        >>> ray_init_config(TrainConfig(collector="ray", num_collectors=2))["num_cpus"]
        2
        >>> ray_init_config(TrainConfig(collector="ray", ray_address="10.0.0.5:6379"))
        {'address': '10.0.0.5:6379'}
    """
    if train.ray_address is not None:
        return {"address": train.ray_address}
    return {"num_cpus": train.num_collectors, "include_dashboard": False, "_node_ip_address": "127.0.0.1"}


def ray_remote_config(train: TrainConfig, device: str | torch.device) -> dict[str, Any]:
    """The resources each Ray collector actor asks for (its ``ray.remote`` options).

    One CPU; GPUs: ``train.ray_gpus_per_collector``, by default ``1 / num_collectors`` with a
    ``cuda`` device (the actors share one GPU, where Ray points each actor's ``cuda:0``) and
    none otherwise. No memory reservation (TorchRL's default asks 2 GiB per actor).

    Args:
        train: the recipe's ``[train]`` table.
        device: the trainer's torch device, on which the actors run env and policy.

    Returns:
        The keyword arguments for ``ray.remote`` of every actor.

    Examples:
        >>> from uavswarm.maddpg.config import TrainConfig
        >>> ray_remote_config(TrainConfig(collector="ray", num_collectors=2), "cpu")
        {'num_cpus': 1, 'num_gpus': 0}
        >>> ray_remote_config(TrainConfig(collector="ray", num_collectors=4), "cuda")
        {'num_cpus': 1, 'num_gpus': 0.25}
    """
    gpus = train.ray_gpus_per_collector
    if gpus is None:
        gpus = 1 / train.num_collectors if torch.device(device).type == "cuda" else 0
    return {"num_cpus": 1, "num_gpus": gpus}


# ---------------------------------------------------------------------------- env state
def _env_state(env: EnvBase) -> dict | None:
    """Battles in flight of the env (its ``get_state()``, e.g. ``SwarmEnv``); None otherwise."""
    base = _base_env(env)
    # TorchRL's EnvBase has an argument-less set_state() stub; only a get_state() marks the pair.
    return base.get_state() if hasattr(base, "get_state") else None


def _load_env_state(env: EnvBase, state: dict) -> bool:
    base = _base_env(env)
    if not hasattr(base, "get_state"):
        return False
    try:
        base.set_state(state)
    except ValueError:  # another number of battles: start fresh ones
        return False
    return True
