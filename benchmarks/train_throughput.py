"""Training-loop throughput: our MADDPG loop against a plain TorchRL MADDPG loop, same run.

"Plain TorchRL" is the loop of TorchRL's multi-agent DDPG tutorial
(``tutorials/multiagent_competitive_ddpg.py``): per group a ``MultiAgentMLP`` actor with
``TanhModule``, ``AdditiveGaussianModule`` exploration, a ``MultiAgentMLP`` critic over the
group's own observations and actions (``centralized=True``), one ``DDPGLoss`` + ``SoftUpdate``
+ two Adam optimisers per group, one uniform ``ReplayBuffer`` per group, and a collector
over the same env. Both loops use the same ``SwarmEnv`` (scenario, ``num_envs``), the same
``frames_per_batch``, minibatch size, gradient steps per batch, hidden widths, activation
and parameter sharing. Ours additionally runs the centralized critics over the global state
and both groups' actions, the all-group target actors, OU noise and the recipe's replay
(the Reward-TD sampler with priority updates and forgetting in both recipes measured).

Rows of ours: the default recipe (``recipes/maddpg_rper_forget_ego_gated.toml``: twin
critics, 16-step targets, egocentric inputs, ...; its policy gate's evaluations are left
out, they are evaluation, not training) and the paper's recipe
(``recipes/maddpg_rper_forget.toml``, Table 3 alone), each through the fused loss
(:mod:`uavswarm.maddpg.fused`, the default) and through the reference path of the
``DDPGLoss`` modules (``fused=False``).

One *update* is one gradient step of every group's actor and critic (+ target update),
including the minibatch draw and the priority update. The loops are run interleaved,
iteration by iteration and, within an iteration's training, a few updates at a time
(``--chunk``), so that load from other processes on a shared machine hits all alike.
Reported: env frames per second of collection, updates per second of training, end-to-end frames per second of whole iterations, and both ratios against the tutorial
loop. A second table gives updates/s and samples/s of the default recipe at larger
minibatches (``--minibatches``), against the tutorial loop at the same minibatch.

Run::

    OMP_NUM_THREADS=1 python benchmarks/train_throughput.py --iterations 8
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, RandomSampler, ReplayBuffer
from torchrl.modules import AdditiveGaussianModule, MultiAgentMLP, TanhModule
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from uavswarm.envs import SwarmEnv
from uavswarm.maddpg.config import DEFAULT_RECIPE, PAPER_RECIPE, RecipeConfig, load_recipe
from uavswarm.maddpg.trainer import MADDPGTrainer

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_RECIPE_PATH = f"recipes/{DEFAULT_RECIPE}"
PAPER_RECIPE_PATH = f"recipes/{PAPER_RECIPE}"


class TutorialMADDPG:
    """TorchRL's multi-agent DDPG tutorial loop, sized like our recipe."""

    def __init__(self, recipe: RecipeConfig, scenario: str, seed: int) -> None:
        torch.manual_seed(seed)
        t, m, n = recipe.train, recipe.maddpg, recipe.network
        self.env = SwarmEnv(scenario, num_envs=t.num_envs, seed=seed)
        env = self.env
        self.groups = list(env.group_map)
        self.m = m
        self.policies, self.explore, self.losses, self.updaters, self.opt, self.rbs = {}, {}, {}, {}, {}, {}
        for g, agents in env.group_map.items():
            obs_dim = env.observation_spec[g, "observation"].shape[-1]
            act_dim = env.full_action_spec[g, "action"].shape[-1]
            actor_net = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=act_dim, n_agents=len(agents),
                                      centralized=False, share_params=n.share_actor_params,
                                      num_cells=list(n.hidden), activation_class=nn.ReLU)
            param = TensorDictModule(actor_net, in_keys=[(g, "observation")], out_keys=[(g, "param")])
            tanh = TanhModule(in_keys=[(g, "param")], out_keys=[(g, "action")],
                              spec=env.full_action_spec_unbatched[g, "action"])
            policy = TensorDictSequential(param, tanh)
            self.policies[g] = policy
            self.explore[g] = TensorDictSequential(
                policy, AdditiveGaussianModule(spec=tanh.spec, annealing_num_steps=t.total_frames // 2,
                                               action_key=(g, "action"), sigma_init=0.9, sigma_end=0.1))
            cat = TensorDictModule(lambda obs, action: torch.cat([obs, action], dim=-1),
                                   in_keys=[(g, "observation"), (g, "action")], out_keys=[(g, "obs_action")])
            critic_net = MultiAgentMLP(n_agent_inputs=obs_dim + act_dim, n_agent_outputs=1, n_agents=len(agents),
                                       centralized=True, share_params=n.share_critic_params,
                                       num_cells=list(n.hidden), activation_class=nn.ReLU)
            critic = TensorDictSequential(cat, TensorDictModule(critic_net, in_keys=[(g, "obs_action")],
                                                                out_keys=[(g, "state_action_value")]))
            loss = DDPGLoss(actor_network=policy, value_network=critic, delay_value=True, loss_function="l2")
            loss.set_keys(state_action_value=(g, "state_action_value"), reward=(g, "reward"), done=(g, "done"),
                          terminated=(g, "terminated"))
            loss.make_value_estimator(ValueEstimators.TD0, gamma=m.gamma)
            self.losses[g] = loss
            self.updaters[g] = SoftUpdate(loss, tau=m.tau)
            self.opt[g] = {
                "loss_actor": torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=m.actor_lr),
                "loss_value": torch.optim.Adam(loss.value_network_params.flatten_keys().values(), lr=m.critic_lr),
            }
            self.rbs[g] = ReplayBuffer(storage=LazyTensorStorage(recipe.replay.capacity), sampler=RandomSampler(),
                                       batch_size=m.minibatch_size)
        self.collector = Collector(env, TensorDictSequential(*self.explore.values()),
                                   frames_per_batch=t.frames_per_batch, total_frames=-1)
        self._it = iter(self.collector)
        self.num_updates = 0

    def collect(self):
        batch = next(self._it)
        for g in self.groups:
            group_batch = batch.exclude(*[k for o in self.groups if o != g for k in (o, ("next", o))])
            self.rbs[g].extend(group_batch.reshape(-1))
            self.explore[g][-1].step(batch.numel())
        return batch.numel()

    def train(self, steps: int) -> None:
        for _ in range(steps):
            for g in self.groups:
                sub = self.rbs[g].sample()
                vals = self.losses[g](sub)
                for name in ("loss_actor", "loss_value"):
                    vals[name].backward()
                    opt = self.opt[g][name]
                    torch.nn.utils.clip_grad_norm_(opt.param_groups[0]["params"], self.m.max_grad_norm)
                    opt.step()
                    opt.zero_grad()
                self.updaters[g].step()
            self.num_updates += 1


