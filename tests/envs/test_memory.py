"""retain_freed_memory: argument checks, and that it really stops the page faults of big tensors."""

import platform
import subprocess
import sys

import pytest

from uavswarm.envs import retain_freed_memory

# TorchRL's auto-reset loop over 4096 random-policy battles: each step writes a 10 MB
# observation and each partial reset copies one; with glibc's defaults the freed blocks go back
# to the kernel and the next ones fault their pages in again.
PROBE = """
import resource, sys, torch
if sys.argv[1] == "retain":
    from uavswarm.envs import retain_freed_memory
    assert retain_freed_memory()
from uavswarm.envs import SwarmEnv
env = SwarmEnv("train-1", num_envs=4096, seed=0)
torch.manual_seed(0)
td = env.reset()
for i in range(50):
    if i == 10:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    _, td = env.step_and_maybe_reset(env.rand_action(td))
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


@pytest.mark.parametrize("kwargs", [{"mmap_threshold": 0}, {"trim_threshold": -5}, {"mmap_threshold": 1.5},
                                    {"trim_threshold": True}, {"mmap_threshold": 2**31}])
def test_rejects_bad_thresholds(kwargs):
    with pytest.raises(ValueError, match="must be a positive int"):
        retain_freed_memory(**kwargs)


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_big_tensors_stop_page_faulting():
    default, retained = _faults("default"), _faults("retain")
    assert default > 40 * 100  # hundreds of 4 KiB pages a step
    assert retained < default / 5
