"""benchmarks/learning_maddpg.py end to end at a tiny budget, and benchmarks/plot_learning.py
reading its report (Markdown table or JSON record) back and drawing it."""

from __future__ import annotations

import pytest

from tests.scripts import ROOT, load_script


def test_learning_report_parses_and_plots(tmp_path, capsys):
    bench = load_script("benchmarks/learning_maddpg.py")
    plot = load_script("benchmarks/plot_learning.py")
    report = tmp_path / "seed3.md"
    out_dir = tmp_path / "bench"
    assert bench.main(["--recipe", str(ROOT / "recipes" / "maddpg_smoke.toml"), "--minutes", "0.01",
                       "--eval-every", "0.005", "--battles", "2", "--seed", "3", "--out", str(report),
                       "--out-dir", str(out_dir)]) == 0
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

    # the same run under --out-dir: its table, its JSON record (the table's numbers unrounded,
    # each evaluation at or after its scheduled minute) and the one-seed summary with its plot
    assert (out_dir / "train-1" / "seed3.md").read_text() == report.read_text()
    record = plot.read_run(out_dir / "train-1" / "seed3.json")
    assert record["complete"] and record["frames"] == parsed["frames"] and record["success"] == parsed["success"]
    assert record["baselines"] == parsed["baselines"]
    assert [round(m, 1) for m in record["minutes"]] == parsed["minutes"]
    assert all(s <= m + 1e-9 for s, m in zip(record["scheduled"], record["minutes"]))
    assert record["scheduled"][-1] == 0.01 and record["updates"][-1] > 0
    summary = (out_dir / "summary.md").read_text()
    assert "## train-1 (1 seed)" in summary and "learning_train-1.png" in summary
    assert (out_dir / "learning_train-1.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    png = tmp_path / "plots" / "from_json.png"
    assert plot.main([str(out_dir / "train-1" / "seed3.json"), "--threshold", "80", "--out", str(png)]) == 0
    assert png.stat().st_size > 0


def test_plot_refuses_a_file_that_is_not_a_report(tmp_path):
    plot = load_script("benchmarks/plot_learning.py")
    bad = tmp_path / "notes.md"
    bad.write_text("# something else\n| a | b |\n")
    with pytest.raises(SystemExit, match="notes.md: not a learning_maddpg.py report"):
        plot.main([str(bad), "--out", str(tmp_path / "x.png")])
    with pytest.raises(ValueError, match="no training table rows"):
        plot.parse_report("# MADDPG learning on train-1 (recipe `x.toml`, seed 0)\n")
    bad_json = tmp_path / "seed0.json"
    bad_json.write_text('{"seed": 0}')
    with pytest.raises(SystemExit, match="seed0.json: not a learning_maddpg.py record"):
        plot.main([str(bad_json), "--out", str(tmp_path / "x.png")])


def test_the_minutes_axis_names_the_runs_clock():
    plot = load_script("benchmarks/plot_learning.py")
    assert "each run's own CPU time" in plot.minutes_label([{"settings": {"clock": "cpu"}}] * 2)
    assert "wall clock," in plot.minutes_label([{"settings": {"clock": "wall"}}, {}])
    assert "mixed" in plot.minutes_label([{"settings": {"clock": "cpu"}}, {"settings": {"clock": "wall"}}])