class OursLoop:
    """Our trainer's collect + train_step, through the fused loss or the reference path."""

    def __init__(self, recipe: RecipeConfig, fused: bool = True) -> None:
        self.trainer = MADDPGTrainer(recipe)
        if not fused:
            self.trainer.learner.loss_module.fused_loss = None

    def collect(self):
        return self.trainer.collect(self.trainer.recipe.train.frames_per_batch).numel()

    def train(self, steps: int) -> None:
        for _ in range(steps):
            self.trainer.train_step()


REFERENCE = "TorchRL tutorial MADDPG (uniform)"


def bench_recipe(path: str, args) -> RecipeConfig:
    """A recipe file with the benchmark's scenario, battles and seed, and no evaluations or files."""
    recipe = load_recipe(ROOT / path)
    train = recipe.train.replace(scenario=args.scenario, num_envs=args.num_envs, seed=args.seed, eval_every=0,
                                 checkpoint_every=0, progress_bar=False, revert_margin=None, gate_actor_lr=None,
                                 frames_per_batch=args.frames_per_batch or recipe.train.frames_per_batch)
    maddpg = recipe.maddpg.replace(updates_per_batch=args.updates or recipe.maddpg.updates_per_batch)
    return recipe.replace(train=train, maddpg=maddpg)


CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def run_interleaved(loops: dict, iterations: int, steps: int, label: str = "", clock: str = "wall", chunk: int = 4) -> dict:
    """Median collect and train seconds per loop over ``iterations`` rounds (after 2 warm-up ones).

    Every round collects one batch with each loop in turn, then trains each loop ``steps``
    updates, ``chunk`` updates at a time in turn (loop A 4 updates, loop B 4, ..., then A
    again), so that a slower or faster stretch of the machine (other processes, a virtual
    CPU's neighbours) falls on all loops alike instead of on whichever ran in it.
    ``clock="cpu"`` times the process's CPU seconds instead of wall seconds: on a machine
    shared with other work it leaves out the time spent waiting for a core.
    """
    now = CLOCKS[clock]
    stats = {k: {"collect": [], "train": [], "frames": 0} for k in loops}
    for it in range(iterations + 2):
        collect, train, frames = {}, dict.fromkeys(loops, 0.0), {}
        for name, loop in loops.items():
            t0 = now()
            frames[name] = loop.collect()
            collect[name] = now() - t0
        done = 0
        while done < steps:
            n = min(chunk, steps - done)
            for name, loop in loops.items():
                t0 = now()
                loop.train(n)
                train[name] += now() - t0
            done += n
        if it >= 2:
            for name in loops:
                stats[name]["collect"].append(collect[name])
                stats[name]["train"].append(train[name])
                stats[name]["frames"] = frames[name]
        print(f"{label}iteration {it + 1}/{iterations + 2}", file=sys.stderr, flush=True)
    return {name: (s["frames"], statistics.median(s["collect"]), statistics.median(s["train"])) for name, s in stats.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--iterations", type=int, default=8, help="timed iterations per loop (after 2 warm-up ones)")
    p.add_argument("--scenario", default="train-1", help="scenario of the shared env (default train-1)")
    p.add_argument("--num-envs", type=int, default=64, help="parallel battles (default 64, the recipe's)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames-per-batch", type=int, default=None, help="frames per collection (default: the recipes')")
    p.add_argument("--updates", type=int, default=None, help="gradient steps per collection (default: the recipes')")
    p.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                   help="wall seconds (default) or the process's CPU seconds (for a machine shared with other work)")
    p.add_argument("--chunk", type=int, default=4,
                   help="updates each loop runs before the next loop's turn (default 4; see run_interleaved)")
    p.add_argument("--minibatches", type=int, nargs="*", default=[32, 256, 1024],
                   help="minibatch sizes of the second table (default 32 256 1024; none: skip it)")
    args = p.parse_args(argv)
    for name in ("iterations", "num_envs", "threads", "frames_per_batch", "updates", "chunk"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if any(m < 1 for m in args.minibatches):
        p.error(f"--minibatches must be >= 1, got {args.minibatches}")
    torch.set_num_threads(args.threads)

    default, paper = bench_recipe(DEFAULT_RECIPE_PATH, args), bench_recipe(PAPER_RECIPE_PATH, args)
    steps = default.maddpg.updates_per_batch
    loops = {
        REFERENCE: TutorialMADDPG(default, args.scenario, args.seed),
        "ours, default recipe (fused)": OursLoop(default),
        "ours, default recipe (reference path)": OursLoop(default, fused=False),
        "ours, paper recipe (fused)": OursLoop(paper),
        "ours, paper recipe (reference path)": OursLoop(paper, fused=False),
    }
    rows = run_interleaved(loops, args.iterations, steps, clock=args.clock, chunk=args.chunk)
    ref_frames, ref_c, ref_t = rows[REFERENCE]
    print(f"\nSwarmEnv {args.scenario}, {args.num_envs} battles, {default.train.frames_per_batch} frames/batch, "
          f"minibatch {default.maddpg.minibatch_size}, {steps} updates/batch, hidden {list(default.network.hidden)}, "
          f"torch threads {args.threads}; medians of {args.iterations} interleaved iterations, {args.clock} clock\n")
    print("| loop | env frames/s (collect) | updates/s (train) | frames/s (whole iteration) | ratio vs TorchRL (update) | ratio vs TorchRL (iteration) |")
    print("|---|---|---|---|---|---|")
    for name, (frames, c, t) in rows.items():
        print(f"| {name} | {frames / c:,.0f} | {steps / t:,.1f} | {frames / (c + t):,.0f} | {ref_t / t:.2f} | "
              f"{(frames / (c + t)) / (ref_frames / (ref_c + ref_t)):.2f} |")

    if args.minibatches:
        print(f"\nMinibatch size (the default recipe, fused, against the tutorial loop at the same size; "
              f"{steps} updates per {default.train.frames_per_batch} frames collected)\n")
        print("| minibatch | ours updates/s | ours samples/s | TorchRL updates/s | TorchRL samples/s | ratio (update) |")
        print("|---|---|---|---|---|---|")
        for mb in args.minibatches:
            recipe = default.replace(maddpg=default.maddpg.replace(minibatch_size=mb))
            pair = {REFERENCE: TutorialMADDPG(recipe, args.scenario, args.seed), "ours": OursLoop(recipe)}
            res = run_interleaved(pair, max(2, args.iterations // 2), steps, label=f"minibatch {mb}: ", clock=args.clock,
                                  chunk=args.chunk)
            ours_ups, ref_ups = steps / res["ours"][2], steps / res[REFERENCE][2]
            print(f"| {mb} | {ours_ups:,.1f} | {ours_ups * mb:,.0f} | {ref_ups:,.1f} | {ref_ups * mb:,.0f} | {ours_ups / ref_ups:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
