"""benchmarks/gpu_check.py on the CPU: it skips cleanly without CUDA, refuses bad settings, its
comparison helpers accept what agrees and reject what does not, and a tiny CPU-against-CPU
run passes every check (the GPU run itself needs a GPU and is not part of the suite)."""

from __future__ import annotations

import doctest
import json
import math

import pytest
import torch

from tests.scripts import load_script

pytest.importorskip("scipy")  # the two-sample tests (in the dev extra)


@pytest.fixture(scope="module")
def gpu_check():
    return load_script("benchmarks/gpu_check.py")


def test_without_cuda_it_says_skipped_and_exits_0(gpu_check, monkeypatch, capsys):
    """No CUDA: one 'skipped: no CUDA' line, exit status 0, and no check runs."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)

    def must_not_run(cfg):
        raise AssertionError("a check ran without CUDA")

    monkeypatch.setattr(gpu_check, "CHECKS", {name: must_not_run for name in gpu_check.CHECKS})
    monkeypatch.setattr(gpu_check, "measure_throughput", must_not_run)
    assert gpu_check.main([]) == 0
    assert gpu_check.main(["--device", "cuda:1", "--only", "env"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == ["skipped: no CUDA (torch.cuda.is_available() is False); nothing was checked"] * 2


@pytest.mark.parametrize("argv, message", [
    (["--battles", "1"], "battles=1 is out of range: must be >= 2"),
    (["--alpha", "0"], "alpha=0.0 is out of range: must be > 0.0"),
    (["--device", "gpu"], "device='gpu' is not a torch device"),
    (["--throughput-battles", "0"], "throughput_battles=0 is out of range: must be >= 1"),
    (["--only", "envs"], "invalid choice: 'envs'"),
])
def test_bad_settings_are_a_usage_error(gpu_check, capsys, argv, message):
    with pytest.raises(SystemExit) as exit_:
        gpu_check.parse_config(argv)
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


def test_sections_follow_only_skip_and_an_empty_throughput_list(gpu_check):
    cfg, _ = gpu_check.parse_config(["--only", "env", "meta", "throughput", "--skip", "meta"])
    assert cfg.sections == ("env", "throughput")
    cfg, _ = gpu_check.parse_config(["--throughput-battles"])
    assert cfg.sections == gpu_check.SECTIONS[:-1]  # every check but the throughput
    cfg, args = gpu_check.parse_config(["--device", "cpu", "--reference", "cpu", "--json", "out.json"])
    assert (cfg.device, cfg.reference, cfg.throughput_battles, args.json) == ("cpu", "cpu", (4096, 65536), "out.json")


def test_bitwise_equal_is_about_bits(gpu_check):
    """Signed zeros differ, NaNs of one payload agree, dtype and shape must match."""
    eq = gpu_check.bitwise_equal
    x = torch.tensor([1.0, float("nan"), -0.0])
    assert eq(x, x.clone())
    assert not eq(torch.tensor([0.0]), torch.tensor([-0.0]))
    assert not eq(x, x.double()) and not eq(x, x[:2])
    assert not eq(torch.tensor([1.0]), torch.tensor([1.0]).nextafter(torch.tensor([2.0])))
    assert eq(torch.tensor([1, 2]), torch.tensor([1, 2])) and not eq(torch.tensor([1, 2]), torch.tensor([1, 3]))


def test_rows_out_of_tolerance_flags_the_rows_that_differ(gpu_check):
    """A battle is out when any float leaf is off by more than rtol/atol or any exact leaf differs;
    NaN matches NaN; the worst error is taken over the rows within tolerance."""
    ref = {"pos": torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, float("nan")], [7.0, 8.0]]),
           "alive": torch.tensor([[True], [True], [False], [True]])}
    other = {"pos": torch.tensor([[1.0, 2.0 + 1e-5], [3.0, 4.1], [5.0, float("nan")], [7.0, 8.0]]),
             "alive": torch.tensor([[True], [True], [False], [False]])}
    out, worst = gpu_check.rows_out_of_tolerance(ref, other, rtol=1e-5, atol=1e-5)
    assert out.tolist() == [False, True, False, True]
    assert 0.3 < worst["pos"] < 1.0 and worst["alive"] == 0.0
    with pytest.raises(ValueError, match="different leaves"):
        gpu_check.rows_out_of_tolerance(ref, {"pos": other["pos"]})
    err = gpu_check.normalized_error(torch.tensor([math.inf, 1.0]), torch.tensor([math.inf, math.nan]), 1e-5, 1e-5)
    assert err.tolist() == [0.0, math.inf]


def test_compare_samples_accepts_one_distribution_and_rejects_a_shift(gpu_check):
    """Two samples of one distribution pass; a shift of a fifth of a std, another outcome rate or
    another spread fail; a rounding-sized offset of a near-constant passes even though KS rejects it."""
    g = torch.Generator().manual_seed(1)
    n = 4000
    same = gpu_check.compare_samples({"x": torch.randn(n, generator=g)}, {"x": torch.randn(n, generator=g)},
                                     alpha=1e-3)
    assert not same[0]["differs"] and same[0]["p"] > 1e-3 and same[0]["test"] == "ks"
    ref = {"x": torch.randn(n, generator=g), "spread": torch.randn(n, generator=g),
           "win": (torch.rand(n, generator=g) < 0.5).double(), "flat": torch.full((n,), 0.25)}
    other = {"x": torch.randn(n, generator=g) + 0.2, "spread": torch.randn(n, generator=g) * 1.2,
             "win": (torch.rand(n, generator=g) < 0.45).double(), "flat": torch.full((n,), 0.25 + 3e-8)}
    rows = {r["name"]: r for r in gpu_check.compare_samples(ref, other, alpha=1e-3, categorical=lambda k: k == "win")}
    assert rows["x"]["differs"] and rows["spread"]["differs"] and rows["win"]["differs"]
    assert rows["win"]["test"] == "chi2"
    assert rows["flat"]["p"] < 1e-9 and not rows["flat"]["differs"]  # rejected by KS, but rounding-sized
    result = gpu_check.distribution_result("family", list(rows.values()), 1e-3)
    assert not result.passed and "differ: x" in result.detail and "flat" not in result.detail.split("differ:")[1]


def test_counts_pvalue_pools_rare_outcomes(gpu_check):
    """Rare categories are merged, so a handful of rare values does not decide the test alone."""
    common = torch.tensor([0] * 500 + [1] * 500)
    assert gpu_check.counts_pvalue(torch.cat([common, torch.tensor([2, 3])]), torch.cat([common, torch.tensor([4])])) > 0.5
    assert gpu_check.counts_pvalue(torch.zeros(50), torch.zeros(60)) == 1.0


def test_env_samples_separate_two_scenarios_but_not_two_seeds(gpu_check):
    """The env comparison has power: train-1 against test-1 (other blue layouts) differs, two seeds
    of train-1 do not."""
    a = gpu_check.env_sample("cpu", "train-1", 32, seed=0, max_steps=6)
    b = gpu_check.env_sample("cpu", "train-1", 32, seed=1, max_steps=6)
    c = gpu_check.env_sample("cpu", "test-1", 32, seed=1, max_steps=6)
    assert a.keys() == b.keys() and all(v.shape == (32,) and v.dtype == torch.float64 for v in a.values())
    assert a["episode/length"].tolist() == [6.0] * 32
    assert not any(r["differs"] for r in gpu_check.compare_samples(a, b, alpha=1e-3, categorical=gpu_check._is_categorical))
    assert any(r["differs"] for r in gpu_check.compare_samples(a, c, alpha=1e-3, categorical=gpu_check._is_categorical))


def test_a_failing_check_is_exit_status_1(gpu_check, monkeypatch, capsys):
    """A FAIL row, or a check that raises (reported as its own FAIL row), makes the run fail."""
    def failing(cfg):
        return [gpu_check.CheckResult("ops: planted", "bitwise", False, "planted difference")]

    def raising(cfg):
        raise RuntimeError("device-side assert")

    monkeypatch.setattr(gpu_check, "CHECKS", {**gpu_check.CHECKS, "ops": failing, "env": raising})
    assert gpu_check.main(["--device", "cpu", "--only", "ops", "env"]) == 1
    out = capsys.readouterr().out
    assert "| ops: planted | bitwise | FAIL | planted difference |" in out
    assert "| env: the check raised | runs | FAIL | RuntimeError: device-side assert |" in out
    assert "0 passed, 2 failed" in out


def test_tiny_cpu_against_cpu_run_passes_every_check(gpu_check, tmp_path, capsys):
    """Every section at tiny sizes, CPU against CPU: exit 0, every check present and passing, the
    CPU-side identical-input checks exact, and the JSON holds the results and throughput rows."""
    out = tmp_path / "gpu_check.json"
    argv = ["--device", "cpu", "--battles", "48", "--max-steps", "12", "--step-battles", "16", "--step-steps", "6",
            "--sampler-items", "200", "--sampler-draws", "10000", "--updates", "2", "--throughput-battles", "2",
            "--throughput-seconds", "0.02", "--train-iterations", "1", "--json", str(out)]
    assert gpu_check.main(argv) == 0
    report = capsys.readouterr().out
    data = json.loads(out.read_text())
    names = [r["name"] for r in data["results"]]
    for prefix in ("ops: mask_zero", "env: same seed", "env: battle outcomes", "env: per-battle means",
                   "step: battle_step", "step: observe_and_state", "step: observations, C kernel",
                   "sampler: TD and reward ranks", "sampler: probabilities", "sampler: indices drawn",
                   "sampler: draws of the device's own generator", "maddpg: 2 updates, maddpg_rper_forget_ego_gated (fused",
                   "maddpg: 2 updates, maddpg_rper_forget_ego_gated (reference", "maddpg: 2 updates, maddpg_rper_forget (fused",
                   "maddpg: one loop iteration", "meta: one MW-MADDPG meta-iteration"):
        assert any(n.startswith(prefix) for n in names), prefix
    assert all(r["passed"] for r in data["results"]), [r for r in data["results"] if not r["passed"]]
    by_name = {r["name"]: r["detail"] for r in data["results"]}
    assert "losses' worst error 0 and TD errors' 0" in by_name["maddpg: 2 updates, maddpg_rper_forget (fused path)"]
    assert by_name["sampler: probabilities (eq. 25)"] == "worst error 0 of rtol=1e-5"
    (env_row,) = data["throughput"]["env"]
    (train_row,) = data["throughput"]["train"]
    assert env_row["battles"] == 2 and env_row["agent_steps_per_s"] > 0
    assert train_row["frames_per_batch"] == 32 and train_row["updates_per_s"] > 0
    assert f"{len(names)} passed, 0 failed" in report and "## Throughput on cpu (CPU)" in report


def test_examples_blocks_are_correct(gpu_check):
    """The module's Examples blocks (run as doctests; the benchmarks folder is not collected)."""
    result = doctest.testmod(gpu_check, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 15 and result.failed == 0
