"""The main job: MW-MADDPG against MAML-MADDPG, MADDPG, domain-randomized MADDPG and a start
from scratch on new battle layouts (paper §5.2, Table 4).

    python examples/mw_maddpg.py                 # the whole comparison on the small embedded budget
    python examples/mw_maddpg.py --help          # every option

What it does, per seed:

1. **MW-MADDPG**: meta-trains the MADDPG actors and critics with learned task weights
   (``recipes/mw_maddpg.toml``, Algorithm 1) on the training scenarios train-1 and train-2,
   one persistent weight ``W_k`` per scenario;
2. **MAML-MADDPG**: the same with uniform, fixed weights (``recipes/maml_maddpg.toml``);
3. **MADDPG**: no meta-training, plain MADDPG on the training scenarios train-1 and train-2
   (each battle on one of them, drawn at its reset) for as many frames as the meta-training used;
4. **domain-randomized MADDPG** (``dr-maddpg``): plain MADDPG on the ``random`` task
   distribution (a new layout every battle) for the same frames;
5. **from scratch** (``scratch``): no pre-training at all;
6. **meta-test**: each initialization is evaluated on test-1 and test-2 (cold start), trained
   further there for the same adaptation budget, and evaluated again (Table 4 metrics:
   reward, success rate, strategic-location ruin number, detect / attack UAVs alive); the
   initializations are also evaluated, without adaptation, on train-1 and train-2.

Every arm uses one learner: the ``[maddpg]``, ``[network]``, ``[exploration]`` and ``[replay]``
tables of the MADDPG recipe (``--recipe-maddpg``; with the default ``--options default``
``recipes/maddpg_rper_forget_ego_gated.toml``), in meta-training, pre-training and adaptation
alike; the meta recipes give the meta-trainer, the tasks and the adaptation protocol
(``[meta_test]``, the same for every arm). The OU noise anneals to its end value within the
adaptation budget (``meta_test.anneal_fraction``); ``--adapt-gate`` adds the MADDPG recipe's
policy gate to every arm's adaptation, its evaluation battles counted as adaptation frames.

It prints the comparison per test scenario — success and reward after adaptation, the cold
start, adaptation frames and wall minutes to 50 % / 80 % success, mean ± 95 % confidence
interval over the seeds, Welch's t-test of MW-MADDPG against each arm, the paper's Table 4
beside — then the Table-4-style tables, and writes into ``--output-dir`` (default
``runs/mw_maddpg``): ``results.md`` and
``results.json``, ``reward_curves.png`` / ``success_curves.png`` (metrics against adaptation
frames on the test scenarios with 95 % confidence bands, as the paper's Fig. 6–7), ``task_weights.png`` (MW-MADDPG's
``W_k`` over meta steps), ``battle_test-1.gif`` (one test battle of the adapted MW-MADDPG), the
logs (CSV through ``torchrl.record.loggers``, or W&B offline: one run per method, seed and
test scenario, and a ``summary`` run with the plots and the GIF as media) and checkpoints. ``--resume``
reuses finished (method, seed) runs and continues interrupted meta-training from its latest
checkpoint.

Budgets (``--budget``) scale the recipes' frame counts, never their algorithmic settings:
``test`` runs in seconds (the test suite), ``small`` is the default (2 seeds, every arm; the
time it takes is in ``docs/meta.md``), ``bench`` the 5-seed benchmark's (about 20 CPU-minutes per
seed and arm), ``medium`` and ``large`` earlier benchmarks', ``recipe`` the recipe files as written
(meant for a GPU machine). ``--options`` picks the recipe set: ``default`` (the default MADDPG
recipe's learner for every arm), ``paper`` (Table 3 as written) or ``ego`` (the paper's settings
plus the four learning options of ``docs/maddpg.md``).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))

from uavswarm.config import ConfigError, run_main  # noqa: E402
from uavswarm.maddpg.config import RecipeConfig, load_recipe  # noqa: E402
from uavswarm.maddpg.evaluation import METRICS, EvalResult  # noqa: E402
from uavswarm.meta.compare import ARMS, compare, comparison_markdown, learner_config, with_learner  # noqa: E402
from uavswarm.meta.config import MetaRecipeConfig, MetaTestConfig, load_meta_recipe  # noqa: E402

METHODS = ARMS
TRAIN_SCENARIOS = ("train-1", "train-2")
TEST_SCENARIOS = ("test-1", "test-2")

#: Paper Table 4 (mean ± std over five seeds; MAML-MADDPG is not in Table 4). Training
#: scenarios: the trained policy; test scenarios: after training there from the initialization.
PAPER_TABLE4: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    "maddpg": {
        "train-1": {"reward": (11.31, 1.31), "success_rate": (80.74, 7.84), "ruin_number": (0.93, 0.44), "detect_alive": (0.83, 0.53), "attack_alive": (1.66, 0.44)},
        "train-2": {"reward": (11.52, 1.29), "success_rate": (82.47, 7.93), "ruin_number": (0.91, 0.36), "detect_alive": (0.88, 0.48), "attack_alive": (1.71, 0.39)},
        "test-1": {"reward": (5.03, 1.88), "success_rate": (13.88, 7.76), "ruin_number": (0.12, 0.09), "detect_alive": (0.21, 0.13), "attack_alive": (0.37, 0.18)},
        "test-2": {"reward": (5.12, 2.13), "success_rate": (15.55, 8.94), "ruin_number": (0.13, 0.08), "detect_alive": (0.19, 0.11), "attack_alive": (0.41, 0.21)},
    },
    "mw-maddpg": {
        "train-1": {"reward": (11.62, 1.14), "success_rate": (81.39, 6.49), "ruin_number": (0.85, 0.37), "detect_alive": (0.91, 0.47), "attack_alive": (1.74, 0.36)},
        "train-2": {"reward": (11.58, 1.26), "success_rate": (79.85, 7.39), "ruin_number": (0.87, 0.31), "detect_alive": (0.83, 0.53), "attack_alive": (1.69, 0.41)},
        "test-1": {"reward": (10.83, 1.53), "success_rate": (78.76, 7.94), "ruin_number": (0.81, 0.54), "detect_alive": (0.63, 0.37), "attack_alive": (1.38, 0.47)},
        "test-2": {"reward": (10.48, 1.45), "success_rate": (75.48, 8.93), "ruin_number": (0.79, 0.66), "detect_alive": (0.71, 0.41), "attack_alive": (1.41, 0.51)},
    },
}
#: Fig. 6-7 text (§5.2.1): mean reward over the test curves and MW-MADDPG's success rate.
PAPER_FIG67 = {
    "reward": {"test-1": {"mw-maddpg": -1.39, "maml-maddpg": -1.59, "maddpg": -4.93},
               "test-2": {"mw-maddpg": -2.25, "maml-maddpg": -2.18, "maddpg": -4.05}},
    "success_rate": {"test-1": {"mw-maddpg": 77.71}, "test-2": {"mw-maddpg": 72.21}},
}

#: Frame budgets. ``task_envs`` battles per task, each support/query collection ``task_steps``
#: steps of them (150: one whole battle per env); ``max_steps`` shortens every battle (the
#: ``test`` budget only). MADDPG gets the meta methods' frame count unless --pretrain-frames.
BUDGETS: dict[str, dict[str, Any] | None] = {
    "test": dict(iterations=1, meta_steps=1, task_envs=2, task_steps=10, batch_size=16,
                 adapt_frames=128, test_envs=4, frames_per_batch=64, warmup=64, eval_every=1,
                 eval_battles=2, updates_per_batch=2, hidden=[16, 16, 16], max_steps=20),
    "small": dict(iterations=5, meta_steps=4, task_envs=8, task_steps=150, batch_size=256,
                  adapt_frames=4096, test_envs=16, frames_per_batch=512, warmup=512, eval_every=4,
                  eval_battles=32, updates_per_batch=16, hidden=None, max_steps=None),
    "bench": dict(iterations=60, meta_steps=8, task_envs=16, task_steps=150, batch_size=256,
                  adapt_frames=131072, test_envs=32, frames_per_batch=1024, warmup=1024, eval_every=16,
                  eval_battles=64, updates_per_batch=32, hidden=None, max_steps=None),
    "medium": dict(iterations=16, meta_steps=8, task_envs=16, task_steps=150, batch_size=256,
                   adapt_frames=16384, test_envs=32, frames_per_batch=1024, warmup=1024, eval_every=4,
                   eval_battles=64, updates_per_batch=32, hidden=None, max_steps=None),
    "large": dict(iterations=100, meta_steps=8, task_envs=16, task_steps=150, batch_size=256,
                  adapt_frames=98304, test_envs=32, frames_per_batch=1024, warmup=1024, eval_every=16,
                  eval_battles=64, updates_per_batch=32, hidden=None, max_steps=None),
    "recipe": None,
}

#: Recipe files (under ``recipes/``) of each method per ``--options`` set.
OPTION_SETS: dict[str, dict[str, str]] = {
    "default": {"mw-maddpg": "mw_maddpg_default.toml", "maml-maddpg": "maml_maddpg_default.toml",
                "maddpg": "maddpg_rper_forget_ego_gated.toml"},
    "paper": {"mw-maddpg": "mw_maddpg.toml", "maml-maddpg": "maml_maddpg.toml", "maddpg": "maddpg_rper_forget.toml"},
    "ego": {"mw-maddpg": "mw_maddpg_ego.toml", "maml-maddpg": "maml_maddpg_ego.toml",
            "maddpg": "maddpg_rper_forget_ego.toml"},
}


# ---------------------------------------------------------------------------- options
class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows defaults, except unset (``None``) ones whose help says what happens instead."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="mw_maddpg.py",
        description="Meta-train MW-MADDPG and MAML-MADDPG, train MADDPG on train-1/2 and on random layouts, "
        "adapt each (and a fresh start) on test-1/test-2 and compare them with the paper's Table 4.",
        formatter_class=_HelpFormatter,
    )
    p.add_argument("--options", default="default", choices=list(OPTION_SETS),
                   help="recipe set: default (every arm on the learner of the default MADDPG recipe, "
                   "maddpg_rper_forget_ego_gated.toml), paper (Table 3 as written) or ego (plus the four "
                   "learning options of docs/maddpg.md, 'Options beyond the paper'); --recipe-* override it")
    p.add_argument("--recipe-mw", default=None,
                   help="MW-MADDPG recipe (a MetaRecipeConfig TOML; unset: recipes/mw_maddpg.toml, or "
                   "mw_maddpg_ego.toml with --options ego); its [meta_test] table sets the shared adaptation "
                   "protocol of every method")
    p.add_argument("--recipe-maml", default=None,
                   help="MAML-MADDPG recipe (a MetaRecipeConfig TOML with meta.weighting = 'uniform'; unset: "
                   "recipes/maml_maddpg.toml, or maml_maddpg_ego.toml with --options ego)")
    p.add_argument("--recipe-maddpg", default=None,
                   help="MADDPG recipe (a RecipeConfig TOML): its [maddpg], [network], [exploration] and [replay] "
                   "tables are every arm's learner, and it trains the MADDPG and domain-randomized arms (unset: "
                   "the --options set's, recipes/maddpg_rper_forget_ego_gated.toml by default)")
    p.add_argument("--adapt-gate", action="store_true",
                   help="adapt every arm with the MADDPG recipe's policy gate ([train] revert_margin, "
                   "gate_actor_lr, eval_every, eval_seed); its evaluation battles count as adaptation frames")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS, metavar="METHOD",
                   help=f"methods to run, any of {', '.join(METHODS)}")
    p.add_argument("--budget", default="small", choices=list(BUDGETS),
                   help="frame budget: test (seconds), small (the default run), bench (the 5-seed benchmark, "
                   "~20 CPU-min per seed and arm), medium, large (earlier benchmarks), recipe "
                   "(the recipe files as written)")
    p.add_argument("--iterations", type=int, default=None,
                   help="meta-training iterations (overrides the budget)")
    p.add_argument("--adapt-frames", type=int, default=None,
                   help="few-shot adaptation frames per test scenario, the same for every method "
                   "(0: zero-shot; overrides the budget)")
    p.add_argument("--pretrain-frames", type=int, default=None,
                   help="MADDPG training frames on train-1+train-2 (unset: the frames MW-MADDPG's "
                   "meta-training collects)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="battle length of every env (unset: the budget's, i.e. the scenarios' 150 steps "
                   "except 20 for --budget test)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="seeds to run (mean ± std over them)")
    p.add_argument("--device", default="cpu", help="torch device: cpu, cuda, cuda:N")
    p.add_argument("--collector", choices=("direct", "process", "ray"), default=None,
                   help="TorchRL collection backend: direct (everything in this process), process (worker "
                        "processes) or ray (Ray actors, on a local Ray or the recipes' ray_address cluster; needs "
                        "pip install 'uavswarm[distributed]'). Meta-training gets one worker per task (tasks.collector: "
                        "every task's support, then query data collected at once, each worker with its own task's "
                        "weights); the MADDPG runs (pre-training of maddpg and dr-maddpg, every arm's adaptation) get "
                        "--num-collectors (train.collector); default: the recipes' own")
    p.add_argument("--num-collectors", type=int, default=None,
                   help="worker processes or Ray actors of the MADDPG runs with --collector process or ray "
                        "(default 2; meta-training always has one per task)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (1 keeps the CPU time an honest estimate of unshared wall time)")
    p.add_argument("--logger", default="csv", choices=["csv", "wandb", "none"],
                   help="metrics backend (torchrl.record.loggers); wandb runs offline unless --wandb-online")
    p.add_argument("--wandb-online", action="store_true", help="let the wandb logger sync online")
    p.add_argument("--output-dir", default="runs/mw_maddpg", help="folder for results, plots, GIF, logs, checkpoints")
    p.add_argument("--resume", action="store_true",
                   help="reuse finished (method, seed) results in --output-dir and continue interrupted "
                   "meta-training from its latest checkpoint")
    p.add_argument("--no-gif", action="store_true", help="skip the GIF of a test battle")
    p.add_argument("--no-references", action="store_true",
                   help="skip the reference rows (random actions, charge, scripted red doctrine)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-report", action="store_true",
                   help="only run the (method, seed) units into --output-dir/results (no report, plots, GIF): "
                   "what the benchmark's workers do")
    args = p.parse_args(argv)
    for method, key in (("mw-maddpg", "recipe_mw"), ("maml-maddpg", "recipe_maml"), ("maddpg", "recipe_maddpg")):
        if getattr(args, key) is None:
            setattr(args, key, str(ROOT / "recipes" / OPTION_SETS[args.options][method]))
    if args.iterations is not None and args.iterations < 0:
        p.error(f"--iterations={args.iterations} must be >= 0")
    if args.adapt_frames is not None and args.adapt_frames < 0:
        p.error(f"--adapt-frames={args.adapt_frames} must be >= 0")
    if args.pretrain_frames is not None and args.pretrain_frames < 1:
        p.error(f"--pretrain-frames={args.pretrain_frames} must be >= 1")
    if args.max_steps is not None and args.max_steps < 1:
        p.error(f"--max-steps={args.max_steps} must be >= 1")
    if args.threads < 1:
        p.error(f"--threads={args.threads} must be >= 1")
    if args.num_collectors is not None:
        if args.num_collectors < 1:
            p.error(f"--num-collectors={args.num_collectors} must be >= 1")
        if args.collector in (None, "direct") and args.num_collectors != 1:
            p.error(f"--num-collectors={args.num_collectors} needs --collector process or ray")
    elif args.collector is not None:
        args.num_collectors = 1 if args.collector == "direct" else 2
    if len(set(args.seeds)) != len(args.seeds):
        p.error(f"--seeds {args.seeds} repeats a seed")
    if not (args.device == "cpu" or args.device.startswith("cuda") or args.device == "mps"):
        p.error(f"--device={args.device!r} is not a torch device (cpu, cuda, cuda:N)")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        p.error(f"--device={args.device} but CUDA is not available")
    return args


def scaled_meta_recipe(recipe: MetaRecipeConfig, args: argparse.Namespace, seed: int) -> MetaRecipeConfig:
    """The recipe with the budget's frame counts, the run's seed and device (algorithm untouched)."""
    budget = BUDGETS[args.budget]
    tasks, train, test = recipe.tasks, recipe.meta_train, recipe.meta_test
    network, maddpg = recipe.network, recipe.maddpg
    if budget is not None:
        frames = budget["task_envs"] * budget["task_steps"]
        tasks = tasks.replace(num_envs=budget["task_envs"], support_frames=frames, query_frames=frames,
                              batch_size=budget["batch_size"])
        train = train.replace(iterations=budget["iterations"], meta_steps_per_iteration=budget["meta_steps"])
        test = test.replace(frames=budget["adapt_frames"], num_envs=budget["test_envs"],
                            frames_per_batch=budget["frames_per_batch"], warmup_frames=budget["warmup"],
                            eval_every=budget["eval_every"], eval_battles=budget["eval_battles"],
                            gate_battles=min(test.gate_battles, budget["eval_battles"]))
        maddpg = maddpg.replace(updates_per_batch=budget["updates_per_batch"])
        if budget["hidden"] is not None:
            network = network.replace(hidden=tuple(budget["hidden"]))
    if args.iterations is not None:
        train = train.replace(iterations=args.iterations)
    if args.adapt_frames is not None:
        test = test.replace(frames=args.adapt_frames)
    train = train.replace(seed=seed, device=args.device, progress_bar=not args.no_progress,
                          checkpoint_every=max(1, train.iterations // 4) if train.iterations else 1)
    max_steps = recipe.max_steps
    if budget is not None and budget["max_steps"] is not None:
        max_steps = budget["max_steps"]
    if args.max_steps is not None:
        max_steps = args.max_steps
    logger = recipe.logger.replace(backend="none") if args.logger == "none" else recipe.logger
    if args.collector is not None:  # one worker per task (tasks.collector)
        tasks = tasks.replace(collector=args.collector)
    return recipe.replace(tasks=tasks, meta_train=train, meta_test=test, network=network, maddpg=maddpg,
                          max_steps=max_steps, logger=logger)


def scaled_maddpg_recipe(recipe: RecipeConfig, meta: MetaRecipeConfig, args: argparse.Namespace) -> RecipeConfig:
    """The MADDPG recipe with the same network, updates per batch and collector sizes as the meta runs."""
    test = meta.meta_test
    train = recipe.train
    if BUDGETS[args.budget] is not None:
        train = train.replace(num_envs=test.num_envs, frames_per_batch=test.frames_per_batch,
                              warmup_frames=test.warmup_frames)
    if args.collector is not None:
        train = train.replace(collector=args.collector, num_collectors=args.num_collectors)
    return recipe.replace(train=train, network=meta.network,
                          maddpg=recipe.maddpg.replace(updates_per_batch=meta.maddpg.updates_per_batch))


def meta_training_frames(recipe: MetaRecipeConfig) -> int:
    """Frames one meta-training run collects: iterations × K × (support + query)."""
    t = recipe.tasks
    return recipe.meta_train.iterations * recipe.meta.num_tasks * (t.support_frames + t.query_frames)


def make_logger(args: argparse.Namespace, out: Path, name: str):
    """A torchrl logger under ``<out>/logs`` (None for ``--logger none``); W&B runs offline unless --wandb-online."""
    if args.logger == "none":
        return None
    if args.logger == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name=name, log_dir=str(out / "logs"))
    from uavswarm.maddpg.trainer import make_wandb_logger

    try:
        return make_wandb_logger(name, out / "logs", project="uavswarm", online=args.wandb_online)
    except ImportError:
        raise SystemExit("error: --logger wandb needs the wandb package (pip install 'uavswarm[wandb]'), "
                         "or use --logger csv") from None


def log_summary_media(args: argparse.Namespace, out: Path, files: list[Path]) -> None:
    """With ``--logger wandb``: the plots and the GIF as media of one more run, ``summary``."""
    if args.logger != "wandb":
        return  # the CSV logger keeps no media: the files are in --output-dir
    from uavswarm.maddpg.trainer import close_logger, log_media

    logger = make_logger(args, out, "summary")
    for path in files:
        if path.suffix in (".png", ".gif"):
            log_media(logger, f"media/{path.stem}", path)
    close_logger(logger)


# ---------------------------------------------------------------------------- one run
def run_unit(method: str, seed: int, recipes: dict, args: argparse.Namespace, out: Path, keep: dict) -> dict:
    """Pre-train (meta-train, or MADDPG on the training scenarios) one method, then meta-test it."""
    from uavswarm.maddpg.trainer import close_logger
    from uavswarm.meta.meta_test import meta_test, pretrain_maddpg
    from uavswarm.meta.mw_maddpg import MetaMADDPGTrainer

    mw_recipe = recipes["mw-maddpg"](seed)
    shared_test: MetaTestConfig = mw_recipe.meta_test
    unit_dir = out / f"{method}-seed{seed}"
    logger = make_logger(args, out, f"{method}-seed{seed}")
    progress = not args.no_progress
    t0 = time.perf_counter()
    info: dict[str, Any] = {"method": method, "seed": seed}
    if method == "scratch":
        recipe, xi = recipes["maddpg"](seed), None  # the learner's tables; nothing is pre-trained
        info["pretrain_frames"] = 0
        info["learner"] = None
    elif method in ("maddpg", "dr-maddpg"):
        recipe = recipes["maddpg"](seed)
        frames = args.pretrain_frames or meta_training_frames(mw_recipe)
        scenarios = TRAIN_SCENARIOS if method == "maddpg" else ("random",)  # random: a new layout per battle
        xi, _ = pretrain_maddpg(recipe, scenarios, frames=frames, seed=seed, device=args.device,
                                collector=args.collector, num_collectors=args.num_collectors,
                                logger=logger, max_steps=mw_recipe.max_steps, progress=progress)
        info["pretrain_frames"] = frames
        info["pretrain_scenarios"] = list(scenarios)
        info["learner"] = learner_config(recipe)
    else:
        recipe = recipes[method](seed)
        with MetaMADDPGTrainer(recipe, device=args.device, logger=logger, output_dir=unit_dir) as trainer:
            # the with block ends the task collectors' workers (--collector process / ray), also on errors
            checkpoint = trainer.checkpoints.latest_readable() if args.resume else None  # skips unreadable ones
            if checkpoint is not None:
                trainer.resume(checkpoint)
            trainer.train(progress=progress)
        trainer.save_initialization()
        xi = trainer.initialization()
        info["pretrain_frames"] = trainer.frames
        info["learner"] = learner_config(recipe)
        info["weights_history"] = trainer.weights_history.tolist()
        info["task_names"] = trainer.task_names
        info["meta_history"] = trainer.history
    info["pretrain_seconds"] = time.perf_counter() - t0
    close_logger(logger)

    t1 = time.perf_counter()
    info["train_eval"] = {}
    for scenario in TRAIN_SCENARIOS if xi is not None else ():
        info["train_eval"][scenario] = _evaluate_xi(xi, recipe, shared_test, scenario, args.device,
                                                    mw_recipe.max_steps).as_dict()
    info["test"] = {}
    for scenario in TEST_SCENARIOS:
        test_logger = make_logger(args, out, f"{method}-seed{seed}-{scenario}")
        res = meta_test(xi, recipe, scenario, seed=seed, device=args.device, test=shared_test,
                        collector=args.collector, num_collectors=args.num_collectors,
                        max_steps=mw_recipe.max_steps, progress=progress, logger=test_logger)
        close_logger(test_logger)
        info["test"][scenario] = res.summary()
        info.setdefault("adapt_learner", learner_config(res.trainer.recipe))
        if method == "mw-maddpg" and scenario == "test-1" and "gif_policy" not in keep:
            keep["gif_policy"] = res.trainer.policy
    info["meta_test_seconds"] = time.perf_counter() - t1
    return info


def reference_results(meta: MetaRecipeConfig, device: str) -> dict:
    """Random actions, the charge and the scripted red doctrine on all four scenarios (the scale of the metrics)."""
    from uavswarm.maddpg.evaluation import charge_policy_module, evaluate, random_policy, scripted_policy_module
    from uavswarm.scenario import scenario_config

    test = meta.meta_test
    out: dict = {}
    for name, policy in (("random", random_policy), ("charge", charge_policy_module), ("scripted", scripted_policy_module)):
        for scenario in TRAIN_SCENARIOS + TEST_SCENARIOS:
            cfg = scenario_config(scenario, **meta.scenario_overrides)
            res = evaluate(policy, cfg, num_battles=test.eval_battles, seed=test.eval_seed, device=device)
            out.setdefault(name, {})[scenario] = res.as_dict()
    return out


def _evaluate_xi(xi: dict, recipe, test: MetaTestConfig, scenario: str, device: str, max_steps: int | None) -> EvalResult:
    """Table 4 metrics of ξ itself on ``scenario`` (no adaptation), with the meta-test's battles and seed."""
    from uavswarm.maddpg.evaluation import evaluate
    from uavswarm.maddpg.learner import MADDPGLearner
    from uavswarm.meta.mw_maddpg import load_initialization, make_task_env
    from uavswarm.scenario import scenario_config

    cfg = scenario_config(scenario, **({} if max_steps is None else {"max_steps": max_steps}))
    learner = MADDPGLearner.from_env(make_task_env(cfg, 1, 0, device), network=recipe.network, device=device)
    load_initialization(learner, xi)
    return evaluate(learner.policy, cfg, num_battles=test.eval_battles, seed=test.eval_seed, device=device)


