"""Task-parallel collection for the meta-trainer: one TorchRL collector worker per task.

:class:`TaskCollectors` holds one collector per task of the meta-batch, each with its own
env (the task's pinned layout) and its own copy of the exploration policy, and collects
every task's batch of one phase (support or query) at once: TorchRL's process backend
(``Collector(backend="process")``, a ``MultiSyncCollector`` of one worker process per task),
its Ray backend (``Collector(backend="ray")``, a ``RayCollector`` of one Ray actor per task)
or, for reference, the same schedule in the calling process (``"direct"``, tasks one after
another). Before a collection each worker receives its own policy weights — ξ's for the
support data, the adapted ξ'_k of task k for its query data — through TorchRL's per-worker
weight push (``update_policy_weights_`` with a ``{worker: weights}`` mapping, or
``worker_ids=k``); the differentiable inner steps stay in the learner process.

Every collection is seeded: ``collect(..., seed=s)`` seeds task 0's env with ``s`` and task
k+1's with the seed TorchRL's ``set_seed`` returns for task k (the collectors' own seed
chain), and each task's env seeds torch's generator *of the process that runs it* from its
own seed (:class:`TaskEnv`), which the exploration noise draws from (the env's battles from a
mix of it, :func:`battle_seed`). A task's batch is hence
a function of its seed and its weights alone, whichever process collects it: the three
backends give the same batches bit for bit on the CPU (tested), and the learner's own random
stream is untouched by collection.
"""

from __future__ import annotations

import copy
import functools
import math
import pickle
import sys
from typing import Any, Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, TransformedEnv

from uavswarm.config import ConfigError

__all__ = ["TaskCollectors", "TaskEnv", "task_env", "battle_seed", "common_chunk", "BACKENDS"]

#: The collection backends of :class:`TaskCollectors` (``tasks.collector`` of a meta recipe).
BACKENDS = ("direct", "process", "ray")


def battle_seed(seed: int) -> int:
    """The seed of a task env's own battle generator for a collection seeded with ``seed``.

    A fixed mix of ``seed``: torch's generator, which the exploration noise draws from, gets
    ``seed`` itself (TorchRL's process workers seed it so on ``set_seed``), and two
    generators seeded alike would draw the same stream.

    Args:
        seed: the collection's seed of the task.

    Examples:
        >>> battle_seed(0) != 0 and battle_seed(0) == battle_seed(0)
        True
    """
    return (int(seed) * 6364136223846793005 + 1442695040888963407) % (2**63)


class TaskEnv(TransformedEnv):
    """A task's env for :class:`TaskCollectors`: ``set_seed`` seeds torch's generator too.

    ``set_seed(s)`` seeds the wrapped env's battle generator with :func:`battle_seed` ``(s)``
    and torch's global generator of the current process with ``s`` (what the policy's
    exploration noise draws from; TorchRL's process workers do the same after every
    ``set_seed``), and returns TorchRL's next seed of the chain (``seed_generator(s)``, as
    ``EnvBase.set_seed`` does). In a collector worker that generator is the worker's own; in
    the learner process :class:`TaskCollectors` forks it around the collection.

    Args:
        env: the task's env (e.g. :func:`uavswarm.meta.mw_maddpg.make_task_env` output).

    Examples:
        >>> from uavswarm.meta.mw_maddpg import make_task_env
        >>> env = TaskEnv(make_task_env("train-1", 2, 0, "cpu"))
        >>> with torch.random.fork_rng():
        ...     _ = env.set_seed(3); a = torch.rand(1)
        ...     _ = env.set_seed(3); b = torch.rand(1)
        >>> bool(a == b)
        True
    """

    def __init__(self, env: EnvBase) -> None:
        super().__init__(env)

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        if seed is None:
            return self.base_env.set_seed(None, static_seed=static_seed)
        from torchrl._utils import seed_generator

        self.base_env.set_seed(battle_seed(seed), static_seed=True)
        torch.manual_seed(int(seed))
        return int(seed) if static_seed else seed_generator(int(seed))


def task_env(env_factory: Callable, scenario: Any, num_envs: int, seed: int, device: str) -> TaskEnv:
    """A worker's env: ``TaskEnv(env_factory(scenario, num_envs, seed, device))``.

    Module-level, so that ``functools.partial(task_env, factory, scenario, ...)`` pickles to
    the workers of the process and Ray backends (``factory`` must pickle too: a module-level
    function or a partial of one, not a closure).

    Args:
        env_factory: ``f(scenario, num_envs, seed, device) -> env``.
        scenario: the task's layout (a pinned ``ScenarioConfig``).
        num_envs: parallel battles of the task.
        seed: the env's initial seed (every collection re-seeds it).
        device: torch device.

    Examples:
        >>> from uavswarm.meta.mw_maddpg import make_task_env
        >>> task_env(make_task_env, "train-1", 2, 0, "cpu").batch_size
        torch.Size([2])
    """
    return TaskEnv(env_factory(scenario, num_envs, seed, device))


