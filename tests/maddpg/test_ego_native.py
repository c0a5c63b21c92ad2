"""The C egocentric-feature kernel (``uavswarm.maddpg.ego_native``) against the PyTorch code, bit for bit."""

from __future__ import annotations

import pytest
import torch

from uavswarm.maddpg import ego_native
from uavswarm.maddpg.models import EgocentricObservation, JointStateAction
from uavswarm.scenario.observe import OBS_DIM, STATE_DIM

pytestmark = pytest.mark.skipif(not ego_native.available(), reason="no C compiler: the PyTorch code runs")


def _inputs(n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 7, OBS_DIM, generator=g) * 2
    obs[..., 7] = (torch.rand(n, 7, generator=g) > 0.3).float()  # the own alive column
    obs[..., 69::6][..., :3] = (torch.rand(n, 7, 3, generator=g) > 0.5).float()  # fire units known
    state = torch.randn(n, STATE_DIM, generator=g) * 2
    return obs, state


def _bits(t: torch.Tensor) -> torch.Tensor:
    return t.view(torch.int32)


@pytest.mark.parametrize("n", [1, 5, 64, 257])
def test_kernel_is_the_pytorch_code_bit_for_bit(n, monkeypatch):
    """Observation rows and state heads of many shapes (PyTorch's square root differs from the
    correctly rounded one in the last bit for about one value in seven: the kernel takes
    PyTorch's); masked entries, non-finite inputs and signed zeros included."""
    obs, state = _inputs(n, n)
    obs[0, 0, 9] = float("nan")  # a NaN command post x: its columns are NaN on both paths
    obs[-1, -1, 0] = float("inf")
    joint = JointStateAction(4, [3, 4, 5, 6])
    monkeypatch.setenv("UAVSWARM_NATIVE", "0")
    ref_obs, ref_state = EgocentricObservation()(obs), joint.state_features(state)
    monkeypatch.setenv("UAVSWARM_NATIVE", "1")
    native_obs, native_state = ego_native.ego_observation(obs), ego_native.ego_state(state, [3, 4, 5, 6])
    assert native_obs is not None and native_state is not None
    assert torch.equal(_bits(native_obs), _bits(ref_obs))
    assert torch.equal(_bits(native_state), _bits(ref_state))
    assert torch.equal(_bits(EgocentricObservation()(obs)), _bits(ref_obs))  # the module takes it


def test_kernel_steps_aside_where_it_does_not_apply(monkeypatch):
    """Inputs that need a gradient, other dtypes, UAVSWARM_NATIVE=0 or a bad head index go to PyTorch."""
    obs, state = _inputs(3, 0)
    leaf = obs.clone().requires_grad_(True)
    assert ego_native.ego_observation(leaf) is None
    out = EgocentricObservation()(leaf)
    out[..., OBS_DIM:].sum().backward()  # the PyTorch path is differentiable
    assert leaf.grad is not None and leaf.grad.abs().sum() > 0
    with torch.no_grad():
        assert ego_native.ego_observation(leaf) is not None  # no gradient wanted: the kernel is fine
    assert ego_native.ego_observation(obs.double()) is None
    assert ego_native.ego_state(state, [0, 7]) is None
    monkeypatch.setenv("UAVSWARM_NATIVE", "0")
    assert ego_native.ego_observation(obs) is None and ego_native.ego_state(state, [0]) is None