# ---------------------------------------------------------------------------- report
def _mean_std(values: list[float]) -> tuple[float, float]:
    t = torch.tensor(values, dtype=torch.float64)
    return float(t.mean()), float(t.std(unbiased=False)) if len(values) > 1 else 0.0


def aggregate(units: list[dict]) -> dict:
    """``{phase: {scenario: {method: {metric: (mean, std over seeds)}}}}`` from per-seed means."""
    table: dict = {"after": {}, "before": {}, "train": {}}
    for unit in units:
        m = unit["method"]
        for scenario, res in unit["test"].items():
            for phase in ("after", "before"):
                cell = table[phase].setdefault(scenario, {}).setdefault(m, {k: [] for k in METRICS})
                for k in METRICS:
                    cell[k].append(res[phase][k][0])
        for scenario, res in unit["train_eval"].items():
            cell = table["train"].setdefault(scenario, {}).setdefault(m, {k: [] for k in METRICS})
            for k in METRICS:
                cell[k].append(res[k][0])
    return {phase: {s: {m: {k: _mean_std(v) for k, v in cell.items()} for m, cell in by_m.items()}
                    for s, by_m in by_s.items()} for phase, by_s in table.items()}


def _cell(ms: tuple[float, float]) -> str:
    return f"{ms[0]:.2f} ± {ms[1]:.2f}"


