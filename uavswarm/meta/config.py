"""Configs of the meta-learning layer (paper §4.2, Table 3), on the :mod:`uavswarm.config` mechanism.

:class:`MetaWeightsConfig` holds the Adam-like meta-weight hyperparameters of eq. 20 and
Algorithm 1 (lines 11–15); :class:`MetaTrainerConfig` holds the rest of Algorithm 1 (task batch,
inner loop, meta step) and nests a :class:`MetaWeightsConfig` under ``weights`` so a recipe's
``[meta]`` / ``[meta.weights]`` TOML tables map straight onto it. Defaults are Table 3's numbers
where the paper gives one; the others are documented in ``docs/meta.md``.
"""

from __future__ import annotations

import dataclasses
from uavswarm.config import Config, ConfigError, check_choice, check_range

__all__ = ["MetaWeightsConfig", "MetaTrainerConfig"]


@dataclasses.dataclass
class MetaWeightsConfig(Config):
    """Hyperparameters of the per-task meta-weights ``w_k`` (eq. 19–20, Algorithm 1 lines 11–15).

    Args:
        lr: weight learning rate α (Table 3: 0.001).
        beta1: decay of the first moment (Table 3: 0.9).
        beta2: decay of the second moment (Table 3: 0.999).
        eps: fuzz factor ε of the step denominator (§4.2: 1e-8).
        init: initial value of every raw weight ``w_k`` (only ratios matter: ``W = w / Σw``).
        min_weight: floor that keeps every ``w_k`` positive; applied after each step
            (projected gradient step onto ``w_k >= min_weight``). Must be below ``init``.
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
    init: float = 1.0
    min_weight: float = 1e-3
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
