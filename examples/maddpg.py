"""Train MADDPG on the UAV-swarm battle from a recipe, evaluate it, and film one battle.

Reads a recipe (``recipes/maddpg*.toml``; every value validated before anything runs), trains
with TorchRL's collector over batched ``SwarmEnv`` battles and the recipe's replay arm,
then evaluates the noise-free policy on the recipe's ``[eval]`` scenarios (Table 4 metrics,
mean ± std over battles, next to the random, charge and scripted baselines) and saves a GIF of one
battle of the trained policy. Everything lands in the run folder: ``scalars/`` (CSV logs),
``checkpoints/``, ``eval.md`` and ``battle.gif``. With ``--logger wandb`` the run's W&B files
(offline: ``wandb/offline-run-*/``, for ``wandb sync``) hold the training scalars, the final
evaluation (``final/<scenario>/<metric>``), the recipe as config and the GIF as media
(``media/battle``).

Examples::

    python examples/maddpg.py --recipe recipes/maddpg_smoke.toml          # seconds
    python examples/maddpg.py --frames 500000 --output-dir runs/maddpg    # the default recipe, ~25 min
    python examples/maddpg.py --output-dir runs/maddpg --resume           # continue that run
    python examples/maddpg.py --recipe recipes/maddpg_rper_forget.toml    # the paper's recipe, no options
    python examples/maddpg.py --recipe recipes/maddpg_per.toml --logger wandb   # W&B offline
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# uavswarm.maddpg.config.DEFAULT_RECIPE, named here so that --help answers without importing torch
DEFAULT_RECIPE = ROOT / "recipes" / "maddpg_rper_forget_ego_gated.toml"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="examples/maddpg.py",
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("Examples::")[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--recipe", default=str(DEFAULT_RECIPE),
                   help="recipe TOML file (default: recipes/maddpg_rper_forget_ego_gated.toml: the paper's replay "
                        "and Table 3 numbers plus the options that make it learn train-1, docs/maddpg.md; "
                        "recipes/maddpg_rper_forget.toml is the paper's recipe without them)")
    p.add_argument("--scenario", default=None,
                   help="training scenario: train-1, train-2, test-1, test-2 or random (default: the recipe's)")
    p.add_argument("--frames", type=int, default=None,
                   help="total training budget in env frames, one frame = one battle step (default: the recipe's)")
    p.add_argument("--seed", type=int, default=None, help="seed of torch, the envs and the replay buffer (default: the recipe's)")
    p.add_argument("--device", default=None, help="torch device, e.g. cpu or cuda:0 (default: the recipe's)")
    p.add_argument("--logger", choices=("csv", "wandb", "none"), default=None,
                   help="metrics backend (default: the recipe's, normally csv); wandb runs offline unless "
                        "--wandb-online")
    p.add_argument("--wandb-online", action="store_true", help="with --logger wandb: sync to the W&B server")
    p.add_argument("--output-dir", default=None,
                   help="run folder for logs, checkpoints, eval.md and battle.gif "
                        "(default: <recipe logger.log_dir>/<name>-<scenario>-seed<seed>)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the latest checkpoint in --output-dir instead of starting over")
    p.add_argument("--eval-battles", type=int, default=None, help="battles per evaluation scenario (default: the recipe's)")
    p.add_argument("--no-baselines", action="store_true", help="skip the random/charge/scripted baseline rows")
    p.add_argument("--no-gif", action="store_true", help="do not film a battle of the trained policy")
    p.add_argument("--gif-steps", type=int, default=None,
                   help="film at most this many steps of the battle (default: until it ends)")
    p.add_argument("--policy", choices=("last", "best"), default="best",
                   help="policy to evaluate and film: the best of the periodic noise-free evaluations on the "
                        "training scenario (train.eval_every; the last policy when none ran; default), or the "
                        "last one (with the recipe's policy gate: the incumbent the trainer acts with)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--collector", choices=("direct", "process", "ray"), default=None,
                   help="TorchRL collection backend: direct (one collector in this process), process "
                        "(worker processes, --num-collectors of them) or ray (Ray actors, --num-collectors of "
                        "them, on a local Ray or the recipe's train.ray_address cluster; needs pip install "
                        "'uavswarm[distributed]'); default: the recipe's train.collector")
    p.add_argument("--num-collectors", type=int, default=None,
                   help="worker processes of --collector process, Ray actors of --collector ray (default: the "
                        "recipe's train.num_collectors, or 2 with --collector process or ray)")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)

    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from uavswarm.config import ConfigError
    from uavswarm.maddpg.config import load_recipe
    from uavswarm.maddpg.baselines import BASELINES
    from uavswarm.maddpg.evaluation import evaluate
    from uavswarm.maddpg.trainer import MADDPGTrainer, close_logger, default_exp_name, log_media

    try:
        recipe = load_recipe(args.recipe)
        num_collectors = args.num_collectors
        if num_collectors is None and args.collector in ("process", "ray") and recipe.train.num_collectors == 1:
            num_collectors = 2
        if args.collector == "direct" and num_collectors is None:
            num_collectors = 1
        train = {k: v for k, v in (("scenario", args.scenario), ("total_frames", args.frames),
                                   ("seed", args.seed), ("device", args.device), ("collector", args.collector),
                                   ("num_collectors", num_collectors)) if v is not None}
        recipe = recipe.replace(train=recipe.train.replace(**train))
        if args.logger is not None or args.wandb_online:
            recipe = recipe.replace(logger=recipe.logger.replace(
                backend=args.logger or recipe.logger.backend,
                wandb_mode="online" if args.wandb_online else recipe.logger.wandb_mode))
        if args.eval_battles is not None:
            recipe = recipe.replace(eval=recipe.eval.replace(battles=args.eval_battles))
    except ConfigError as err:
        parser.error(str(err))

    out = Path(args.output_dir) if args.output_dir else ROOT / recipe.logger.log_dir / default_exp_name(recipe)
    if out.exists() and any(out.iterdir()) and not args.resume and (out / "checkpoints").exists():
        parser.error(f"{out} already holds a run; pass --resume to continue it or choose another --output-dir")
    trainer = MADDPGTrainer(recipe, output_dir=out, resume=args.resume)
    if args.resume:
        print(f"resuming at frame {trainer.frames} of {recipe.train.total_frames}")
    print(f"training {recipe.name} on {recipe.train.scenario} for {recipe.train.total_frames} frames -> {out}")
    try:
        trainer.train(progress=not args.no_progress)
    finally:
        trainer.close()  # the collector's worker processes or Ray actors, if any
    policy, which = trainer.policy, "the last policy"
    if args.policy == "best":
        if trainer.best is None:
            print("--policy best: no periodic evaluation ran (train.eval_every); evaluating the last policy")
        else:
            policy = trainer.best_policy()
            which = (f"the best periodic evaluation's policy (frame {trainer.best['frames']}, "
                     f"{trainer.best['success_rate']:.1f} % on {recipe.train.scenario})")

    rows = [
        f"# {recipe.name}: Table 4 metrics after {trainer.frames} frames ({trainer.learner.num_updates} updates)",
        "",
        f"Policy: {which}.",
        "",
        f"{recipe.eval.battles} noise-free battles per scenario, seed {recipe.eval.seed}; mean ± std over battles.",
        "",
        "| scenario / policy | reward | success rate % | ruin number | detect alive | attack alive |",
        "|---|---|---|---|---|---|",
    ]
    for scenario in recipe.eval.scenarios:
        res = evaluate(policy, scenario, num_battles=recipe.eval.battles, seed=recipe.eval.seed,
                       device=trainer.device)
        rows.append(res.markdown_row(f"{scenario} MADDPG"))
        if trainer.logger is not None:
            for key, value in res.flat(f"final/{scenario}/").items():
                trainer.logger.log_scalar(key, value, step=trainer.frames)
        if not args.no_baselines:
            for name, factory in BASELINES.items():
                base = evaluate(factory, scenario, num_battles=recipe.eval.battles, seed=recipe.eval.seed,
                                device=trainer.device)
                rows.append(base.markdown_row(f"{scenario} {name}"))
        print(rows[-1 if args.no_baselines else -1 - len(BASELINES)], flush=True)
    text = "\n".join(rows) + "\n"
    (out / "eval.md").write_text(text)
    print(text)

    if not args.no_gif:
        try:
            from uavswarm.envs.render import record_episode
        except ImportError as err:
            print(f"no GIF: the renderer is unavailable ({err})")
        else:
            from uavswarm.envs import SwarmEnv

            env = SwarmEnv(recipe.train.scenario, num_envs=1, device=trainer.device, seed=recipe.eval.seed)
            with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                path, last = record_episode(env, policy, out / "battle.gif", max_steps=args.gif_steps,
                                            return_tensordict=True)
            if bool(last["done"].item()):
                outcome = "red won" if bool(last["episode", "win"].item()) else "blue won"
            else:
                outcome = f"first {args.gif_steps} steps"
            print(f"battle GIF of the trained policy: {path} ({outcome})")
            log_media(trainer.logger, "media/battle", path, step=trainer.frames)
    close_logger(trainer.logger)
    return 0


if __name__ == "__main__":
    from uavswarm.config import run_main

    sys.exit(run_main(main))  # a bad setting or checkpoint: one line on stderr, exit status 2