def markdown_report(agg: dict, units: list[dict], args: argparse.Namespace, seconds: float, cpu_seconds: float,
                    recipes_used: dict, references: dict | None = None) -> str:
    seeds = sorted({u["seed"] for u in units})
    methods = [m for m in METHODS if any(u["method"] == m for u in units)]
    names = {"reward": "reward", "success_rate": "success %", "ruin_number": "ruin number",
             "detect_alive": "detect alive", "attack_alive": "attack alive"}
    lines = ["# MW-MADDPG against MAML-MADDPG, MADDPG, domain-randomized MADDPG and from scratch (paper Table 4)", ""]
    frames = {m: sorted({u["pretrain_frames"] for u in units if u["method"] == m}) for m in methods}
    adapt = sorted({r["frames"] for u in units for r in u["test"].values()})
    lines += [
        f"Budget `{args.budget}`, seeds {seeds} (mean ± std over the seeds' means). Pre-training frames: "
        + ", ".join(f"{m} {'/'.join(map(str, frames[m]))}" for m in methods)
        + f". Adaptation on each test scenario: {'/'.join(map(str, adapt))} frames, the same for every method. "
        f"Wall time of this call {seconds:.0f} s (process CPU time {cpu_seconds:.0f} s); the (method, seed) runs "
        f"took {sum(u['pretrain_seconds'] + u['meta_test_seconds'] for u in units) / 60:.1f} min of wall time in "
        "all, counting runs reused by --resume or run by parallel workers.",
        "",
        "Recipes: " + ", ".join(f"{m}: `{p}`" for m, p in recipes_used.items() if m in methods or m == "learner")
        + ". Every arm's learner (network, losses, optimisers, noise, replay) is the MADDPG recipe's; "
        "dr-maddpg pre-trains on the `random` task distribution (a new layout per battle), scratch not at all.",
        "",
        "## Adaptation on the test scenarios: every arm, 95 % confidence intervals, significance",
        "",
        comparison_markdown(compare(units, TEST_SCENARIOS, arms=methods), PAPER_TABLE4),
    ]

    def with_paper(title: str, phase: str, scenarios: tuple[str, ...]) -> list[str]:
        """A table of ``agg[phase]`` with the paper's success rate and reward beside each row."""
        out = ["", title, "",
               "| scenario | method | " + " | ".join(names[k] for k in METRICS) + " | paper success % | paper reward |",
               "|---|---|" + "---|" * (len(METRICS) + 2)]
        for scenario in scenarios:
            for m in methods:
                row = agg[phase].get(scenario, {}).get(m)
                if row is None:
                    continue
                paper = PAPER_TABLE4.get(m, {}).get(scenario)
                ps = _cell(paper["success_rate"]) if paper else "—"
                pr = _cell(paper["reward"]) if paper else "—"
                out.append(f"| {scenario} | {m} | " + " | ".join(_cell(row[k]) for k in METRICS) + f" | {ps} | {pr} |")
        return out

    lines += with_paper("## Test scenarios after adaptation (ours | paper Table 4)", "after", TEST_SCENARIOS)
    lines += ["", "## Test scenarios, cold start (the initialization before any adaptation)", "",
              "| scenario | method | " + " | ".join(names[k] for k in METRICS) + " |",
              "|---|---|" + "---|" * len(METRICS)]
    for scenario in TEST_SCENARIOS:
        for m in methods:
            row = agg["before"].get(scenario, {}).get(m)
            if row is not None:
                lines.append(f"| {scenario} | {m} | " + " | ".join(_cell(row[k]) for k in METRICS) + " |")
    lines += with_paper("## Training scenarios (the initialization, no adaptation; paper: the trained policy)",
                        "train", TRAIN_SCENARIOS)
    if references:
        lines += ["", "## References: random actions, charge (straight on at full speed, command post targeted) and the scripted red doctrine (no learning)", "",
                  "| scenario | policy | " + " | ".join(names[k] for k in METRICS) + " |",
                  "|---|---|" + "---|" * len(METRICS)]
        for scenario in TRAIN_SCENARIOS + TEST_SCENARIOS:
            for name, by_s in references.items():
                row = by_s[scenario]
                lines.append(f"| {scenario} | {name} | " + " | ".join(f"{row[k][0]:.2f} ± {row[k][1]:.2f}" for k in METRICS) + " |")
        lines += ["", "(± here is over battles, not seeds.)"]
    lines += ["", "Paper, §5.2.1 (Fig. 6–7): mean test reward MW / MAML / MADDPG = -1.39 / -1.59 / -4.93 "
              "(test-1), -2.25 / -2.18 / -4.05 (test-2); MW-MADDPG success 77.71 / 72.21 %. The paper's "
              "budget is ~5e5 meta-training episodes; compare the ordering, not the levels.", ""]
    return "\n".join(lines)


