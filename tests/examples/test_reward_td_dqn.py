"""examples/reward_td_dqn.py: every option has help; a tiny budget trains a TorchRL DQN on
CartPole whose TD errors reach our sampler; bad options are one-line errors."""

from __future__ import annotations

import pytest
import torch

from tests.scripts import load_script
from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler


def _load():
    return load_script("examples/reward_td_dqn.py")


def test_help_documents_every_option(capsys):
    mod = _load()
    parser = mod.build_parser()
    for action in parser._actions:
        assert action.help, f"option {action.option_strings} has no help text"
    with pytest.raises(SystemExit) as exit_:
        mod.main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    for opt in ("--frames", "--seed", "--device", "--batch-size", "--rho", "--psi", "--eta", "--beta", "--sampler",
                "--writer"):
        assert opt in out


def test_tiny_run_trains_with_our_sampler_and_updates_priorities(capsys):
    """A few hundred frames: gradient steps happen, the buffer holds every frame, the sampler is
    ours with the forgetting writer, and the losses' TD errors changed the stored TD priorities
    (not all at the new-item default any more)."""
    result = _load().main(["--frames", "600", "--frames-per-batch", "100", "--init-random-frames", "200",
                           "--updates-per-batch", "4", "--batch-size", "32", "--buffer-size", "400",
                           "--eval-episodes", "1", "--no-progress", "--seed", "1"])
    rb = result["buffer"]
    assert isinstance(rb.sampler, RewardTDPrioritizedSampler) and isinstance(rb.writer, ForgettingWriter)
    assert result["frames"] == 600 and result["updates"] == 5 * 4  # learning starts after 200 frames
    assert len(rb) == 400  # full: the forgetting writer evicted 200 items
    td = rb.sampler.priorities()["td"]
    assert td.unique().numel() > 10
    counts = rb.sampler.ranks()["count"]
    assert counts.sum() > 0
    out = capsys.readouterr().out
    assert "greedy return before training" in out and "greedy return after training" in out


@pytest.mark.parametrize("sampler", ["per", "uniform"])
def test_baseline_samplers_run(sampler):
    result = _load().main(["--frames", "300", "--frames-per-batch", "100", "--init-random-frames", "100",
                           "--updates-per-batch", "2", "--batch-size", "16", "--buffer-size", "300",
                           "--eval-episodes", "1", "--no-progress", "--sampler", sampler, "--writer", "fifo"])
    assert result["updates"] == 3 * 2
    assert type(result["buffer"].sampler).__name__ == {"per": "PrioritizedSampler", "uniform": "RandomSampler"}[sampler]


def test_bad_options_fail_before_any_work(capsys):
    mod = _load()
    with pytest.raises(SystemExit, match="--writer forgetting needs --sampler reward-td"):
        mod.main(["--sampler", "per"])
    with pytest.raises(SystemExit, match="--frames=0 must be >= 1"):
        mod.main(["--frames", "0"])
    from uavswarm.config import ConfigError

    with pytest.raises(ConfigError, match="rho=2.0 is out of range"):
        mod.main(["--rho", "2", "--eval-episodes", "0", "--frames", "1"])
    torch.manual_seed(0)
