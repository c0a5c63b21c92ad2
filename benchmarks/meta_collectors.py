"""What task-parallel meta collection buys on this machine: a meta-iteration's wall time per backend.

Runs ``MetaMADDPGTrainer`` on the default MW-MADDPG recipe (``recipes/mw_maddpg_default.toml``,
K = 2 tasks, train-1 and train-2) at the main job's ``small`` budget scale (8 battles per task,
1,200 support and 1,200 query frames per task and iteration, 4 meta steps per iteration,
minibatches of 256), with

* ``direct`` — the original sequential schedule (``tasks.collector = "direct"``, shared RNG);
* ``direct per-task`` — the task-parallel schedule run in this process, task after task
  (``collection_seeds = "per_task"``), the reference the worker backends reproduce bit for bit;
* ``process`` — one worker process per task (``tasks.collector = "process"``);
* ``ray`` — one Ray actor per task, on a local Ray of 2 CPUs that the trainer starts and stops
  (left out without the ``ray`` package),

and reports per backend the time to build the trainer (the workers' start) and the median wall
time of a meta-iteration and of its collection alone, over ``--iterations`` iterations after one
warm-up. Only the wall clock is comparable (the workers' CPU time is not this process's): run it
on an otherwise idle machine.

Run::

    OMP_NUM_THREADS=1 python benchmarks/meta_collectors.py --iterations 4
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from uavswarm.meta.config import load_meta_recipe  # noqa: E402
from uavswarm.meta.mw_maddpg import MetaMADDPGTrainer  # noqa: E402

#: name -> (tasks.collector, tasks.collection_seeds)
BACKENDS = {"direct": ("direct", None), "direct per-task": ("direct", "per_task"),
            "process": ("process", None), "ray": ("ray", None)}


def recipe_for(name: str, num_envs: int):
    """The benchmark's recipe for one backend (the ``small`` budget's task sizes)."""
    collector, seeds = BACKENDS[name]
    recipe = load_meta_recipe(ROOT / "recipes" / "mw_maddpg_default.toml")
    frames = num_envs * 150
    return recipe.replace(
        tasks=recipe.tasks.replace(num_envs=num_envs, support_frames=frames, query_frames=frames, batch_size=256,
                                   collector=collector, collection_seeds=seeds),
        meta_train=recipe.meta_train.replace(meta_steps_per_iteration=4, checkpoint_every=0, progress_bar=False),
        logger=recipe.logger.replace(backend="none"),
    )


def measure(name: str, iterations: int, num_envs: int, out: Path) -> tuple[float, float, float]:
    """(build seconds, median iteration seconds, median collection seconds) of one backend."""
    t0 = time.perf_counter()
    trainer = MetaMADDPGTrainer(recipe_for(name, num_envs), output_dir=out / name.replace(" ", "-"))
    build = time.perf_counter() - t0
    spent = [0.0]

    def timed(fn):
        def wrapper(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[0] += time.perf_counter() - t
        return wrapper

    if trainer.task_collectors is not None:
        trainer.task_collectors.collect = timed(trainer.task_collectors.collect)
    else:
        trainer._collect = timed(trainer._collect)
    whole, collect = [], []
    with trainer:
        for it in range(iterations + 1):
            spent[0] = 0.0
            t = time.perf_counter()
            trainer.iteration()
            if it >= 1:
                whole.append(time.perf_counter() - t)
                collect.append(spent[0])
            print(f"{name}: iteration {it + 1}/{iterations + 1}", file=sys.stderr, flush=True)
    return build, statistics.median(whole), statistics.median(collect)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--iterations", type=int, default=4, help="timed meta-iterations per backend (after 1 warm-up)")
    p.add_argument("--num-envs", type=int, default=8, help="battles per task (150 steps each per phase)")
    p.add_argument("--threads", type=int, default=1, help="torch threads of the learner process")
    p.add_argument("--output-dir", default="/tmp/meta_collectors", help="the trainers' run folders")
    args = p.parse_args(argv)
    if args.iterations < 1 or args.num_envs < 1:
        p.error("--iterations and --num-envs must be >= 1")
    torch.set_num_threads(args.threads)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # one line per replay buffer otherwise
    names = [n for n, (c, _) in BACKENDS.items() if c != "ray" or importlib.util.find_spec("ray") is not None]
    if len(names) < len(BACKENDS):
        print("no ray package: the ray row is left out (pip install -e '.[distributed]')", file=sys.stderr)
    rows = {n: measure(n, args.iterations, args.num_envs, Path(args.output_dir)) for n in names}
    ref = rows["direct"][1]
    frames = 2 * 2 * args.num_envs * 150
    print(f"\nDefault MW-MADDPG recipe, K = 2 tasks x {args.num_envs} battles, {frames:,} frames and 4 meta steps "
          f"per meta-iteration; medians of {args.iterations} iterations, wall clock\n")
    print("| backend | build s | meta-iteration s | of which collection s | iteration vs direct |")
    print("|---|---|---|---|---|")
    for name, (build, whole, coll) in rows.items():
        print(f"| {name} | {build:.1f} | {whole:.2f} | {coll:.2f} | {whole / ref:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
