"""benchmarks/train_throughput.py runs end to end at a tiny budget and refuses bad settings."""

import pytest

from tests.scripts import load_script


def test_tiny_run_prints_both_tables(capsys):
    bench = load_script("benchmarks/train_throughput.py")
    assert bench.main(["--iterations", "1", "--num-envs", "4", "--frames-per-batch", "64", "--updates", "2",
                       "--minibatches", "8", "--clock", "cpu"]) == 0
    out = capsys.readouterr().out
    for row in ("| TorchRL tutorial MADDPG (uniform) |", "| ours, default recipe (fused) |",
                "| ours, default recipe (reference path) |", "| ours, paper recipe (fused) |",
                "| ours, paper recipe (reference path) |", "| 8 |"):
        assert out.count(row) == 1, row
    assert "cpu clock" in out and "ratio vs TorchRL (update)" in out


def test_interleaved_medians_and_bad_settings():
    bench = load_script("benchmarks/train_throughput.py")
    calls = []

    class Loop:
        def __init__(self, name):
            self.name = name

        def collect(self):
            calls.append(("collect", self.name))
            return 10

        def train(self, steps):
            calls.append(("train", self.name, steps))

    rows = bench.run_interleaved({"a": Loop("a"), "b": Loop("b")}, iterations=2, steps=5, chunk=2)
    # per round: both collect, then the 5 updates in turns of 2, 2 and 1
    assert calls[:8] == [("collect", "a"), ("collect", "b"), ("train", "a", 2), ("train", "b", 2),
                         ("train", "a", 2), ("train", "b", 2), ("train", "a", 1), ("train", "b", 1)]
    assert len(calls) == (2 + 2) * 8 and set(rows) == {"a", "b"} and rows["a"][0] == 10
    for bad in (["--iterations", "0"], ["--minibatches", "0"], ["--updates", "0"], ["--clock", "gpu"], ["--chunk", "0"]):
        with pytest.raises(SystemExit):
            bench.main(bad)
