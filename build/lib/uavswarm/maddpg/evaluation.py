"""Table 4 evaluation: run a policy without exploration noise for N battles and summarize.

The layer above the environment that every method (MADDPG, MAML-MADDPG, MW-MADDPG) and
every baseline is measured with. :func:`evaluate` steps a batched
:class:`uavswarm.envs.SwarmEnv` under ``ExplorationType.DETERMINISTIC`` until ``num_battles``
battles have ended, reads each battle's final ``("episode", ...)`` outcome at its ``done``
step (docs/interfaces.md) and returns the paper's Table 4 metrics with mean ± std over the
battles (:class:`EvalResult`):

=============  =============================================================================
reward         the team's episode return (``("episode", "return")``: every UAV's reward summed)
success_rate   percentage of battles red won (command post destroyed, ``win``), 0–100
ruin_number    strategic key locations destroyed per battle: command post + airport (0–2)
detect_alive   detect UAVs alive at the end (0–4)
attack_alive   attack UAVs alive at the end (0–3)
=============  =============================================================================

The std of ``success_rate`` is that of the per-battle 0/100 outcome (the paper reports mean ±
std over runs; over battles is what one evaluation can give — aggregate several seeds'
means for the paper's form). Baselines: :func:`random_policy` (uniform actions in the box)
and :func:`scripted_policy_module` (the scenario's scripted red doctrine,
:func:`uavswarm.scenario.scripted_policy`). Both are *policy factories*: pass them to
:func:`evaluate` as they are and they are built on the evaluation's own env.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = [
    "METRICS",
    "MetricStat",
    "EvalResult",
    "episode_metrics",
    "summarize",
    "evaluate",
    "RandomPolicy",
    "random_policy",
    "ScriptedPolicy",
    "scripted_policy_module",
    "ChargePolicy",
    "charge_policy_module",
]

#: Table 4 metrics, in the paper's column order.
METRICS = ("reward", "success_rate", "ruin_number", "detect_alive", "attack_alive")

#: ``("episode", name)`` entries read from the env (docs/interfaces.md).
EPISODE_KEYS = ("win", "command_post_destroyed", "airport_destroyed", "detect_alive", "attack_alive", "return")


@dataclasses.dataclass(frozen=True)
class MetricStat:
    """Mean and (population) standard deviation of one metric over the evaluated battles."""

    mean: float
    std: float

    def __iter__(self):  # allows ``mean, std = result["reward"]``
        return iter((self.mean, self.std))

    def __str__(self) -> str:
        return f"{self.mean:.2f} ± {self.std:.2f}"


@dataclasses.dataclass(frozen=True)
class EvalResult:
    """Table 4 metrics of one evaluation.

    Attributes:
        reward, success_rate, ruin_number, detect_alive, attack_alive: :class:`MetricStat`.
        num_battles: battles the statistics are over.
        per_battle: ``{metric: (num_battles,) tensor}`` — the raw outcomes.

    Examples:
        >>> r = summarize({"reward": torch.tensor([1., 3.]), "success_rate": torch.tensor([0., 100.]),
        ...                "ruin_number": torch.tensor([0., 2.]), "detect_alive": torch.tensor([4., 2.]),
        ...                "attack_alive": torch.tensor([3., 3.])})
        >>> r.success_rate.mean, r["reward"].std
        (50.0, 1.0)
        >>> r.as_dict()["ruin_number"]
        (1.0, 1.0)
    """

    reward: MetricStat
    success_rate: MetricStat
    ruin_number: MetricStat
    detect_alive: MetricStat
    attack_alive: MetricStat
    num_battles: int
    per_battle: Mapping[str, torch.Tensor] = dataclasses.field(repr=False, compare=False)

    def __getitem__(self, metric: str) -> MetricStat:
        if metric not in METRICS:
            raise KeyError(f"unknown metric {metric!r} (known: {', '.join(METRICS)})")
        return getattr(self, metric)

    def as_dict(self) -> dict[str, tuple[float, float]]:
        """``{metric: (mean, std)}`` in Table 4 order."""
        return {m: (self[m].mean, self[m].std) for m in METRICS}

    def flat(self, prefix: str = "") -> dict[str, float]:
        """``{prefix+metric: mean, prefix+metric_std: std}`` — a row for a logger."""
        out = {}
        for m in METRICS:
            out[f"{prefix}{m}"] = self[m].mean
            out[f"{prefix}{m}_std"] = self[m].std
        return out

    def markdown_row(self, label: str) -> str:
        """``| label | reward | success | ruin | detect | attack |`` with ``mean ± std`` cells."""
        return "| " + " | ".join([label, *(str(self[m]) for m in METRICS)]) + " |"


def episode_metrics(episode: TensorDictBase) -> dict[str, torch.Tensor]:
    """Per-battle Table 4 quantities from final ``("episode", ...)`` outcomes.

    Args:
        episode: the ``"episode"`` sub-tensordict at the battles' ``done`` step, batch
            ``(N,)``, each entry ``(N, 1)`` float (``win``, ``command_post_destroyed``,
            ``airport_destroyed``, ``detect_alive``, ``attack_alive``, ``return``).

    Returns:
        ``{metric: (N,) float tensor}`` for every name in :data:`METRICS`.

    Examples:
        >>> ep = TensorDict({"win": torch.tensor([[1.], [0.]]), "command_post_destroyed": torch.tensor([[1.], [0.]]),
        ...     "airport_destroyed": torch.tensor([[1.], [0.]]), "detect_alive": torch.tensor([[2.], [0.]]),
        ...     "attack_alive": torch.tensor([[3.], [1.]]), "return": torch.tensor([[20.], [-3.]])}, [2])
        >>> episode_metrics(ep)["ruin_number"]
        tensor([2., 0.], dtype=torch.float64)
    """
    missing = [k for k in EPISODE_KEYS if k not in episode.keys()]
    if missing:
        raise KeyError(f"episode outcome lacks {missing} (expected the keys of docs/interfaces.md)")

    def get(name: str) -> torch.Tensor:
        return episode.get(name).reshape(-1).to(torch.float64)

    return {
        "reward": get("return"),
        "success_rate": 100.0 * (get("win") > 0.5).to(torch.float64),
        "ruin_number": (get("command_post_destroyed") > 0.5).to(torch.float64)
        + (get("airport_destroyed") > 0.5).to(torch.float64),
        "detect_alive": get("detect_alive"),
        "attack_alive": get("attack_alive"),
    }


def summarize(per_battle: Mapping[str, torch.Tensor]) -> EvalResult:
    """Mean ± population std of every metric of :func:`episode_metrics` output.

    Args:
        per_battle: ``{metric: (N,) tensor}`` with every name of :data:`METRICS`.
    """
    n = {int(per_battle[m].numel()) for m in METRICS}
    if len(n) != 1 or 0 in n:
        raise ValueError(f"every metric needs the same, non-zero number of battles, got {sorted(n)}")
    stats = {}
    for m in METRICS:
        x = per_battle[m].to(torch.float64)
        stats[m] = MetricStat(float(x.mean()), float(x.std(unbiased=False)))
    return EvalResult(**stats, num_battles=n.pop(), per_battle={m: per_battle[m].clone() for m in METRICS})


PolicyLike = TensorDictModuleBase | Callable[[TensorDictBase], TensorDictBase]


def evaluate(
    policy: PolicyLike | Callable[[EnvBase], PolicyLike],
    scenario="test-1",
    *,
    num_battles: int = 100,
    seed: int = 0,
    device: torch.device | str = "cpu",
    num_envs: int | None = None,
    env: EnvBase | None = None,
    max_steps: int = 100_000,
    progress: bool = False,
    exploration_type: ExplorationType = ExplorationType.DETERMINISTIC,
) -> EvalResult:
    """Run ``policy`` without exploration noise for ``num_battles`` battles; Table 4 metrics.

    Args:
        policy: a module writing ``("detect", "action")`` and ``("attack", "action")``
            (e.g. ``trainer.policy``), or a factory ``f(env) -> module`` such as
            :func:`random_policy` / :func:`scripted_policy_module`, built on the env used here.
        scenario: scenario name (``train-1``, ``train-2``, ``test-1``, ``test-2``, ``random``)
            or a ``ScenarioConfig``; ignored when ``env`` is given.
        num_battles: battles to evaluate; the first ``num_battles`` to finish count, in env
            order within each round of ``num_envs`` parallel battles.
        seed: seeds the env (blue's random doctrine, random layouts), so equal arguments give
            equal results for a deterministic policy.
        device: device of the env (and of the policy's inputs).
        num_envs: parallel battles (default ``min(num_battles, 256)``).
        env: an existing batched env to use instead of building a ``SwarmEnv``.
        max_steps: safety bound on env steps per round; exceeding it raises.
        progress: show a tqdm bar over finished battles.
        exploration_type: TorchRL exploration mode of the run; ``RANDOM`` measures an
            exploring policy (noise modules act, e.g. ``benchmarks/noisy_baselines.py``).

    Returns:
        :class:`EvalResult` (``.as_dict()`` gives ``{metric: (mean, std)}``).

    Examples:
        >>> # res = evaluate(trainer.policy, "test-1", num_battles=100)
        >>> # res = evaluate(scripted_policy_module, "train-1", num_battles=256)
        >>> # print(res.success_rate)   # e.g. "74.61 ± 43.52"
    """
    if isinstance(num_battles, bool) or not isinstance(num_battles, int) or num_battles < 1:
        raise ValueError(f"num_battles={num_battles!r} must be a positive int")
    if env is None:
        from uavswarm.envs import SwarmEnv

        num_envs = num_envs or min(num_battles, 256)
        env = SwarmEnv(scenario=scenario, num_envs=num_envs, device=device, seed=seed)
    else:
        env.set_seed(seed)
    num_envs = int(env.batch_size[0]) if env.batch_size else 1
    module = _as_policy(policy, env)

    outcomes: list[TensorDictBase] = []
    done_battles = 0
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=num_battles, desc="evaluate", unit="battle", leave=False)
    with torch.no_grad(), set_exploration_type(exploration_type):
        while done_battles < num_battles:
            finished = _run_round(env, module, max_steps)  # (num_envs,) episode tds
            take = min(num_envs, num_battles - done_battles)
            outcomes.append(finished[:take])
            done_battles += take
            if bar is not None:
                bar.update(take)
    if bar is not None:
        bar.close()
    episode = torch.cat(outcomes, 0)
    return summarize(episode_metrics(episode))


def _run_round(env: EnvBase, policy: Callable, max_steps: int) -> TensorDictBase:
    """Run every env of the batch through one complete battle; their final outcomes.

    Each env contributes its *first* battle of the round (battles that end early are reset
    and keep running, unrecorded, until the slowest one ends), so short battles are not
    over-represented as they would be when counting whichever battles finish first.
    """
    td = env.reset()
    num_envs = td.batch_size[0]
    finished = torch.zeros(num_envs, dtype=torch.bool, device=td.device)
    final: TensorDictBase | None = None
    for _ in range(max_steps):
        td = policy(td)
        td, td_next = env.step_and_maybe_reset(td)
        nxt = td.get("next")
        newly = nxt.get("done").reshape(num_envs) & ~finished
        if newly.any():
            episode = nxt.get("episode").select(*EPISODE_KEYS)
            if final is None:
                final = episode.clone()
            else:
                final[newly] = episode[newly]
            finished |= newly
            if finished.all():
                return final
        td = td_next
    raise RuntimeError(f"evaluation: battles still running after max_steps={max_steps} env steps")


def _as_policy(policy, env: EnvBase):
    if getattr(policy, "_is_policy_factory", False):
        return policy(env)  # random_policy, scripted_policy_module: built on this env
    if callable(policy):
        return policy
    raise TypeError(f"policy must be a TensorDictModule, a callable or a policy factory, got {type(policy).__name__}")


# --------------------------------------------------------------------------- baselines
class RandomPolicy(TensorDictModuleBase):
    """Uniform random actions in each group's action box (the "random" baseline).

    Args:
        action_specs: ``{group: Bounded spec}`` (batch dims allowed; only the trailing
            ``(n_agents, action_dim)`` and the bounds are used).
        seed: seed of its own generator (independent of the global RNG).

    Examples:
        >>> from torchrl.data import Bounded
        >>> pol = RandomPolicy({"detect": Bounded(-1, 1, (4, 2))})
        >>> pol(TensorDict({}, [5]))["detect", "action"].shape
        torch.Size([5, 4, 2])
    """

    def __init__(self, action_specs: Mapping[str, object], seed: int = 0) -> None:
        super().__init__()
        self.groups = list(action_specs)
        self.in_keys = []
        self.out_keys = [(g, "action") for g in self.groups]
        self._shapes, self._low, self._high = {}, {}, {}
        for g, spec in action_specs.items():
            shape = tuple(spec.shape[-2:])
            low = torch.as_tensor(spec.space.low).expand(spec.shape).reshape(-1, *shape)[0]
            high = torch.as_tensor(spec.space.high).expand(spec.shape).reshape(-1, *shape)[0]
            self._shapes[g], self._low[g], self._high[g] = shape, low, high
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        for g in self.groups:
            shape = (*tensordict.batch_size, *self._shapes[g])
            u = torch.rand(shape, generator=self.generator)
            low, high = self._low[g], self._high[g]
            tensordict.set((g, "action"), (low + (high - low) * u).to(tensordict.device))
        return tensordict


def random_policy(env: EnvBase, seed: int = 0) -> RandomPolicy:
    """The random baseline for ``env``: uniform actions in every group's action box.

    Args:
        env: the env whose ``full_action_spec`` gives the groups and boxes.
        seed: the policy's own RNG seed.

    Examples:
        >>> # evaluate(random_policy, "train-1", num_battles=256)
    """
    specs = {g: env.full_action_spec[g, "action"] for g in env.group_map}
    return RandomPolicy(specs, seed=seed)


random_policy._is_policy_factory = True


class ScriptedPolicy(TensorDictModuleBase):
    """The scripted red doctrine (:func:`uavswarm.scenario.scripted_policy`) as env actions.

    It reads the battle state of the env it was built on (only red-knowable fields, through
    ``SwarmEnv.scripted_action``), so it must be used with that env. The attack UAVs'
    target choice becomes logits ``+1`` for the chosen target and ``-1`` elsewhere (the env
    takes the argmax; column 2 is "hold fire").

    Args:
        env: a :class:`uavswarm.envs.SwarmEnv` (possibly inside a ``TransformedEnv``).
    """

    def __init__(self, env: EnvBase) -> None:
        super().__init__()
        base = _base_env(env)
        if not hasattr(base, "scripted_action"):
            raise TypeError(f"{type(base).__name__} has no scripted_action(); the scripted baseline needs a SwarmEnv")
        self.env = base
        self.in_keys = []
        self.out_keys = [("detect", "action"), ("attack", "action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.env.scripted_action(tensordict)


def scripted_policy_module(env: EnvBase) -> ScriptedPolicy:
    """The scripted baseline for ``env`` (see :class:`ScriptedPolicy`).

    Examples:
        >>> # evaluate(scripted_policy_module, "test-1", num_battles=256)
    """
    return ScriptedPolicy(env)


scripted_policy_module._is_policy_factory = True


class ChargePolicy(TensorDictModuleBase):
    """The "charge" baseline: an open-loop policy that needs no learning at all.

    Every UAV flies straight on at full acceleration (turn ``0``, accel ``+1``) and every
    attack UAV selects the command post at every step (its ATGs fire whenever it is in range).
    It shows what a constant action achieves on a layout: where the command post lies on the
    red start heading (``train-1``) it wins often, elsewhere it flies past. A learned policy
    that does not beat it has not learned the battle.

    Args:
        env: the env whose ``full_action_spec`` gives the groups and shapes (a ``SwarmEnv``,
            possibly transformed; the attack action's column 2 onward are the target logits).

    Examples:
        >>> from uavswarm.envs import SwarmEnv
        >>> env = SwarmEnv("train-1", num_envs=2, seed=0)
        >>> td = charge_policy_module(env)(env.reset())
        >>> td["attack", "action"][0, 0].tolist()
        [0.0, 1.0, -1.0, -1.0, -1.0, -1.0, 1.0, -1.0]
    """

    def __init__(self, env: EnvBase) -> None:
        super().__init__()
        from uavswarm.scenario import TARGET_NAMES

        self.groups = list(env.group_map)
        self.in_keys = []
        self.out_keys = [(g, "action") for g in self.groups]
        self._shapes = {g: tuple(env.full_action_spec[g, "action"].shape[-2:]) for g in self.groups}
        self._target_column = 2 + TARGET_NAMES.index("command_post")

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        for g in self.groups:
            n, dim = self._shapes[g]
            action = torch.zeros((*tensordict.batch_size, n, dim), device=tensordict.device)
            action[..., 1] = 1.0
            if dim > 2:  # target logits: +1 on the command post, -1 elsewhere
                action[..., 2:] = -1.0
                action[..., self._target_column] = 1.0
            tensordict.set((g, "action"), action)
        return tensordict


def charge_policy_module(env: EnvBase) -> ChargePolicy:
    """The charge baseline for ``env`` (see :class:`ChargePolicy`).

    Examples:
        >>> # evaluate(charge_policy_module, "train-1", num_battles=256)
    """
    return ChargePolicy(env)


charge_policy_module._is_policy_factory = True


def _base_env(env: EnvBase) -> EnvBase:
    while hasattr(env, "base_env"):
        env = env.base_env
    return env

