"""An optional C kernel for the observations on CPU, compiled on first use and cached.

:func:`uavswarm.scenario.observe_and_state` is the step's largest single part: at 4096 battles
PyTorch builds the ``(B, 7, 87)`` observations from a hundred small tensor ops over tiny
trailing dimensions (≈ 40 % of a pure battle step on one CPU thread). This module compiles
``native_observe.c``, the same computation in one pass over the battles, with the system's C
compiler (``cc``, or ``$CC``) into ``$XDG_CACHE_HOME/uavswarm`` (default ``~/.cache/uavswarm``;
a per-user folder of the temporary directory where that is not writable) the first time it is
needed, loads it with :mod:`ctypes` and calls it with the tensors' data
pointers. Its results are bit for bit those of the PyTorch reference
(``tests/scenario/test_native.py`` compares the two on many random states).

It is used for CPU tensors of the state's dtypes when it builds; else, and with the environment
variable ``UAVSWARM_NATIVE=0``, the PyTorch code runs (on CUDA always). The build, cache and
load machinery is :mod:`uavswarm._native`, shared with the replay sampler's kernel; nothing in
the package needs a compiler to work.
"""

from __future__ import annotations

import ctypes
import tempfile  # noqa: F401  (the build helper's fallback folder: tempfile.gettempdir())
from pathlib import Path

import torch

from uavswarm._native import FLAGS as _FLAGS
from uavswarm._native import Kernel, build_library, compile_library, enabled
from uavswarm.scenario.config import N_ATTACK, N_FIRE_UNITS, N_UAV

__all__ = ["available", "enabled", "build_error", "native_observe_and_state"]

_SOURCE = Path(__file__).with_name("native_observe.c")


class _Params(ctypes.Structure):
    _fields_ = [
        ("scale", ctypes.c_float), ("inv_v_max", ctypes.c_float), ("inv_arm", ctypes.c_float),
        ("inv_atg", ctypes.c_float), ("inv_max_steps", ctypes.c_float), ("inv_salvo", ctypes.c_float),
        ("sam_missiles", ctypes.c_float), ("slots", ctypes.c_float), ("n_slots", ctypes.c_int64),
    ]


_F32, _I64, _BOOL = torch.float32, torch.int64, torch.bool
_U, _F, _A = N_UAV, N_FIRE_UNITS, N_ATTACK  # 7, 3, 3: the sizes native_observe.c is written for
# (kernel input in the order of its Inputs struct, BattleState field or None, dtype, shape: "B"
# battles, "S" missile slots). The kernel reads these sizes blindly, so every tensor is checked
# against them first.
_FIELDS = (
    ("pos", "uav_pos", _F32, ("B", _U, 2)), ("cos_h", None, _F32, ("B", _U)), ("sin_h", None, _F32, ("B", _U)),
    ("speed", "uav_speed", _F32, ("B", _U)), ("last", "uav_last_action", _F32, ("B", _U, 3)),
    ("alive", "uav_alive", _BOOL, ("B", _U)), ("arm", "arm_left", _I64, ("B", _A)), ("atg", "atg_left", _I64, ("B", _A)),
    ("step", "step", _I64, ("B",)), ("cp_pos", "command_post_pos", _F32, ("B", 2)),
    ("ap_pos", "airport_pos", _F32, ("B", 2)), ("cp_destroyed", "command_post_destroyed", _BOOL, ("B",)),
    ("ap_destroyed", "airport_destroyed", _BOOL, ("B",)), ("fu_pos", "fire_unit_pos", _F32, ("B", _F, 2)),
    ("radar_on", "radar_on", _BOOL, ("B", _F)), ("radar_destroyed", "radar_destroyed", _BOOL, ("B", _F)),
    ("known", "fire_unit_known", _BOOL, ("B", _F)), ("alerted", "fire_unit_alerted", _BOOL, ("B", _F)),
    ("sam_left", "sam_left", _I64, ("B", _F)), ("sam_launched", "sam_launched", _I64, ("B", _F)),
    ("missile_active", "missile_active", _BOOL, ("B", _F, "S")), ("uav_range", None, _F32, (_U,)),
)


class _Inputs(ctypes.Structure):
    _fields_ = [(name, ctypes.c_void_p) for name, *_ in _FIELDS]


def _compile(command: list[str], target: Path) -> None:
    compile_library(command, _SOURCE, target)


