"""Baseline table: the random, charge and scripted red policies on every named scenario (Table 4 metrics).

The scale against which learned policies are read (issue #4: a random policy should win
rarely; the open-loop "charge" shows what a constant action achieves on each layout; the
scripted doctrine shows the battle can be won). ``python -m
uavswarm.maddpg.baselines --battles 256`` prints the Markdown table of ``docs/maddpg.md``.
"""

from __future__ import annotations

import torch

from uavswarm.maddpg.evaluation import charge_policy_module, evaluate, random_policy, scripted_policy_module

__all__ = ["baseline_table", "BASELINES"]

#: The baseline policy factories, by name, in table order.
BASELINES = {"random": random_policy, "charge": charge_policy_module, "scripted": scripted_policy_module}


def baseline_table(
    scenarios=("train-1", "train-2", "test-1", "test-2", "random"),
    *,
    num_battles: int = 256,
    seed: int = 0,
    device: torch.device | str = "cpu",
) -> str:
    """A Markdown table of the random, charge and scripted baselines' Table 4 metrics per scenario.

    Args:
        scenarios: scenario names.
        num_battles: battles per scenario and policy.
        seed: evaluation seed.
        device: env device.

    Examples:
        >>> # print(baseline_table(num_battles=256))   # the table of docs/maddpg.md
    """
    rows = [
        "| scenario | policy | reward | success rate % | ruin number | detect alive | attack alive |",
        "|---|---|---|---|---|---|---|",
    ]
    for scenario in scenarios:
        for name, factory in BASELINES.items():
            res = evaluate(factory, scenario, num_battles=num_battles, seed=seed, device=device)
            rows.append(res.markdown_row(f"{scenario} | {name}"))
    return "\n".join(rows)


def _main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m uavswarm.maddpg.baselines",
        description="Table 4 metrics of the random, charge and scripted baselines on every named scenario.",
    )
    p.add_argument("--battles", type=int, default=256, help="battles per scenario and policy (default 256)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    p.add_argument("--device", default="cpu", help="env device (default cpu)")
    args = p.parse_args(argv)
    print(baseline_table(num_battles=args.battles, seed=args.seed, device=args.device))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
