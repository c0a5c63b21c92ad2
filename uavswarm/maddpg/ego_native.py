"""An optional C kernel for the egocentric input columns of the networks, on CPU.

:class:`~uavswarm.maddpg.models.EgocentricObservation` (the actors' inputs) and
:meth:`~uavswarm.maddpg.models.JointStateAction.state_features` (the critics' own-UAV columns)
compute, per UAV and target, a bearing and a distance from about forty small tensor operations:
four calls per gradient update of the default recipe and one per collection step, each costing
more in per-operation overhead than in arithmetic. ``native_ego.c`` does the same in one pass,
operation for operation in PyTorch's order, so the results are the same bits
(``tests/maddpg/test_ego_native.py``). It is built and loaded by :mod:`uavswarm._native` on
first use; it runs only for float32 CPU tensors that need no gradient, and everything else —
CUDA, other dtypes, inputs that require grad, ``UAVSWARM_NATIVE=0``, a machine without a C
compiler — takes the PyTorch code.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Sequence

import torch

from uavswarm._native import Kernel, build_library, enabled
from uavswarm.scenario.config import N_FIRE_UNITS, N_UAV
from uavswarm.scenario.observe import FIRE_UNIT_DIM, FIRE_UNIT_STATE_DIM, OBS_DIM, OTHER_DIM, OWN_DIM, STATE_DIM, STRATEGIC_DIM, UAV_STATE_DIM

__all__ = ["available", "ego_observation", "ego_state"]

_SOURCE = Path(__file__).with_name("native_ego.c")
_N_TARGETS = 2 + N_FIRE_UNITS


class _Layout(ctypes.Structure):
    _fields_ = [(name, ctypes.c_int64) for name in (
        "obs_dim", "obs_pos", "obs_cs", "obs_alive", "obs_cp", "obs_ap", "obs_fu", "fu_dim", "fu_known", "fu_xy",
        "state_dim", "uav_dim", "uav_alive", "state_cp", "state_ap", "state_fu", "fu_state_dim", "n_fu")]


_STATE_FU = N_UAV * UAV_STATE_DIM
_STATE_CP = _STATE_FU + N_FIRE_UNITS * FIRE_UNIT_STATE_DIM
_OBS_FU = OWN_DIM + STRATEGIC_DIM + (N_UAV - 1) * OTHER_DIM
#: the column layout of the observation and state rows (uavswarm.scenario.observe), as models.py reads it
_LAYOUT = _Layout(
    obs_dim=OBS_DIM, obs_pos=0, obs_cs=2, obs_alive=OWN_DIM - 2, obs_cp=OWN_DIM, obs_ap=OWN_DIM + 3, obs_fu=_OBS_FU,
    fu_dim=FIRE_UNIT_DIM, fu_known=0, fu_xy=1, state_dim=STATE_DIM, uav_dim=UAV_STATE_DIM, uav_alive=UAV_STATE_DIM - 1,
    state_cp=_STATE_CP, state_ap=_STATE_CP + 3, state_fu=_STATE_FU, fu_state_dim=FIRE_UNIT_STATE_DIM, n_fu=N_FIRE_UNITS,
)


def _build() -> ctypes.CDLL:
    lib = build_library(_SOURCE, "native_ego")
    ptr, i64, i32 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int
    lib.uavswarm_ego_observation.argtypes = [ctypes.POINTER(_Layout), ptr, i64, ptr, ptr, ptr, i32]
    lib.uavswarm_ego_observation.restype = None
    lib.uavswarm_ego_state.argtypes = [ctypes.POINTER(_Layout), ptr, i64, ptr, i64, ptr, ptr, ptr, i32]
    lib.uavswarm_ego_state.restype = None
    return lib


_kernel = Kernel(_build, "the C egocentric-feature kernel")


def available() -> bool:
    """Whether the kernel is enabled and built (building it now if it was not tried yet).

    Examples:
        >>> isinstance(available(), bool)
        True
    """
    return _kernel.available()


def _usable(x: torch.Tensor, width: int) -> bool:
    return (x.device.type == "cpu" and x.dtype == torch.float32 and x.dim() >= 1 and x.shape[-1] == width
            and not (x.requires_grad and torch.is_grad_enabled()) and enabled())


def ego_observation(obs: torch.Tensor) -> torch.Tensor | None:
    """``EgocentricObservation()(obs)`` from the kernel: ``(*B, OBS_DIM) → (*B, OBS_DIM + 3·T)``.

    Returns ``None`` (the caller then runs the PyTorch code) where the kernel does not apply:
    not a float32 CPU tensor of observation rows, an input that requires grad, or no kernel.

    Args:
        obs: observation rows (any leading dimensions).

    Examples:
        >>> out = ego_observation(torch.zeros(2, 7, OBS_DIM))
        >>> out is None or tuple(out.shape) == (2, 7, OBS_DIM + 15)
        True
    """
    if not _usable(obs, OBS_DIM):
        return None
    lib = _kernel.load()
    if lib is None:
        return None
    src = obs.detach().contiguous()
    rows = src.numel() // OBS_DIM
    out = torch.empty((*obs.shape[:-1], OBS_DIM + 3 * _N_TARGETS))
    total = torch.empty((rows, _N_TARGETS))
    layout = ctypes.byref(_LAYOUT)
    lib.uavswarm_ego_observation(layout, src.data_ptr(), rows, out.data_ptr(), total.data_ptr(), None, 0)
    dist = torch.sqrt(total)  # PyTorch's square root, as the reference takes it
    lib.uavswarm_ego_observation(layout, src.data_ptr(), rows, out.data_ptr(), None, dist.data_ptr(), 1)
    return out


def ego_state(state: torch.Tensor, uavs: Sequence[int]) -> torch.Tensor | None:
    """``JointStateAction(len(uavs), uavs).state_features(state)`` from the kernel: ``(*B, STATE_DIM) → (*B, H, 3·T)``.

    Returns ``None`` where the kernel does not apply (see :func:`ego_observation`).

    Args:
        state: global state rows (any leading dimensions).
        uavs: the global UAV index of each head, in ``[0, N_UAV)``.

    Examples:
        >>> out = ego_state(torch.zeros(4, STATE_DIM), [0, 1, 2, 3])
        >>> out is None or tuple(out.shape) == (4, 4, 15)
        True
    """
    if not _usable(state, STATE_DIM) or not all(0 <= int(u) < N_UAV for u in uavs):
        return None
    lib = _kernel.load()
    if lib is None:
        return None
    src = state.detach().contiguous()
    rows, heads = src.numel() // STATE_DIM, len(uavs)
    index = torch.tensor([int(u) for u in uavs], dtype=torch.int64)
    out = torch.empty((*state.shape[:-1], heads, 3 * _N_TARGETS))
    total = torch.empty((rows, heads, _N_TARGETS))
    layout = ctypes.byref(_LAYOUT)
    lib.uavswarm_ego_state(layout, src.data_ptr(), rows, index.data_ptr(), heads, out.data_ptr(), total.data_ptr(), None, 0)
    dist = torch.sqrt(total)  # PyTorch's square root, as the reference takes it
    lib.uavswarm_ego_state(layout, src.data_ptr(), rows, index.data_ptr(), heads, out.data_ptr(), None, dist.data_ptr(), 1)
    return out
