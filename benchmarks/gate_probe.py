"""Gate probe: from one winning incumbent, how do the policy gate's settings and the actor step fare?

The policy gate (``train.revert_margin``, ``docs/maddpg.md`` → "Holding winning play") holds a
policy that wins, but with the Table 3 actor step it stops improving once it binds. This
probe separates the two questions that matter there, on one shared starting point:

1. It trains a gated recipe (default ``recipes/maddpg_rper_forget_ego_gated.toml``) until its
   gate has accepted a candidate with at least ``--win`` % success, and checkpoints that
   trainer (``--checkpoint``; an existing checkpoint there is reused, so variants can be
   added later against the same start). The checkpoint holds the replay buffer: about
   0.6 GB with the recipe's 100 k transitions.
2. ``--perturb``: adds Gaussian noise of each ``--sigmas`` std to the incumbent's parameters
   (all actors, then only the detect actor, then only the attack actor; ``--draws`` draws
   each) and evaluates the perturbed policies on the gate's own battles. This measures how
   sharply the win rate depends on the parameters.
3. Each ``--variant EVERY:LR`` restores the checkpoint, sets the actor learning rate to ``LR``
   and the gate interval to ``EVERY`` iterations, trains for ``--minutes`` of wall clock
   with the gate on, and reports the accepted candidates, the best gate score and the
   incumbent's success on three fresh seeds (1, 2, 3; ``--battles`` battles each), which the
   gate never selected on.
4. ``--drift``: where do the gradient steps take a candidate from the incumbent? For each
   actor learning rate of ``--drift-lrs`` (``0``: the critics train, the actors do not), it
   restores the checkpoint, starts the candidate at the incumbent and trains
   ``--drift-iterations`` iterations (collection and the recipe's gradient steps, no gate).
   Every 2 iterations the incumbent and the candidate play the same ``--drift-battles``
   fresh battles (one batched env, seeds 4242 + k; success rate, team reward and the UAVs
   alive at the battle's end), and the candidate's actions on the
   replay's first 20,000 observations are compared with the incumbent's: the mean shift of
   every motion column per group, and the share of attack UAVs whose target changes. So a
   candidate that loses the incumbent's wins along a consistent direction of the critic's
   action gradient, rather than by noise, shows.
5. ``--heads``: which part of the policy loses the wins? Like ``--drift`` (at each
   ``--drift-lrs`` rate), but every 2 iterations the incumbent, the candidate and policies
   made of the incumbent with one part of the candidate swapped in — the detect actor, the
   attack actor's motion columns (turn, acceleration), its target columns — play the same
   ``--drift-battles`` fresh battles (common random numbers). At the end the incumbent and
   the candidate also play *with* the collection noise (the learner's ε, and × 0.3, × 0.1):
   is the candidate better at the noisy play the critics are fit to?
6. ``--climb GATES``: does another gate climb from the same incumbent? It restores the
   checkpoint into a trainer of ``--climb-recipe`` (a gated recipe, e.g. the line-search
   gate's ``recipes/maddpg_rper_forget_ego_line.toml``; its actor learning rate, or its
   ``gate_actor_lr`` once its gate has restored a winning incumbent), trains ``GATES`` gate
   intervals and, every 8 of them, plays the starting incumbent and the current one on the
   same ``--climb-battles`` fresh battles (seed 999, common random numbers).

Run (two seeds at a time fit the 2 cores)::

    OMP_NUM_THREADS=1 python benchmarks/gate_probe.py --seed 1 --minutes 4 \
        --variant 2:1e-4 --variant 1:1e-4 --variant 2:3e-6 --variant 1:1e-5
    OMP_NUM_THREADS=1 python benchmarks/gate_probe.py --seed 1 --perturb --no-variants
    OMP_NUM_THREADS=1 python benchmarks/gate_probe.py --seed 21 --win 50 --drift --no-variants
    OMP_NUM_THREADS=1 python benchmarks/gate_probe.py --seed 21 --win 50 --heads --drift-lrs 3e-6 --no-variants
    OMP_NUM_THREADS=1 python benchmarks/gate_probe.py --seed 21 --win 50 --no-variants --climb 32 \
        --climb-recipe recipes/maddpg_rper_forget_ego_line.toml
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from uavswarm.envs import SwarmEnv
from uavswarm.maddpg.config import load_recipe
from uavswarm.maddpg.evaluation import METRICS, evaluate, summarize
from uavswarm.maddpg.models import MOTION_DIM
from uavswarm.maddpg.population import PopulationPolicy, evaluate_population
from uavswarm.maddpg.trainer import MADDPGTrainer, _paired_env

ROOT = Path(__file__).resolve().parents[1]


def parse_variant(text: str) -> tuple[int, float]:
    """``"EVERY:LR"`` as ``(eval_every, actor_lr)``.

    Examples:
        >>> parse_variant("2:3e-6")
        (2, 3e-06)
    """
    every, sep, lr = text.partition(":")
    try:
        out = int(every), float(lr)
    except ValueError:
        out = None
    if not sep or out is None or out[0] < 1 or out[1] <= 0:
        raise argparse.ArgumentTypeError(f"--variant {text!r}: expected EVERY:LR with EVERY >= 1 and LR > 0")
    return out


def _trainer(recipe, scenario: str) -> MADDPGTrainer:
    return MADDPGTrainer(recipe, env_fn=lambda n, seed: SwarmEnv(scenario, num_envs=n, seed=seed))


def first_win(recipe, scenario: str, win: float, checkpoint: Path, max_minutes: float) -> None:
    """Train until the gate's best score reaches ``win`` % and checkpoint that trainer."""
    trainer = _trainer(recipe, scenario)
    start = time.perf_counter()
    while trainer.best is None or trainer.best["success_rate"] < win:
        if time.perf_counter() - start > max_minutes * 60:
            raise SystemExit(f"no gate evaluation reached {win} % within {max_minutes} minutes")
        trainer.train(frames=recipe.train.frames_per_batch * recipe.train.eval_every, progress=False)
    print(f"incumbent: {trainer.best['success_rate']:.1f} % on the gate's battles after {trainer.frames} frames "
          f"({(time.perf_counter() - start) / 60:.1f} min)", flush=True)
    trainer.save_checkpoint(checkpoint)


