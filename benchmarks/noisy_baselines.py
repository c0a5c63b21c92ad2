"""Exploration benchmark: how often the charge and scripted policies still win under exploration noise.

A learner only sees the wins its *exploring* policy produces. This runs the open-loop "charge"
(a constant action) and the closed-loop scripted doctrine through the same exploration modules
the MADDPG collector uses (``build_noise_modules``) — per-group Ornstein–Uhlenbeck noise
(``GroupOUNoise``, at a fixed ``eps``) and optionally random target flips
(``TargetChoiceNoise``) — and prints their win rates.
The finding of ``docs/maddpg.md`` ("What made it find winning play"): OU noise integrates into
the heading and ruins open-loop play (charge: 76 % → 0 % at σ = 0.2 on train-1), while a
policy that steers keeps winning.

Run::

    OMP_NUM_THREADS=1 python benchmarks/noisy_baselines.py --scenario train-1 --battles 256
"""

from __future__ import annotations

import argparse
import sys

import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.envs.utils import ExplorationType

from uavswarm.envs import SwarmEnv
from uavswarm.maddpg.config import ExplorationConfig
from uavswarm.maddpg.evaluation import charge_policy_module, evaluate, scripted_policy_module
from uavswarm.maddpg.exploration import build_noise_modules

POLICIES = {"charge": charge_policy_module, "scripted": scripted_policy_module}


def noisy_win_rate(policy_name: str, scenario: str, sigma: float, flip: float, battles: int, seed: int) -> float:
    """Win rate (%) of a baseline policy with OU noise ``sigma`` (eps = 1) and target flips ``flip``.

    Args:
        policy_name: ``"charge"`` or ``"scripted"``.
        scenario: scenario name.
        sigma: OU σ (θ, dt as in the recipes' ``[exploration]`` defaults).
        flip: ``TargetChoiceNoise`` probability (0: none).
        battles: parallel battles.
        seed: env and torch seed.

    Examples:
        >>> # noisy_win_rate("charge", "train-1", 0.0, 0.0, 256, 3)  # ≈ 76
    """
    torch.manual_seed(seed)
    env = TransformedEnv(SwarmEnv(scenario, num_envs=battles, seed=seed), InitTracker())
    cfg = ExplorationConfig(sigma=sigma, eps_init=1.0, eps_end=1.0, target_flip=flip)
    _, noise = build_noise_modules({g: env.full_action_spec[g, "action"] for g in ("detect", "attack")}, cfg)
    result = evaluate(TensorDictSequential(POLICIES[policy_name](env), *noise), env=env, num_battles=battles, seed=seed,
                      exploration_type=ExplorationType.RANDOM)
    return result.success_rate.mean


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="train-1", help="scenario name (default train-1)")
    p.add_argument("--battles", type=int, default=256, help="battles per cell (default 256)")
    p.add_argument("--seed", type=int, default=3, help="env and torch seed (default 3)")
    p.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2], help="OU sigmas")
    p.add_argument("--flips", type=float, nargs="+", default=[0.0, 0.3], help="target-flip probabilities")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    print(f"# Win rate % under exploration noise on {args.scenario} ({args.battles} battles, seed {args.seed}, eps = 1)\n")
    print("| policy | OU σ | " + " | ".join(f"flip {f:g}" for f in args.flips) + " |")
    print("|---|---|" + "---|" * len(args.flips))
    for name in POLICIES:
        for sigma in args.sigmas:
            cells = [noisy_win_rate(name, args.scenario, sigma, f, args.battles, args.seed) for f in args.flips]
            print(f"| {name} | {sigma:g} | " + " | ".join(f"{c:.1f}" for c in cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
