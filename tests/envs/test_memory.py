"""retain_freed_memory: argument checks, and that glibc really keeps big freed blocks for reuse."""

import platform
import subprocess
import sys

import pytest

from uavswarm.envs import retain_freed_memory

# What glibc does with big blocks, read from its own counters (mallinfo2, glibc >= 2.33): a
# 40 MiB tensor (above glibc's largest adaptive mmap threshold, 32 MiB) and then 120 MiB of
# 10 MiB tensors, all freed again. With glibc's defaults each is a fresh mmap, unmapped when
# freed; retained, they come from the heap and the freed heap stays in the process.
PROBE = """
import ctypes, sys
import torch
class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                                                     "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL(None)
libc.mallinfo2.restype = MallInfo2
if sys.argv[1] == "retain":
    from uavswarm.envs import retain_freed_memory
    assert retain_freed_memory()
mib = 2**20
big = torch.empty(40 * mib // 4)
mapped = libc.mallinfo2().hblkhd >= 40 * mib
del big
parts = [torch.ones(10 * mib // 4) for _ in range(12)]
del parts
print(int(mapped), libc.mallinfo2().fordblks // mib)
"""


def _malloc_outcome(mode: str) -> tuple[bool, int]:
    """(was the 40 MiB tensor its own mmap, MiB of freed memory the heap kept) in a fresh process."""
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True)
    mapped, kept_mib = out.stdout.split()
    return mapped == "1", int(kept_mib)


@pytest.mark.parametrize("kwargs", [{"mmap_threshold": 0}, {"trim_threshold": -5}, {"mmap_threshold": 1.5},
                                    {"trim_threshold": True}, {"mmap_threshold": 2**31}])
def test_rejects_bad_thresholds(kwargs):
    with pytest.raises(ValueError, match="must be a positive int"):
        retain_freed_memory(**kwargs)


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc"
                    or tuple(map(int, platform.libc_ver()[1].split(".")[:2])) < (2, 33), reason="glibc >= 2.33 only")
def test_freed_big_blocks_stay_in_the_process():
    # glibc's defaults: big blocks are mapped and unmapped, nothing is kept (each new one faults in)
    mapped, kept_mib = _malloc_outcome("default")
    assert mapped
    assert kept_mib < 10
    mapped, kept_mib = _malloc_outcome("retain")
    assert not mapped
    assert kept_mib >= 120