def write_plots(units: list[dict], out: Path) -> list[Path]:
    from uavswarm.meta.plots import plot_curves, plot_weights

    written = []
    for metric, label, name, bounds in (("reward", "team episode reward", "reward_curves.png", None),
                                        ("success_rate", "success rate (%)", "success_curves.png", (0.0, 100.0))):
        curves: dict = {}
        for u in units:
            for scenario, res in u["test"].items():
                points = [(f, r[metric][0]) for f, r in res["curve"]]
                curves.setdefault(scenario, {}).setdefault(u["method"], []).append(points)
        if curves:
            written.append(plot_curves(curves, out / name, ylabel=label, bounds=bounds, band="ci",
                                       title=f"adaptation: {label} against adaptation frames "
                                       "(mean, 95 % CI over seeds)"))
    mw = [u for u in units if u["method"] == "mw-maddpg" and u.get("weights_history")]
    if mw:
        written.append(plot_weights({f"seed {u['seed']}": torch.tensor(u["weights_history"]) for u in mw},
                                    out / "task_weights.png", labels=mw[0].get("task_names"),
                                    title="MW-MADDPG task weights W_k over the meta steps"))
    return written


def write_gif(policy, args: argparse.Namespace, out: Path, seed: int, max_steps: int | None) -> Path:
    from uavswarm.envs import SwarmEnv, record_episode

    env = SwarmEnv("test-1", num_envs=1, device=args.device, seed=seed,
                   **({} if max_steps is None else {"max_steps": max_steps}))
    return record_episode(env, policy, out / "battle_test-1.gif", progress=not args.no_progress)


