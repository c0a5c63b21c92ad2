"""benchmarks/env_throughput.py runs end to end at a tiny budget and refuses bad settings."""

import pytest

from tests.scripts import load_script


def test_tiny_run_prints_its_table(capsys):
    bench = load_script("benchmarks/env_throughput.py")
    rows = bench.main(["--batches", "1", "3", "--seconds", "0.01", "--min-steps", "2", "--repeats", "1",
                       "--no-vmas", "--no-retain-memory"])
    assert [r["batch"] for r in rows] == [1, 3]
    assert all(r["ours"] > 0 and r["pure"] > 0 for r in rows)
    out = capsys.readouterr().out
    assert "retain_freed_memory: not called" in out
    assert out.count("\n| 3 |") == 1 and "| battles | SwarmEnv (TorchRL) |" in out


@pytest.mark.parametrize("argv", [["--batches", "0"], ["--clock", "gpu"], ["--repeats", "0"]])
def test_bad_settings_stop_before_work(argv, capsys):
    bench = load_script("benchmarks/env_throughput.py")
    with pytest.raises(SystemExit) as err:
        bench.main(argv + ["--no-vmas"])
    assert err.value.code == 2
    assert "error:" in capsys.readouterr().err
