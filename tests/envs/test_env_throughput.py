"""benchmarks/env_throughput.py runs end to end at a tiny budget and refuses bad settings."""

import pytest

from tests.scripts import load_script


def test_tiny_run_prints_its_table(capsys):
    bench = load_script("benchmarks/env_throughput.py")
    rows = bench.main(["--batches", "1", "3", "--seconds", "0.01", "--min-steps", "2", "--repeats", "1",
                       "--no-vmas", "--no-retain-memory"])
    assert [r["batch"] for r in rows] == [1, 3]
    assert all(r["ours"] > 0 and r["pure"] > 0 and r["checks_us"] > 0 for r in rows)
    out = capsys.readouterr().out
    assert "retain_freed_memory: not called" in out
    assert "observations: C kernel" in out or "observations: PyTorch (C kernel not built" in out
    assert out.count("\n| 3 |") == 1 and "| battles | SwarmEnv (TorchRL) |" in out and "| checks (µs/step) |" in out


def test_rounds_interleave_the_loops_in_alternating_order():
    bench = load_script("benchmarks/env_throughput.py")
    calls = []
    loops = {name: (lambda name=name: calls.append(name)) for name in ("ours", "pure", "vmas")}
    cfg = bench.ThroughputConfig(seconds=1e-9, min_steps=2, repeats=3)
    rates = bench.time_interleaved(loops, cfg)
    assert {k: len(v) for k, v in rates.items()} == {"ours": 3, "pure": 3, "vmas": 3}
    assert all(r > 0 for v in rates.values() for r in v)
    warmup, timed = calls[:9], calls[9:]
    assert warmup == ["ours"] * 3 + ["pure"] * 3 + ["vmas"] * 3
    blocks = [timed[i] for i in range(0, len(timed), 2)]  # each block is min_steps = 2 calls
    assert timed == [name for name in blocks for _ in range(2)]
    assert blocks == ["ours", "pure", "vmas", "vmas", "pure", "ours", "ours", "pure", "vmas"]


def test_ratio_is_the_median_of_the_rounds():
    bench = load_script("benchmarks/env_throughput.py")
    assert bench.round_ratios([1.0, 4.0, 3.0, 2.0], [2.0, 2.0, 2.0, 2.0]) == (1.25, 0.5, 2.0)
    with pytest.raises(ValueError, match="same positive number of rounds"):
        bench.round_ratios([1.0], [1.0, 2.0])


@pytest.mark.parametrize("argv", [["--batches", "0"], ["--clock", "gpu"], ["--repeats", "0"]])
def test_bad_settings_stop_before_work(argv, capsys):
    bench = load_script("benchmarks/env_throughput.py")
    with pytest.raises(SystemExit) as err:
        bench.main(argv + ["--no-vmas"])
    assert err.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_header_names_the_observation_path(monkeypatch):
    bench = load_script("benchmarks/env_throughput.py")
    assert bench._observation_path("meta") == "PyTorch"
    monkeypatch.setenv("UAVSWARM_NATIVE", "0")
    assert bench._observation_path("cpu") == "PyTorch (UAVSWARM_NATIVE=0)"
