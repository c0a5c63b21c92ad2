"""Meta-test curve plots: the std band of a bounded metric stays inside its range."""

from __future__ import annotations

import torch

from uavswarm.meta.plots import plot_curves, std_band


def test_std_band_is_mean_pm_std_clipped_to_the_bounds():
    mean, std = torch.tensor([0.0, 23.4, 50.0, 95.0]), torch.tensor([0.0, 33.2, 10.0, 10.0])
    low, high = std_band(mean, std, (0.0, 100.0))
    torch.testing.assert_close(low, torch.tensor([0.0, 0.0, 40.0, 85.0]))
    torch.testing.assert_close(high, torch.tensor([0.0, 56.6, 60.0, 100.0]))
    low, high = std_band(mean, std)  # unbounded (rewards)
    torch.testing.assert_close(low, mean - std)


def test_plot_curves_writes_a_png_with_bounds(tmp_path):
    curves = {"test-2": {"mw-maddpg": [[(0, 0.0), (8, 70.0)], [(0, 0.0), (8, 0.0)]]}}
    path = plot_curves(curves, tmp_path / "s.png", ylabel="success rate (%)", bounds=(0.0, 100.0))
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
