"""Meta-test: start MADDPG from a (meta-)learned initialization ξ on a test scenario (paper §5.2).

The last stage of the meta-learning experiments. :func:`meta_test` builds a plain
:class:`~uavswarm.maddpg.trainer.MADDPGTrainer` on the test scenario, copies ξ into its actors,
critics and target networks (:func:`~uavswarm.meta.mw_maddpg.load_initialization`), evaluates
the cold start, keeps training for a given frame budget (few-shot adaptation; fresh
optimisers and noise schedule, the same for every method) and evaluates along the way with
the Table 4 metrics (:func:`uavswarm.maddpg.evaluation.evaluate`). The same function serves
MW-MADDPG, MAML-MADDPG and the MADDPG baseline (whose ξ is its training-scenario policy), so
the three are compared under identical adaptation. :func:`pretrain_maddpg` is that baseline's
training on several training scenarios at once (each battle on one of their layouts, drawn at
its reset: :func:`~uavswarm.scenario.layout_set`).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch

from uavswarm.maddpg.config import EvalConfig, RecipeConfig, TrainConfig
from uavswarm.maddpg.evaluation import EvalResult
from uavswarm.maddpg.trainer import MADDPGTrainer
from uavswarm.meta.config import MetaRecipeConfig, MetaTestConfig
from uavswarm.meta.mw_maddpg import initialization_state, load_initialization
from uavswarm.scenario import ScenarioConfig, layout_set, scenario_config

__all__ = ["MetaTestResult", "meta_test", "maddpg_recipe_for", "pretrain_maddpg"]


@dataclasses.dataclass
class MetaTestResult:
    """Outcome of one meta-test run.

    Attributes:
        scenario: the test scenario.
        frames: adaptation frames actually spent.
        before: Table 4 metrics of ξ itself (cold start, no adaptation).
        after: Table 4 metrics after the adaptation budget.
        curve: ``[(frames, EvalResult)]`` from 0 to ``frames`` (the reward / success curves);
            ``frames`` are adaptation frames: collected ones plus the gate's evaluation battles.
        trainer: the adapted :class:`MADDPGTrainer` (its ``policy`` plays the adapted battle).
        wall_seconds: wall time of the adaptation at each point of ``curve`` (training and the
            gate's evaluations; the curve's own measuring evaluations excluded).
        gate_frames: env frames the policy gate's evaluations played (0 without a gate).
        eps: the OU noise scale at each point of ``curve``.
    """

    scenario: str
    frames: int
    before: EvalResult
    after: EvalResult
    curve: list[tuple[int, EvalResult]]
    trainer: Any = dataclasses.field(repr=False, default=None)
    wall_seconds: list[float] = dataclasses.field(default_factory=list)
    gate_frames: int = 0
    eps: list[float] = dataclasses.field(default_factory=list)

    def first_reaching(self, success: float) -> tuple[int, float] | None:
        """``(adaptation frames, wall seconds)`` of the first curve point whose noise-free success
        rate (percent) is at least ``success``; ``None`` if no point reaches it.

        Examples:
            >>> # res.first_reaching(50.0)  ->  (24576, 131.2)
        """
        for i, (frames, result) in enumerate(self.curve):
            if float(result.success_rate.mean) >= success:
                return frames, (self.wall_seconds[i] if i < len(self.wall_seconds) else float("nan"))
        return None

    def summary(self) -> dict[str, Any]:
        """Plain data (JSON-serializable): means and stds before/after, the curve and its times."""
        return {
            "scenario": self.scenario,
            "frames": self.frames,
            "before": self.before.as_dict(),
            "after": self.after.as_dict(),
            "curve": [(f, r.as_dict()) for f, r in self.curve],
            "wall_seconds": list(self.wall_seconds),
            "gate_frames": self.gate_frames,
            "eps": list(self.eps),
        }


def _scenario(recipe, name: str, max_steps: int | None) -> ScenarioConfig:
    if max_steps is None and isinstance(recipe, MetaRecipeConfig):
        max_steps = recipe.max_steps
    return scenario_config(name, **({} if max_steps is None else {"max_steps": max_steps}))


class _EnvFn:
    """``env_fn`` of a :class:`MADDPGTrainer`; with ``counter``, the env steps of every env but the
    first (the trainer's training env, built first) are added to ``counter[0]``: what the gate's
    evaluations play.

    A class, not a closure, so that it pickles to the workers of the ``"process"`` and ``"ray"``
    collector backends; a pickled copy counts nothing (its steps are collected frames, which
    the trainer counts itself).
    """

    def __init__(self, scenario: ScenarioConfig, device: str, counter: list[int] | None = None) -> None:
        self.scenario, self.device, self.counter, self.built = scenario, device, counter, 0

    def __getstate__(self) -> dict:
        return {**self.__dict__, "counter": None}

    def __call__(self, num_envs: int, seed: int):
        from uavswarm.envs import SwarmEnv

        env = SwarmEnv(self.scenario, num_envs=num_envs, device=self.device, seed=seed)
        self.built += 1
        counter = self.counter
        if counter is not None and self.built > 1:
            step = env._step

            def counted_step(tensordict):
                counter[0] += env.num_envs
                return step(tensordict)

            env._step = counted_step
        return env


def _env_fn(scenario: ScenarioConfig, device: str, counter: list[int] | None = None) -> _EnvFn:
    """``env_fn`` of a :class:`MADDPGTrainer` on ``scenario`` (see :class:`_EnvFn`)."""
    return _EnvFn(scenario, device, counter)


def _with_collector(train: TrainConfig, collector: str | None, num_collectors: int | None) -> TrainConfig:
    """``train`` with another collection backend (``None``: keep its own)."""
    changes = {k: v for k, v in (("collector", collector), ("num_collectors", num_collectors)) if v is not None}
    if collector == "direct" and num_collectors is None:
        changes["num_collectors"] = 1
    return train.replace(**changes) if changes else train


def maddpg_recipe_for(
    recipe: MetaRecipeConfig | RecipeConfig,
    scenario: str,
    *,
    frames: int,
    seed: int,
    device: str,
    test: MetaTestConfig | None = None,
    progress: bool = False,
    anneal_frames: int | None = None,
    collector: str | None = None,
    num_collectors: int | None = None,
) -> RecipeConfig:
    """The :class:`RecipeConfig` of a MADDPG run on ``scenario`` with ``recipe``'s MADDPG settings.

    Args:
        recipe: a meta recipe (its ``[maddpg]``, ``[network]``, ``[exploration]``,
            ``[replay]``, ``[logger]`` tables are used) or a MADDPG recipe (all tables but
            ``[train]``'s scenario/budget/seed/device/evaluation, and with the evaluations the
            policy gate, are kept).
        scenario: the scenario to train on.
        frames: the frame budget (``train.total_frames``).
        seed: the run's seed.
        device: torch device.
        test: collector sizes and evaluation settings (default: ``recipe.meta_test`` for a
            meta recipe, the MADDPG recipe's own ``[train]`` sizes and ``[eval]`` otherwise).
        progress: tqdm bar of the MADDPG loop.
        anneal_frames: ``[exploration] annealing_frames`` of the run (``None``: the recipe's).
        collector: the run's ``train.collector`` (``"direct"``, ``"process"``, ``"ray"``;
            ``None``: a MADDPG recipe's own, ``"direct"`` otherwise).
        num_collectors: the run's ``train.num_collectors`` (``None``: as ``collector``).

    With a ``test`` (or a meta recipe's ``[meta_test]``) whose ``revert_margin`` is set, the run
    has the policy gate (``train.revert_margin``, ``eval_every = test.gate_every``,
    ``eval_battles = test.gate_battles``, ``eval_seed = test.gate_seed``, ``gate_actor_lr``).
    """
    if test is None and isinstance(recipe, RecipeConfig):
        # A MADDPG recipe keeps its own collector sizes and evaluation settings; the run has no
        # periodic evaluations, hence no policy gate either.
        train = recipe.train.replace(
            scenario=scenario, total_frames=max(frames, 1), seed=seed, device=device,
            eval_every=0, revert_margin=None, gate_actor_lr=None, checkpoint_every=0, progress_bar=progress,
        )
        eval_cfg = recipe.eval.replace(scenarios=(scenario,))
    else:
        test = test if test is not None else recipe.meta_test
        train = TrainConfig(
            scenario=scenario,
            num_envs=test.num_envs,
            frames_per_batch=test.frames_per_batch,
            total_frames=max(frames, 1),
            warmup_frames=test.warmup_frames,
            device=device,
            seed=seed,
            eval_every=test.gate_every if test.revert_margin is not None else 0,
            eval_battles=test.gate_battles if test.revert_margin is not None else test.eval_battles,
            eval_seed=test.gate_seed,
            revert_margin=test.revert_margin,
            gate_actor_lr=test.gate_actor_lr,
            checkpoint_every=0,
            progress_bar=progress,
        )
        eval_cfg = EvalConfig(scenarios=(scenario,), battles=test.eval_battles, seed=test.eval_seed)
    train = _with_collector(train, collector, num_collectors)
    tables = {name: getattr(recipe, name) for name in ("maddpg", "network", "exploration", "replay", "logger")}
    if anneal_frames is not None:
        tables["exploration"] = tables["exploration"].replace(annealing_frames=int(anneal_frames))
    return RecipeConfig(
        name=f"{recipe.name}-{scenario}",
        description=recipe.description,
        train=train,
        eval=eval_cfg,
        **tables,
    )


def meta_test(
    initialization: Mapping | str | Path | None,
    recipe: MetaRecipeConfig | RecipeConfig,
    scenario: str,
    *,
    frames: int | None = None,
    seed: int = 0,
    device: str | torch.device | None = None,
    logger: Any | None = None,
    test: MetaTestConfig | None = None,
    max_steps: int | None = None,
    progress: bool = False,
    collector: str | None = None,
    num_collectors: int | None = None,
) -> MetaTestResult:
    """Evaluate ξ on ``scenario``, adapt it by MADDPG training for ``frames``, evaluate again.

    Args:
        initialization: ξ (:func:`~uavswarm.meta.mw_maddpg.initialization_state` output or an
            ``xi.pt`` file); ``None`` starts from a fresh random initialization.
        recipe: supplies the MADDPG settings and, for a meta recipe, ``[meta_test]``.
        scenario: the test scenario.
        frames: adaptation budget (default ``test.frames``); 0 = zero-shot.
        seed: seed of the adaptation run (the evaluation seed is ``test.eval_seed``).
        device: torch device (default: the recipe's).
        logger: a torchrl logger for the adaptation run (metrics under its usual names).
        test: the :class:`MetaTestConfig` (default ``recipe.meta_test``).
        max_steps: battle length override (default: a meta recipe's ``max_steps``; ``None``
            keeps the scenario's).
        progress: tqdm bar over the adaptation frames.
        collector: the adaptation run's collection backend (``train.collector``: ``"direct"``,
            ``"process"``, ``"ray"``; ``None``: a MADDPG recipe's own, ``"direct"`` otherwise).
            The workers are ended when the adaptation ends (the returned trainer's
            ``policy`` and ``evaluate`` run in this process).
        num_collectors: its ``train.num_collectors`` (``None``: as ``collector``).

    The adaptation runs collection by collection until ``frames`` adaptation frames are spent:
    the collected frames plus, with the policy gate (``test.revert_margin``), every env step of
    the gate's evaluation battles, which also advance the OU noise schedule; the last
    collection (and gate evaluation) may end past ``frames``, and ``result.frames`` says by how
    much. With ``test.anneal_fraction`` the noise scale reaches ``eps_end`` after that fraction
    of ``frames``. A point of the curve is measured every ``test.eval_every`` collections
    (``test.eval_battles`` noise-free battles on ``test.eval_seed``), not counted as adaptation.

    Returns:
        a :class:`MetaTestResult`.

    Examples:
        >>> # res = meta_test("runs/mw_maddpg-seed0/xi.pt", recipe, "test-1", frames=20_000)
        >>> # print(res.before.success_rate, "->", res.after.success_rate, res.first_reaching(50.0))
    """
    given_test = test
    if test is None:
        test = recipe.meta_test if isinstance(recipe, MetaRecipeConfig) else MetaTestConfig()
    frames = test.frames if frames is None else int(frames)
    if frames < 0:
        raise ValueError(f"frames={frames} must be >= 0")
    if device is None:
        device = recipe.meta_train.device if isinstance(recipe, MetaRecipeConfig) else recipe.train.device
    device = str(device)
    anneal = None if test.anneal_fraction is None else max(1, round(test.anneal_fraction * frames))
    mrecipe = maddpg_recipe_for(recipe, scenario, frames=frames, seed=seed, device=device, test=given_test,
                                anneal_frames=anneal, collector=collector, num_collectors=num_collectors)
    scenario_cfg = _scenario(recipe, scenario, max_steps)
    gate_counter = [0]
    trainer = MADDPGTrainer(mrecipe, device=device, logger=logger, output_dir=None,
                            env_fn=_env_fn(scenario_cfg, device, gate_counter))
    if initialization is not None:
        load_initialization(trainer.learner, initialization)

    def evaluation() -> EvalResult:
        return trainer.evaluate(scenario_cfg, num_battles=test.eval_battles, seed=test.eval_seed)

    def eps() -> float:
        return float(next(iter(trainer.learner.noises.values())).eps)

    def spent() -> int:
        return trainer.frames + gate_counter[0]

    try:
        curve, walls, epss = [(0, evaluation())], [0.0], [eps()]
        per_batch = mrecipe.train.frames_per_batch
        bar = None
        if progress and frames > 0:
            from tqdm.auto import tqdm

            bar = tqdm(total=frames, unit="frame", desc=f"meta-test {scenario}", leave=False)
        wall, collections = 0.0, 0
        while spent() < frames:
            start, gate_before, t0 = spent(), gate_counter[0], time.perf_counter()
            trainer.train(per_batch, progress=False)  # one collection, its updates, the gate when due
            if gate_counter[0] > gate_before:  # the gate's battles are adaptation frames: the schedule moves on
                trainer.learner.step_exploration(gate_counter[0] - gate_before)
            wall += time.perf_counter() - t0
            collections += 1
            if (test.eval_every and collections % test.eval_every == 0) or spent() >= frames:
                curve.append((spent(), evaluation()))
                walls.append(wall)
                epss.append(eps())
            if bar is not None:
                bar.update(min(spent(), frames) - min(start, frames))
        if bar is not None:
            bar.close()
    finally:
        trainer.close()  # the collector's workers, if any; policy and evaluation stay usable
    return MetaTestResult(
        scenario=scenario, frames=spent(), before=curve[0][1], after=curve[-1][1], curve=curve, trainer=trainer,
        wall_seconds=walls, gate_frames=gate_counter[0], eps=epss,
    )


def pretrain_maddpg(
    recipe: MetaRecipeConfig | RecipeConfig,
    scenarios: Sequence[str] = ("train-1", "train-2"),
    *,
    frames: int,
    seed: int = 0,
    device: str | torch.device | None = None,
    logger: Any | None = None,
    switch_every: int | None = None,
    max_steps: int | None = None,
    progress: bool = False,
    collector: str | None = None,
    num_collectors: int | None = None,
) -> tuple[dict, MADDPGTrainer]:
    """The MADDPG baseline: no meta-training, plain MADDPG on the training scenarios.

    One :class:`MADDPGTrainer`, one replay buffer, one env over
    :func:`~uavswarm.scenario.layout_set` of ``scenarios``: each battle draws its layout from
    ``scenarios`` (uniformly, with the env's seeded generator) at its own reset and is played
    to its end on it, so every battle has its full length, no transition joins two layouts, and
    each new battle starts with ``is_init`` set (its OU noise reset). The policy is trained on
    all the scenarios at once, in the proportions of the draws.

    Args:
        recipe: supplies the MADDPG settings (and collector sizes through ``meta_test``).
        scenarios: the training scenarios (names; they may differ only in their layouts).
        frames: the training budget (e.g. the meta-training frames of the meta methods).
        seed: the run's seed.
        device: torch device.
        logger: a torchrl logger.
        switch_every: deprecated and ignored (with a ``DeprecationWarning``): the scenarios
            used to be switched every this many frames, which restarted every battle at once;
            battles now draw their layout at their own reset.
        max_steps: battle length override (default: a meta recipe's ``max_steps``).
        progress: tqdm bar.
        collector: the run's collection backend (``train.collector``; ``None``: a MADDPG
            recipe's own, ``"direct"`` otherwise); its workers are ended when training ends.
        num_collectors: its ``train.num_collectors`` (``None``: as ``collector``).

    Returns:
        ``(ξ, trainer)`` with ξ as :func:`initialization_state` output.

    Examples:
        >>> # xi, trainer = pretrain_maddpg(load_recipe("recipes/maddpg_rper_forget.toml"), frames=100_000)
        >>> # trainer.env.base_env.scenario.name
        >>> # 'train-1+train-2'
    """
    if isinstance(scenarios, str):
        scenarios = (scenarios,)
    if not scenarios:
        raise ValueError("scenarios must name at least one training scenario")
    if switch_every is not None:
        warnings.warn(
            "pretrain_maddpg(switch_every=...) is deprecated and ignored: every battle draws its layout "
            "from the training scenarios at its own reset (uavswarm.scenario.layout_set)",
            DeprecationWarning,
            stacklevel=2,
        )
    if device is None:
        device = recipe.meta_train.device if isinstance(recipe, MetaRecipeConfig) else recipe.train.device
    device = str(device)
    mrecipe = maddpg_recipe_for(recipe, scenarios[0], frames=frames, seed=seed, device=device, progress=progress,
                                collector=collector, num_collectors=num_collectors)
    configs = [_scenario(recipe, name, max_steps) for name in scenarios]
    scenario = configs[0] if len(configs) == 1 else layout_set(configs)
    trainer = MADDPGTrainer(mrecipe, device=device, logger=logger, output_dir=None, env_fn=_env_fn(scenario, device))
    try:
        trainer.train(frames, progress=progress)
    finally:
        trainer.close()  # the collector's workers, if any
    return initialization_state(trainer.learner), trainer
