"""Sensing: distances, the shared red picture of the fire units, and blue's early warning.

Red locates a fire unit only while its guidance radar emits and some live red UAV has it within
that UAV's detection range (10 km detect, 35 km attack, §3.1.1); what one UAV locates every red
UAV knows at once (§3.1.3), and a located unit stays known (fire units do not move within a
battle). Blue cues a fire unit once a live red UAV comes within ``alert_range`` of it — the
trigger of the scripted radar-on timing in :mod:`uavswarm.scenario.blue`.
"""

from __future__ import annotations

import torch

__all__ = ["pairwise_distance", "vector_length", "update_red_knowledge", "blue_alert"]


def pairwise_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Euclidean distances between point sets ``a (B, n, 2)`` and ``b (B, m, 2)`` → ``(B, n, m)``.

    Examples:
        >>> pairwise_distance(torch.zeros(1, 1, 2), torch.tensor([[[3.0, 4.0]]])).item()
        5.0
    """
    # cdist's direct kernel avoids broadcasting over the tiny trailing (x, y) dimension, which
    # is several times slower on CPU; no matrix-multiply shortcut, so distances stay exact.
    return torch.cdist(a, b, compute_mode="donot_use_mm_for_euclid_dist")


def vector_length(v: torch.Tensor) -> torch.Tensor:
    """Length of the 2-d vectors ``v (..., 2)`` → ``(...)``, as ``sqrt(x² + y²)``.

    Elementwise on the two components: a reduction over a trailing dimension of 2 (``norm``,
    ``pow(2).sum(-1)``) is three times slower on CPU; the result equals ``pow(2).sum(-1).sqrt()``
    bitwise.

    Examples:
        >>> vector_length(torch.tensor([[3.0, 4.0], [0.0, -2.0]])).tolist()
        [5.0, 2.0]
    """
    x, y = v.unbind(-1)
    return (x * x).add_(y * y).sqrt_()


def update_red_knowledge(
    known: torch.Tensor,
    emitting: torch.Tensor,
    uav_fu_dist: torch.Tensor,
    uav_alive: torch.Tensor,
    uav_range: torch.Tensor,
) -> torch.Tensor:
    """The shared red picture after one step of sensing.

    Args:
        known: ``(B, F)`` bool, fire units red had located.
        emitting: ``(B, F)`` bool, radars on and not destroyed.
        uav_fu_dist: ``(B, U, F)`` km, UAV-to-fire-unit distances.
        uav_alive: ``(B, U)`` bool.
        uav_range: ``(U,)`` km, each UAV's detection range.

    Returns:
        ``(B, F)`` bool: ``known | (emitting & any live UAV within its range)``.

    Examples:
        >>> update_red_knowledge(torch.zeros(1, 1, dtype=torch.bool), torch.ones(1, 1, dtype=torch.bool),
        ...     torch.tensor([[[9.0], [50.0]]]), torch.ones(1, 2, dtype=torch.bool), torch.tensor([10.0, 35.0])).item()
        True
    """
    # any live UAV with d <= r  <=>  the least d - r over live UAVs is <= 0 (the sign of a
    # float difference is exact); on CPU a float minimum is about twice as fast as the bool
    # comparison, mask and any() it replaces
    margin = torch.where(uav_alive.unsqueeze(-1), uav_fu_dist - uav_range[:, None], float("inf"))  # (B, U, F)
    return known | (emitting & (margin.amin(1) <= 0.0))


def blue_alert(
    alerted: torch.Tensor, uav_fu_dist: torch.Tensor, uav_alive: torch.Tensor, alert_range: float
) -> torch.Tensor:
    """Blue's early warning: a fire unit is cued, for good, once a live red UAV is near.

    Args:
        alerted: ``(B, F)`` bool, already cued.
        uav_fu_dist: ``(B, U, F)`` km.
        uav_alive: ``(B, U)`` bool.
        alert_range: km.

    Returns:
        ``(B, F)`` bool.

    Examples:
        >>> blue_alert(torch.zeros(1, 1, dtype=torch.bool), torch.tensor([[[39.0]]]),
        ...     torch.ones(1, 1, dtype=torch.bool), 40.0).item()
        True
    """
    nearest = torch.where(uav_alive.unsqueeze(-1), uav_fu_dist, float("inf")).amin(1)  # (B, F)
    return alerted | (nearest <= alert_range)