def perturb(recipe, scenario: str, checkpoint: Path, sigmas: list[float], draws: int, battles: int) -> list[str]:
    """Success of the incumbent with Gaussian parameter noise, per actor group and std."""
    trainer = _trainer(recipe, scenario)
    trainer.load_checkpoint(checkpoint)
    env = SwarmEnv(scenario, num_envs=battles, seed=recipe.train.eval_seed)

    def score(actors) -> float:
        return float(evaluate(TensorDictSequential(*actors.values()), env=env, num_battles=battles,
                              seed=recipe.train.eval_seed).success_rate.mean)

    gen = torch.Generator().manual_seed(0)
    lines = [f"incumbent, unperturbed: {score(trainer._acting):.1f} %",
             "| perturbed | " + " | ".join(f"σ = {s:g}" for s in sigmas) + " |",
             "|---|" + "---|" * len(sigmas)]
    print("\n".join(lines), flush=True)
    for which in ("all", *trainer.groups):
        cells = []
        for sigma in sigmas:
            runs = []
            for _ in range(draws):
                actors = copy.deepcopy(trainer._acting)
                with torch.no_grad():
                    for group, module in actors.items():
                        if which in ("all", group):
                            for p in module.parameters():
                                p.add_(torch.randn(p.shape, generator=gen) * sigma)
                runs.append(score(actors))
            cells.append(" / ".join(f"{r:.0f}" for r in runs))
        lines.append(f"| {which} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    return lines


def run_variant(recipe, scenario: str, checkpoint: Path, every: int, lr: float, minutes: float,
                battles: int) -> str:
    """Gate every ``every`` iterations with actor lr ``lr`` for ``minutes``, from the checkpoint."""
    recipe = recipe.replace(train=recipe.train.replace(eval_every=every, gate_actor_lr=None))
    trainer = _trainer(recipe, scenario)
    trainer.load_checkpoint(checkpoint)
    # from here on the actors step at `lr`: now, and after every restore to the incumbent
    for group in (*trainer.learner.actor_optimizer.param_groups, *trainer.incumbent["actor_optimizer"]["param_groups"]):
        group["lr"] = lr
    accepted = []
    gate = trainer.gate

    def counting_gate(result):
        rejected = gate(result)
        if not rejected:
            accepted.append(f"{float(result.success_rate.mean):.0f}")
        return rejected

    trainer.gate = counting_gate
    start, gates, frames0 = time.perf_counter(), 0, trainer.frames
    while gates == 0 or time.perf_counter() - start < minutes * 60:  # at least one gate
        trainer.train(frames=recipe.train.frames_per_batch * every, progress=False)
        gates += 1
    fresh = [float(evaluate(trainer.policy, scenario, num_battles=battles, seed=s).success_rate.mean)
             for s in (1, 2, 3)]
    line = (f"| {every} | {lr:g} | {gates} | {len(accepted)} ({' '.join(accepted[-8:]) or '-'}) | "
            f"{trainer.best['success_rate']:.1f} | {sum(fresh) / 3:.1f} ({' / '.join(f'{x:.0f}' for x in fresh)}) | "
            f"{trainer.frames - frames0} |")
    print(line, flush=True)
    return line


def _candidate_trainer(recipe, scenario: str, checkpoint: Path, lr: float) -> MADDPGTrainer:
    """The checkpoint's trainer with its learner's actors at the incumbent, stepping at ``lr`` (no gate_actor_lr)."""
    trainer = _trainer(recipe.replace(train=recipe.train.replace(gate_actor_lr=None)), scenario)
    trainer.load_checkpoint(checkpoint)
    trainer.learner.load_actor_state(trainer.incumbent)
    for group in trainer.learner.actor_optimizer.param_groups:
        group["lr"] = lr if lr > 0 else 0.0
    return trainer


def _every_second_iteration(trainer: MADDPGTrainer, iterations: int):
    """Collect and take the recipe's gradient steps ``iterations`` times (no gate); yield after every second."""
    for it in range(1, iterations + 1):
        trainer.collect(trainer.recipe.train.frames_per_batch)
        for _ in range(trainer.recipe.maddpg.updates_per_batch):
            trainer.train_step()
        if it % 2 == 0:
            yield it


def drift(recipe, scenario: str, checkpoint: Path, lr: float, iterations: int, battles: int) -> list[str]:
    """Train a candidate from the checkpoint's incumbent with actor lr ``lr`` (no gate); table rows.

    Every 2 iterations: incumbent and candidate success and team episode reward on the same
    fresh ``battles`` battles, the mean shift of each group's motion columns on the replay's first 20,000 observations and
    the share of changed attack targets there.
    """
    trainer = _candidate_trainer(recipe, scenario, checkpoint, lr)
    observations = trainer.replay_buffer[: min(20_000, len(trainer.replay_buffer))].clone()  # new data overwrite rows
    incumbent = copy.deepcopy(trainer.learner.actors)

    def actions(actors):
        with torch.no_grad():
            return {g: actors[g](observations.get((g, "observation"))) for g in trainer.groups}

    before = actions(incumbent)
    env = _paired_env(trainer._env_fn(2 * battles, 4242), 2)  # both policies meet the same battles, as in the gate
    rows = []
    for it in _every_second_iteration(trainer, iterations):
        inc, cand = evaluate_population(trainer.learner.actors, [trainer.incumbent, trainer.learner.actor_state()],
                                        env, battles, 4242 + it)
        after = actions(trainer.learner.actors)
        shifts = []
        for g in trainer.groups:
            shift = (after[g][..., :MOTION_DIM] - before[g][..., :MOTION_DIM]).mean(dim=tuple(range(after[g].dim() - 1)))
            shifts.append(f"{g} {shift[0]:+.3f} / {shift[1]:+.3f}")
        flips = (after["attack"][..., MOTION_DIM:].argmax(-1) != before["attack"][..., MOTION_DIM:].argmax(-1)).float().mean()
        rows.append(f"| {lr:g} | {trainer.learner.num_updates} | {float(inc.success_rate.mean):.1f} | "
                    f"{float(cand.success_rate.mean):.1f} | {' · '.join(shifts)} | {100 * float(flips):.1f} | "
                    f"{float(inc.reward.mean):.2f} | {float(cand.reward.mean):.2f} | "
                    f"{float(inc.attack_alive.mean):.2f} / {float(cand.attack_alive.mean):.2f} | "
                    f"{float(inc.detect_alive.mean):.2f} / {float(cand.detect_alive.mean):.2f} |")
        print(rows[-1], flush=True)
    return rows


class SpliceColumns(nn.Module):
    """One group's actor whose motion columns come from ``motion`` and target columns from ``target``."""

    def __init__(self, motion: nn.Module, target: nn.Module) -> None:
        super().__init__()
        self.motion, self.target = motion, target

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.cat((self.motion(obs)[..., :MOTION_DIM], self.target(obs)[..., MOTION_DIM:]), -1)


#: ``--heads`` policies: for each group, where its (motion, target) columns come from.
HEAD_SWAPS = {
    "incumbent": {},
    "candidate": {"detect": ("cand", "cand"), "attack": ("cand", "cand")},
    "candidate's detect actor": {"detect": ("cand", "cand")},
    "candidate's attack motion": {"attack": ("cand", "inc")},
    "candidate's attack targets": {"attack": ("inc", "cand")},
}


def spliced_policy(incumbent: nn.ModuleDict, candidate: nn.ModuleDict, swaps: dict) -> TensorDictSequential:
    """The incumbent's actors with the candidate's columns swapped in per ``swaps`` (a :data:`HEAD_SWAPS` value)."""
    source = {"inc": incumbent, "cand": candidate}
    modules = []
    for g, actor in incumbent.items():
        motion, target = swaps.get(g, ("inc", "inc"))
        net = SpliceColumns(copy.deepcopy(source[motion][g].module), copy.deepcopy(source[target][g].module))
        modules.append(TensorDictModule(net, in_keys=[(g, "observation")], out_keys=[(g, "action")]))
    return TensorDictSequential(*modules)


def heads(recipe, scenario: str, checkpoint: Path, lr: float, iterations: int, battles: int) -> list[str]:
    """Train a candidate from the incumbent (no gate) and score it one part at a time; table rows."""
    trainer = _candidate_trainer(recipe, scenario, checkpoint, lr)
    incumbent = copy.deepcopy(trainer.learner.actors)
    env = _paired_env(trainer._env_fn(len(HEAD_SWAPS) * battles, 4242), len(HEAD_SWAPS))
    rows = []
    for it in _every_second_iteration(trainer, iterations):
        policies = [spliced_policy(incumbent, trainer.learner.actors, swaps) for swaps in HEAD_SWAPS.values()]
        result = evaluate(PopulationPolicy(policies, battles, list(incumbent)), env=env,
                          num_battles=len(policies) * battles, seed=4242 + it)
        parts = [summarize({m: result.per_battle[m][c * battles:(c + 1) * battles] for m in METRICS})
                 for c in range(len(policies))]
        rows.append(f"| {lr:g} | {trainer.learner.num_updates} | "
                    + " | ".join(f"{float(r.success_rate.mean):.1f} ({float(r.reward.mean):.1f})" for r in parts) + " |")
        print(rows[-1], flush=True)
    candidate, inc_state = trainer.learner.actor_state(), copy.deepcopy(trainer.incumbent)
    for scale in (1.0, 0.3, 0.1):
        cells = [noisy_success(trainer, state, scale, battles) for state in (inc_state, candidate)]
        print(f"with the collection noise × {scale:g}: incumbent {cells[0]:.1f} %, candidate {cells[1]:.1f} % "
              f"(battles finished in 300 steps of {battles} envs, seed 999)", flush=True)
    trainer.learner.load_actor_state(candidate)
    return rows


def noisy_success(trainer: MADDPGTrainer, state: dict, eps_scale: float, battles: int, steps: int = 300) -> float:
    """Success % of the actors ``state`` played *with* the learner's exploration noise (its eps × ``eps_scale``).

    The same env seed and torch seed for every call, so two policies meet the same battles and
    the same noise draws until their actions part them.
    """
    from torchrl.envs import InitTracker, TransformedEnv
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    learner = trainer.learner
    learner.load_actor_state(state)
    saved = {g: noise.eps.detach().clone() for g, noise in learner.noises.items()}
    try:
        for g, noise in learner.noises.items():
            noise.eps.data.mul_(eps_scale)
        env = TransformedEnv(trainer._env_fn(battles, 999), InitTracker())
        torch.manual_seed(999)
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            rollout = env.rollout(steps, learner.exploration_policy, break_when_any_done=False)
    finally:
        for g, noise in learner.noises.items():
            noise.eps.data.copy_(saved[g])
    done = rollout["next", "done"].squeeze(-1)
    return 100.0 * float(rollout["next", "episode", "win"].squeeze(-1)[done].float().mean()) if done.any() else float("nan")


def climb(recipe, scenario: str, checkpoint: Path, gates: int, battles: int) -> list[str]:
    """Train ``gates`` gate intervals of ``recipe`` from the checkpoint; start against current incumbent, table rows."""
    trainer = _trainer(recipe, scenario)
    trainer.load_checkpoint(checkpoint)
    trainer.learner.load_actor_state(trainer.incumbent)
    if recipe.train.gate_actor_lr is None:  # the checkpoint's optimizer state carries the rate of its own gate
        for group in (*trainer.learner.actor_optimizer.param_groups, *trainer.incumbent["actor_optimizer"]["param_groups"]):
            group["lr"] = recipe.maddpg.actor_lr
    trainer._apply_gate_actor_lr()
    start = copy.deepcopy(trainer.incumbent)
    env = _paired_env(trainer._env_fn(2 * battles, 999), 2)
    t0, frames0, rows = time.process_time(), trainer.frames, []
    for gate in range(1, gates + 1):
        trainer.train(frames=recipe.train.frames_per_batch * recipe.train.eval_every, progress=False)
        if gate % 8 and gate != gates:
            continue
        first, now = evaluate_population(trainer.learner.actors, [start, trainer.incumbent], env, battles, 999)
        adopted = trainer.line_adopted if recipe.train.gate_rule == "line" else "-"
        rows.append(f"| {gate} | {float(first.success_rate.mean):.1f} | {float(now.success_rate.mean):.1f} | "
                    f"{float(first.reward.mean):.2f} | {float(now.reward.mean):.2f} | {adopted} | {trainer.reverts} | "
                    f"{trainer.frames - frames0} | {time.process_time() - t0:.0f} |")
        print(rows[-1], flush=True)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipe", default=str(ROOT / "recipes" / "maddpg_rper_forget_ego_gated.toml"),
                   help="a gated MADDPG recipe (train.revert_margin set)")
    p.add_argument("--scenario", default="train-1", help="training and evaluation scenario (default train-1)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    p.add_argument("--win", type=float, default=40.0, help="gate score %% that makes the starting incumbent (default 40)")
    p.add_argument("--max-minutes", type=float, default=15.0, help="give up finding that incumbent after this long")
    p.add_argument("--checkpoint", default=None,
                   help="checkpoint folder of the starting trainer (default runs/gate_probe/<recipe>-<scenario>-seed<seed>); "
                        "reused if present")
    p.add_argument("--variant", action="append", type=parse_variant, default=None, metavar="EVERY:LR",
                   help="gate interval in iterations and actor lr (repeatable; default 2:1e-4 and 2:3e-6)")
    p.add_argument("--no-variants", action="store_true", help="run no variant (e.g. only --perturb)")
    p.add_argument("--minutes", type=float, default=4.0, help="wall-clock minutes per variant (default 4)")
    p.add_argument("--perturb", action="store_true", help="also measure the incumbent's sensitivity to parameter noise")
    p.add_argument("--sigmas", type=float, nargs="+", default=[1e-4, 3e-4, 1e-3, 3e-3], help="noise stds for --perturb")
    p.add_argument("--draws", type=int, default=3, help="noise draws per std and group (default 3)")
    p.add_argument("--battles", type=int, default=64, help="battles per fresh-seed evaluation (default 64)")
    p.add_argument("--drift", action="store_true",
                   help="train candidates from the incumbent without a gate and measure where they go")
    p.add_argument("--heads", action="store_true",
                   help="like --drift, and score the candidate's detect actor, attack motion and attack targets one at a time")
    p.add_argument("--drift-lrs", type=float, nargs="+", default=[3e-6, 3e-7, 0.0],
                   help="actor learning rates of --drift (0: the actors do not step; default 3e-6 3e-7 0)")
    p.add_argument("--drift-iterations", type=int, default=8, help="iterations per --drift rate (default 8)")
    p.add_argument("--drift-battles", type=int, default=256, help="battles per policy per --drift evaluation (default 256)")
    p.add_argument("--climb", type=int, default=0, metavar="GATES",
                   help="train this many gate intervals of --climb-recipe from the checkpoint's incumbent")
    p.add_argument("--climb-recipe", default=None, help="the gated recipe of --climb (default: --recipe)")
    p.add_argument("--climb-battles", type=int, default=512, help="battles per policy of --climb's comparisons (default 512)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    args = p.parse_args(argv)
    if args.drift and (args.drift_iterations < 2 or args.drift_battles < 1 or any(lr < 0 for lr in args.drift_lrs)):
        p.error("--drift needs --drift-iterations >= 2, --drift-battles >= 1 and --drift-lrs >= 0")
    if args.climb < 0 or args.climb_battles < 1:
        p.error("--climb needs GATES >= 0 and --climb-battles >= 1")
    torch.set_num_threads(args.threads)
    recipe = load_recipe(args.recipe)
    if recipe.train.revert_margin is None:
        raise SystemExit(f"error: {args.recipe} has no policy gate (train.revert_margin)")
    recipe = recipe.replace(
        train=recipe.train.replace(scenario=args.scenario, seed=args.seed, checkpoint_every=0, progress_bar=False),
        logger=recipe.logger.replace(backend="none"),
    )
    checkpoint = Path(args.checkpoint or ROOT / "runs" / "gate_probe" / f"{recipe.name}-{args.scenario}-seed{args.seed}")
    if not checkpoint.exists():
        first_win(recipe, args.scenario, args.win, checkpoint, args.max_minutes)
    print(f"# gate probe: {Path(args.recipe).name}, seed {args.seed}, start {checkpoint}", flush=True)
    if args.perturb:
        perturb(recipe, args.scenario, checkpoint, args.sigmas, args.draws, recipe.train.eval_battles)
    if args.drift:
        print("| actor lr | updates | incumbent % | candidate % | mean action shift (turn / acceleration) "
              "| attack targets changed % | incumbent reward | candidate reward "
              "| attack UAVs alive at the end (incumbent / candidate) | detect UAVs alive |\n"
              "|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|", flush=True)
        for lr in args.drift_lrs:
            drift(recipe, args.scenario, checkpoint, lr, args.drift_iterations, args.drift_battles)
    if args.climb:
        climber = load_recipe(args.climb_recipe or args.recipe)
        if climber.train.revert_margin is None:
            raise SystemExit(f"error: {args.climb_recipe} has no policy gate (train.revert_margin)")
        climber = climber.replace(
            train=climber.train.replace(scenario=args.scenario, seed=args.seed, checkpoint_every=0, progress_bar=False),
            logger=climber.logger.replace(backend="none"),
        )
        print(f"# climb: {climber.name} from the incumbent, {args.climb_battles} shared battles per policy (seed 999)\n"
              "| gates | start % | incumbent % | start reward | incumbent reward | adopted copies | restores "
              "| frames | CPU s |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|", flush=True)
        climb(climber, args.scenario, checkpoint, args.climb, args.climb_battles)
    if args.heads:
        print("| actor lr | updates | " + " | ".join(f"{name} % (reward)" for name in HEAD_SWAPS) + " |\n"
              "|---:|---:|" + "---:|" * len(HEAD_SWAPS), flush=True)
        for lr in args.drift_lrs:
            heads(recipe, args.scenario, checkpoint, lr, args.drift_iterations, args.drift_battles)
    if not args.no_variants:
        print("| every | actor lr | gates | accepted (last scores) | best gate score | incumbent on seeds 1/2/3 | frames |\n"
              "|---:|---:|---:|---|---:|---|---:|", flush=True)
        for every, lr in args.variant or [(2, 1e-4), (2, 3e-6)]:
            run_variant(recipe, args.scenario, checkpoint, every, lr, args.minutes, args.battles)
    return 0


if __name__ == "__main__":
    sys.exit(main())
