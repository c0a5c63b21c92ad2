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


def test_plot_weights_draws_one_panel_per_seed_and_refuses_mismatched_tasks(tmp_path):
    """The task-weight figure: one panel per entry of a mapping (e.g. per seed, wider figure),
    task names in the legend; panels with different K or a wrong number of labels are refused."""
    import pytest
    from PIL import Image

    from uavswarm.meta.plots import plot_weights

    one = plot_weights(torch.tensor([[0.45, 0.55], [0.4, 0.6]]), tmp_path / "one.png", labels=["train-1", "train-2"])
    two = plot_weights({"seed 0": [[0.45, 0.55]], "seed 1": [[0.55, 0.45], [0.6, 0.4]]}, tmp_path / "two.png",
                       labels=["train-1", "train-2"])
    assert Image.open(two).width > Image.open(one).width
    with pytest.raises(ValueError, match=r"same number of task weights, got \[2, 3\]"):
        plot_weights({"a": [[0.5, 0.5]], "b": [[0.3, 0.3, 0.4]]}, tmp_path / "bad.png")
    with pytest.raises(ValueError, match="labels has 1 names for 2 task weights"):
        plot_weights([[0.5, 0.5]], tmp_path / "bad.png", labels=["train-1"])
    with pytest.raises(ValueError, match=r"weights\['a'\] must have shape"):
        plot_weights({"a": [0.5, 0.5]}, tmp_path / "bad.png")
