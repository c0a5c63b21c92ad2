"""Learning diagnostics: what the greedy policy does, and what its critic believes, during training.

The learning benchmark (``learning_maddpg.py``) shows *that* a MADDPG run finds winning play on
train-1 and loses it again; this script is the probe for *why*. It trains a recipe and, every
``--every`` frames (a frame count, so runs that share a CPU stay comparable), plays
``--battles`` noise-free battles on a fixed seed and records one JSON line:

- ``win``: success rate % of the greedy policy, and ``win_forced_cp``: the same actors with the
  attack UAVs' target forced to the command post (motion unchanged). A collapse with a high
  ``win_forced_cp`` is a target-choice flip; with both low, the motion broke;
- ``target``: share of live attack-UAV steps choosing each of ``TARGET_NAMES``;
  ``turn_saturated``: share of their turn commands with ``|a| > 0.95``;
- ``q`` / ``G``: the attack critic's ``Q(s, μ(s))`` (the minimum over twin critics) and the
  realised discounted return from the same step, averaged over the live attack UAVs of the
  first 120 steps of every battle (``q0`` / ``G0``: at the first step only). ``q - G`` is
  the critic's bias on the policy's own trajectories;
- ``replay_wins``: stored transitions in which some attack UAV's reward exceeds 5 (a
  command-post or win reward; Table 2).

With ``--save-actors`` the actors of every evaluation are saved next to the JSON lines.

Run (one core; ``docs/maddpg.md`` "Why a found policy is lost" used these)::

    OMP_NUM_THREADS=1 python benchmarks/maddpg_diagnostics.py \\
        --recipe recipes/maddpg_rper_forget_ego_greedy.toml --frames 900000 --every 16384 \\
        --out runs/diagnostics/ego_greedy_s0
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from uavswarm.envs import SwarmEnv
from uavswarm.maddpg.config import load_recipe
from uavswarm.maddpg.trainer import MADDPGTrainer
from uavswarm.scenario import TARGET_NAMES

ROOT = Path(__file__).resolve().parents[1]
COMMAND_POST = TARGET_NAMES.index("command_post")
Q_STEPS = 120  # steps of each battle over which Q and the realised return are compared


class ForcedTarget(TensorDictModuleBase):
    """A policy whose attack UAVs always select target ``target`` (their motion unchanged).

    Args:
        policy: the joint policy to wrap (e.g. ``trainer.policy``).
        target: index into ``TARGET_NAMES``.

    Examples:
        >>> env = SwarmEnv(num_envs=2, seed=0)
        >>> td = ForcedTarget(lambda td: env.rand_action(td), COMMAND_POST)(env.reset())
        >>> td["attack", "action"][0, :, 2:].argmax(-1).tolist()
        [4, 4, 4]
    """

    def __init__(self, policy, target: int) -> None:
        super().__init__()
        self.policy = policy
        self.target = target
        self.in_keys = getattr(policy, "in_keys", [])
        self.out_keys = [("detect", "action"), ("attack", "action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.policy(tensordict)
        action = tensordict["attack", "action"].clone()
        action[..., 2:] = -1.0
        action[..., 2 + self.target] = 1.0
        tensordict["attack", "action"] = action
        return tensordict


def discounted_returns(reward: torch.Tensor, done: torch.Tensor, gamma: float) -> torch.Tensor:
    """Return-to-go ``G_t = r_t + γ G_{t+1}`` within each episode.

    Args:
        reward: ``(B, T, n)`` rewards of ``n`` agents.
        done: ``(B, T)`` bool, the episode ends after step ``t``.
        gamma: discount.

    Examples:
        >>> r = torch.tensor([[[1.0], [1.0], [1.0]]])
        >>> discounted_returns(r, torch.tensor([[False, True, False]]), 0.5)[0, :, 0].tolist()
        [1.5, 1.0, 1.0]
    """
    out = torch.zeros_like(reward)
    acc = torch.zeros_like(reward[:, 0])
    for t in reversed(range(reward.shape[1])):
        acc = reward[:, t] + gamma * acc * (~done[:, t]).unsqueeze(-1)
        out[:, t] = acc
    return out


def first_episode_mask(done: torch.Tensor) -> torch.Tensor:
    """``(B, T)`` bool: the steps of each battle's first episode (its last step included).

    Examples:
        >>> first_episode_mask(torch.tensor([[False, True, False]])).tolist()
        [[True, True, False]]
    """
    d = done.long()
    return (d.cumsum(1) - d) == 0


@torch.no_grad()
def diagnose(trainer: MADDPGTrainer, env: SwarmEnv, seed: int, gamma: float) -> dict:
    """One diagnostic record of the trainer's greedy policy on ``env`` (see the module docstring).

    Args:
        trainer: the MADDPG trainer.
        env: the evaluation env (its batch size is the number of battles).
        seed: the env seed, so every record plays the same battles.
        gamma: discount of the realised returns (the recipe's).
    """
    steps = env.scenario.max_steps + 1
    env.set_seed(seed)
    td = env.rollout(steps, policy=trainer.policy, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)  # (B, T)
    first = first_episode_mask(done)
    win = (td["next", "episode", "win"].squeeze(-1) * (done & first)).sum(1)
    live = first.unsqueeze(-1) & td["attack", "alive"].squeeze(-1)  # (B, T, 3)
    action = td["attack", "action"]
    target = action[..., 2:].argmax(-1)
    turn = action[..., 0][live]
    b, n = done.shape[0], min(Q_STEPS, done.shape[1])
    head = td[:, :n].reshape(-1).clone()
    q = trainer.learner.critics["attack"](head)["attack", "state_action_value"]
    q = q.reshape(b, n, q.shape[-2], -1).min(-1).values  # (B, n, 3)
    ret = discounted_returns(td["next", "attack", "reward"].squeeze(-1), done, gamma)[:, :n]
    live_q = live[:, :n]
    env.set_seed(seed)
    forced = env.rollout(steps, policy=ForcedTarget(trainer.policy, COMMAND_POST), break_when_any_done=False)
    f_done = forced["next", "done"].squeeze(-1)
    f_win = (forced["next", "episode", "win"].squeeze(-1) * (f_done & first_episode_mask(f_done))).sum(1)
    return {
        "win": float(win.mean() * 100),
        "win_forced_cp": float(f_win.mean() * 100),
        "target": {name: float(((target == k) & live).sum() / live.sum().clamp_min(1)) for k, name in
                   enumerate(TARGET_NAMES)},
        "turn_saturated": float((turn.abs() > 0.95).float().mean()) if turn.numel() else 0.0,
        "q": float(q[live_q].mean()), "G": float(ret[live_q].mean()),
        "q0": float(q[:, 0].mean()), "G0": float(ret[:, 0].mean()),
    }


def replay_wins(trainer: MADDPGTrainer) -> int:
    """Stored transitions where some attack UAV's reward exceeds 5."""
    n = len(trainer.replay_buffer)
    if not n:
        return 0
    reward = trainer.replay_buffer.storage[:n]["next", "attack", "reward"]
    return int((reward.reshape(n, -1).max(-1).values > 5).sum())


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipe", default=str(ROOT / "recipes" / "maddpg_rper_forget_ego_greedy.toml"),
                   help="MADDPG recipe TOML (default: the ego + noise-free-battles recipe)")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--frames", type=int, default=900_000, help="training frames in all")
    p.add_argument("--every", type=int, default=16_384, help="frames between diagnostic records")
    p.add_argument("--battles", type=int, default=32, help="noise-free battles per record")
    p.add_argument("--eval-seed", type=int, default=12345, help="seed of the diagnostic battles")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    p.add_argument("--out", default=None, help="write OUT.jsonl (and OUT.actors.<frames>.pt with --save-actors)")
    p.add_argument("--save-actors", action="store_true", help="save the actors at every record")
    args = p.parse_args(argv)
    for key in ("frames", "every", "battles"):
        if getattr(args, key) < 1:
            raise SystemExit(f"error: --{key}={getattr(args, key)} must be positive")
    if args.save_actors and args.out is None:
        raise SystemExit("error: --save-actors needs --out")
    torch.set_num_threads(args.threads)
    recipe = load_recipe(args.recipe)
    gated = recipe.train.revert_margin is not None  # the gate's own evaluations are part of training
    recipe = recipe.replace(train=recipe.train.replace(seed=args.seed, eval_every=recipe.train.eval_every if gated else 0,
                                                        checkpoint_every=0, progress_bar=False))
    trainer = MADDPGTrainer(recipe)
    env = SwarmEnv(recipe.train.scenario, num_envs=args.battles, seed=args.eval_seed)
    out = Path(args.out) if args.out else None
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        (out.parent / (out.name + ".jsonl")).write_text("")
    records, t0 = [], time.perf_counter()
    print("frames  updates  win%  forced-CP%  q      G      q0     G0     replay wins  targets (hold fu0 fu1 fu2 cp ap)")
    while True:
        rec = {"frames": trainer.frames, "updates": trainer.learner.num_updates,
               "minutes": (time.perf_counter() - t0) / 60,
               **diagnose(trainer, env, args.eval_seed, recipe.maddpg.gamma), "replay_wins": replay_wins(trainer)}
        records.append(rec)
        shares = " ".join(f"{v:.2f}" for v in rec["target"].values())
        print(f"{rec['frames']:7d} {rec['updates']:7d} {rec['win']:5.1f} {rec['win_forced_cp']:9.1f}  "
              f"{rec['q']:+.2f}  {rec['G']:+.2f}  {rec['q0']:+.2f}  {rec['G0']:+.2f}  {rec['replay_wins']:11d}  {shares}",
              flush=True)
        if out is not None:
            with open(out.parent / (out.name + ".jsonl"), "a") as f:
                f.write(json.dumps(rec) + "\n")
            if args.save_actors:
                torch.save({g: a.state_dict() for g, a in trainer.learner.actors.items()},
                           out.parent / f"{out.name}.actors.{trainer.frames}.pt")
        if trainer.frames >= args.frames:
            return records
        trainer.train(min(args.every, args.frames - trainer.frames), progress=False)


if __name__ == "__main__":
    main(sys.argv[1:])
