"""MW-MADDPG and MAML-MADDPG: Algorithm 1 of the paper on the MADDPG actors and critics.

This module puts the generic :class:`~uavswarm.meta.MetaTrainer` on top of the MADDPG pieces
(:class:`~uavswarm.maddpg.learner.MADDPGLearner`, its TorchRL ``DDPGLoss``-based losses, a
TorchRL :class:`~torchrl.collectors.Collector` per task, replay buffers from
:func:`~uavswarm.maddpg.replay_factory.make_replay_buffer`) and the battle
(:class:`~uavswarm.envs.SwarmEnv`). The meta-parameters ξ are every group's actor and
centralized critic. The K tasks are fixed for the run: the named training scenarios
(``[tasks] source = "scenarios"``, by default train-1 and train-2, as in the paper's §5.1), or
K layouts drawn once from the ``random`` scenario's task distribution
(:class:`~uavswarm.meta.tasks.LayoutTaskSampler`). Task k owns the meta-weight ``w_k`` and its
Adam moments for the whole run (keyed by the task's name), so eq. 20 accumulates evidence about
that task over every meta step. One meta-iteration (:meth:`MetaMADDPGTrainer.iteration`):

1. fresh support and query buffers per task (unless ``tasks.buffer_iterations`` keeps data);
2. per task, collect ``support_frames`` with ξ's exploration policy (Algorithm 1 line 5);
3. ``meta_steps_per_iteration`` times: adapt ξ → ξ'_k by ``inner_steps`` gradient steps of the
   summed MADDPG losses on minibatches of task k's support data, with functional parameters
   (ξ itself untouched; second or first order); on the first of these, collect
   ``query_frames`` with ξ'_k (line 8); the query loss is the MADDPG loss at ξ'_k on task k's
   query data; the meta-weights take their eq. 20 step and ξ its meta step on
   ``Σ_k W_k L_k(ξ'_k)`` (eq. 19, lines 10–17); the target networks follow ξ by the soft
   update τ.

With ``tasks.collector = "process"`` or ``"ray"`` (or ``tasks.collection_seeds = "per_task"``)
the collection is task-parallel (:mod:`uavswarm.meta.parallel`): one TorchRL collector worker
per task, step 2 for all tasks at once, and on the first meta step all tasks are adapted
first, then every task's query data collected at once with its own ξ'_k pushed to its worker,
then the query losses computed; each collection is seeded per task, so the backends agree bit
for bit.

MAML-MADDPG is the same with ``meta.weighting = "uniform"``. The meta-learned ξ is written
with :meth:`MetaMADDPGTrainer.save_initialization` and started from on a test scenario by
:func:`uavswarm.meta.meta_test.meta_test`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import warnings
from pathlib import Path
from typing import Any, Callable, Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, InitTracker, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uavswarm.checkpoint import (
    CheckpointError,
    CheckpointManager,
    atomic_save,
    get_rng_state,
    safe_load,
    set_rng_state,
)
from uavswarm.maddpg.evaluation import EPISODE_KEYS, episode_metrics
from uavswarm.maddpg.learner import MADDPGLearner
from uavswarm.maddpg.replay_factory import add_team_reward, make_replay_buffer, stored_transitions
from uavswarm.meta.config import MetaRecipeConfig
from uavswarm.meta.parallel import TaskCollectors, common_chunk, task_env
from uavswarm.meta.tasks import LayoutTaskSampler, ScenarioTasks
from uavswarm.meta.trainer import MetaTrainer
from uavswarm.scenario import ScenarioConfig, scenario_config

__all__ = [
    "MetaMADDPGTrainer",
    "MADDPGTask",
    "make_logger",
    "make_task_env",
    "actor_params",
    "load_initialization",
    "initialization_state",
]

EnvFactory = Callable[[ScenarioConfig, int, int, torch.device], EnvBase]


def make_logger(recipe: MetaRecipeConfig, output_dir: str | Path):
    """The recipe's :mod:`torchrl.record.loggers` logger for a run folder (``None`` for ``none``).

    ``csv`` writes ``<output_dir>/scalars/<name>.csv`` (one file per metric, e.g.
    ``scalars/meta/W_0.csv``); ``wandb`` is imported only when chosen and runs offline unless
    ``logger.wandb_mode = "online"``, one W&B run per call
    (:func:`uavswarm.maddpg.trainer.make_wandb_logger`).

    Args:
        recipe: the meta recipe (its ``[logger]`` table).
        output_dir: the run folder.
    """
    cfg = recipe.logger
    output_dir = Path(output_dir)
    if cfg.backend == "none":
        return None
    if cfg.backend == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name=output_dir.name, log_dir=str(output_dir.parent))
    from uavswarm.maddpg.trainer import make_wandb_logger  # one W&B run per logger, the recipe as config

    return make_wandb_logger(cfg.exp_name or output_dir.name, output_dir, project=cfg.wandb_project,
                             online=cfg.wandb_mode == "online", config=recipe.to_dict())


def make_task_env(scenario: ScenarioConfig | str, num_envs: int, seed: int, device: torch.device | str) -> EnvBase:
    """The env of one task: a :class:`~uavswarm.envs.SwarmEnv` with TorchRL's ``InitTracker``.

    ``InitTracker`` writes ``"is_init"``, which resets each battle's OU noise
    (:mod:`uavswarm.maddpg.exploration`).

    Args:
        scenario: a name or a (pinned) :class:`ScenarioConfig`.
        num_envs: parallel battles.
        seed: the env generator's seed.
        device: torch device.
    """
    from uavswarm.envs import SwarmEnv

    return TransformedEnv(SwarmEnv(scenario, num_envs=num_envs, device=device, seed=seed), InitTracker())


@contextlib.contextmanager
def actor_params(learner: MADDPGLearner, params: TensorDictBase | None):
    """Run the learner's actors (hence its policies) with ``params["actor"]`` swapped in.

    Args:
        learner: the MADDPG learner.
        params: a TensorDict with the layout of :meth:`MADDPGLearner.params` (e.g. ξ'_k,
            detached), or ``None`` for the actors' own parameters.
    """
    if params is None:
        yield
        return
    swapped = {}
    try:
        for group, actor in learner.actors.items():
            swapped[group] = params.get(("actor", group)).to_module(actor, return_swap=True)
        yield
    finally:
        for group, old in swapped.items():
            old.to_module(learner.actors[group])


def initialization_state(learner: MADDPGLearner) -> dict[str, dict[str, dict[str, torch.Tensor]]]:
    """ξ as plain tensors: ``{"actor": {group: state_dict}, "critic": {group: state_dict}}``."""
    return {
        "actor": {g: {k: v.detach().clone() for k, v in a.state_dict().items()} for g, a in learner.actors.items()},
        "critic": {g: {k: v.detach().clone() for k, v in c.state_dict().items()} for g, c in learner.critics.items()},
    }


def load_initialization(learner: MADDPGLearner, source: Mapping | str | Path) -> None:
    """Start ``learner`` from a meta-learned ξ: actors and critics, and target copies of them.

    Optimisers, noise schedule and counters of ``learner`` are left as they are (fresh for
    a meta-test run).

    Args:
        learner: the learner to overwrite.
        source: :func:`initialization_state` output, or a file written by
            :meth:`MetaMADDPGTrainer.save_initialization` (loaded with ``weights_only=True``).

    Examples:
        >>> # learner = trainer.learner; load_initialization(learner, "runs/mw/xi.pt")
    """
    if isinstance(source, (str, Path)):
        source = safe_load(source, map_location=learner.device)
        source = source.get("xi", source)
    for part, modules in (("actor", learner.actors), ("critic", learner.critics)):
        if part not in source:
            raise KeyError(f"initialization lacks {part!r} (has {sorted(source)})")
        missing = sorted(set(modules) - set(source[part]))
        if missing:
            raise KeyError(f"initialization has no {part} for group {missing[0]!r}")
        for g, module in modules.items():
            module.load_state_dict(source[part][g])
    with warnings.catch_warnings():
        # TorchRL warns that the targets were initialized before: re-initializing them is the point.
        warnings.filterwarnings("ignore", message="Updated already initialized")
        for updater in learner.loss_module.target_updaters.values():
            updater.init_()


@dataclasses.dataclass
class MADDPGTask:
    """One task of a meta-iteration: its layout, env and support/query replay buffers.

    Attributes:
        scenario: the pinned layout (a :class:`ScenarioConfig`).
        env: the task's batched env.
        support: transitions collected with ξ.
        query: transitions collected with the adapted ξ'_k.
        query_collected: whether ``query`` was filled in the current iteration.
        stats: collection statistics of the current iteration (returns, win rates).
    """

    scenario: ScenarioConfig
    env: EnvBase
    support: Any
    query: Any
    query_collected: bool = False
    stats: dict[str, float] = dataclasses.field(default_factory=dict)


class _BufferSet:
    """Several replay buffers seen as one by :mod:`uavswarm.checkpoint` (``storage``/``sampler``/``writer``)."""

    class _Part:
        def __init__(self, buffers: Mapping[str, Any], name: str) -> None:
            self.buffers, self.name = buffers, name

        def dumps(self, path) -> None:
            for key, rb in self.buffers.items():
                (Path(path) / key).mkdir(parents=True, exist_ok=True)
                getattr(rb, self.name).dumps(Path(path) / key)

        def loads(self, path) -> None:
            for key, rb in self.buffers.items():
                getattr(rb, self.name).loads(Path(path) / key)

    def __init__(self, buffers: Mapping[str, Any]) -> None:
        self.storage = self._Part(buffers, "storage")
        self.sampler = self._Part(buffers, "sampler")
        self.writer = self._Part(buffers, "writer")


class MetaMADDPGTrainer:
    """Meta-train the MADDPG actors and critics over battle layouts (MW-MADDPG / MAML-MADDPG).

    Args:
        recipe: a :class:`~uavswarm.meta.config.MetaRecipeConfig` (``recipes/mw_maddpg.toml``).
        device: torch device (default ``recipe.meta_train.device``).
        logger: a ``torchrl.record.loggers.Logger`` (``log_scalar(name, value, step)``);
            ``None`` builds the recipe's ``[logger]`` (:func:`make_logger`: CSV files under
            ``output_dir/scalars``, W&B offline by default, or none). Meta-step metrics go
            under ``meta/`` (``meta/W_k``: the normalized task weights, step = meta step),
            per-iteration collection statistics under ``collect/`` (step = iteration).
        output_dir: where checkpoints (``checkpoints/``) and ξ (``xi.pt``) are written
            (default: ``<logger.log_dir>/<name>-seed<seed>``).
        env_factory: ``f(scenario, num_envs, seed, device) -> env``; default
            :func:`make_task_env`. With ``tasks.collector = "process"`` or ``"ray"`` it is sent
            to the workers, so it must pickle (a module-level function or a partial of one).

    With ``tasks.collector = "process"`` or ``"ray"`` the trainer holds worker processes or
    Ray actors (:attr:`task_collectors`): :meth:`close` ends them (also as a context manager,
    ``with MetaMADDPGTrainer(recipe) as trainer: ...``).

    Examples:
        >>> # recipe = load_toml("recipes/mw_maddpg.toml", MetaRecipeConfig)
        >>> # trainer = MetaMADDPGTrainer(recipe); trainer.train(); trainer.save_initialization()
        >>> # recipe = recipe.replace(tasks=recipe.tasks.replace(collector="process"))  # a worker per task
        >>> # with MetaMADDPGTrainer(recipe) as trainer: trainer.train()
    """

    def __init__(
        self,
        recipe: MetaRecipeConfig,
        *,
        device: torch.device | str | None = None,
        logger: Any | None = None,
        output_dir: str | Path | None = None,
        env_factory: EnvFactory | None = None,
    ) -> None:
        if not isinstance(recipe, MetaRecipeConfig):
            raise TypeError(f"recipe must be a MetaRecipeConfig, got {type(recipe).__name__}")
        self.recipe = recipe
        run = recipe.meta_train
        self.device = torch.device(device if device is not None else run.device)
        self.logger = logger
        self.output_dir = Path(
            output_dir if output_dir is not None else Path(recipe.logger.log_dir) / f"{recipe.name}-seed{run.seed}"
        )
        self.env_factory = env_factory or make_task_env
        if logger is None:
            self.logger = make_logger(recipe, self.output_dir)
        torch.manual_seed(run.seed)
        K = recipe.meta.num_tasks
        overrides = recipe.scenario_overrides
        if recipe.tasks.source == "random":
            self.task_sampler: Any = LayoutTaskSampler(scenario_config("random", **overrides), seed=run.seed)
        else:
            self.task_sampler = ScenarioTasks(recipe.tasks.scenarios, **overrides)
        first = self.task_sampler(K)  # the run's K tasks, drawn once
        self._envs = [
            self.env_factory(first[k], recipe.tasks.num_envs, self._env_seed(0, k), self.device) for k in range(K)
        ]
        self.learner = MADDPGLearner.from_env(
            self._envs[0],
            maddpg=recipe.maddpg,
            network=recipe.network,
            exploration=recipe.exploration,
            device=self.device,
        )
        self.tasks: list[MADDPGTask] = [self._make_task(first[k], k) for k in range(K)]
        self.per_task_seeds = recipe.tasks.seeding == "per_task"
        self.meta = MetaTrainer(
            {"actor": self.learner.actors, "critic": self.learner.critics},
            self.tasks,  # the same K task objects every meta step: W_k is task k's weight
            self._support_loss,
            self._query_loss,
            recipe.meta,
            task_keys=self.task_names,
            prepare_queries=self._collect_queries if self.per_task_seeds else None,
        )
        #: with per-task seeds: the :class:`~uavswarm.meta.parallel.TaskCollectors` (one
        #: collector per task, in this process or in workers); ``None`` otherwise
        self.task_collectors: TaskCollectors | None = None
        self._closed = False
        self.iteration_count = 0
        self.frames = 0
        self.history: list[dict[str, float]] = []
        self.checkpoints = CheckpointManager(self.output_dir / "checkpoints", keep=run.keep_checkpoints)
        if self.per_task_seeds:  # last: nothing can fail after the workers start
            self.task_collectors = self._make_task_collectors(first)

    # ------------------------------------------------------------------ tasks and data
    def _env_seed(self, iteration: int, slot: int) -> int:
        # A fixed function of (seed, iteration, slot): a resumed run re-seeds its envs identically.
        return (self.recipe.meta_train.seed * 1_000_003 + iteration * 7919 + slot) % (2**31)

    @property
    def task_names(self) -> list[str]:
        """The names of the run's K tasks, in weight order (``W_k`` is ``task_names[k]``'s weight)."""
        return [t.scenario.name for t in self.tasks]

    def _buffer_capacity(self, frames: int) -> int:
        n = self.recipe.tasks.buffer_iterations
        keep = frames if n == 1 else (frames * n if n > 0 else self.recipe.replay.capacity)
        return max(min(keep, self.recipe.replay.capacity), self.recipe.tasks.batch_size)

    def _make_buffer(self, frames: int):
        cfg = self.recipe.replay.replace(capacity=self._buffer_capacity(frames))
        return make_replay_buffer(cfg, batch_size=self.recipe.tasks.batch_size, device=self.device)

    def _make_task(self, scenario: ScenarioConfig, slot: int) -> MADDPGTask:
        env = self._envs[slot]
        base = env.base_env if hasattr(env, "base_env") else env
        if base.scenario != scenario:
            base.set_scenario(scenario)
        return MADDPGTask(
            scenario=scenario,
            env=env,
            support=self._make_buffer(self.recipe.tasks.support_frames),
            query=self._make_buffer(self.recipe.tasks.query_frames),
        )

    def _make_task_collectors(self, scenarios: list[ScenarioConfig]) -> TaskCollectors:
        tasks = self.recipe.tasks
        backend = tasks.collector
        env_fns = [functools.partial(task_env, self.env_factory, scenarios[k], tasks.num_envs,
                                     self._env_seed(0, k), str(self.device)) for k in range(len(scenarios))]
        ray_kw: dict[str, Any] = {}
        if backend == "ray":
            from uavswarm.maddpg.trainer import _init_ray, ray_remote_config

            train = self._ray_train_config()
            ray_kw = dict(ray_init=functools.partial(_init_ray, train),
                          ray_remote_config=ray_remote_config(train, self.device))
        return TaskCollectors(env_fns, self.learner.exploration_policy, backend=backend, device=self.device,
                              frames_per_batch=common_chunk(tasks.support_frames, tasks.query_frames), **ray_kw)

    def _ray_train_config(self):
        """The ``[train]`` table whose Ray settings the MADDPG trainer's Ray helpers read (one actor per task)."""
        from uavswarm.maddpg.config import TrainConfig

        K, tasks = self.recipe.meta.num_tasks, self.recipe.tasks
        return TrainConfig(collector="ray", num_collectors=K, num_envs=K, frames_per_batch=K, device=str(self.device),
                           ray_address=tasks.ray_address, ray_gpus_per_collector=tasks.ray_gpus_per_collector)

    def close(self) -> None:
        """End the task collectors' workers (processes or Ray actors, and a local Ray the
        trainer started); idempotent, and a no-op with ``tasks.collector = "direct"``.

        Examples:
            >>> # trainer = MetaMADDPGTrainer(recipe); try: trainer.train() finally: trainer.close()
        """
        if self._closed:
            return
        self._closed = True
        if self.task_collectors is not None:
            self.task_collectors.close()

    def __enter__(self) -> "MetaMADDPGTrainer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _collection_seed(self, phase: str) -> int:
        # per-task seeds: a fixed function of (seed, iteration, phase); task k's seed follows by TorchRL's chain
        salt = {"support": 104_729, "query": 224_737}[phase]
        return (self.recipe.meta_train.seed * 1_000_003 + self.iteration_count * 7919 + salt) % (2**31)

    def _policy_weights(self, params: TensorDictBase | None) -> TensorDictBase:
        """The exploration policy's weights (noise scale included) with ``params["actor"]`` as the actors."""
        with torch.no_grad(), actor_params(self.learner, params):
            return TensorDict.from_module(self.learner.exploration_policy).data.clone()

    def _collect_all(self, phase: str, params: list[TensorDictBase | None]) -> None:
        """Every task's ``phase`` data at once, task k played by ``params[k]`` (``None``: ξ)."""
        frames = self.recipe.tasks.support_frames if phase == "support" else self.recipe.tasks.query_frames
        weights = [self._policy_weights(p) for p in params]
        batches = self.task_collectors.collect(weights, frames, self._collection_seed(phase))
        for task, batch in zip(self.tasks, batches):
            self._store(task, task.support if phase == "support" else task.query, batch, frames, phase)

    def _collect_queries(self, adapted: list[TensorDictBase], tasks: list[MADDPGTask]) -> None:
        """``MetaTrainer``'s ``prepare_queries``: every task's query data at once, with its own ξ'_k."""
        if all(t.query_collected for t in tasks):
            return
        self._collect_all("query", [a.detach() for a in adapted])
        for task in tasks:
            task.query_collected = True

    def _collect(self, task: MADDPGTask, buffer, frames: int, params: TensorDictBase | None, phase: str) -> None:
        """Fill ``buffer`` with ``frames`` transitions of ``task`` played by ξ (or ``params``)."""
        with torch.no_grad(), actor_params(self.learner, params), set_exploration_type(ExplorationType.RANDOM):
            collector = Collector(
                task.env,
                self.learner.exploration_policy,
                frames_per_batch=frames,
                total_frames=frames,
                device=self.device,
            )
            try:
                batch = next(iter(collector))
            finally:
                collector.shutdown()
        self._store(task, buffer, batch, frames, phase)

    def _store(self, task: MADDPGTask, buffer, batch: TensorDictBase, frames: int, phase: str) -> None:
        """A collected ``(battles, T)`` batch into ``buffer``; counters, noise schedule, statistics."""
        if batch.numel() != frames:
            raise RuntimeError(f"collected {batch.numel()} frames of {task.scenario.name}, expected {frames}")
        m = self.learner.cfg
        buffer.extend(stored_transitions(batch, list(self.learner.groups), m.n_step, m.gamma))
        batch = batch.reshape(-1)
        add_team_reward(batch, list(self.learner.groups))  # one-step team reward, for the stats
        self.frames += frames
        self.learner.step_exploration(frames)
        done = batch.get(("next", "done")).reshape(-1)
        episode = batch.get("next").get("episode")[done]
        stats = {f"{phase}_reward": float(batch.get(("next", "team_reward")).sum()) / max(len(batch), 1)}
        if done.any():
            metrics = episode_metrics(episode.select(*EPISODE_KEYS))
            stats[f"{phase}_return"] = float(metrics["reward"].mean())
            stats[f"{phase}_success_rate"] = float(metrics["success_rate"].mean())
        task.stats.update(stats)

    def _loss_on(self, buffer, params: TensorDictBase) -> torch.Tensor:
        batch = buffer.sample().to(self.device)
        out = self.learner.loss(batch, params)
        if hasattr(buffer, "update_tensordict_priority"):
            buffer.update_tensordict_priority(batch)
        return out["loss"]

    def _support_loss(self, params: TensorDictBase, task: MADDPGTask) -> torch.Tensor:
        return self._loss_on(task.support, params)

    def _query_loss(self, params: TensorDictBase, task: MADDPGTask) -> torch.Tensor:
        if not task.query_collected and self.per_task_seeds:
            raise RuntimeError(
                f"no query data of task {task.scenario.name!r}: with per-task seeds every task's query data are "
                "collected at once, by MetaTrainer.step's prepare_queries (run the step through self.meta)"
            )
        if not task.query_collected:
            # Algorithm 1 line 8: re-sample trajectories with the adapted policy ξ'_k.
            self._collect(task, task.query, self.recipe.tasks.query_frames, params.detach(), "query")
            task.query_collected = True
        return self._loss_on(task.query, params)

    # ------------------------------------------------------------------ the loop
    def iteration(self) -> dict[str, float]:
        """One meta-iteration of Algorithm 1 (see the module docstring); returns its summary."""
        recipe = self.recipe
        if self._closed and self.task_collectors is not None:
            raise RuntimeError("the trainer is closed (its task collectors are shut down)")
        for k, task in enumerate(self.tasks):
            if not self._persistent_buffers() and self.iteration_count > 0:
                # this iteration's data only (Algorithm 1): the task, its env and its weight stay
                task.support = self._make_buffer(recipe.tasks.support_frames)
                task.query = self._make_buffer(recipe.tasks.query_frames)
            task.query_collected = False
            task.stats = {}
            if not self.per_task_seeds:
                task.env.set_seed(self._env_seed(self.iteration_count, k))
                self._collect(task, task.support, recipe.tasks.support_frames, None, "support")
        if self.per_task_seeds:  # every task's support data at once, all played by ξ
            self._collect_all("support", [None] * len(self.tasks))
        steps = []
        for _ in range(recipe.meta_train.meta_steps_per_iteration):
            metrics = self.meta.step([t for t in self.tasks])
            self.learner.loss_module.update_targets()
            steps.append(metrics)
            if self.logger is not None:
                for name, value in metrics.items():
                    if name != "iteration":
                        self.logger.log_scalar(f"meta/{name}", value, step=self.meta.iteration)
        self.iteration_count += 1
        last = steps[-1]
        summary: dict[str, float] = {
            "iteration": float(self.iteration_count),
            "frames": float(self.frames),
            "meta_loss": sum(m["meta_loss"] for m in steps) / len(steps),
            "query_loss_mean": sum(m["query_loss_mean"] for m in steps) / len(steps),
        }
        for k, task in enumerate(self.tasks):
            summary[f"W_{k}"] = last[f"W_{k}"]
            for name, value in task.stats.items():
                summary[f"{name}_{k}"] = value
        for name in ("support_return", "support_success_rate", "query_return", "query_success_rate"):
            values = [t.stats[name] for t in self.tasks if name in t.stats]
            if values:
                summary[name] = sum(values) / len(values)
        self.history.append(summary)
        if self.logger is not None:
            for name, value in summary.items():
                if name != "iteration" and not name.startswith("W_"):
                    self.logger.log_scalar(f"collect/{name}", value, step=self.iteration_count)
        return summary

    def train(self, iterations: int | None = None, *, progress: bool | None = None) -> list[dict[str, float]]:
        """Run meta-iterations up to ``iterations`` in total (default ``meta_train.iterations``).

        Checkpoints every ``meta_train.checkpoint_every`` iterations and at the end. A resumed
        trainer continues from its ``iteration_count``.

        Args:
            iterations: the total number of meta-iterations of the run.
            progress: show a tqdm bar (default ``meta_train.progress_bar``).
        """
        run = self.recipe.meta_train
        total = run.iterations if iterations is None else iterations
        if isinstance(total, bool) or not isinstance(total, int) or total < 0:
            raise ValueError(f"iterations={total!r} must be an int >= 0")
        bar = None
        if progress if progress is not None else run.progress_bar:
            from tqdm.auto import tqdm

            bar = tqdm(total=total, initial=min(self.iteration_count, total), desc=f"meta-train {self.recipe.method}")
        out = []
        while self.iteration_count < total:
            summary = self.iteration()
            out.append(summary)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(
                    loss=f"{summary['meta_loss']:.3g}",
                    ret=f"{summary.get('query_return', float('nan')):.2f}",
                    W0=f"{summary['W_0']:.3f}",
                )
            if run.checkpoint_every and self.iteration_count % run.checkpoint_every == 0:
                self.save_checkpoint()
        if bar is not None:
            bar.close()
        if out and not (run.checkpoint_every and self.iteration_count % run.checkpoint_every == 0):
            self.save_checkpoint()
        return out

    # ------------------------------------------------------------------ results
    @property
    def weights_history(self) -> torch.Tensor:
        """``W`` of every meta step so far, shape ``(meta_steps, K)``."""
        return self.meta.weights_history

    def initialization(self) -> dict:
        """ξ as plain tensors (:func:`initialization_state`)."""
        return initialization_state(self.learner)

    def save_initialization(self, path: str | Path | None = None) -> Path:
        """Write ξ atomically (default ``<output_dir>/xi.pt``) for :func:`load_initialization`.

        Returns:
            the file written.
        """
        path = Path(path) if path is not None else self.output_dir / "xi.pt"
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_save(
            {
                "xi": self.initialization(),
                "method": self.recipe.method,
                "iterations": self.iteration_count,
                "frames": self.frames,
                "recipe": self.recipe.to_dict(),
            },
            path,
        )
        return path

    # ------------------------------------------------------------------ checkpoints
    def _persistent_buffers(self) -> bool:
        return self.recipe.tasks.buffer_iterations != 1

    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs (tensors and plain containers only)."""
        return {
            "recipe": self.recipe.to_dict(),
            "learner": self.learner.full_state_dict(),
            "meta": self.meta.state_dict(),
            "iteration": self.iteration_count,
            "frames": self.frames,
            "tasks": [t.scenario.to_dict() for t in self.tasks],
            "history": [dict(h) for h in self.history],
            "rng": get_rng_state(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` output (the task buffers are restored by :meth:`resume`)."""
        if state["recipe"]["meta"] != self.recipe.to_dict()["meta"]:
            raise CheckpointError("checkpoint was written with different [meta] settings than this recipe")
        if self.per_task_seeds:
            saved = [ScenarioConfig.from_dict(t) for t in state["tasks"]]
            if saved != [t.scenario for t in self.tasks]:
                # the task collectors' envs were built on this trainer's layouts
                raise CheckpointError("checkpoint was written on other task layouts than this trainer's task collectors play")
        self.learner.load_full_state_dict(state["learner"])
        self.meta.load_state_dict(state["meta"])
        self.iteration_count = int(state["iteration"])
        self.frames = int(state["frames"])
        # The same task objects (the meta-trainer holds them), on the checkpoint's layouts.
        for k, saved in enumerate(state["tasks"]):
            fresh = self._make_task(ScenarioConfig.from_dict(saved), k)
            self.tasks[k].scenario, self.tasks[k].support, self.tasks[k].query = fresh.scenario, fresh.support, fresh.query
        self.history = [dict(h) for h in state["history"]]
        set_rng_state(state["rng"])

    def _buffer_set(self) -> _BufferSet:
        buffers = {}
        for k, task in enumerate(self.tasks):
            buffers[f"support_{k}"] = task.support
            buffers[f"query_{k}"] = task.query
        return _BufferSet(buffers)

    def save_checkpoint(self) -> Path:
        """Write a checkpoint atomically under ``<output_dir>/checkpoints``; returns its folder."""
        buffers = self._buffer_set() if self._persistent_buffers() else None
        return self.checkpoints.save(self.state_dict(), step=self.iteration_count, buffer=buffers)

    def resume(self, path: str | Path | None = None) -> int:
        """Continue from a checkpoint (default: the latest under ``output_dir``).

        Args:
            path: a checkpoint folder.

        Returns:
            the iteration the run continues from.
        """
        loaded = self.checkpoints.load(path, map_location=self.device)
        self.load_state_dict(loaded["state"])
        if self._persistent_buffers():
            from uavswarm.checkpoint import load_buffer

            load_buffer(self._buffer_set(), loaded["path"] / "buffer")
        return self.iteration_count

