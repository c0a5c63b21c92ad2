"""Keeping freed memory in the process: glibc ``malloc`` settings for large batched CPU envs.

At 4096 battles one :class:`~uavswarm.envs.SwarmEnv` step writes a 10 MB observation tensor,
and each partial reset copies one. By default glibc hands large freed blocks back to the
kernel (it serves them by ``mmap`` and trims the top of the heap). The next such tensor then
page-faults on first touch. Through TorchRL's ``step_and_maybe_reset`` loop with random
actions, that was 150–700 page faults per step in 24 of 29 processes measured here (about 1.5 ms of
kernel time, 8 % of the step, at 600), and 0–100 when retained; the count varies from process to
process, as glibc's adaptive thresholds sometimes keep the blocks by themselves.
:func:`retain_freed_memory` raises glibc's mmap and trim thresholds so freed blocks are reused
instead. It changes only when memory goes back to the operating system, never a result. It is
process-wide, so it is opt-in: ``benchmarks/env_throughput.py`` calls it, and a script of your
own that steps thousands of battles per call may too (at the 64 battles of the training recipes
the tensors are about 150 kB and glibc's adaptive threshold already reuses them).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import platform

__all__ = ["retain_freed_memory"]

# mallopt parameter numbers of glibc's <malloc.h>
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


def retain_freed_memory(mmap_threshold: int = 64 * 2**20, trim_threshold: int = 256 * 2**20) -> bool:
    """Let glibc keep freed blocks for reuse instead of returning them to the kernel.

    Blocks smaller than ``mmap_threshold`` come from the heap instead of fresh ``mmap``
    pages, and up to ``trim_threshold`` bytes of free memory at the top of the heap stay in
    the process. The cost is resident memory: up to ``trim_threshold`` of freed memory may
    stay allocated to the process. Call it once, early; it holds for the whole process.

    Args:
        mmap_threshold: bytes; larger blocks still get their own ``mmap``. The default, 64 MiB,
            covers the tensors of up to about 24,000 battles.
        trim_threshold: bytes of free heap top kept before glibc trims it.

    Returns:
        whether the settings took effect: ``False`` where the C library is not glibc (macOS,
        Windows, musl), which is then left as it was.

    Raises:
        ValueError: if a threshold is not a positive int.

    Examples:
        >>> from uavswarm.envs import retain_freed_memory
        >>> retain_freed_memory()  # doctest: +SKIP
        True
    """
    for name, value in (("mmap_threshold", mmap_threshold), ("trim_threshold", trim_threshold)):
        if isinstance(value, bool) or not isinstance(value, int) or not 0 < value < 2**31:
            raise ValueError(f"{name}={value!r} must be a positive int below 2**31 (bytes)")
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    path = ctypes.util.find_library("c")
    if path is None:
        return False
    mallopt = getattr(ctypes.CDLL(path), "mallopt", None)
    if mallopt is None:
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    # glibc answers 1 on success, 0 for a value it refuses
    return mallopt(_M_MMAP_THRESHOLD, mmap_threshold) == 1 and mallopt(_M_TRIM_THRESHOLD, trim_threshold) == 1
