"""benchmarks/collector_backends.py: its backends and argument checks (the timing itself runs by hand)."""

from __future__ import annotations

import pytest

from tests.scripts import load_script


def test_backends_and_bad_arguments():
    bench = load_script("benchmarks/collector_backends.py")
    assert bench.BACKENDS == {"direct": ("direct", 1), "process x1": ("process", 1), "process x2": ("process", 2),
                              "ray x1": ("ray", 1), "ray x2": ("ray", 2)}
    for bad in (["--iterations", "0"], ["--num-envs", "3"], ["--num-envs", "0"]):
        with pytest.raises(SystemExit):
            bench.main(bad)
