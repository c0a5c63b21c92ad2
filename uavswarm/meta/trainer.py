"""The meta-trainer: Algorithm 1 of the paper (MW-MADDPG), and MAML with uniform weights.

:class:`MetaTrainer` is the top of the data flow (scenario → envs → collector → replay → maddpg →
meta). It is generic: it holds the meta-parameters ξ (one module or a dict of modules, e.g.
per-group actors and critics), a task sampler and two per-task callables,
``support_loss(params, task)`` and ``query_loss(params, task)``. Data collection belongs to those
callables (collect with ``params`` on ``task``, then return a TorchRL loss or its output), so
the MADDPG pieces plug in without the trainer knowing about environments. One
:meth:`MetaTrainer.step` samples K tasks, adapts ξ to each with functional parameters
(:func:`uavswarm.meta.functional.adapt`), evaluates the query losses at ξ'_k, moves the
meta-weights on those losses (eq. 20, :class:`~uavswarm.meta.weights.MetaWeights`) and takes one
meta step of ξ on ``Σ_k W_k L_k(ξ'_k)`` (eq. 19) with a torch optimizer.
"""

from __future__ import annotations

import copy
from typing import Any, Callable, Mapping, Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from uavswarm.config import ConfigError
from uavswarm.meta.config import MetaTrainerConfig
from uavswarm.meta.functional import adapt, params_of, total_loss, weighted_meta_loss
from uavswarm.meta.weights import MetaWeights

__all__ = ["MetaTrainer"]

TaskLoss = Callable[[TensorDictBase, Any], Any]


