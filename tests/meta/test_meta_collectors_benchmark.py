"""benchmarks/meta_collectors.py: its backends, recipes and argument checks (the timing itself runs by hand)."""

from __future__ import annotations

import pytest

from tests.scripts import load_script


def test_backends_recipes_and_bad_arguments():
    bench = load_script("benchmarks/meta_collectors.py")
    assert bench.BACKENDS == {"direct": ("direct", None), "direct per-task": ("direct", "per_task"),
                              "process": ("process", None), "ray": ("ray", None)}
    recipe = bench.recipe_for("process", 8)
    assert recipe.tasks.collector == "process" and recipe.tasks.seeding == "per_task"
    assert recipe.tasks.support_frames == recipe.tasks.query_frames == 1200
    assert bench.recipe_for("direct", 8).tasks.seeding == "shared"
    for bad in (["--iterations", "0"], ["--num-envs", "0"]):
        with pytest.raises(SystemExit):
            bench.main(bad)
