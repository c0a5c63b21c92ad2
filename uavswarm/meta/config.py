"""Configs of the meta-learning layer (paper §4.2, Table 3), on the :mod:`uavswarm.config` mechanism.

:class:`MetaWeightsConfig` holds the Adam-like meta-weight hyperparameters of eq. 20 and
Algorithm 1 (lines 11–15); :class:`MetaTrainerConfig` holds the rest of Algorithm 1 (task batch,
inner loop, meta step) and nests a :class:`MetaWeightsConfig` under ``weights`` so a recipe's
``[meta]`` / ``[meta.weights]`` TOML tables map straight onto it. :class:`MetaRecipeConfig` is a
whole MW-MADDPG / MAML-MADDPG recipe: the meta-trainer, the task distribution
(:class:`TaskConfig`), the meta-training run (:class:`MetaTrainConfig`), the meta-test
(:class:`MetaTestConfig`) and the MADDPG tables shared with :mod:`uavswarm.maddpg.config`. Defaults are Table 3's numbers
where the paper gives one; the others are documented in ``docs/meta.md``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from uavswarm.config import Config, ConfigError, check_choice, check_device, check_range
from uavswarm.maddpg.config import ExplorationConfig, LoggerConfig, MADDPGConfig, NetworkConfig, ReplayConfig, check_ray_options

__all__ = [
    "MetaWeightsConfig",
    "MetaTrainerConfig",
    "TaskConfig",
    "MetaTrainConfig",
    "MetaTestConfig",
    "MetaRecipeConfig",
    "load_meta_recipe",
]


@dataclasses.dataclass
class MetaWeightsConfig(Config):
    """Hyperparameters of the per-task meta-weights ``w_k`` (eq. 19–20, Algorithm 1 lines 11–15).

    Args:
        lr: weight learning rate α (Table 3: 0.001).
        beta1: decay of the first moment (Table 3: 0.9).
        beta2: decay of the second moment (Table 3: 0.999).
        eps: fuzz factor ε of the step denominator (§4.2: 1e-8).
        init: initial value of every raw weight ``w_k`` (paper silent). Only ratios matter
            (``W = w / Σw``), but the Adam-like step moves each ``w_k`` by about ``lr`` whatever
            the loss scale, so ``lr / init`` is the relative change of ``W`` per step: 0.02
            gives 5 % per step, enough for a consistent loss difference to move ``W`` from 1/2
            to 1/4–3/4 within the 20 meta steps of the default example run.
        min_weight: floor that keeps every ``w_k`` positive; applied after each step
            (projected gradient step onto ``w_k >= min_weight``). Must be below ``init``;
            ``init / 10`` keeps a task's ``W`` above about 5 % with K = 2.
        uniform: fixed, uniform weights that never change (MAML); the step is then a no-op.

    Examples:
        >>> MetaWeightsConfig().lr
        0.001
        >>> MetaWeightsConfig(beta1=1.0)
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: beta1=1.0 is out of range: must be < 1.0
    """

    lr: float = 1e-3
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8
    init: float = 0.02
    min_weight: float = 2e-3
    uniform: bool = False

    def check(self) -> None:
        check_range("lr", self.lr, 0.0)
        check_range("beta1", self.beta1, 0.0, 1.0, high_open=True)
        check_range("beta2", self.beta2, 0.0, 1.0, high_open=True)
        check_range("eps", self.eps, 0.0, low_open=True)
        check_range("min_weight", self.min_weight, 0.0, low_open=True)
        if not self.init > self.min_weight:
            raise ConfigError(f"init={self.init!r} must be > min_weight={self.min_weight!r}")


@dataclasses.dataclass
class MetaTrainerConfig(Config):
    """Settings of one run of Algorithm 1 (the meta-trainer).

    Args:
        num_tasks: K, the tasks (trajectories) sampled per meta-iteration; one meta-weight each.
        inner_steps: gradient steps of the inner adaptation ξ → ξ'_k (Algorithm 1 line 7 uses
            one); 0 disables adaptation (joint weighted multi-task training).
        inner_lr: inner step size. Algorithm 1 line 7 writes it α, the same symbol as the
            weight learning rate (Table 3: 0.001), hence the default. A table ``{name: lr}``
            gives each top-level module its own rate (e.g. actor 1e-4, critic 5e-4); every
            module then needs an entry.
        meta_lr: meta learning rate β (Table 3: 0.001).
        meta_optimizer: ``"sgd"`` is the paper's plain ``ξ ← ξ − β∇`` (the default);
            ``"adam"`` uses Adam for the meta step, as Finn et al.'s MAML does.
        first_order: drop the second-order term (FOMAML): the meta-gradient is the query
            gradient at ξ'_k instead of ``(I − α H) ∇L(ξ'_k)``.
        weighting: ``"meta"`` learns the weights (MW-MADDPG); ``"uniform"`` keeps them equal
            and fixed (MAML-MADDPG), overriding ``weights.uniform``.
        max_grad_norm: clip the meta-gradient to this global norm (``None``: no clipping;
            not in the paper).
        weights: the :class:`MetaWeightsConfig`.

    Examples:
        >>> cfg = MetaTrainerConfig.from_dict({"num_tasks": 2, "weights": {"lr": 0.01}})
        >>> cfg.weights.lr, cfg.meta_lr
        (0.01, 0.001)
        >>> MetaTrainerConfig(num_tasks=0)
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: num_tasks=0 is out of range: must be >= 1
    """

    num_tasks: int = 2
    inner_steps: int = 1
    inner_lr: float | dict[str, float] = 1e-3
    meta_lr: float = 1e-3
    meta_optimizer: str = "sgd"
    first_order: bool = False
    weighting: str = "meta"
    max_grad_norm: float | None = None
    weights: MetaWeightsConfig = dataclasses.field(default_factory=MetaWeightsConfig)

    def check(self) -> None:
        check_range("num_tasks", self.num_tasks, 1)
        check_range("inner_steps", self.inner_steps, 0)
        if isinstance(self.inner_lr, dict):
            if not self.inner_lr:
                raise ConfigError("inner_lr={} is empty: give a float or one rate per module")
            for name, lr in self.inner_lr.items():
                check_range(f"inner_lr.{name}", lr, 0.0)
        else:
            check_range("inner_lr", self.inner_lr, 0.0)
        check_range("meta_lr", self.meta_lr, 0.0, low_open=True)
        check_choice("meta_optimizer", self.meta_optimizer, ("sgd", "adam"))
        check_choice("weighting", self.weighting, ("meta", "uniform"))
        if self.max_grad_norm is not None:
            check_range("max_grad_norm", self.max_grad_norm, 0.0, low_open=True)


#: Keys of earlier versions of :class:`TaskConfig`, and why they are gone.
_REMOVED_TASK_KEYS = {
    "resample_every": "the K tasks are fixed for the whole run, so that each keeps its own weight W_k "
    "and the weights persist across meta-iterations (docs/meta.md, 'What a weight belongs to'); delete the key",
    "reset_weights_on_resample": "the weights are never reset: each belongs to one task of the run "
    "(docs/meta.md, 'What a weight belongs to'); delete the key",
}


@dataclasses.dataclass
class TaskConfig(Config):
    """The meta-training tasks and how much data each gets (Algorithm 1 lines 3–8).

    A task is one battle layout (command post, airport, fire units), pinned for all of the
    task's battles. The K tasks are fixed for the whole run and task k owns the meta-weight
    ``w_k`` (with its Adam moments) from the first meta step to the last, so eq. 20 can move it.
    ``source="scenarios"`` uses the named ``scenarios`` (one per task, e.g. the paper's two
    training scenarios ``["train-1", "train-2"]``); ``source="random"`` draws K layouts once,
    at the start of the run, from the task distribution of the ``random`` scenario
    (:meth:`ScenarioConfig.sample_task`, seeded by ``meta_train.seed``).

    Args:
        source: ``"scenarios"`` or ``"random"``.
        scenarios: the named scenarios when ``source="scenarios"`` (``len == meta.num_tasks``,
            no repeats).
        buffer_iterations: how many meta-iterations' worth of data a task's support and query
            buffers hold: 1 (default) only the current iteration's, as Algorithm 1 (fresh buffers
            every iteration); ``n > 1`` up to ``n`` iterations' transitions (the buffers live
            across iterations and are checkpointed); 0 up to ``replay.capacity``.
        num_envs: parallel battles per task (the vectorized env's batch).
        support_frames: frames collected with ξ per task and iteration (Algorithm 1 line 5);
            a multiple of ``num_envs``.
        query_frames: frames collected with ξ'_k per task and iteration (line 8).
        batch_size: transitions per support/query loss evaluation (one minibatch per inner
            step and per query loss).
        collector: where the tasks' data are collected (the names of ``train.collector`` of
            the MADDPG recipes): ``"direct"`` (default: in the learner process, task after
            task), ``"process"`` (TorchRL's ``Collector(backend="process")``: one worker
            process per task, every task's support data, then every task's query data, collected
            at once, each worker playing its own task's weights: ξ, then the adapted ξ'_k) or
            ``"ray"`` (``Collector(backend="ray")``: the same with one Ray actor per task, on a
            local Ray or the cluster of ``ray_address``; the ``distributed`` extra). The
            workers are ``meta.num_tasks``, one per task. ``docs/meta.md``, "Task-parallel
            collection".
        collection_seeds: ``"shared"``: each collection's exploration noise draws from the
            learner's torch generator, tasks one after another, and every task's env is seeded
            once per iteration (the original schedule; only with ``collector = "direct"``);
            ``"per_task"``: every collection seeds its task's env and noise from (run seed,
            iteration, phase, task), in whichever process plays it, and the query data of all
            tasks are collected after all tasks are adapted (the task-parallel schedule: the
            same results with every backend). ``None`` (default): ``"shared"`` with
            ``"direct"``, ``"per_task"`` otherwise.
        ray_address: with ``collector = "ray"``: the Ray cluster to join (as
            ``train.ray_address``: ``"auto"``, ``"<host>:<port>"``, ``"ray://<host>:<port>"``);
            ``None`` starts a local Ray of ``meta.num_tasks`` CPUs on the loopback interface
            (unless the program runs one already).
        ray_gpus_per_collector: with ``collector = "ray"``: the GPUs each Ray actor reserves;
            ``None``: ``1 / num_tasks`` with a ``cuda`` device, none otherwise.

    Examples:
        >>> TaskConfig(num_envs=8, support_frames=100)
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: support_frames=100 must be a multiple of num_envs=8
        >>> TaskConfig.from_dict({"resample_every": 1}, where="tasks")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: tasks.resample_every was removed: the K tasks are fixed for the whole run, ...
    """

    source: str = "scenarios"
    scenarios: tuple[str, ...] | list[str] = ("train-1", "train-2")
    buffer_iterations: int = 1
    num_envs: int = 16
    support_frames: int = 2400
    query_frames: int = 2400
    batch_size: int = 256
    collector: str = "direct"
    collection_seeds: str | None = None
    ray_address: str | None = None
    ray_gpus_per_collector: float | None = None

    @property
    def seeding(self) -> str:
        """``collection_seeds`` resolved: ``"shared"`` or ``"per_task"`` (see the class)."""
        if self.collection_seeds is not None:
            return self.collection_seeds
        return "shared" if self.collector == "direct" else "per_task"

    def check(self) -> None:
        self.scenarios = tuple(self.scenarios)
        check_choice("source", self.source, ("random", "scenarios"))
        if self.source == "scenarios" and not self.scenarios:
            raise ConfigError("source='scenarios' needs a non-empty scenarios list")
        repeated = sorted({n for n in self.scenarios if self.scenarios.count(n) > 1})
        if repeated:
            raise ConfigError(f"scenarios repeats {repeated[0]!r}: each task owns one weight, name it once")
        check_range("buffer_iterations", self.buffer_iterations, 0)
        check_range("num_envs", self.num_envs, 1)
        for key in ("support_frames", "query_frames"):
            value = getattr(self, key)
            check_range(key, value, 1)
            if value % self.num_envs:
                raise ConfigError(f"{key}={value} must be a multiple of num_envs={self.num_envs}")
        check_range("batch_size", self.batch_size, 1)
        check_choice("collector", self.collector, ("direct", "process", "ray"))
        if self.collection_seeds is not None:
            check_choice("collection_seeds", self.collection_seeds, ("shared", "per_task"))
            if self.collection_seeds == "shared" and self.collector != "direct":
                raise ConfigError(
                    f"collection_seeds='shared' needs collector = 'direct' (the {self.collector!r} workers "
                    "draw their noise from per-task seeds: use 'per_task')"
                )
        check_ray_options(self.collector, self.ray_address, self.ray_gpus_per_collector)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str | None = None) -> "TaskConfig":
        """As :meth:`Config.from_dict`, with a one-line explanation for keys that were removed."""
        where = where or cls.__name__
        if isinstance(data, Mapping):
            for key, why in _REMOVED_TASK_KEYS.items():
                if key in data:
                    raise ConfigError(f"{where}.{key} was removed: {why}")
        return super().from_dict(data, where=where)


@dataclasses.dataclass
class MetaTrainConfig(Config):
    """The meta-training run: budget, seed, device, checkpoints.

    Args:
        iterations: meta-iterations of Algorithm 1 (each: sample tasks, collect, adapt, re-collect).
        meta_steps_per_iteration: meta steps (eq. 19 + weight step, on fresh minibatches of
            the same tasks' data) per iteration; 1 is Algorithm 1 literally, more reuses the
            collected data off-policy as MADDPG's ``updates_per_batch`` does.
        seed: seeds torch, the task sampler and every task's env.
        device: torch device of envs, networks and buffers.
        checkpoint_every: save a checkpoint every this many iterations (0: only at the end).
        keep_checkpoints: complete checkpoints kept on disk.
        progress_bar: show a tqdm bar.
    """

    iterations: int = 100
    meta_steps_per_iteration: int = 8
    seed: int = 0
    device: str = "cpu"
    checkpoint_every: int = 10
    keep_checkpoints: int = 2
    progress_bar: bool = True

    def check(self) -> None:
        check_range("iterations", self.iterations, 0)
        check_range("meta_steps_per_iteration", self.meta_steps_per_iteration, 1)
        check_range("checkpoint_every", self.checkpoint_every, 0)
        check_range("keep_checkpoints", self.keep_checkpoints, 1)
        check_device("device", self.device)


@dataclasses.dataclass
class MetaTestConfig(Config):
    """Meta-test: start from ξ on each test scenario, keep training, evaluate (paper §5.2).

    Args:
        scenarios: the test scenarios.
        frames: few-shot adaptation budget per scenario, in env frames, spent by plain
            MADDPG training from ξ (0: zero-shot, evaluate ξ as it is).
        num_envs: parallel battles of the adaptation run.
        frames_per_batch: frames per collection of the adaptation run (multiple of ``num_envs``).
        warmup_frames: no gradient step before the buffer holds this many transitions.
        eval_every: evaluate every this many collections during adaptation (0: only before
            and after) — the points of the reward / success curves.
        eval_battles: battles per evaluation (Table 4 metrics).
        eval_seed: seed of the evaluation battles.
        anneal_fraction: the OU noise scale ``eps`` anneals linearly from ``eps_init`` to
            ``eps_end`` over this fraction of ``frames`` (adaptation frames, the gate's
            evaluation battles included) and stays at ``eps_end`` after it, so that the
            adaptation ends exploiting; ``None`` keeps ``[exploration] annealing_frames``.
            Paper silent; 0.5 spends the first half of the budget exploring.
        revert_margin: the policy gate of :class:`~uavswarm.maddpg.config.TrainConfig` in the
            adaptation run (``None``: off). Its evaluation battles are adaptation frames: they
            count against ``frames`` and advance the ``eps`` schedule.
        gate_every: collections between the gate's evaluations.
        gate_battles: battles per gate evaluation.
        gate_seed: seed of the gate's evaluations (not ``eval_seed``: the gate selects a policy).
        gate_actor_lr: the actors' learning rate from the gate's first rejection on
            (``TrainConfig.gate_actor_lr``; ``None``: unchanged).

    Examples:
        >>> MetaTestConfig(frames=8192, anneal_fraction=0.5).anneal_fraction
        0.5
        >>> MetaTestConfig(gate_actor_lr=1e-5)
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: gate_actor_lr=1e-05 needs revert_margin (the gate whose rejections switch it on)
    """

    scenarios: tuple[str, ...] | list[str] = ("test-1", "test-2")
    frames: int = 20_000
    num_envs: int = 16
    frames_per_batch: int = 1024
    warmup_frames: int = 1024
    eval_every: int = 5
    eval_battles: int = 64
    eval_seed: int = 12345
    anneal_fraction: float | None = 0.5
    revert_margin: float | None = None
    gate_every: int = 2
    gate_battles: int = 16
    gate_seed: int = 2026
    gate_actor_lr: float | None = None

    def check(self) -> None:
        self.scenarios = tuple(self.scenarios)
        if not self.scenarios:
            raise ConfigError("scenarios=() must name at least one test scenario")
        check_range("frames", self.frames, 0)
        check_range("num_envs", self.num_envs, 1)
        check_range("frames_per_batch", self.frames_per_batch, 1)
        if self.frames_per_batch % self.num_envs:
            raise ConfigError(
                f"frames_per_batch={self.frames_per_batch} must be a multiple of num_envs={self.num_envs}"
            )
        check_range("warmup_frames", self.warmup_frames, 0)
        check_range("eval_every", self.eval_every, 0)
        check_range("eval_battles", self.eval_battles, 1)
        if self.anneal_fraction is not None:
            check_range("anneal_fraction", self.anneal_fraction, 0.0, 1.0, low_open=True)
        if self.revert_margin is not None:
            check_range("revert_margin", self.revert_margin, 0.0, 100.0)
        check_range("gate_every", self.gate_every, 1)
        check_range("gate_battles", self.gate_battles, 1)
        if self.gate_actor_lr is not None:
            check_range("gate_actor_lr", self.gate_actor_lr, 0.0, 1.0, low_open=True)
            if self.revert_margin is None:
                raise ConfigError(
                    f"gate_actor_lr={self.gate_actor_lr} needs revert_margin (the gate whose rejections switch it on)"
                )


@dataclasses.dataclass
class MetaRecipeConfig(Config):
    """A whole meta-learning experiment (MW-MADDPG or MAML-MADDPG): one TOML file in ``recipes/``.

    Tables: ``[meta]`` (+ ``[meta.weights]``) the meta-trainer, ``[tasks]`` the task
    distribution, ``[meta_train]`` the run, ``[meta_test]`` the few-shot test, and the MADDPG
    tables shared with :class:`uavswarm.maddpg.config.RecipeConfig`: ``[maddpg]``,
    ``[network]``, ``[exploration]``, ``[replay]``, ``[logger]``. ``meta.weighting = "uniform"``
    makes it MAML-MADDPG. ``max_steps`` (top level) overrides the battle length of every env
    of the experiment (``None``: the scenarios' own, 150 steps).

    Examples:
        >>> cfg = MetaRecipeConfig.from_dict({"meta": {"weighting": "uniform"}, "tasks": {"num_envs": 8}})
        >>> cfg.meta.weighting, cfg.tasks.support_frames, cfg.maddpg.gamma
        ('uniform', 2400, 0.95)
        >>> MetaRecipeConfig.from_dict({"meta": {"num_tasks": 3}, "tasks": {"source": "scenarios",
        ...                                                              "scenarios": ["train-1", "train-2"]}})
        Traceback (most recent call last):
        ...
        uavswarm.config.ConfigError: MetaRecipeConfig: tasks.scenarios has 2 scenarios but meta.num_tasks=3
    """

    name: str = "mw_maddpg"
    description: str = ""
    max_steps: int | None = None
    meta: MetaTrainerConfig = dataclasses.field(default_factory=MetaTrainerConfig)
    tasks: TaskConfig = dataclasses.field(default_factory=TaskConfig)
    meta_train: MetaTrainConfig = dataclasses.field(default_factory=MetaTrainConfig)
    meta_test: MetaTestConfig = dataclasses.field(default_factory=MetaTestConfig)
    maddpg: MADDPGConfig = dataclasses.field(default_factory=MADDPGConfig)
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    exploration: ExplorationConfig = dataclasses.field(default_factory=ExplorationConfig)
    replay: ReplayConfig = dataclasses.field(default_factory=ReplayConfig)
    logger: LoggerConfig = dataclasses.field(default_factory=LoggerConfig)

    def check(self) -> None:
        from uavswarm.scenario.config import SCENARIO_NAMES

        if self.max_steps is not None:
            check_range("max_steps", self.max_steps, 1)
        if self.tasks.source == "scenarios":
            for name in self.tasks.scenarios:
                check_choice("tasks.scenarios", name, SCENARIO_NAMES)
            if len(self.tasks.scenarios) != self.meta.num_tasks:
                raise ConfigError(
                    f"tasks.scenarios has {len(self.tasks.scenarios)} scenarios but meta.num_tasks={self.meta.num_tasks}"
                )
        for name in self.meta_test.scenarios:
            check_choice("meta_test.scenarios", name, SCENARIO_NAMES)
        if isinstance(self.meta.inner_lr, dict):
            unknown = sorted(set(self.meta.inner_lr) - {"actor", "critic"})
            missing = sorted({"actor", "critic"} - set(self.meta.inner_lr))
            if unknown or missing:
                raise ConfigError(
                    f"meta.inner_lr needs exactly the keys 'actor' and 'critic', got {sorted(self.meta.inner_lr)}"
                )
        steps = self.meta_test.frames_per_batch // self.meta_test.num_envs
        if self.maddpg.n_step > steps:
            raise ConfigError(
                f"maddpg.n_step={self.maddpg.n_step} is more than the {steps} steps per battle of an adaptation batch "
                f"(meta_test.frames_per_batch / meta_test.num_envs), where k-step targets are cut"
            )
        gpus = self.tasks.ray_gpus_per_collector
        if gpus is not None and gpus > 0 and not self.meta_train.device.startswith("cuda"):
            raise ConfigError(
                f"tasks.ray_gpus_per_collector={gpus} needs a cuda device (meta_train.device={self.meta_train.device!r})"
            )
        if self.replay.capacity < self.tasks.batch_size:
            raise ConfigError(
                f"replay.capacity={self.replay.capacity} is smaller than tasks.batch_size={self.tasks.batch_size}"
            )

    @property
    def scenario_overrides(self) -> dict:
        """``ScenarioConfig`` overrides every env of the experiment uses (``max_steps``)."""
        return {} if self.max_steps is None else {"max_steps": self.max_steps}

    @property
    def method(self) -> str:
        """``"mw-maddpg"`` or ``"maml-maddpg"`` (from ``meta.weighting``)."""
        return "maml-maddpg" if self.meta.weighting == "uniform" else "mw-maddpg"


def load_meta_recipe(path) -> MetaRecipeConfig:
    """Read and validate a meta-learning recipe (``recipes/mw_maddpg*.toml``, ``recipes/maml_maddpg*.toml``).

    Every unknown key, wrong type or out-of-range value raises a one-line
    :class:`~uavswarm.config.ConfigError` naming the file and the dotted key, before anything
    is built.

    Args:
        path: the ``.toml`` file.

    Examples:
        >>> load_meta_recipe("recipes/maml_maddpg.toml").method  # doctest: +SKIP
        'maml-maddpg'
    """
    from uavswarm.config import load_toml

    return load_toml(path, MetaRecipeConfig)