class MetaTrainer:
    """Meta-train an initialization ξ over a task distribution (Algorithm 1).

    Per iteration (:meth:`step`):

    1. ``tasks = task_sampler(K)`` (or the fixed sequence given as ``task_sampler``);
    2. per task, ``ξ'_k = adapt(ξ, support_loss(·, task_k))`` — ``inner_steps`` gradient steps,
       second or first order, ξ itself untouched;
    3. ``L_k = query_loss(ξ'_k, task_k)``;
    4. the meta-weights take one Adam-like step on the detached ``L`` (eq. 20) and give ``W``
       (Algorithm 1 updates the weights before the meta update, line 15 before line 17);
    5. ``meta_optimizer`` steps ξ on ``Σ_k W_k L_k`` (eq. 19), backpropagated through step 2.

    ``W_k`` belongs to the k-th *slot* of the task batch, and the weights, their moments and
    ``t`` persist for the whole run (Algorithm 1's ``t`` runs over all meta steps). With a fixed
    list of tasks (e.g. the two training scenarios; name them with ``task_keys``) slot k is
    always the same task and ``W_k`` is that task's learned weight; a sampler that draws new
    tasks every step makes the slots exchangeable, and the weights then mostly drift.

    MAML-MADDPG is ``weighting="uniform"`` (fixed, equal weights); first-order MAML is
    ``first_order=True``.

    Args:
        module: ξ — an ``nn.Module`` or a mapping ``{name: nn.Module}`` (kept as an
            ``nn.ModuleDict``); the callables then receive a nested TensorDict with one entry
            per name and evaluate a network with ``params[name].to_module(net)``.
        task_sampler: ``task_sampler(K)`` returning K tasks (any objects), or a sequence of
            exactly K tasks used every iteration. If it has ``state_dict``/``load_state_dict``
            (e.g. its own RNG), the trainer's checkpoint includes it.
        support_loss: ``support_loss(params, task)`` → scalar tensor or TorchRL loss terms
            (entries ``loss*`` are summed); the inner-loop loss, on data collected with ``params``.
        query_loss: ``query_loss(params, task)`` → the same; evaluated at the adapted params.
        config: a :class:`MetaTrainerConfig`; keyword ``overrides`` replace its fields
            (``weights={"lr": 0.01}`` replaces only the named weight settings).
        optimizer: a torch optimizer over ``module``'s parameters, replacing the one the
            config describes (``meta_optimizer``, ``meta_lr``); e.g. one with per-group rates.
        meta_weights: a :class:`MetaWeights` replacing the one built from ``config.weights``.
        task_keys: names of the K tasks of a fixed task list, in order; the weights are keyed
            by them (:attr:`MetaWeights.keys`), so a checkpoint of other tasks is refused.
        prepare_queries: ``prepare_queries(adapted, tasks)``, called by :meth:`step` (and
            :meth:`evaluate`) with every task's adapted parameters ξ'_k, in task order, once
            all K adaptations are done and before the first query loss; e.g. to collect the
            query data of every task at once, each with its own ξ'_k (the task-parallel
            collection of :class:`~uavswarm.meta.MetaMADDPGTrainer`). With it a step adapts
            all tasks first, then evaluates their query losses; without it (``None``) task k's
            query loss follows its adaptation, before task k+1 is adapted.

    Examples:
        >>> torch.manual_seed(0)
        <torch._C.Generator object at ...>
        >>> net = nn.Linear(1, 1)
        >>> x = torch.linspace(-1, 1, 16).unsqueeze(-1)
        >>> def mse(params, slope):      # tasks: y = slope * x
        ...     with params.to_module(net):
        ...         return (net(x) - slope * x).pow(2).mean()
        >>> trainer = MetaTrainer(net, [0.5, 2.0], mse, mse, num_tasks=2, inner_lr=0.1, meta_lr=0.1)
        >>> metrics = trainer.step()
        >>> sorted(k for k in metrics if k.startswith("W_"))
        ['W_0', 'W_1']
        >>> trainer = MetaTrainer(net, [0.5, 2.0], mse, mse, num_tasks=2, weighting="uniform")
        >>> trainer.step()["W_0"]
        0.5
    """

    def __init__(
        self,
        module: nn.Module | Mapping[str, nn.Module],
        task_sampler: Callable[[int], Sequence[Any]] | Sequence[Any],
        support_loss: TaskLoss,
        query_loss: TaskLoss,
        config: MetaTrainerConfig | None = None,
        *,
        optimizer: torch.optim.Optimizer | None = None,
        meta_weights: MetaWeights | None = None,
        task_keys: Sequence[str] | None = None,
        prepare_queries: Callable[[list[TensorDictBase], list[Any]], None] | None = None,
        **overrides: Any,
    ) -> None:
        config = config if config is not None else MetaTrainerConfig()
        if isinstance(overrides.get("weights"), Mapping):
            # A partial table, merged onto the config's own weight settings.
            overrides["weights"] = config.weights.replace(**overrides["weights"])
        if overrides:
            config = config.replace(**overrides)
        self.config = config
        if isinstance(module, Mapping):
            module = nn.ModuleDict(dict(module))
        if not isinstance(module, nn.Module):
            raise TypeError(f"module must be an nn.Module or a mapping of them, got {type(module).__name__}")
        self.module = module
        self._check_inner_lr()
        params = list(module.parameters())
        if not any(p.requires_grad for p in params):
            raise ValueError("module has no parameter that requires grad: nothing to meta-train")
        device = params[0].device
        if not callable(task_sampler):
            tasks = list(task_sampler)
            if len(tasks) != config.num_tasks:
                raise ConfigError(
                    f"num_tasks={config.num_tasks} but the fixed task list has {len(tasks)} tasks"
                )
        self.task_sampler = task_sampler
        self.support_loss = support_loss
        self.query_loss = query_loss
        self.prepare_queries = prepare_queries

        if optimizer is None:
            trainable = [p for p in params if p.requires_grad]
            if config.meta_optimizer == "sgd":
                optimizer = torch.optim.SGD(trainable, lr=config.meta_lr)
            else:
                optimizer = torch.optim.Adam(trainable, lr=config.meta_lr)
        self.meta_optimizer = optimizer

        if meta_weights is None:
            wcfg = config.weights
            if config.weighting == "uniform":
                wcfg = wcfg.replace(uniform=True)
            meta_weights = MetaWeights(config.num_tasks, wcfg, device=device, keys=task_keys)
        elif task_keys is not None:
            raise ValueError("task_keys names the weights MetaTrainer builds: give it to the MetaWeights passed instead")
        if meta_weights.num_weights != config.num_tasks:
            raise ConfigError(
                f"num_tasks={config.num_tasks} but meta_weights has {meta_weights.num_weights} weights"
            )
        self.meta_weights = meta_weights
        self.iteration = 0
        self.history: list[dict[str, float]] = []

    def _check_inner_lr(self) -> None:
        lr = self.config.inner_lr
        if not isinstance(lr, dict):
            return
        if not isinstance(self.module, nn.ModuleDict):
            raise ConfigError(f"inner_lr={lr!r} is per module but module is a single {type(self.module).__name__}")
        names = list(self.module.keys())
        missing = [n for n in names if n not in lr]
        unknown = [n for n in lr if n not in names]
        if unknown:
            raise ConfigError(f"inner_lr has unknown module {unknown[0]!r} (modules: {', '.join(names)})")
        if missing:
            raise ConfigError(f"inner_lr has no rate for module {missing[0]!r}")

    @property
    def params(self) -> TensorDictBase:
        """ξ as a TensorDict whose leaves are the module's own parameters."""
        return params_of(self.module)

    def sample_tasks(self) -> list[Any]:
        """The K tasks of one iteration (from the sampler, or the fixed list)."""
        K = self.config.num_tasks
        tasks = list(self.task_sampler(K)) if callable(self.task_sampler) else list(self.task_sampler)
        if len(tasks) != K:
            raise ValueError(f"task_sampler returned {len(tasks)} tasks, expected num_tasks={K}")
        return tasks

    def adapt(self, task: Any, *, first_order: bool | None = None, return_losses: bool = False):
        """ξ'_k for one task (Algorithm 1 lines 5–7), ξ untouched.

        Args:
            task: the task, passed to ``support_loss``.
            first_order: override ``config.first_order`` (meta-test adaptation needs no graph:
                pass ``True`` and ``.detach()`` the result).
            return_losses: also return the support loss before each inner step.
        """
        cfg = self.config
        return adapt(
            self.params,
            lambda p: self.support_loss(p, task),
            lr=cfg.inner_lr,
            steps=cfg.inner_steps,
            first_order=cfg.first_order if first_order is None else first_order,
            return_losses=return_losses,
        )

    def step(self, tasks: Sequence[Any] | None = None) -> dict[str, float]:
        """One meta-iteration of Algorithm 1; returns its metrics (also appended to ``history``).

        Args:
            tasks: the K tasks to use instead of sampling (e.g. to replay an iteration).

        Returns:
            scalars: ``iteration``, ``meta_loss`` (eq. 19 with the new W), ``query_loss_mean``,
            ``support_loss_mean`` (at ξ, before adaptation; absent when ``inner_steps=0``),
            ``meta_grad_norm``, and per slot k ``query_loss_k``, ``support_loss_k``, ``W_k``
            (normalized weight used in the meta step) and ``w_k`` (raw weight).
        """
        tasks = self.sample_tasks() if tasks is None else list(tasks)
        K = self.config.num_tasks
        if len(tasks) != K:
            raise ValueError(f"got {len(tasks)} tasks, expected num_tasks={K}")
        query_losses, support_losses = [], []
        if self.prepare_queries is None:
            for task in tasks:
                adapted, s_losses = self.adapt(task, return_losses=True)
                support_losses.append(s_losses[0] if s_losses else None)
                query_losses.append(total_loss(self.query_loss(adapted, task)))
        else:  # every task adapted first, then the hook (e.g. all query data at once), then the losses
            adapted_all = []
            for task in tasks:
                adapted, s_losses = self.adapt(task, return_losses=True)
                support_losses.append(s_losses[0] if s_losses else None)
                adapted_all.append(adapted)
            self.prepare_queries(adapted_all, tasks)
            for adapted, task in zip(adapted_all, tasks):
                query_losses.append(total_loss(self.query_loss(adapted, task)))
        query = torch.stack(query_losses)  # (K,)
        W = self.meta_weights.step(query.detach())  # (K,)
        meta_loss = weighted_meta_loss(query, W)

        self.meta_optimizer.zero_grad(set_to_none=True)
        meta_loss.backward()
        grads = [p.grad for p in self.module.parameters() if p.grad is not None]
        if self.config.max_grad_norm is not None:
            grad_norm = torch.nn.utils.clip_grad_norm_(self.module.parameters(), self.config.max_grad_norm)
        else:
            grad_norm = torch.nn.utils.get_total_norm(grads) if grads else torch.zeros(())
        self.meta_optimizer.step()
        self.iteration += 1

        metrics: dict[str, float] = {
            "iteration": float(self.iteration),
            "meta_loss": meta_loss.item(),
            "query_loss_mean": query.mean().item(),
            "meta_grad_norm": float(grad_norm),
        }
        if support_losses[0] is not None:
            metrics["support_loss_mean"] = torch.stack(support_losses).mean().item()
        w = self.meta_weights.weights
        for k in range(K):
            metrics[f"query_loss_{k}"] = query[k].item()
            if support_losses[k] is not None:
                metrics[f"support_loss_{k}"] = support_losses[k].item()
            metrics[f"W_{k}"] = W[k].item()
            metrics[f"w_{k}"] = w[k].item()
        self.history.append(metrics)
        return metrics

    def train(
        self,
        iterations: int,
        *,
        logger: Any | None = None,
        callback: Callable[["MetaTrainer", dict[str, float]], None] | None = None,
        progress: bool = False,
    ) -> list[dict[str, float]]:
        """Run :meth:`step` ``iterations`` times.

        Args:
            iterations: the number of meta-iterations.
            logger: a ``torchrl.record.loggers.Logger`` (anything with ``log_scalar(name, value,
                step)``); every metric is logged under ``meta/<name>`` at step ``iteration``.
            callback: called as ``callback(trainer, metrics)`` after each iteration
                (evaluation, checkpoints).
            progress: show a tqdm progress bar.

        Returns:
            the metrics of these iterations.
        """
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
            raise ValueError(f"iterations={iterations!r} must be an int >= 0")
        steps = range(iterations)
        if progress:
            from tqdm.auto import tqdm

            steps = tqdm(steps, desc="meta-train")
        out = []
        for _ in steps:
            metrics = self.step()
            if logger is not None:
                for name, value in metrics.items():
                    if name != "iteration":
                        logger.log_scalar(f"meta/{name}", value, step=self.iteration)
            if callback is not None:
                callback(self, metrics)
            out.append(metrics)
        return out

    @torch.no_grad()
    def _eval_loss(self, params: TensorDictBase, task: Any) -> float:
        return total_loss(self.query_loss(params, task)).item()

    def evaluate(self, tasks: Sequence[Any] | None = None) -> dict[str, float]:
        """Query losses at ξ and after (first-order) adaptation, without changing anything.

        Args:
            tasks: tasks to evaluate (default: one sampled batch).

        Returns:
            ``pre_adapt_loss`` and ``post_adapt_loss``, means over the tasks.
        """
        tasks = self.sample_tasks() if tasks is None else list(tasks)
        xi = self.params.detach()
        pre, post = [], []
        if self.prepare_queries is None:
            for task in tasks:
                pre.append(self._eval_loss(xi, task))
                post.append(self._eval_loss(self.adapt(task, first_order=True).detach(), task))
        else:
            adapted = [self.adapt(task, first_order=True).detach() for task in tasks]
            self.prepare_queries(adapted, tasks)
            for a, task in zip(adapted, tasks):
                pre.append(self._eval_loss(xi, task))
                post.append(self._eval_loss(a, task))
        return {"pre_adapt_loss": sum(pre) / len(pre), "post_adapt_loss": sum(post) / len(post)}

    @property
    def weights_history(self) -> torch.Tensor:
        """``W`` of every iteration so far, shape ``(iterations, K)``."""
        K = self.config.num_tasks
        return torch.tensor([[m[f"W_{k}"] for k in range(K)] for m in self.history]).reshape(-1, K)

    def state_dict(self) -> dict[str, Any]:
        """ξ, meta-optimizer, meta-weights and moments, counters, history (and sampler state)."""
        state = {
            "module": copy.deepcopy(self.module.state_dict()),
            "meta_optimizer": copy.deepcopy(self.meta_optimizer.state_dict()),
            "meta_weights": self.meta_weights.state_dict(),
            "iteration": self.iteration,
            "history": copy.deepcopy(self.history),
        }
        if hasattr(self.task_sampler, "state_dict"):
            state["task_sampler"] = self.task_sampler.state_dict()
        return state

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` output exactly; the next :meth:`step` is then identical.

        Args:
            state_dict: as produced by :meth:`state_dict`.
        """
        for key in ("module", "meta_optimizer", "meta_weights", "iteration"):
            if key not in state_dict:
                raise KeyError(f"MetaTrainer state_dict is missing {key!r}")
        self.module.load_state_dict(state_dict["module"])
        self.meta_optimizer.load_state_dict(state_dict["meta_optimizer"])
        self.meta_weights.load_state_dict(state_dict["meta_weights"])
        self.iteration = int(state_dict["iteration"])
        self.history = copy.deepcopy(list(state_dict.get("history", [])))
        if "task_sampler" in state_dict and hasattr(self.task_sampler, "load_state_dict"):
            self.task_sampler.load_state_dict(state_dict["task_sampler"])
