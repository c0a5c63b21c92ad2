"""Population evaluation for the policy gate: many actor sets scored in one batched env.

The policy gate of :class:`~uavswarm.maddpg.trainer.MADDPGTrainer` (``train.revert_margin``)
judges one candidate — the actors after the last gradient steps — against the best score so
far. Once a policy wins, the critic's gradient rarely points uphill from it (``docs/maddpg.md``,
"Small actor steps once the gate binds"), and the gate holds the first good incumbent without
improving on it. ``train.gate_population = P`` gives each gate evaluation ``P`` more
candidates that do not depend on the critic: the incumbent with Gaussian noise on its actor
parameters (``train.gate_sigma`` per parameter). All of them, the incumbent itself and the
gradient candidate are played in one batched :class:`~uavswarm.envs.SwarmEnv` on the same
fresh battles (one block of ``eval_battles`` battles each, with common random numbers across
the blocks: ``SwarmEnv.random_blocks``); a perturbed candidate that beats both the
incumbent and the gradient candidate on those battles becomes the incumbent, so the gate can
select on the success rate itself, a (1 + λ) evolution strategy beside the gradient (measured
on test-2 over five seeds it did not raise the success rate: ``docs/maddpg.md``, "A population
in the gate").

This module holds the pieces: :func:`perturb_actor_state`, :class:`PopulationPolicy` and
:func:`evaluate_population`.
"""

from __future__ import annotations

import copy
from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from uavswarm.maddpg.evaluation import METRICS, EvalResult, evaluate, summarize
from uavswarm.maddpg.exploration import JointPolicy

__all__ = ["perturb_actor_state", "PopulationPolicy", "evaluate_population"]

_ACTORS = "actors."


def perturb_actor_state(state: dict, sigma: float, generator: torch.Generator) -> dict:
    """A copy of an actor state (:meth:`MADDPGLearner.actor_state`) with ``N(0, σ²)`` noise on every actor parameter.

    The target actors and the actor optimizer's state are copied unchanged.

    Args:
        state: ``{"modules": {key: tensor}, "actor_optimizer": ...}``.
        sigma: noise std per parameter (``> 0``).
        generator: the noise's random generator (CPU).

    Examples:
        >>> s = {"modules": {"actors.g.w": torch.zeros(3), "critic.x": torch.zeros(1)}, "actor_optimizer": {}}
        >>> p = perturb_actor_state(s, 0.1, torch.Generator().manual_seed(0))
        >>> bool(p["modules"]["actors.g.w"].abs().sum() > 0), p["modules"]["critic.x"].tolist()
        (True, [0.0])
    """
    if not sigma > 0 or sigma != sigma or sigma == float("inf"):
        raise ValueError(f"sigma={sigma!r} must be a positive finite float")
    modules = {}
    for key, value in state["modules"].items():
        if key.startswith(_ACTORS) and value.is_floating_point():
            noise = torch.randn(value.shape, generator=generator, dtype=value.dtype).to(value.device)
            modules[key] = value + sigma * noise
        else:
            modules[key] = value.clone()
    return {"modules": modules, "actor_optimizer": copy.deepcopy(state["actor_optimizer"])}


class PopulationPolicy(TensorDictModuleBase):
    """``C`` joint policies on one batch of battles: policy ``c`` acts in battles ``[c·n, (c+1)·n)``.

    Args:
        policies: the joint policies (each writes every group's action).
        battles_per_policy: ``n``, the battles of each policy's block.
        groups: the agent groups (their ``(group, "observation")`` is read and
            ``(group, "action")`` written).

    Examples:
        >>> # policy = PopulationPolicy([trainer.policy, other_policy], battles_per_policy=64, groups=["detect", "attack"])
    """

    def __init__(self, policies: Sequence[nn.Module], battles_per_policy: int, groups: Sequence[str]) -> None:
        super().__init__()
        if not policies or battles_per_policy < 1:
            raise ValueError(f"need at least one policy and battles_per_policy >= 1, got {len(policies)} and {battles_per_policy}")
        self.policies = nn.ModuleList(policies)
        self.n = int(battles_per_policy)
        self.groups = list(groups)
        self.in_keys = [(g, "observation") for g in self.groups]
        self.out_keys = [(g, "action") for g in self.groups]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        expected = self.n * len(self.policies)
        if tensordict.batch_size[:1] != torch.Size([expected]):
            raise ValueError(f"PopulationPolicy needs {expected} battles ({len(self.policies)} × {self.n}), got {tuple(tensordict.batch_size)}")
        blocks = [policy(tensordict[c * self.n:(c + 1) * self.n].select(*self.in_keys)) for c, policy in enumerate(self.policies)]
        for key in self.out_keys:
            tensordict.set(key, torch.cat([block.get(key) for block in blocks]))
        return tensordict


def evaluate_population(actors: nn.ModuleDict, states: Sequence[dict], env, battles: int, seed: int,
                        scratch: list | None = None) -> list[EvalResult]:
    """Table 4 metrics of every actor state in ``states``, ``battles`` noise-free battles each, in one env.

    Args:
        actors: the learner's actors (``{group: actor}``), copied to hold each state.
        states: actor states (:meth:`MADDPGLearner.actor_state`), one per policy.
        env: a batched env of ``len(states) · battles`` battles (e.g. a ``SwarmEnv``; with
            ``random_blocks = len(states)`` every state meets the same battles).
        battles: battles per state.
        seed: the env's seed for this evaluation.
        scratch: a list that keeps the actor copies between calls (filled on first use).

    Returns:
        One :class:`EvalResult` per state, in order.

    Examples:
        >>> # results = evaluate_population(learner.actors, [incumbent, candidate], env, 64, seed=2026)
    """
    scratch = [] if scratch is None else scratch
    while len(scratch) < len(states):
        scratch.append(copy.deepcopy(actors))
    policies = []
    for copy_, state in zip(scratch, states):
        copy_.load_state_dict({k[len(_ACTORS):]: v for k, v in state["modules"].items() if k.startswith(_ACTORS)})
        policies.append(JointPolicy(*copy_.values()))
    result = evaluate(PopulationPolicy(policies, battles, list(actors)), env=env, num_battles=len(states) * battles, seed=seed)
    return [summarize({m: result.per_battle[m][c * battles:(c + 1) * battles] for m in METRICS}) for c in range(len(states))]
