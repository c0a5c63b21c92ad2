"""Learning benchmark: success rate on a scenario against wall-clock minutes of MADDPG training.

Trains the default recipe (``recipes/maddpg_rper_forget_ego_gated.toml``,
:data:`uavswarm.maddpg.config.DEFAULT_RECIPE`: Table 3 MADDPG with Reward-TD prioritized replay
and forgetting, plus the options of ``docs/maddpg.md`` that make it learn train-1; pass
``--recipe recipes/maddpg_rper_forget.toml`` for the paper's recipe without them) and, every
``--eval-every`` minutes of training time, evaluates the deterministic policy (no exploration
noise) for ``--battles`` battles. The random, charge and scripted baselines are measured in the
same run, on the same scenario, seed and battle count, so the numbers are comparable on a
shared machine. Evaluation time is not
counted as training time.

Prints (and writes with ``--out``) a Markdown table: minutes, frames, gradient updates,
success rate, team episode reward, ruin number; then the best of those evaluated policies
(``MADDPGTrainer.track_best``) re-evaluated on a fresh seed, since a policy that has won may
be lost again by later updates.

A recipe with the policy gate (``train.revert_margin``) keeps its own periodic evaluations of
the candidate (their time counts as training time; they need a ``train.eval_seed`` other than
this benchmark's); the table then evaluates ``trainer.policy``, the incumbent the trainer acts
with, and the best policy is the one the gate's evaluations selected.

``--env KEY=VALUE`` (repeatable) changes the battle for training and evaluation alike, e.g. the
threat-free "sanity" layout of ``docs/maddpg.md`` (command post 110 km ahead, fire units out of
the way), on which a learner must at least learn to fly there and fire. Values are JSON
(lists become tuples) and are validated like every scenario setting.

Run::

    OMP_NUM_THREADS=1 python benchmarks/learning_maddpg.py --minutes 30 --out runs/learning_maddpg.md
    python benchmarks/plot_learning.py runs/learning_maddpg.md --out runs/learning_maddpg.png
    OMP_NUM_THREADS=1 python benchmarks/learning_maddpg.py --recipe recipes/maddpg_per.toml --minutes 4 \
        --eval-every 0.75 --env command_post=[120,160] --env airport=[5,230] \
        --env "fire_units=[[230,20],[230,40],[230,60]]"
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from uavswarm.config import ConfigError
from uavswarm.envs import SwarmEnv
from uavswarm.maddpg.baselines import BASELINES
from uavswarm.maddpg.config import DEFAULT_RECIPE, load_recipe
from uavswarm.maddpg.evaluation import evaluate
from uavswarm.maddpg.trainer import MADDPGTrainer
from uavswarm.scenario import scenario_config

ROOT = Path(__file__).resolve().parents[1]


def parse_env_overrides(pairs: list[str]) -> dict:
    """``["key=json", ...]`` as ScenarioConfig overrides (JSON lists become tuples).

    Examples:
        >>> parse_env_overrides(["dt=20", "command_post=[120, 160]", "name=sanity"])
        {'dt': 20, 'command_post': (120, 160), 'name': 'sanity'}
    """

    def tuples(v):
        return tuple(tuples(x) for x in v) if isinstance(v, list) else v

    out = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"--env {pair!r}: expected KEY=VALUE")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text  # a bare string
        out[key] = tuples(value)
    return out


def build_parser() -> argparse.ArgumentParser:
    """The command line of this benchmark."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipe", default=str(ROOT / "recipes" / DEFAULT_RECIPE),
                   help=f"MADDPG recipe TOML (default recipes/{DEFAULT_RECIPE})")
    p.add_argument("--scenario", default="train-1", help="training and evaluation scenario (default train-1)")
    p.add_argument("--minutes", type=float, default=30.0, help="training wall-clock budget in minutes (default 30)")
    p.add_argument("--eval-every", type=float, default=3.0, help="minutes of training between evaluations (default 3)")
    p.add_argument("--battles", type=int, default=128, help="battles per evaluation (default 128)")
    p.add_argument("--seed", type=int, default=0, help="training seed (evaluation uses seed 12345)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                   help="scenario setting for training and evaluation (JSON value; repeatable)")
    p.add_argument("--out", default=None, help="also write the Markdown table to this file")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    overrides = parse_env_overrides(args.env)
    try:
        scenario = scenario_config(args.scenario, **overrides)  # validated before any work
    except ConfigError as err:
        raise SystemExit(f"error: {err}") from None

    recipe = load_recipe(args.recipe)
    eval_seed = 12345
    # A recipe with a policy gate (train.revert_margin) keeps its own periodic evaluations: they
    # are part of its training, so their time counts, and they must not run on the battles
    # measured here.
    gated = recipe.train.revert_margin is not None
    if gated and recipe.train.eval_seed in (None, eval_seed, eval_seed + 1):
        raise SystemExit(f"error: {args.recipe}: a gated recipe needs a train.eval_seed other than {eval_seed} "
                         f"and {eval_seed + 1}, the seeds of this benchmark's evaluations")
    recipe = recipe.replace(train=recipe.train.replace(scenario=args.scenario, seed=args.seed,
                                                        eval_every=recipe.train.eval_every if gated else 0,
                                                        checkpoint_every=0, progress_bar=False))
    lines = [
        f"# MADDPG learning on {args.scenario} (recipe `{Path(args.recipe).name}`, seed {args.seed})",
        "",
        *([f"Scenario overrides: `{overrides}`", ""] if overrides else []),
        f"Evaluation: {args.battles} noise-free battles, seed {eval_seed}; torch threads {args.threads}; "
        "shared 2-core CPU.",
        "",
    ]
    base = {}
    lines += ["| policy | success rate % | episode reward | ruin number |", "|---|---|---|---|"]
    for name, factory in BASELINES.items():
        base[name] = evaluate(factory, scenario, num_battles=args.battles, seed=eval_seed)
        print(f"{name:9s} baseline: success {base[name].success_rate}  reward {base[name].reward}", flush=True)
        lines.append(f"| {name} | {base[name].success_rate} | {base[name].reward} | {base[name].ruin_number} |")
    lines += [
        "",
        "| train minutes | frames | updates | battles | success rate % | episode reward | ruin number |",
        "|---|---|---|---|---|---|---|",
    ]

    trainer = MADDPGTrainer(recipe, env_fn=lambda n, seed: SwarmEnv(scenario, num_envs=n, seed=seed))
    fpb = recipe.train.frames_per_batch

    def row(train_s: float) -> str:
        res = evaluate(trainer.policy, scenario, num_battles=args.battles, seed=eval_seed)
        if not gated:  # a gated trainer selects on its own evaluations
            trainer.track_best(res)
        line = (
            f"| {train_s / 60:.1f} | {trainer.frames} | {trainer.learner.num_updates} | {trainer.episodes} | "
            f"{res.success_rate} | {res.reward} | {res.ruin_number} |"
        )
        print(line, flush=True)
        return line

    lines.append(row(0.0))
    train_s, next_eval = 0.0, args.eval_every * 60
    budget = args.minutes * 60
    while train_s < budget:
        t0 = time.perf_counter()
        trainer.train(frames=fpb, progress=False)
        train_s += time.perf_counter() - t0
        if train_s >= next_eval or train_s >= budget:
            lines.append(row(train_s))
            next_eval += args.eval_every * 60
    # The evaluations above select the best policy; a fresh seed gives an unbiased figure for it.
    if trainer.best is None:  # a gated run too short for one gate evaluation
        trainer.track_best(evaluate(trainer.policy, scenario, num_battles=args.battles, seed=eval_seed))
    best = trainer.best
    fresh = evaluate(trainer.best_policy(), scenario, num_battles=args.battles, seed=eval_seed + 1)
    selection = (f"the gate's evaluations (seed {recipe.train.eval_seed}, every {recipe.train.eval_every} iterations; "
                 f"{trainer.reverts} reverts)" if gated else "these evaluations")
    lines += [
        "",
        f"Best policy of {selection}: from {best['frames']} frames, success {best['success_rate']:.2f} % "
        f"(selection seed {recipe.train.eval_seed if gated else eval_seed}); re-evaluated on seed {eval_seed + 1}: "
        f"success {fresh.success_rate} %, reward {fresh.reward}, ruin number {fresh.ruin_number}.",
    ]
    print(lines[-1], flush=True)
    recipe_arg = "" if Path(args.recipe).resolve() == (ROOT / "recipes" / DEFAULT_RECIPE).resolve() else (
        f"--recipe {args.recipe} ")
    lines += ["", f"Command: `OMP_NUM_THREADS={args.threads} python benchmarks/learning_maddpg.py {recipe_arg}"
                  f"--minutes {args.minutes:g} --eval-every {args.eval_every:g} --battles {args.battles} "
                  f"--scenario {args.scenario} --seed {args.seed}"
                  + "".join(f" --env '{pair}'" for pair in args.env) + "`"]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