# ---------------------------------------------------------------------------- main
def load_base_recipes(args: argparse.Namespace) -> dict:
    """The three recipes of the run, with one learner for every arm (the MADDPG recipe's tables).

    Raises:
        ConfigError: a bad recipe, a MW recipe with uniform weights, a MAML recipe without, or
            ``--adapt-gate`` with a MADDPG recipe that has no gate (one line, before any work).
    """
    try:
        base = {"maddpg": load_recipe(args.recipe_maddpg)}
        # one learner for every arm: the MADDPG recipe's [maddpg], [network], [exploration], [replay]
        base["mw-maddpg"] = with_learner(load_meta_recipe(args.recipe_mw), base["maddpg"])
        base["maml-maddpg"] = with_learner(load_meta_recipe(args.recipe_maml), base["maddpg"])
        if args.adapt_gate:
            train = base["maddpg"].train
            if train.revert_margin is None:
                raise ConfigError(f"--adapt-gate: {args.recipe_maddpg} has no policy gate (train.revert_margin)")
            gate = dict(revert_margin=train.revert_margin, gate_actor_lr=train.gate_actor_lr,
                        gate_every=train.eval_every, gate_battles=train.eval_battles,
                        gate_seed=train.eval_seed if train.eval_seed is not None else 2026)
            for m in ("mw-maddpg", "maml-maddpg"):
                base[m] = base[m].replace(meta_test=base[m].meta_test.replace(**gate))
    except ConfigError as err:  # run_main prints it in one line and exits with status 2
        raise ConfigError(str(err).splitlines()[0]) from None
    if base["mw-maddpg"].method != "mw-maddpg":
        raise ConfigError(f"--recipe-mw {args.recipe_mw} has meta.weighting='uniform' (that is MAML-MADDPG)")
    if base["maml-maddpg"].method != "maml-maddpg":
        raise ConfigError(f"--recipe-maml {args.recipe_maml} must set meta.weighting = 'uniform'")
    return base


