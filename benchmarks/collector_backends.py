"""What TorchRL's process and Ray collector backends buy on this machine: frames/s against direct.

Runs the default MADDPG recipe's trainer (64 battles, 1,024 frames per batch, 32 updates per
batch) with ``train.collector = "direct"``, with ``"process"`` at 1 and 2 worker processes and
with ``"ray"`` at 1 and 2 Ray actors (each on a local Ray of that many CPUs that the trainer
starts and stops; the Ray rows are left out without the ``ray`` package), and reports per
backend the frames/s of collection alone (``trainer.collect``) and of whole iterations
(collect + 32 updates), wall clock, medians over ``--iterations`` iterations after 2 warm-up
ones. The workers' CPU time is not the training process's, so only the wall clock is
comparable: run it on an otherwise idle machine. With ``--threads 1`` (default) the training
process uses one torch thread (and Ray gives each actor one).

Run::

    OMP_NUM_THREADS=1 python benchmarks/collector_backends.py --iterations 6
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from uavswarm.maddpg.config import DEFAULT_RECIPE, load_recipe  # noqa: E402
from uavswarm.maddpg.trainer import MADDPGTrainer  # noqa: E402

BACKENDS = {"direct": ("direct", 1), "process x1": ("process", 1), "process x2": ("process", 2),
            "ray x1": ("ray", 1), "ray x2": ("ray", 2)}


def _has_ray() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def measure(name: str, iterations: int, num_envs: int) -> tuple[float, float]:
    """(collection frames/s, whole-iteration frames/s) of one backend, wall clock."""
    backend, workers = BACKENDS[name]
    recipe = load_recipe(ROOT / "recipes" / DEFAULT_RECIPE)
    recipe = recipe.replace(train=recipe.train.replace(
        num_envs=num_envs, collector=backend, num_collectors=workers, eval_every=0, revert_margin=None,
        gate_actor_lr=None, checkpoint_every=0, progress_bar=False))
    trainer = MADDPGTrainer(recipe)
    collect, whole = [], []
    try:
        for it in range(iterations + 2):
            t0 = time.perf_counter()
            frames = trainer.collect().numel()
            t1 = time.perf_counter()
            for _ in range(recipe.maddpg.updates_per_batch):
                trainer.train_step()
            t2 = time.perf_counter()
            if it >= 2:
                collect.append(frames / (t1 - t0))
                whole.append(frames / (t2 - t0))
            print(f"{name}: iteration {it + 1}/{iterations + 2}", file=sys.stderr, flush=True)
    finally:
        trainer.close()
    return statistics.median(collect), statistics.median(whole)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--iterations", type=int, default=6, help="timed iterations per backend (after 2 warm-up ones)")
    p.add_argument("--num-envs", type=int, default=64, help="battles in all (split over the workers)")
    p.add_argument("--threads", type=int, default=1, help="torch threads of the training process")
    args = p.parse_args(argv)
    if args.iterations < 1 or args.num_envs < 2 or args.num_envs % 2:
        p.error("--iterations must be >= 1 and --num-envs an even number >= 2")
    torch.set_num_threads(args.threads)
    names = [name for name, (backend, _) in BACKENDS.items() if backend != "ray" or _has_ray()]
    if len(names) < len(BACKENDS):
        print("no ray package: the ray rows are left out (pip install -e '.[distributed]')", file=sys.stderr)
    rows = {name: measure(name, args.iterations, args.num_envs) for name in names}
    ref_c, ref_w = rows["direct"]
    print(f"\nDefault recipe, {args.num_envs} battles, 1,024 frames per batch, 32 updates per batch; "
          f"medians of {args.iterations} iterations, wall clock\n")
    print("| backend | collection frames/s | whole-iteration frames/s | vs direct (collection) | vs direct (iteration) |")
    print("|---|---|---|---|---|")
    for name, (c, w) in rows.items():
        print(f"| {name} | {c:,.0f} | {w:,.0f} | {c / ref_c:.2f} | {w / ref_w:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
