"""Per-task meta-weights of MW-MADDPG (paper §4.2, eq. 19–20, Algorithm 1 lines 10–15).

The meta-objective of MW-MADDPG is the weighted sum ``Σ_k W_k L_k`` of the K post-adaptation
(query) losses, with normalized weights ``W_k = w_k / Σ_i w_i``. :class:`MetaWeights` owns the
raw weights ``w_k``, computes their gradient (eq. 20) from the K losses and moves them with the
Adam-like step of Algorithm 1, keeping them positive. It knows nothing of networks or
environments: it takes a vector of K losses and returns K normalized weights, so it serves the
meta-trainer (:mod:`uavswarm.meta.trainer`) and any other weighted multi-task objective. The
weights, their moments and ``t`` persist across steps (Algorithm 1's ``t`` counts the steps of
the whole meta-training), so weight k must always be stepped with the loss of the same task k;
``keys`` names those tasks, and a checkpoint of other tasks is refused.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import torch

from uavswarm.meta.config import MetaWeightsConfig

__all__ = ["MetaWeights", "weight_gradient"]


def weight_gradient(weights: torch.Tensor, losses: torch.Tensor) -> torch.Tensor:
    """Eq. 20: ``g_k = Σ_i w_i (L_k − L_i) / (Σ_i w_i)^2``, the gradient of eq. 19 w.r.t. ``w_k``.

    This is exactly ``∂(Σ_i W_i L_i)/∂w_k`` with ``W_i = w_i / Σ w``: the quotient rule gives
    ``L_k/S − Σ_i w_i L_i / S^2``, which is the last line of eq. 20. Because eq. 19 does not
    change when all ``w`` are scaled together, ``Σ_k w_k g_k = 0``: the step only shifts mass
    between tasks, away from the tasks whose loss is above the weighted mean.

    Args:
        weights: raw positive weights ``w``, shape ``(K,)``.
        losses: the K task losses ``L_k``, shape ``(K,)`` (treated as constants).

    Returns:
        ``g``, shape ``(K,)``, same dtype as ``weights``.

    Examples:
        >>> weight_gradient(torch.tensor([1.0, 1.0]), torch.tensor([3.0, 1.0]))
        tensor([ 0.5000, -0.5000])
    """
    losses = losses.to(weights)
    total = weights.sum()
    # (K, K) table of L_k − L_i, weighted by w_i along the last axis: eq. 20 literally.
    diff = losses.unsqueeze(-1) - losses.unsqueeze(-2)
    return (weights.unsqueeze(-2) * diff).sum(-1) / total.square()


class MetaWeights:
    """K positive task weights with eq. 20 gradients and an Adam-like step (Algorithm 1).

    One step, given the K (detached) query losses ``L``::

        g   = eq. 20 (w, L)
        m   = β1 m + (1 − β1) g            v = β2 v + (1 − β2) g²
        m̂   = m / (1 − β1^t)              v̂ = v / (1 − β2^t)      # standard bias correction
        w   = max(w − α m̂ / (√v̂ + ε), min_weight)
        W   = w / Σ w

    The paper writes the bias correction as ``m / (1 − β1)`` and ``v / (1 − β2)``, a typo for
    the ``t``-th powers of Adam (with ``1 − β`` the first steps would be ~10× and ~1000× too
    small and the correction would never fade); its text also uses ``m`` instead of ``m̂`` in the
    final update while Algorithm 1 line 14 uses ``m̂``. This class follows Adam: ``m̂``, ``(1 − β^t)``.
    Positivity: after each step the weights are clamped to ``min_weight`` (a projected gradient
    step). A parametrization such as ``w = exp(u)`` would change the gradient of eq. 20, so the
    clamp keeps the paper's update exact whenever it does not bind.

    With ``uniform=True`` (MAML) the weights stay equal to ``init`` forever and :meth:`step`
    only returns ``W = 1/K``.

    Args:
        num_weights: K, the number of tasks (trajectories) per meta-iteration.
        config: a :class:`MetaWeightsConfig` (defaults: Table 3).
        device: where the weights live.
        dtype: their dtype (float64 by default: weights move by ~``lr`` per step).
        keys: the identity of each of the K tasks (e.g. scenario names), ``None`` for
            anonymous slots; kept in :meth:`state_dict`, and :meth:`load_state_dict` refuses
            the weights of other tasks.
        **overrides: fields of ``config`` to replace, e.g. ``lr=0.01``.

    Examples:
        >>> mw = MetaWeights(2, init=1.0, lr=0.1, keys=["train-1", "train-2"])
        >>> W = mw.step(torch.tensor([2.0, 1.0]))   # task 0 is worse: its weight drops
        >>> [round(x, 4) for x in W.tolist()]
        [0.45, 0.55]
        >>> mw2 = MetaWeights(2, init=1.0, lr=0.1, keys=["train-1", "train-2"]); mw2.load_state_dict(mw.state_dict())
        >>> torch.equal(mw2.step(torch.tensor([2.0, 1.0])), mw.step(torch.tensor([2.0, 1.0])))
        True
        >>> MetaWeights(2, keys=["test-1", "test-2"]).load_state_dict(mw.state_dict())
        Traceback (most recent call last):
        ...
        ValueError: MetaWeights state_dict holds the weights of tasks ['train-1', 'train-2'], not of ['test-1', 'test-2']
    """

    def __init__(
        self,
        num_weights: int,
        config: MetaWeightsConfig | None = None,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float64,
        keys: Sequence[str] | None = None,
        **overrides: Any,
    ) -> None:
        if isinstance(num_weights, bool) or not isinstance(num_weights, int) or num_weights < 1:
            raise ValueError(f"num_weights={num_weights!r} must be an int >= 1")
        if keys is not None:
            keys = [str(k) for k in keys]
            if len(keys) != num_weights or len(set(keys)) != num_weights:
                raise ValueError(f"keys={keys!r} must name each of the {num_weights} tasks once")
        self.keys: list[str] | None = keys
        config = config if config is not None else MetaWeightsConfig()
        if overrides:
            config = config.replace(**overrides)
        self.config = config
        self.num_weights = num_weights
        self._w = torch.full((num_weights,), config.init, device=device, dtype=dtype)
        self._exp_avg = torch.zeros_like(self._w)
        self._exp_avg_sq = torch.zeros_like(self._w)
        self._step = 0
        self.last_gradient: torch.Tensor | None = None

    @property
    def uniform(self) -> bool:
        """Whether the weights are fixed and equal (MAML)."""
        return self.config.uniform

    @property
    def step_count(self) -> int:
        """``t``, the number of Adam-like steps taken so far."""
        return self._step

    @property
    def weights(self) -> torch.Tensor:
        """The raw weights ``w``, shape ``(K,)`` (a copy)."""
        return self._w.clone()

    @property
    def moments(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The first and second moments ``(m, v)``, shape ``(K,)`` each (copies)."""
        return self._exp_avg.clone(), self._exp_avg_sq.clone()

    def normalized(self) -> torch.Tensor:
        """``W = w / Σ w``, shape ``(K,)``, summing to one (eq. 19)."""
        return self._w / self._w.sum()

    def _check_losses(self, losses: torch.Tensor) -> torch.Tensor:
        losses = torch.as_tensor(losses).detach()
        if losses.shape != (self.num_weights,):
            raise ValueError(
                f"losses must have shape ({self.num_weights},), one per task, got {tuple(losses.shape)}"
            )
        if not torch.isfinite(losses).all():
            raise ValueError(f"losses must be finite, got {losses.tolist()}")
        return losses.to(self._w)

    def gradient(self, losses: torch.Tensor) -> torch.Tensor:
        """Eq. 20 at the current weights; see :func:`weight_gradient`.

        Args:
            losses: the K task losses, shape ``(K,)`` (detached here).
        """
        return weight_gradient(self._w, self._check_losses(losses))

    @torch.no_grad()
    def step(self, losses: torch.Tensor) -> torch.Tensor:
        """Move the weights one Adam-like step on eq. 19 and return the new ``W``.

        Args:
            losses: the K (query) losses of this meta-iteration, shape ``(K,)``.

        Returns:
            the normalized weights ``W`` after the step, shape ``(K,)``.
        """
        losses = self._check_losses(losses)
        grad = weight_gradient(self._w, losses)
        self.last_gradient = grad
        if self.uniform:
            return self.normalized()
        cfg = self.config
        self._step += 1
        t = self._step
        self._exp_avg.mul_(cfg.beta1).add_(grad, alpha=1.0 - cfg.beta1)
        self._exp_avg_sq.mul_(cfg.beta2).addcmul_(grad, grad, value=1.0 - cfg.beta2)
        m_hat = self._exp_avg / (1.0 - cfg.beta1**t)
        v_hat = self._exp_avg_sq / (1.0 - cfg.beta2**t)
        self._w.sub_(cfg.lr * m_hat / (v_hat.sqrt() + cfg.eps)).clamp_(min=cfg.min_weight)
        return self.normalized()

    def state_dict(self) -> dict[str, Any]:
        """Weights, moments, step count (copies) and task keys, enough to continue exactly."""
        state = {
            "weights": self._w.clone(),
            "exp_avg": self._exp_avg.clone(),
            "exp_avg_sq": self._exp_avg_sq.clone(),
            "step": self._step,
        }
        if self.keys is not None:
            state["keys"] = list(self.keys)
        return state

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` output; shapes must match ``num_weights``.

        Args:
            state_dict: a mapping with ``weights``, ``exp_avg``, ``exp_avg_sq`` and ``step``
                (and ``keys``: when both it and this instance name their tasks, they must agree).
        """
        missing = [k for k in ("weights", "exp_avg", "exp_avg_sq", "step") if k not in state_dict]
        if missing:
            raise KeyError(f"MetaWeights state_dict is missing {missing[0]!r}")
        saved_keys = state_dict.get("keys")
        if saved_keys is not None and self.keys is not None and list(saved_keys) != self.keys:
            raise ValueError(
                f"MetaWeights state_dict holds the weights of tasks {list(saved_keys)!r}, not of {self.keys!r}"
            )
        for key in ("weights", "exp_avg", "exp_avg_sq"):
            value = torch.as_tensor(state_dict[key])
            if value.shape != (self.num_weights,):
                raise ValueError(
                    f"MetaWeights state_dict[{key!r}] has shape {tuple(value.shape)}, "
                    f"expected ({self.num_weights},)"
                )
        self._w = torch.as_tensor(state_dict["weights"]).to(self._w).clone()
        self._exp_avg = torch.as_tensor(state_dict["exp_avg"]).to(self._w).clone()
        self._exp_avg_sq = torch.as_tensor(state_dict["exp_avg_sq"]).to(self._w).clone()
        self._step = int(state_dict["step"])

    def to(self, device: torch.device | str) -> "MetaWeights":
        """Move weights and moments to ``device`` (in place); returns ``self``."""
        self._w = self._w.to(device)
        self._exp_avg = self._exp_avg.to(device)
        self._exp_avg_sq = self._exp_avg_sq.to(device)
        return self

    def __repr__(self) -> str:
        names = self.keys or [str(k) for k in range(self.num_weights)]
        W = ", ".join(f"{n}: {x:.4f}" for n, x in zip(names, self.normalized().tolist()))
        mode = "uniform" if self.uniform else f"lr={self.config.lr}, init={self.config.init}"
        return f"MetaWeights(K={self.num_weights}, {mode}, t={self._step}, W={{{W}}})"
