"""Plot the learning benchmark: success rate against training minutes, one line per run.

Reads the runs that ``benchmarks/learning_maddpg.py`` writes (the Markdown table of ``--out``
or ``<out-dir>/<scenario>/seed<S>.md``, or the run's ``seed<S>.json``; one per seed or recipe)
and draws each run's success rate of the noise-free policy against training
minutes, with the random, charge and scripted baselines of the first run (or given ones) as
grey lines and, with ``--threshold``, a target level, so several seeds read at a glance.
``learning_maddpg.py`` draws its per-scenario plots with :func:`plot_reports`.

Run::

    python benchmarks/learning_maddpg.py --seeds 0 1 --jobs 2 --out-dir runs/learning
    python benchmarks/plot_learning.py runs/learning/train-1/seed*.json --threshold 80 \\
        --out runs/learning/success.png
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

__all__ = ["parse_report", "read_run", "plot_reports"]

_HEADER = re.compile(r"^# MADDPG learning on (?P<scenario>\S+) \(recipe `(?P<recipe>[^`]+)`, seed (?P<seed>-?\d+)\)")


def _mean(cell: str) -> float:
    """``"92.97 ± 25.57"`` → 92.97."""
    return float(cell.split("±")[0])


def parse_report(text: str) -> dict:
    """The numbers of one ``learning_maddpg.py`` report.

    Args:
        text: the Markdown the benchmark printed or wrote with ``--out``.

    Returns:
        ``{"scenario", "recipe", "seed", "baselines": {name: success %}, "minutes": [...],
        "frames": [...], "success": [...], "reward": [...]}`` (means; the lists in table order).

    Raises:
        ValueError: the text is not such a report (no header line or no training rows).

    Examples:
        >>> r = parse_report('''# MADDPG learning on train-1 (recipe `x.toml`, seed 3)
        ...
        ... | policy | success rate % | episode reward | ruin number |
        ... |---|---|---|---|
        ... | random | 0.00 ± 0.00 | -0.41 ± 0.75 | 0.01 ± 0.09 |
        ...
        ... | train minutes | frames | updates | battles | success rate % | episode reward | ruin number |
        ... |---|---|---|---|---|---|---|
        ... | 0.0 | 0 | 0 | 0 | 0.00 ± 0.00 | -0.06 ± 0.00 | 0.00 ± 0.00 |
        ... | 3.0 | 51200 | 1600 | 338 | 90.62 ± 29.15 | 12.38 ± 4.89 | 0.91 ± 0.29 |''')
        >>> r["seed"], r["baselines"], r["minutes"], r["success"]
        (3, {'random': 0.0}, [0.0, 3.0], [0.0, 90.62])
    """
    lines = text.splitlines()
    head = next((m for m in map(_HEADER.match, lines) if m), None)
    if head is None:
        raise ValueError("not a learning_maddpg.py report: no '# MADDPG learning on …' header line")
    out = {"scenario": head["scenario"], "recipe": head["recipe"], "seed": int(head["seed"]), "baselines": {},
           "minutes": [], "frames": [], "success": [], "reward": []}
    table = None
    for line in lines:
        if line.startswith("| policy |"):
            table = "baselines"
        elif line.startswith("| train minutes |"):
            table = "training"
        elif not line.startswith("|"):
            table = None
        elif table and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if table == "baselines":
                out["baselines"][cells[0]] = _mean(cells[1])
            else:
                out["minutes"].append(float(cells[0]))
                out["frames"].append(int(cells[1]))
                out["success"].append(_mean(cells[4]))
                out["reward"].append(_mean(cells[5]))
    if not out["minutes"]:
        raise ValueError("not a learning_maddpg.py report: no training table rows")
    return out


def read_run(path: str | Path) -> dict:
    """One run of ``learning_maddpg.py`` from its Markdown table or its JSON record.

    Args:
        path: a ``.md`` report (:func:`parse_report`) or a run's ``.json``.

    Returns:
        The :func:`parse_report` form: ``baselines`` as ``{name: success %}``; a JSON record
        keeps its other keys (``scheduled``, ``updates``, ``settings``, …).

    Raises:
        OSError: the file cannot be read.
        ValueError: it is neither such a report nor such a record.

    Examples:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "seed0.json"
        >>> _ = p.write_text('{"scenario": "train-1", "recipe": "x.toml", "seed": 0, "minutes": [0.0, 2.0], '
        ...                  '"frames": [0, 9], "success": [0.0, 50.0], "reward": [0.0, 1.0], '
        ...                  '"baselines": {"charge": {"success": 70.0, "reward": 3.0, "ruin_number": 1.0}}}')
        >>> read_run(p)["baselines"]
        {'charge': 70.0}
    """
    path = Path(path)
    text = path.read_text()
    if path.suffix != ".json":
        return parse_report(text)
    try:
        run = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"not a learning_maddpg.py record: {err}") from None
    if not isinstance(run, dict) or not all(k in run for k in ("seed", "minutes", "success", "baselines")):
        raise ValueError("not a learning_maddpg.py record: no seed, minutes, success or baselines")
    base = {k: v["success"] if isinstance(v, dict) else v for k, v in run["baselines"].items()}
    return {**run, "baselines": base}


def minutes_label(reports: list[dict]) -> str:
    """The x-axis label: which clock the runs' training minutes are (``settings["clock"]``, default wall).

    Args:
        reports: run records (:func:`read_run` / :func:`parse_report`).

    Examples:
        >>> minutes_label([{"settings": {"clock": "cpu"}}])
        "training minutes (each run's own CPU time, one CPU thread per run)"
        >>> minutes_label([{}])
        'training minutes (wall clock, one CPU thread per run)'
    """
    clocks = {r.get("settings", {}).get("clock", "wall") for r in reports}
    clock = "wall clock or CPU time (mixed runs)" if len(clocks) > 1 else (
        "each run's own CPU time" if clocks == {"cpu"} else "wall clock")
    return f"training minutes ({clock}, one CPU thread per run)"


def plot_reports(reports: list[dict], path: str | Path, *, title: str | None = None,
                 baselines: dict[str, float] | None = None, threshold: float | None = None) -> Path:
    """Draw the success curves of ``reports`` (from :func:`parse_report` or :func:`read_run`) into a PNG.

    Args:
        reports: parsed reports, one line each (labelled by seed).
        path: the PNG to write (its folder is created).
        title: the figure title (default: scenario and recipe of the first report).
        baselines: ``{name: success %}`` drawn as horizontal grey lines (default: the first
            report's).
        threshold: a success rate % drawn as a red dotted target line (default: none).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Examples:
        >>> r = {"scenario": "train-1", "recipe": "x.toml", "seed": 0, "baselines": {"random": 0.0},
        ...      "minutes": [0.0, 3.0], "frames": [0, 51200], "success": [0.0, 90.6], "reward": [0.0, 12.0]}
        >>> import tempfile, os
        >>> os.path.getsize(plot_reports([r], tempfile.mkdtemp() + "/s.png")) > 0
        True
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=110)
    for r in reports:
        ax.plot(r["minutes"], r["success"], marker="o", ms=3.5, lw=1.6, label=f"seed {r['seed']}")
    # greys, so that no baseline shares a colour with a run's line
    styles = {"scripted": ("#222", "--"), "charge": ("#666", ":"), "random": ("#aaa", "-.")}
    for name, value in (reports[0]["baselines"] if baselines is None else baselines).items():
        color, ls = styles.get(name, ("#555", "--"))
        ax.axhline(value, color=color, ls=ls, lw=1.2, label=f"{name} ({value:.0f} %)")
    if threshold is not None:
        ax.axhline(threshold, color="#c33", ls=(0, (1, 2)), lw=1.2, label=f"target {threshold:g} %")
    first = reports[0]
    ax.set_title(title or f"MADDPG on {first['scenario']}: recipe {first['recipe']}", fontsize=10)
    ax.set_xlabel(minutes_label(reports))
    ax.set_ylabel("success rate of the noise-free policy, %")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center right", ncol=1)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("reports", nargs="+", help="runs of learning_maddpg.py: Markdown tables (.md) or records (.json)")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--title", default=None, help="figure title (default: scenario and recipe)")
    p.add_argument("--threshold", type=float, default=None, help="draw a target success rate %% line (e.g. 80)")
    args = p.parse_args(argv)
    reports = []
    for name in args.reports:
        try:
            reports.append(read_run(name))
        except (OSError, ValueError) as err:
            raise SystemExit(f"error: {name}: {err}") from None
    print(plot_reports(reports, args.out, title=args.title, threshold=args.threshold))
    return 0


if __name__ == "__main__":
    sys.exit(main())