class TaskCollectors:
    """One TorchRL collector per task; :meth:`collect` gathers every task's batch at once.

    Args:
        env_fns: one env factory per task, each ``f() -> env`` returning a :class:`TaskEnv`
            (e.g. ``functools.partial(task_env, make_task_env, scenario, num_envs, seed, "cpu")``);
            they must pickle for ``"process"`` and ``"ray"``. All tasks have the same number
            of battles.
        policy: the exploration policy (an ``nn.Module``); each worker gets a copy, and the
            weights :meth:`collect` pushes have the layout of ``TensorDict.from_module(policy)``.
        frames_per_batch: frames one collector batch holds per task: every collection is a
            whole number of these (a common divisor of the support and query frames).
        backend: ``"direct"`` (the collectors in this process, tasks one after another),
            ``"process"`` (one worker process per task) or ``"ray"`` (one Ray actor per task).
        device: torch device of envs and policy.
        ray_init: with ``"ray"``: a callable that starts or joins Ray and returns whether it
            started it (then :meth:`close` calls ``ray.shutdown()``); ``None``: Ray must run.
        ray_remote_config: with ``"ray"``: the ``ray.remote`` options of each actor.

    Examples:
        >>> import functools
        >>> from uavswarm.maddpg.learner import MADDPGLearner
        >>> from uavswarm.meta.mw_maddpg import make_task_env
        >>> fns = [functools.partial(task_env, make_task_env, s, 2, 0, "cpu") for s in ("train-1", "train-2")]
        >>> learner = MADDPGLearner.from_env(fns[0]())
        >>> with TaskCollectors(fns, learner.exploration_policy, frames_per_batch=20, backend="direct") as tc:
        ...     w = TensorDict.from_module(learner.exploration_policy).data
        ...     batches = tc.collect([w, w], frames=40, seed=7)
        >>> [tuple(b.shape) for b in batches]
        [(2, 20), (2, 20)]
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], EnvBase]],
        policy: torch.nn.Module,
        *,
        frames_per_batch: int,
        backend: str = "direct",
        device: torch.device | str = "cpu",
        ray_init: Callable[[], bool] | None = None,
        ray_remote_config: dict | None = None,
    ) -> None:
        if backend not in BACKENDS:
            raise ConfigError(f"collector={backend!r} is not one of {', '.join(map(repr, BACKENDS))}")
        if not env_fns:
            raise ValueError("TaskCollectors needs at least one task")
        if isinstance(frames_per_batch, bool) or not isinstance(frames_per_batch, int) or frames_per_batch < 1:
            raise ValueError(f"frames_per_batch={frames_per_batch!r} must be an int >= 1")
        self.backend = backend
        self.num_tasks = len(env_fns)
        self.frames_per_batch = frames_per_batch
        self.device = torch.device(device)
        self.policy = policy
        self._ray_started = False
        self._closed = False
        self.collector: Any = None
        self._local: list[tuple[EnvBase, Collector, Any]] = []
        if backend != "direct":
            for k, fn in enumerate(env_fns):
                try:
                    pickle.dumps(fn)
                except Exception as err:  # noqa: BLE001 - any pickling failure is the same mistake
                    raise ValueError(
                        f"the env factory of task {k} does not pickle ({type(err).__name__}: {err}); the "
                        f"{backend!r} backend sends it to a worker: use a module-level function or a "
                        "functools.partial of one, not a closure or a lambda"
                    ) from None
        if backend == "ray":
            from uavswarm.maddpg.trainer import _require_ray

            _require_ray("tasks.collector")
        try:
            if backend == "direct":
                # built on a fork of torch's generator, as the workers' are built in processes
                # of their own: the learner's random stream is the same with every backend
                with torch.random.fork_rng(devices=self._rng_devices()):
                    for fn in env_fns:
                        env = fn()
                        collector = Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=-1,
                                              device=self.device)
                        self._local.append((env, collector, iter(collector)))
            elif backend == "process":
                # distinct policy factories: TorchRL gives every worker weights of its own
                # (SharedMemWeightSyncScheme(per_worker_weights=True)), pushed with {worker: weights}
                from torchrl.weight_update import SharedMemWeightSyncScheme

                self.collector = Collector(
                    list(env_fns), None, policy_factory=[functools.partial(copy.deepcopy, policy) for _ in env_fns],
                    weight_sync_schemes={"policy": SharedMemWeightSyncScheme(per_worker_weights=True)},
                    num_collectors=self.num_tasks, sync=True, frames_per_batch=[frames_per_batch] * self.num_tasks,
                    total_frames=-1, device=self.device, backend="process",
                )
            else:
                from uavswarm.maddpg.trainer import _RayWorkerCollector

                if ray_init is not None:
                    self._ray_started = bool(ray_init())
                self.collector = Collector(
                    list(env_fns), policy, num_collectors=self.num_tasks, sync=True,
                    frames_per_batch=frames_per_batch * self.num_tasks, total_frames=sys.maxsize,
                    device=self.device, backend="ray", collector_class=_RayWorkerCollector,
                    remote_configs=ray_remote_config or {"num_cpus": 1, "num_gpus": 0},
                )
            self._iter = iter(self.collector) if self.collector is not None else None
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ collection
    def collect(self, weights: Sequence[TensorDictBase], frames: int, seed: int) -> list[TensorDictBase]:
        """Every task's batch of ``frames`` transitions, task k played with ``weights[k]``.

        Each task's battles start afresh (the envs are re-seeded and reset); the batch is
        ``(num_envs, frames / num_envs)``, as one ``Collector`` batch of ``frames`` gives it.

        Args:
            weights: per task, the policy's weights (``TensorDict.from_module(policy)`` layout,
                detached), e.g. ξ's for every task, or each task's adapted ξ'_k.
            frames: frames per task, a multiple of ``frames_per_batch``.
            seed: the collection's seed (task 0's env seed; the others follow TorchRL's seed chain).

        Returns:
            one batch per task, in task order.
        """
        if self._closed:
            raise RuntimeError("TaskCollectors is closed")
        if len(weights) != self.num_tasks:
            raise ValueError(f"got {len(weights)} weights for {self.num_tasks} tasks")
        if frames < 1 or frames % self.frames_per_batch:
            raise ValueError(f"frames={frames} must be a positive multiple of frames_per_batch={self.frames_per_batch}")
        chunks = frames // self.frames_per_batch
        if self.backend == "direct":
            return [self._collect_local(k, weights[k], chunks, seed_k)
                    for k, seed_k in enumerate(self.task_seeds(seed))]
        if self.backend == "process":
            self.collector.update_policy_weights_({k: w for k, w in enumerate(weights)})
            self.collector.set_seed(seed)  # the seed chain over the workers, then a reset of every env
        else:
            import ray

            for k, w in enumerate(weights):
                self.collector.update_policy_weights_(w, worker_ids=k)
            self.collector.set_seed(seed)
            ray.get([c.reset.remote() for c in self.collector.remote_collectors])
        parts = [next(self._iter) for _ in range(chunks)]  # (tasks, battles, T) each
        batch = torch.cat(parts, dim=-1) if chunks > 1 else parts[0]
        out = [batch[k] for k in range(self.num_tasks)]
        self._check_frames(out, frames)
        return out

    def task_seeds(self, seed: int) -> list[int]:
        """The env seed of every task for a collection seeded with ``seed`` (TorchRL's seed chain).

        Args:
            seed: the collection's seed.

        Examples:
            >>> # tc.task_seeds(7)  ->  [7, <the seed TorchRL's set_seed(7) returns>, ...]
        """
        from torchrl._utils import seed_generator

        seeds = [int(seed)]
        for _ in range(self.num_tasks - 1):
            seeds.append(seed_generator(seeds[-1]))
        return seeds

    def _collect_local(self, k: int, weights: TensorDictBase, chunks: int, seed: int) -> TensorDictBase:
        env, collector, iterator = self._local[k]
        with torch.random.fork_rng(devices=self._rng_devices()), torch.no_grad():
            env.set_seed(seed)  # seeds this fork of torch's generator too (TaskEnv)
            collector.reset()
            swapped = weights.to_module(self.policy, return_swap=True)
            try:
                parts = [next(iterator).clone() for _ in range(chunks)]
            finally:
                swapped.to_module(self.policy)
        return torch.cat(parts, dim=-1) if chunks > 1 else parts[0]

    def _rng_devices(self) -> list:
        return [self.device] if self.device.type == "cuda" else []

    @staticmethod
    def _check_frames(batches: list[TensorDictBase], frames: int) -> None:
        for k, b in enumerate(batches):
            if b.numel() != frames:
                raise RuntimeError(f"task {k}'s collector returned {b.numel()} frames, expected {frames}")

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Shut every collector down (worker processes, Ray actors); idempotent.

        With ``"ray"``, ``ray.shutdown()`` follows where this object started Ray itself
        (``ray_init`` returned ``True``); a Ray that was running before is left as it is.
        """
        if self._closed:
            return
        self._closed = True
        try:
            if self.collector is not None:
                self.collector.shutdown()
            for _, collector, _ in self._local:
                collector.shutdown()
        finally:
            self._local = []
            if self._ray_started:
                import ray

                self._ray_started = False
                if ray.is_initialized():
                    ray.shutdown()

    def __enter__(self) -> "TaskCollectors":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def common_chunk(*frames: int) -> int:
    """The largest batch that divides every collection: ``gcd`` of the frame counts.

    Examples:
        >>> common_chunk(2400, 1600)
        800
    """
    return functools.reduce(math.gcd, frames)
