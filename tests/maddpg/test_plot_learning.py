"""benchmarks/learning_maddpg.py end to end at a tiny budget, and benchmarks/plot_learning.py
reading its report back and drawing it."""

from __future__ import annotations

import pytest

from tests.scripts import ROOT, load_script


def test_learning_report_parses_and_plots(tmp_path, capsys):
    bench = load_script("benchmarks/learning_maddpg.py")
    plot = load_script("benchmarks/plot_learning.py")
    report = tmp_path / "seed3.md"
    assert bench.main(["--recipe", str(ROOT / "recipes" / "maddpg_smoke.toml"), "--minutes", "0.01",
                       "--eval-every", "0.005", "--battles", "2", "--seed", "3", "--out", str(report)]) == 0
    printed = capsys.readouterr().out
    parsed = plot.parse_report(report.read_text())
    assert parsed["seed"] == 3 and parsed["scenario"] == "train-1" and parsed["recipe"] == "maddpg_smoke.toml"
    assert set(parsed["baselines"]) == {"random", "charge", "scripted"}
    assert parsed["minutes"][0] == 0.0 and parsed["frames"][0] == 0 and len(parsed["minutes"]) >= 2
    assert parsed["frames"] == sorted(parsed["frames"]) and parsed["frames"][-1] > 0
    assert all(0.0 <= s <= 100.0 for s in parsed["success"])
    # each training row of the printed table is in the parsed lists
    rows = [line for line in printed.splitlines() if line.startswith("| ") and line.split("|")[2].strip().isdigit()]
    assert [float(r.split("|")[1]) for r in rows][: len(parsed["minutes"])] == parsed["minutes"]

    png = tmp_path / "plots" / "success.png"
    assert plot.main([str(report), str(report), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_refuses_a_file_that_is_not_a_report(tmp_path):
    plot = load_script("benchmarks/plot_learning.py")
    bad = tmp_path / "notes.md"
    bad.write_text("# something else\n| a | b |\n")
    with pytest.raises(SystemExit, match="notes.md: not a learning_maddpg.py report"):
        plot.main([str(bad), "--out", str(tmp_path / "x.png")])
    with pytest.raises(ValueError, match="no training table rows"):
        plot.parse_report("# MADDPG learning on train-1 (recipe `x.toml`, seed 0)\n")
