"""The comparison of initializations on the test layouts: its arms, their shared learner, its report.

Five arms start a MADDPG learner on a test scenario and adapt it with the same budget and
protocol (:func:`uavswarm.meta.meta_test.meta_test`); they differ only in where the
initialization comes from:

* ``mw-maddpg`` — meta-trained with learned task weights (Algorithm 1);
* ``maml-maddpg`` — the same with uniform, fixed weights;
* ``maddpg`` — plain MADDPG on the training scenarios (train-1 + train-2);
* ``dr-maddpg`` — plain MADDPG on the ``random`` task distribution (a new layout per battle:
  domain randomization), for as many frames as the meta-training collects;
* ``scratch`` — no pre-training (a fresh random initialization).

:func:`with_learner` gives every arm the learner tables of one MADDPG recipe, and
:func:`learner_config` reads them back (the main job records them per arm; a test holds them
equal). :func:`compare` turns the per-seed results into per-arm means with Student-t 95 %
confidence intervals, frames and wall minutes to 50 % / 80 % success, and Welch's t-test of
MW-MADDPG against every other arm (:mod:`uavswarm.meta.stats`); :func:`comparison_markdown`
writes it as Markdown with the paper's Table 4 beside.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from uavswarm.meta.stats import mean_ci, welch_t_test

__all__ = [
    "ARMS",
    "ARM_TITLES",
    "LEARNER_TABLES",
    "THRESHOLDS",
    "learner_config",
    "with_learner",
    "first_reaching",
    "compare",
    "comparison_markdown",
]

ARMS = ("mw-maddpg", "maml-maddpg", "maddpg", "dr-maddpg", "scratch")
ARM_TITLES = {
    "mw-maddpg": "MW-MADDPG",
    "maml-maddpg": "MAML-MADDPG",
    "maddpg": "MADDPG (train-1 + train-2)",
    "dr-maddpg": "domain-randomized MADDPG",
    "scratch": "from scratch",
}
#: The recipe tables that make the learner: network, losses and optimisers, noise, replay.
LEARNER_TABLES = ("maddpg", "network", "exploration", "replay")
#: Success rates (percent) whose first crossing during adaptation is reported.
THRESHOLDS = (50.0, 80.0)


def learner_config(recipe: Any) -> dict[str, dict]:
    """The learner tables of a MADDPG or meta recipe as plain data (``{table: dict}``).

    Args:
        recipe: a :class:`~uavswarm.maddpg.config.RecipeConfig` or
            :class:`~uavswarm.meta.config.MetaRecipeConfig`.

    Examples:
        >>> from uavswarm.maddpg.config import RecipeConfig
        >>> sorted(learner_config(RecipeConfig()))
        ['exploration', 'maddpg', 'network', 'replay']
    """
    missing = [t for t in LEARNER_TABLES if not hasattr(recipe, t)]
    if missing:
        raise TypeError(f"{type(recipe).__name__} has no [{missing[0]}] table: not a MADDPG or meta recipe")
    return {t: getattr(recipe, t).to_dict() for t in LEARNER_TABLES}


def with_learner(recipe: Any, source: Any) -> Any:
    """``recipe`` with the learner tables (:data:`LEARNER_TABLES`) of ``source``; the rest unchanged.

    Args:
        recipe: the recipe to change (e.g. a meta recipe).
        source: the recipe whose learner every arm uses (e.g. the default MADDPG recipe).

    Examples:
        >>> from uavswarm.maddpg.config import RecipeConfig
        >>> from uavswarm.meta.config import MetaRecipeConfig
        >>> src = RecipeConfig.from_dict({"network": {"num_critics": 2}})
        >>> with_learner(MetaRecipeConfig(), src).network.num_critics
        2
    """
    learner_config(source)
    return recipe.replace(**{t: getattr(source, t) for t in LEARNER_TABLES})


def first_reaching(summary: Mapping[str, Any], success: float) -> tuple[int, float] | None:
    """``(adaptation frames, wall seconds)`` where a meta-test summary's curve first reaches ``success`` %.

    Args:
        summary: :meth:`MetaTestResult.summary` output (``curve``, ``wall_seconds``).
        success: the threshold in percent.

    Returns:
        the first point at or above the threshold, ``None`` if there is none.

    Examples:
        >>> s = {"curve": [(0, {"success_rate": (0.0, 0.0)}), (512, {"success_rate": (62.5, 48.0)})],
        ...      "wall_seconds": [0.0, 30.0]}
        >>> first_reaching(s, 50.0), first_reaching(s, 80.0)
        ((512, 30.0), None)
    """
    walls = summary.get("wall_seconds") or []
    for i, (frames, metrics) in enumerate(summary["curve"]):
        if metrics["success_rate"][0] >= success:
            return int(frames), float(walls[i]) if i < len(walls) else float("nan")
    return None


def _stat(values: Sequence[float]) -> dict[str, Any]:
    values = [float(v) for v in values]
    if not values:
        return {"n": 0, "mean": None, "ci95": None, "values": []}
    mean, half = mean_ci(values)
    return {"n": len(values), "mean": mean, "ci95": None if math.isnan(half) else half, "values": values}


def compare(units: Sequence[Mapping[str, Any]], scenarios: Sequence[str], *, reference: str = "mw-maddpg",
            arms: Sequence[str] = ARMS) -> dict[str, dict[str, dict[str, Any]]]:
    """Per test scenario and arm: the adaptation's outcome over seeds, with CIs and Welch's test.

    Args:
        units: per (arm, seed) results of the main job: ``{"method", "seed", "test": {scenario:
            MetaTestResult.summary()}}``.
        scenarios: the test scenarios to report.
        reference: the arm every other one is tested against (MW-MADDPG).
        arms: the arms, in report order (those without results are left out).

    Returns:
        ``{scenario: {arm: cell}}``; a cell has ``seeds``, ``success``, ``reward`` (after
        adaptation), ``cold_success``, ``cold_reward`` (before), each ``{"n", "mean", "ci95",
        "values"}``; per threshold ``"50"``/``"80"``: ``frames`` and ``minutes`` over the seeds that
        reached it and ``reached`` (their count); and for every arm but ``reference``
        ``welch_success`` / ``welch_reward``: ``{"t", "df", "p"}`` of Welch's two-sided test of
        the reference's seeds against this arm's (``None`` with fewer than two seeds in either).

    Examples:
        >>> unit = lambda m, s, v: {"method": m, "seed": s, "test": {"test-1": {
        ...     "curve": [(0, {"success_rate": (0.0, 0), "reward": (0.0, 0)}),
        ...               (64, {"success_rate": (v, 0), "reward": (v / 10, 0)})], "wall_seconds": [0, 6.0]}}}
        >>> units = [unit("mw-maddpg", 0, 90.0), unit("mw-maddpg", 1, 70.0), unit("scratch", 0, 0.0), unit("scratch", 1, 10.0)]
        >>> cell = compare(units, ["test-1"])["test-1"]
        >>> cell["mw-maddpg"]["success"]["mean"], cell["mw-maddpg"]["50"]["reached"], round(cell["scratch"]["welch_success"]["p"], 3)
        (80.0, 2, 0.045)
    """
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for scenario in scenarios:
        by_arm: dict[str, dict[str, Any]] = {}
        for arm in arms:
            runs = sorted((u for u in units if u["method"] == arm and scenario in u.get("test", {})),
                          key=lambda u: u["seed"])
            if not runs:
                continue
            tests = [u["test"][scenario] for u in runs]
            cell: dict[str, Any] = {"seeds": [u["seed"] for u in runs]}
            last = [t["curve"][-1][1] for t in tests]
            first = [t["curve"][0][1] for t in tests]
            cell["success"] = _stat([m["success_rate"][0] for m in last])
            cell["reward"] = _stat([m["reward"][0] for m in last])
            cell["cold_success"] = _stat([m["success_rate"][0] for m in first])
            cell["cold_reward"] = _stat([m["reward"][0] for m in first])
            cell["frames"] = _stat([t.get("frames", t["curve"][-1][0]) for t in tests])
            for threshold in THRESHOLDS:
                hits = [h for h in (first_reaching(t, threshold) for t in tests) if h is not None]
                cell[f"{threshold:.0f}"] = {"reached": len(hits), "of": len(tests),
                                             "frames": _stat([h[0] for h in hits]),
                                             "minutes": _stat([h[1] / 60.0 for h in hits])}
            by_arm[arm] = cell
        if reference in by_arm:
            ref = by_arm[reference]
            for arm, cell in by_arm.items():
                if arm == reference:
                    continue
                for metric in ("success", "reward"):
                    a, b = ref[metric]["values"], cell[metric]["values"]
                    if len(a) >= 2 and len(b) >= 2:
                        t, df, p = welch_t_test(a, b)
                        cell[f"welch_{metric}"] = {"t": t, "df": df, "p": p}
                    else:
                        cell[f"welch_{metric}"] = None
        out[scenario] = by_arm
    return out


def _ci(stat: Mapping[str, Any], digits: int = 1) -> str:
    if not stat or stat["mean"] is None:
        return "—"
    if stat["ci95"] is None:
        return f"{stat['mean']:.{digits}f}"
    return f"{stat['mean']:.{digits}f} ± {stat['ci95']:.{digits}f}"


def _reach(cell: Mapping[str, Any], key: str, scale: float = 1.0, digits: int = 0) -> str:
    r = cell[key] if key in cell else None
    if r is None or r["reached"] == 0:
        return f"not reached (0/{r['of'] if r else 0})"
    stat = r["frames"] if scale == 1.0 else r["minutes"]
    return f"{_ci(stat, digits)} ({r['reached']}/{r['of']})"


def _p(test: Mapping[str, float] | None) -> str:
    if test is None:
        return "—"
    return f"{test['p']:.3f}" if test["p"] >= 0.001 else "< 0.001"


def comparison_markdown(comparison: Mapping[str, Mapping[str, Mapping[str, Any]]],
                        paper: Mapping[str, Mapping[str, Mapping[str, tuple[float, float]]]] | None = None,
                        *, reference: str = "mw-maddpg") -> str:
    """The :func:`compare` result as Markdown tables, one per test scenario, the paper's Table 4 beside.

    Args:
        comparison: :func:`compare` output.
        paper: ``{arm: {scenario: {"success_rate": (mean, std), "reward": (mean, std)}}}`` (Table 4).
        reference: the arm the p-values test against.

    Examples:
        >>> # print(comparison_markdown(compare(units, ["test-1", "test-2"]), PAPER_TABLE4))
    """
    paper = paper or {}
    lines = [
        f"Mean ± 95 % confidence half-width over seeds (Student t, n − 1 degrees of freedom). "
        f"p: Welch's two-sided t-test (unequal variances) of {ARM_TITLES.get(reference, reference)}'s seeds "
        "against the arm's, on success and on reward after adaptation; the arms' runs are independent "
        "trainings, so seeds are not paired. Frames and minutes to 50 % / 80 %: the first evaluation of "
        "the noise-free policy at or above it, in adaptation frames (collected frames plus the policy "
        "gate's battles) and wall minutes of adaptation, over the seeds that reached it (k/n).",
    ]
    for scenario, by_arm in comparison.items():
        lines += ["", f"### {scenario}", "",
                  "| arm | seeds | success % | reward | cold-start success % | cold-start reward | "
                  "frames to 50 % | frames to 80 % | min to 50 % | min to 80 % | p (success) | p (reward) "
                  "| paper success % | paper reward |",
                  "|---|---|" + "---|" * 12]
        for arm, cell in by_arm.items():
            ref = paper.get(arm, {}).get(scenario)
            ps = f"{ref['success_rate'][0]:.2f} ± {ref['success_rate'][1]:.2f}" if ref else "—"
            pr = f"{ref['reward'][0]:.2f} ± {ref['reward'][1]:.2f}" if ref else "—"
            lines.append(
                f"| {ARM_TITLES.get(arm, arm)} | {len(cell['seeds'])} | {_ci(cell['success'])} | {_ci(cell['reward'], 2)} "
                f"| {_ci(cell['cold_success'])} | {_ci(cell['cold_reward'], 2)} | {_reach(cell, '50')} | {_reach(cell, '80')} "
                f"| {_reach(cell, '50', 60.0, 1)} | {_reach(cell, '80', 60.0, 1)} "
                f"| {'(reference)' if arm == reference else _p(cell.get('welch_success'))} "
                f"| {'(reference)' if arm == reference else _p(cell.get('welch_reward'))} | {ps} | {pr} |"
            )
        ordering = sorted((a for a in by_arm if by_arm[a]["success"]["mean"] is not None),
                          key=lambda a: -by_arm[a]["success"]["mean"])
        if ordering:
            text = f"{ARM_TITLES.get(ordering[0], ordering[0])} ({by_arm[ordering[0]]['success']['mean']:.1f} %)"
            for prev, a in zip(ordering, ordering[1:]):
                sign = ">" if by_arm[prev]["success"]["mean"] > by_arm[a]["success"]["mean"] else "="
                text += f" {sign} {ARM_TITLES.get(a, a)} ({by_arm[a]['success']['mean']:.1f} %)"
            lines += ["", f"Ordering by mean success after adaptation: {text}."]
            if reference in by_arm:
                better = [a for a in by_arm if a != reference and by_arm[a].get("welch_success")
                          and by_arm[a]["success"]["mean"] > by_arm[reference]["success"]["mean"]]
                beaten = [a for a in by_arm if a != reference and by_arm[a].get("welch_success")
                          and by_arm[a]["welch_success"]["p"] < 0.05
                          and by_arm[a]["success"]["mean"] < by_arm[reference]["success"]["mean"]]
                if better:
                    lines.append(f"{ARM_TITLES[reference]} does not beat: "
                                 + ", ".join(ARM_TITLES.get(a, a) for a in better) + " (higher mean success).")
                lines.append(f"{ARM_TITLES[reference]} is significantly better (p < 0.05) than: "
                             + (", ".join(ARM_TITLES.get(a, a) for a in beaten) if beaten else "none") + ".")
    return "\n".join(lines)
