"""Fight one battle with a random or the scripted red policy and save it as an animated GIF.

The smallest end-to-end use of uavswarm: build a :class:`uavswarm.envs.SwarmEnv`, play one
episode with a baseline policy (uniform random actions, or the scripted doctrine of
:func:`uavswarm.scenario.scripted_policy`), film it with :func:`uavswarm.envs.record_episode`
and print the battle's outcome (the quantities of the paper's Table 4). Beside the GIF it writes
the battle's after-action log (``battle.events.jsonl``: who fired at whom, which SAM launched,
what destroyed each UAV). What the picture shows is explained in ``docs/rendering.md``.

    python examples/random_battle.py --policy scripted --scenario train-1 --output battle.gif
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uavswarm.envs import EPISODE_KEYS, SwarmEnv, record_episode
from uavswarm.envs.render import event_log_path
from uavswarm.scenario import SCENARIO_NAMES


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--scenario", default="train-1", choices=SCENARIO_NAMES,
                        help="battle layout (random: a fresh draw of the task distribution)")
    parser.add_argument("--policy", default="random", choices=("random", "scripted"),
                        help="red policy: uniform random actions or the scripted doctrine")
    parser.add_argument("--seed", type=int, default=0, help="seed of the battle's random generator")
    parser.add_argument("--output", type=Path, default=Path("battle.gif"), help="GIF to write")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="stop after this many steps (default: the episode length of the scenario)")
    parser.add_argument("--fps", type=float, default=8.0, help="frames per second of the GIF")
    parser.add_argument("--size", type=int, default=640, help="frame width and height in pixels")
    parser.add_argument("--device", default="cpu", help="torch device of the simulation")
    parser.add_argument("--no-event-log", action="store_true", help="write no after-action log beside the GIF")
    args = parser.parse_args(argv)
    if args.max_steps is not None and args.max_steps < 1:
        parser.error(f"--max-steps={args.max_steps} must be >= 1")
    if not 64 <= args.size <= 4096:
        parser.error(f"--size={args.size} must be between 64 and 4096")
    if args.fps <= 0:
        parser.error(f"--fps={args.fps} must be > 0")
    return args


def main(argv: list[str] | None = None) -> dict[str, float]:
    args = parse_args(argv)
    env = SwarmEnv(args.scenario, num_envs=1, device=args.device, seed=args.seed, record_events=not args.no_event_log)
    policy = env.scripted_action if args.policy == "scripted" else None
    path, last = record_episode(env, policy, args.output, max_steps=args.max_steps, fps=args.fps,
                                size=(args.size, args.size), progress=True, return_tensordict=True)
    outcome = {key: float(last["episode", key][0]) for key in EPISODE_KEYS}
    print(f"{args.scenario} / {args.policy} policy / seed {args.seed}: "
          + ", ".join(f"{k}={v:g}" for k, v in outcome.items()))
    print(f"wrote {path}" + ("" if args.no_event_log else f" and {event_log_path(path)}"))
    return outcome


if __name__ == "__main__":
    from uavswarm.config import run_main

    sys.exit(run_main(main))  # a bad setting: one line on stderr, exit status 2