def main(argv: list[str] | None = None) -> dict:
    """Run the comparison; returns ``{"table": markdown, "aggregate": ..., "files": [...], "seconds": s}``."""
    args = parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    torch.set_num_threads(args.threads)
    out = Path(args.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = load_base_recipes(args)
    recipes = {
        "mw-maddpg": lambda s: scaled_meta_recipe(base["mw-maddpg"], args, s),
        "maml-maddpg": lambda s: scaled_meta_recipe(base["maml-maddpg"], args, s),
    }
    recipes["maddpg"] = lambda s: scaled_maddpg_recipe(base["maddpg"], scaled_meta_recipe(base["mw-maddpg"], args, s), args)
    recipes_used = {"mw-maddpg": args.recipe_mw, "maml-maddpg": args.recipe_maml, "maddpg": args.recipe_maddpg,
                    "learner": args.recipe_maddpg}

    t0, c0 = time.perf_counter(), time.process_time()
    units: list[dict] = []
    keep: dict = {}
    plan = [(m, s) for s in args.seeds for m in METHODS if m in args.methods]
    bar = None
    if not args.no_progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(plan), desc="main job", unit="run", position=0)
    for method, seed in plan:
        done_file = out / "results" / f"{method}-seed{seed}.json"
        if args.resume and done_file.is_file():
            units.append(json.loads(done_file.read_text()))
        else:
            unit = run_unit(method, seed, recipes, args, out, keep)
            done_file.parent.mkdir(parents=True, exist_ok=True)
            tmp = done_file.with_suffix(".tmp")
            tmp.write_text(json.dumps(unit))
            tmp.replace(done_file)
            units.append(unit)
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{method} seed {seed} done")
    if bar is not None:
        bar.close()
    if args.no_report:
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        return {"table": "", "aggregate": aggregate(units), "files": [], "seconds": seconds, "cpu_seconds": cpu,
                "units": units}

    references = None
    if not args.no_references:
        references = reference_results(recipes["mw-maddpg"](args.seeds[0]), args.device)
    files = write_plots(units, out)
    if not args.no_gif and "mw-maddpg" in args.methods:
        policy = keep.get("gif_policy")
        if policy is None:  # resumed: play the meta-learned initialization itself
            from uavswarm.maddpg.learner import MADDPGLearner
            from uavswarm.meta.mw_maddpg import load_initialization, make_task_env

            env = make_task_env("test-1", 1, args.seeds[0], args.device)
            learner = MADDPGLearner.from_env(env, network=recipes["mw-maddpg"](args.seeds[0]).network, device=args.device)
            load_initialization(learner, out / f"mw-maddpg-seed{args.seeds[0]}" / "xi.pt")
            policy = learner.policy
        files.append(write_gif(policy, args, out, args.seeds[0], recipes["mw-maddpg"](args.seeds[0]).max_steps))
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    agg = aggregate(units)
    table = markdown_report(agg, units, args, seconds, cpu, recipes_used, references)
    (out / "results.md").write_text(table)
    (out / "results.json").write_text(json.dumps({"aggregate": agg, "units": units, "references": references,
                                                  "comparison": compare(units, TEST_SCENARIOS,
                                                                        arms=[m for m in METHODS if m in args.methods]),
                                                  "seconds": seconds,
                                                  "cpu_seconds": cpu, "argv": sys.argv[1:] if argv is None else argv}))
    log_summary_media(args, out, files)
    files += [out / "results.md", out / "results.json"]
    print(table)
    print("wrote: " + ", ".join(str(f) for f in files))
    return {"table": table, "aggregate": agg, "files": files, "seconds": seconds, "cpu_seconds": cpu, "units": units}


if __name__ == "__main__":
    sys.exit(run_main(main))
