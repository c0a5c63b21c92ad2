"""Figures of the meta-learning experiments: task weights over time, reward / success curves.

The last step of the data flow: the meta-trainer's ``weights_history`` (``W_k`` per meta step,
what eq. 20 does to the task weighting) and the meta-test curves (Table 4 metrics against
adaptation frames on the test scenarios, the paper's Fig. 6–7) become PNG files. Matplotlib's
``Agg`` backend is used, so no display is needed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import torch

__all__ = ["plot_weights", "plot_curves", "std_band"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: str | Path) -> Path:
    """Lay out ``fig``, write it to ``path`` (creating the folder), close it; returns the path."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_weights(
    weights: torch.Tensor | Sequence[Sequence[float]] | Mapping[str, torch.Tensor | Sequence[Sequence[float]]],
    path: str | Path,
    *,
    title: str = "",
    labels: Sequence[str] | None = None,
) -> Path:
    """Plot the normalized task weights ``W_k`` against the meta step; one line per task k.

    Args:
        weights: ``(meta_steps, K)`` (``MetaTrainer.weights_history``), or a mapping
            ``{panel title: (meta_steps, K)}`` (e.g. one entry per seed), drawn side by side
            on a shared ``W`` axis.
        path: the PNG to write.
        title: figure title.
        labels: the K task names (e.g. ``MetaMADDPGTrainer.task_names``), shown in the legend.

    Returns:
        the path written.

    Examples:
        >>> import tempfile, os
        >>> folder = tempfile.mkdtemp()
        >>> p = plot_weights(torch.tensor([[0.5, 0.5], [0.45, 0.55]]), os.path.join(folder, "w.png"),
        ...                  labels=["train-1", "train-2"])
        >>> p.suffix
        '.png'
        >>> p = plot_weights({"seed 0": [[0.45, 0.55]], "seed 1": [[0.52, 0.48], [0.6, 0.4]]},
        ...                  os.path.join(folder, "seeds.png"))
    """
    panels = dict(weights) if isinstance(weights, Mapping) else {"": weights}
    if not panels:
        raise ValueError("weights is an empty mapping: nothing to plot")
    panels = {name: torch.as_tensor(W, dtype=torch.float64) for name, W in panels.items()}
    for name, W in panels.items():
        if W.ndim != 2 or W.shape[0] == 0:
            where = f"weights[{name!r}]" if name else "weights"
            raise ValueError(f"{where} must have shape (meta_steps, K) with at least one step, got {tuple(W.shape)}")
    K = {W.shape[1] for W in panels.values()}
    if len(K) != 1:
        raise ValueError(f"every panel must have the same number of task weights, got {sorted(K)}")
    K = K.pop()
    if labels is not None and len(labels) != K:
        raise ValueError(f"labels has {len(labels)} names for {K} task weights")
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(7 if len(panels) == 1 else 4.5 * len(panels), 3.5),
                             dpi=100, sharey=True, squeeze=False)
    for ax, (name, W) in zip(axes[0], panels.items()):
        steps = torch.arange(1, W.shape[0] + 1)
        for k in range(K):
            line = f"$W_{k}$" if labels is None else f"$W_{k}$ ({labels[k]})"
            ax.plot(steps.numpy(), W[:, k].numpy(), label=line, lw=1.2, marker="o" if W.shape[0] <= 40 else None, ms=3)
        ax.axhline(1.0 / K, color="grey", lw=0.8, ls="--", label="uniform (MAML)")
        ax.set_xlabel("meta step")
        if name:
            ax.set_title(name, fontsize=9)
    axes[0][0].set_ylabel("normalized task weight $W_k$")
    axes[0][0].legend(loc="best", fontsize=8)
    fig.suptitle(title or "MW-MADDPG task weights (eq. 19-20)", fontsize=11)
    return _save(plt, fig, path)


def std_band(mean: torch.Tensor, std: torch.Tensor, bounds: tuple[float, float] | None = None):
    """``(mean − std, mean + std)``, clipped to ``bounds`` when given.

    Args:
        mean, std: per-point mean and std over seeds.
        bounds: ``(low, high)`` range of the metric, or ``None``.

    Examples:
        >>> import torch
        >>> [b.tolist() for b in std_band(torch.tensor([10.0, 90.0]), torch.tensor([20.0, 20.0]), (0, 100))]
        [[0.0, 70.0], [30.0, 100.0]]
    """
    low, high = mean - std, mean + std
    if bounds is not None:
        low, high = low.clamp(min=bounds[0]), high.clamp(max=bounds[1])
    return low, high


def plot_curves(
    curves: Mapping[str, Mapping[str, Sequence[tuple[float, float]]]],
    path: str | Path,
    *,
    ylabel: str,
    title: str = "",
    bounds: tuple[float, float] | None = None,
    band: str = "std",
) -> Path:
    """One panel per scenario, one line per method: mean and a band over seeds against frames.

    Args:
        curves: ``{scenario: {method: [(frames, value), ...] per seed, as a list of such lists}}``
            — i.e. ``curves[scenario][method]`` is a list (seeds) of lists of ``(frames, value)``
            points; seeds are aligned by position.
        path: the PNG to write.
        ylabel: the metric's label.
        title: figure title.
        bounds: ``(low, high)`` the metric cannot leave (e.g. ``(0, 100)`` for a success
            rate); the band is clipped to it.
        band: ``"std"`` (mean ± the population std over seeds) or ``"ci"`` (the Student-t 95 %
            confidence interval of the mean, :func:`uavswarm.meta.stats.mean_ci`).

    Returns:
        the path written.

    Examples:
        >>> import tempfile, os
        >>> c = {"test-1": {"mw-maddpg": [[(0, 1.0), (100, 2.0)], [(0, 0.5), (100, 2.5)]]}}
        >>> plot_curves(c, os.path.join(tempfile.mkdtemp(), "r.png"), ylabel="reward").name
        'r.png'
    """
    if not curves:
        raise ValueError("no curves to plot")
    if band not in ("std", "ci"):
        raise ValueError(f"band={band!r} is not one of 'std', 'ci'")
    plt = _pyplot()
    scenarios = list(curves)
    fig, axes = plt.subplots(1, len(scenarios), figsize=(5.5 * len(scenarios), 3.8), dpi=100, squeeze=False)
    for ax, scenario in zip(axes[0], scenarios):
        for method, runs in curves[scenario].items():
            runs = [r for r in runs if r]
            if not runs:
                continue
            n = min(len(r) for r in runs)
            # seeds aligned by position; their frames may differ by a gate evaluation: the mean frame
            x = torch.tensor([[p[0] for p in r[:n]] for r in runs], dtype=torch.float64).mean(0)
            y = torch.tensor([[p[1] for p in r[:n]] for r in runs], dtype=torch.float64)  # (seeds, n)
            mean = y.mean(0)
            if band == "ci" and y.shape[0] > 1:
                from uavswarm.meta.stats import t_ppf

                std = t_ppf(0.975, y.shape[0] - 1) * y.std(0, unbiased=True) / y.shape[0] ** 0.5
            else:
                std = y.std(0, unbiased=False)
            line = ax.plot(x.numpy(), mean.numpy(), marker="o", ms=3, label=method)[0]
            if y.shape[0] > 1:
                low, high = std_band(mean, std, bounds)
                ax.fill_between(x.numpy(), low.numpy(), high.numpy(), color=line.get_color(), alpha=0.2)
        ax.set_title(scenario)
        ax.set_xlabel("adaptation frames on the test scenario")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(plt, fig, path)