def _build() -> ctypes.CDLL:
    """Compile (unless cached) and load the kernel; raises ``RuntimeError`` with the reason."""
    lib = build_library(_SOURCE, "native_observe", _FLAGS, compile=lambda command, target: _compile(command, target))
    fn = lib.uavswarm_observe
    fn.argtypes = [ctypes.POINTER(_Inputs), ctypes.POINTER(_Params), ctypes.c_int64, ctypes.c_int64,
                   ctypes.c_void_p, ctypes.c_void_p]
    fn.restype = None
    return lib


_kernel = Kernel(lambda: _build(), "the C observation kernel")


def _load() -> ctypes.CDLL | None:
    return _kernel.load()


def available() -> bool:
    """Whether the C kernel is enabled and built (building it now if it was not tried yet).

    Examples:
        >>> isinstance(available(), bool)
        True
    """
    return enabled() and _load() is not None


def build_error() -> str | None:
    """Why the kernel could not be built (``None`` if it was, or was not tried yet)."""
    return _kernel.error


def _params(cfg, n_slots: int) -> _Params:
    return _Params(
        scale=1.0 / cfg.map_size, inv_v_max=1.0 / cfg.v_max, inv_arm=1.0 / max(cfg.arm_per_uav, 1),
        inv_atg=1.0 / max(cfg.atg_per_uav, 1), inv_max_steps=1.0 / cfg.max_steps,
        inv_salvo=1.0 / cfg.salvo_max, sam_missiles=max(cfg.sam_missiles, 1), slots=n_slots, n_slots=n_slots,
    )


def native_observe_and_state(state, const, cos_h: torch.Tensor, sin_h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The observations ``(B, U, OBS_DIM)`` and global state ``(B, STATE_DIM)`` from the C kernel.

    Returns ``None`` (the caller then runs the PyTorch code) when the kernel is disabled or
    not built, or when a tensor is not on the CPU or not of the state's usual dtype and shape
    (one batch dimension, 7 UAVs, 3 fire units), or when one requires grad (the kernel is not
    differentiable; PyTorch's ops are).

    Args:
        state: the :class:`~uavswarm.scenario.BattleState`.
        const: its :class:`~uavswarm.scenario.BattleConstants`.
        cos_h, sin_h: ``torch.cos`` and ``torch.sin`` of ``state.uav_heading`` (PyTorch's values).

    Examples:
        >>> from uavswarm.scenario import BattleConstants, ScenarioConfig, initial_state
        >>> const = BattleConstants.from_config(ScenarioConfig())
        >>> s = initial_state(const, 2)
        >>> out = native_observe_and_state(s, const, s.uav_heading.cos(), s.uav_heading.sin())
        >>> out is None or (tuple(out[0].shape), tuple(out[1].shape)) == ((2, 7, 87), (2, 87))
        True
    """
    if not enabled() or state.uav_pos.device.type != "cpu":
        return None
    lib = _load()
    if lib is None:
        return None
    fields = state._tensordict._tensordict  # the tensorclass's raw field dict (no per-field wrapping)
    extra = {"cos_h": cos_h, "sin_h": sin_h, "uav_range": const.uav_range}
    pos, active = fields["uav_pos"], fields["missile_active"]
    if pos.dim() != 3 or active.dim() != 3:
        return None
    sizes = {"B": pos.shape[0], "S": active.shape[-1]}
    keep = []  # every tensor whose pointer is passed stays referenced through the call
    for name, field, dtype, shape in _FIELDS:
        t = extra[name] if field is None else fields[field]
        if (t.dtype != dtype or t.device.type != "cpu" or t.requires_grad
                or t.shape != tuple(sizes.get(n, n) for n in shape)):
            return None
        keep.append(t if t.is_contiguous() else t.contiguous())
    from uavswarm.scenario.observe import OBS_DIM, STATE_DIM  # observe imports this module

    b = sizes["B"]
    obs = torch.empty((b, _U, OBS_DIM))
    gstate = torch.empty((b, STATE_DIM))
    inputs = _Inputs(*(t.data_ptr() for t in keep))
    params = _params(const.cfg, sizes["S"])
    lib.uavswarm_observe(ctypes.byref(inputs), ctypes.byref(params), 0, b, obs.data_ptr(), gstate.data_ptr())
    return obs, gstate
