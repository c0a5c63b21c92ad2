"""Typed configs of the MADDPG learner, its replay, exploration, loop and logging.

Each component of :mod:`uavswarm.maddpg` reads one small :class:`uavswarm.config.Config`
dataclass whose defaults are the paper's Table 3 numbers (cited per field). A recipe
(:class:`RecipeConfig`, one TOML file in ``recipes/``) nests them as tables; the meta-trainer
reuses the same network/MADDPG/replay configs. Ranges are checked on construction, so a bad
value fails with a one-line :class:`uavswarm.config.ConfigError` before any work starts.

How Table 3's "batch size 1,024 / minibatch size 32" is read here: the collector gathers
``frames_per_batch = 1024`` transitions (env steps × parallel battles) per iteration, and each
gradient step samples a ``minibatch_size = 32`` minibatch from the replay buffer;
``updates_per_batch = 1024 / 32 = 32`` gradient steps follow each collection, so on average
every new transition is replayed once before the next collection.
"""

from __future__ import annotations

import dataclasses
import re

from pathlib import Path

from uavswarm.config import Config, ConfigError, check_choice, check_device, check_range, load_toml

__all__ = [
    "DEFAULT_RECIPE",
    "PAPER_RECIPE",
    "NetworkConfig",
    "MADDPGConfig",
    "ExplorationConfig",
    "ReplayConfig",
    "TrainConfig",
    "LoggerConfig",
    "EvalConfig",
    "RecipeConfig",
    "REPLAY_ARMS",
    "load_recipe",
]

#: The four replay arms of the paper's Fig. 8-9: (sampler, writer).
REPLAY_ARMS = {
    "rtd+forgetting": ("rtd", "forgetting"),
    "rtd+fifo": ("rtd", "fifo"),
    "per": ("per", "fifo"),
    "uniform": ("uniform", "fifo"),
}


def _check_scenario(key: str, name: str) -> None:
    from uavswarm.scenario import SCENARIO_NAMES  # scenario sits below maddpg: allowed

    check_choice(key, name, SCENARIO_NAMES)


@dataclasses.dataclass
class NetworkConfig(Config):
    """Actor and critic network shapes (§5.1: MLP, three hidden ReLU layers).

    Args:
        hidden: widths of the hidden layers of every actor and critic (the paper gives the
            depth, three, not the widths; 64 follows the original MADDPG code).
        share_actor_params: one actor network per group instead of one per UAV.
        share_critic_params: one critic network per group instead of one per UAV.
        num_critics: critics per group, ``1`` (MADDPG, the paper) or ``2`` (twin critics as in
            TD3: both regress to ``r + γ·min(Q'_1, Q'_2)``, the actor ascends ``Q_1``).
        target_head: how an attack actor emits its target-number columns. ``"tanh"``: like
            every other column (logits in ``[-1, 1]``; the env takes their argmax, so the
            critic sees logits whose effect is a step function of them). ``"straight_through"``:
            the one-hot of the argmax, scaled to ``±1`` — exactly the decision the env acts on —
            with the softmax's gradient in the backward pass (the straight-through estimator;
            see :class:`uavswarm.maddpg.models.MotionTargetHead`).
        egocentric: also give every actor and critic head the body-frame geometry of its UAV
            — ``(cos, sin)`` of the bearing relative to the heading and the distance of the
            command post, the airport and each (known) fire unit — computed from the
            observation (actors) or the state (critics) by a parameter-free layer
            (:class:`uavswarm.maddpg.models.EgocentricObservation`). The env's observations
            are unchanged; the MLPs no longer have to learn trigonometry to home in. Needs
            ``SwarmEnv``'s observation and state layouts.

    Examples:
        >>> NetworkConfig().hidden
        (64, 64, 64)
    """

    # TOML arrays arrive as lists; accepted and normalised to a tuple in check().
    hidden: tuple[int, ...] | list[int] = (64, 64, 64)
    share_actor_params: bool = False
    share_critic_params: bool = False
    num_critics: int = 1
    target_head: str = "tanh"
    egocentric: bool = False

    def check(self) -> None:
        check_range("num_critics", self.num_critics, 1, 2)
        check_choice("target_head", self.target_head, ("tanh", "straight_through"))
        self.hidden = tuple(self.hidden)
        if len(self.hidden) == 0:
            raise ConfigError("hidden=() must list at least one layer width")
        for width in self.hidden:
            check_range("hidden", width, 1)


@dataclasses.dataclass
class MADDPGConfig(Config):
    """Losses and optimisation of MADDPG (§4.1, Algorithm 2, Table 3).

    Args:
        gamma: discount factor (Table 3: 0.95).
        actor_lr: Adam learning rate of the actors (Table 3: 1e-4).
        critic_lr: Adam learning rate of the critics (Table 3: 5e-4).
        tau: soft target update ``θ' ← τθ + (1-τ)θ'`` (Table 3: 0.01).
        minibatch_size: transitions per gradient step (Table 3: 32).
        updates_per_batch: gradient steps after each collected batch (1024 / 32).
        max_grad_norm: gradient-norm clip per optimiser step; 0 disables clipping.
        loss_function: critic regression loss, ``"l2"``, ``"l1"`` or ``"smooth_l1"``.
        td_error_reduction: how the per-UAV ``|δ|`` of one transition become its single
            priority, ``"max"`` (TorchRL's PER default) or ``"mean"``.
        use_is_weights: weight the losses by the sampler's importance weights when it
            returns them (PER with β).
        target_noise: std of the Gaussian noise added to the target actors' actions in the
            critic target (TD3's target policy smoothing); ``0`` (the paper's MADDPG) disables it.
        target_noise_clip: the smoothing noise is clipped to ``±target_noise_clip`` (and the
            noisy action to the action box ``[-1, 1]``).
        policy_delay: the actors (and the soft target update) step once every
            ``policy_delay`` critic steps (TD3: 2; the paper's MADDPG: 1).
        actor_preact_l2: weight of an L2 penalty on the actors' pre-tanh motion outputs
            (turn rate and acceleration), added to the actor loss; it keeps the deterministic
            policy off the saturated, zero-gradient ends of tanh (bang-bang turns). ``0``: off.
        n_step: critic targets over up to ``n_step`` steps of reward before bootstrapping
            with ``γ^k`` (:mod:`uavswarm.maddpg.nstep`; cut at episode and batch ends, so at
            most ``frames_per_batch / num_envs`` steps, which a recipe checks); ``1``
            is the paper's one-step target.

    Examples:
        >>> MADDPGConfig().gamma
        0.95
    """

    gamma: float = 0.95
    actor_lr: float = 1e-4
    critic_lr: float = 5e-4
    tau: float = 0.01
    minibatch_size: int = 32
    updates_per_batch: int = 32
    max_grad_norm: float = 10.0
    loss_function: str = "l2"
    td_error_reduction: str = "max"
    use_is_weights: bool = True
    target_noise: float = 0.0
    target_noise_clip: float = 0.5
    policy_delay: int = 1
    actor_preact_l2: float = 0.0
    n_step: int = 1

    def check(self) -> None:
        check_range("n_step", self.n_step, 1, 64)
        check_range("actor_preact_l2", self.actor_preact_l2, 0.0)
        check_range("target_noise", self.target_noise, 0.0)
        check_range("target_noise_clip", self.target_noise_clip, 0.0)
        check_range("policy_delay", self.policy_delay, 1)
        check_range("gamma", self.gamma, 0.0, 1.0)
        check_range("actor_lr", self.actor_lr, 0.0, low_open=True)
        check_range("critic_lr", self.critic_lr, 0.0, low_open=True)
        check_range("tau", self.tau, 0.0, 1.0, low_open=True)
        check_range("minibatch_size", self.minibatch_size, 1)
        check_range("updates_per_batch", self.updates_per_batch, 0)
        check_range("max_grad_norm", self.max_grad_norm, 0.0)
        check_choice("loss_function", self.loss_function, ("l2", "l1", "smooth_l1"))
        check_choice("td_error_reduction", self.td_error_reduction, ("max", "mean"))


@dataclasses.dataclass
class ExplorationConfig(Config):
    """Ornstein–Uhlenbeck action noise (Table 3: "Act noise: Uhlenbeck-Ornstein").

    The discrete OU step is ``x ← x + θ(μ - x)dt + σ√dt·N(0, 1)`` per UAV and action
    column, reset at the start of each battle, scaled by ``eps`` that anneals linearly
    from ``eps_init`` to ``eps_end`` over ``annealing_frames`` collected frames. With the
    defaults (dt = 1, one env step) the stationary noise std is
    ``σ / sqrt(2θ - θ²) ≈ 0.38`` of the ``[-1, 1]`` action box with a correlation time of
    about 7 steps; TorchRL's default dt = 0.01 would barely move within a battle.

    Args:
        theta, sigma, mu, dt: OU parameters.
        eps_init, eps_end: noise scale at the start / end of annealing.
        annealing_frames: frames over which ``eps`` decays; 0 keeps ``eps_init``.
        target_flip: per UAV and step, the probability (times the annealed ``eps``) that an
            attack UAV's target choice is replaced by a uniformly random one during
            collection — discrete exploration of the target number, which additive noise on
            ``±1`` one-hot columns (``target_head = "straight_through"``) would almost never
            flip. Meant for that head: the stored target columns become ``±1`` one-hots, which
            the ``"tanh"`` head never emits. ``0``: off.
        greedy_envs: fraction of the collector's parallel battles (the first
            ``round(greedy_envs·num_envs)`` rows of the batch) played without any exploration
            noise, like the noise-free actors of Ape-X (Horgan et al., 2018): when the greedy
            policy finds winning play, those battles put it into the replay, which the
            exploring battles alone rarely do. Not in the paper. ``0``: off.
    """

    theta: float = 0.15
    sigma: float = 0.2
    mu: float = 0.0
    dt: float = 1.0
    eps_init: float = 1.0
    eps_end: float = 0.1
    annealing_frames: int = 1_000_000
    target_flip: float = 0.0
    greedy_envs: float = 0.0

    def check(self) -> None:
        check_range("target_flip", self.target_flip, 0.0, 1.0)
        check_range("greedy_envs", self.greedy_envs, 0.0, 1.0)
        check_range("theta", self.theta, 0.0)
        check_range("sigma", self.sigma, 0.0)
        check_range("dt", self.dt, 0.0, low_open=True)
        check_range("eps_init", self.eps_init, 0.0)
        check_range("eps_end", self.eps_end, 0.0, self.eps_init)
        check_range("annealing_frames", self.annealing_frames, 0)


@dataclasses.dataclass
class ReplayConfig(Config):
    """Which replay arm (sampler × writer) and its parameters (§4.3, Table 3).

    Args:
        sampler: ``"rtd"`` (Reward-TD ranks, eq. 21–26), ``"per"`` (TorchRL's TD-error
            ``PrioritizedSampler``) or ``"uniform"``.
        writer: ``"forgetting"`` (evict lowest priority first) or ``"fifo"``. The forgetting
            writer is only meaningful with the ``rtd`` sampler.
        capacity: buffer size (Table 3: 1e5).
        rho, eta, eps, psi: Reward-TD parameters (Table 3: 0.4, 1, 1e-4, 10).
        rtd_beta: importance-sampling exponent of the Reward-TD sampler (None: no weights).
        alpha: PER exponent (Table 3: "prioritized experience replay parameter" 0.6).
        per_beta: PER importance-sampling exponent (paper silent; 0.4 as in Schaul et al.).
        per_eps: PER priority floor.
    """

    sampler: str = "rtd"
    writer: str = "forgetting"
    capacity: int = 100_000
    rho: float = 0.4
    eta: float = 1.0
    eps: float = 1e-4
    psi: int = 10
    rtd_beta: float | None = None
    alpha: float = 0.6
    per_beta: float = 0.4
    per_eps: float = 1e-4

    def check(self) -> None:
        check_choice("sampler", self.sampler, ("rtd", "per", "uniform"))
        check_choice("writer", self.writer, ("forgetting", "fifo"))
        if self.writer == "forgetting" and self.sampler != "rtd":
            raise ConfigError(
                f"writer='forgetting' needs sampler='rtd' (its eviction order), got sampler={self.sampler!r}"
            )
        check_range("capacity", self.capacity, 1)
        check_range("rho", self.rho, 0.0, 1.0)
        check_range("eta", self.eta, 0.0)
        check_range("eps", self.eps, 0.0, low_open=True)
        check_range("psi", self.psi, 0)
        if self.rtd_beta is not None:
            check_range("rtd_beta", self.rtd_beta, 0.0)
        check_range("alpha", self.alpha, 0.0)
        check_range("per_beta", self.per_beta, 0.0)
        check_range("per_eps", self.per_eps, 0.0, low_open=True)

    @classmethod
    def arm(cls, name: str, **overrides) -> "ReplayConfig":
        """The config of one named arm of Fig. 8–9 (see :data:`REPLAY_ARMS`).

        Examples:
            >>> ReplayConfig.arm("per").sampler
            'per'
        """
        check_choice("replay arm", name, REPLAY_ARMS)
        sampler, writer = REPLAY_ARMS[name]
        return cls(sampler=sampler, writer=writer, **overrides)


#: what ``train.ray_address`` accepts: ``auto``, ``<host>:<port>``, ``ray://<host>:<port>``
_RAY_ADDRESS = re.compile(r"auto|(ray://)?[A-Za-z0-9_.-]+:[0-9]{1,5}")


def check_ray_options(collector: str, ray_address: str | None, ray_gpus_per_collector: float | None) -> None:
    """The Ray keys of a collector config (``TrainConfig``, the meta recipes' ``TaskConfig``): one-line errors.

    Args:
        collector: the config's ``collector`` value.
        ray_address: its ``ray_address`` (needs ``collector = "ray"`` and a Ray address).
        ray_gpus_per_collector: its ``ray_gpus_per_collector`` (needs ``collector = "ray"``, ``>= 0``).

    Examples:
        >>> check_ray_options("ray", "auto", 0.5)
        >>> check_ray_options("direct", "auto", None)
        Traceback (most recent call last):
        uavswarm.config.ConfigError: ray_address='auto' needs collector = 'ray'
    """
    if ray_address is not None:
        if collector != "ray":
            raise ConfigError(f"ray_address={ray_address!r} needs collector = 'ray'")
        if not _RAY_ADDRESS.fullmatch(ray_address):
            raise ConfigError(
                f"ray_address={ray_address!r} is not a Ray address ('auto', '<host>:<port>' or 'ray://<host>:<port>')"
            )
    if ray_gpus_per_collector is not None:
        if collector != "ray":
            raise ConfigError(f"ray_gpus_per_collector={ray_gpus_per_collector} needs collector = 'ray'")
        check_range("ray_gpus_per_collector", ray_gpus_per_collector, 0.0)


@dataclasses.dataclass
class TrainConfig(Config):
    """The off-policy loop: environment, collector sizes, budget, checkpoints.

    Args:
        scenario: scenario name for training (``train-1``, ``train-2``, ``test-1``,
            ``test-2``, ``random``).
        num_envs: parallel battles in the vectorized env.
        frames_per_batch: transitions collected per iteration (Table 3 "batch size" 1024).
        total_frames: training budget in env frames (one frame = one battle step).
        init_random_frames: frames collected with uniformly random actions before learning.
        warmup_frames: no gradient step until the buffer holds this many transitions.
        device: torch device of env, networks and buffer.
        seed: seeds torch, the env and the buffer.
        eval_every: evaluate (no noise) every this many iterations; 0 disables.
        eval_battles: battles per evaluation.
        eval_seed: seed of those periodic evaluations; ``None``: ``eval.seed``, the seed of the
            final Table 4 evaluation. Give it another seed when the periodic evaluations select
            a policy (``revert_margin``, :meth:`MADDPGTrainer.track_best`), so that the final
            figure is not measured on the battles the selection was made on.
        revert_margin: policy gate, not in the paper (off with ``None``). The collector and the
            trainer's ``policy`` act with an incumbent copy of the actors; each periodic
            evaluation scores the trained candidate. Within this many percentage points of
            the best success rate so far it becomes the incumbent; further below, it is
            restored to the incumbent (actors, their target copies and the actors' optimizer
            state; the critics keep what they learned). As AlphaGo Zero's evaluator keeps the
            best player generating the data (``MADDPGTrainer.gate``). Needs ``eval_every > 0``.
        gate_actor_lr: not in the paper (off with ``None``): the actors' learning rate from the
            gate's first rejection on, i.e. once an incumbent is good enough that the gate
            binds. Small steps around a winning incumbent keep candidates near it, so the gate
            can accept better ones instead of rejecting every candidate (``docs/maddpg.md``,
            "Small actor steps once the gate binds"). Needs ``revert_margin``.
        gate_lr_factor: not in the paper (off with ``None``; needs ``gate_rule = "paired"`` or
            ``"champion"``): the gate's verdicts set the actors' learning rate. It starts at
            ``maddpg.actor_lr``; every adopted candidate multiplies it by this factor (at most
            ``maddpg.actor_lr``), every restored one divides it (at least ``gate_actor_lr``, or
            ``maddpg.actor_lr / 1000`` without it); a candidate in the champion gate's band
            leaves it. So steps stay large while they keep winning and shrink where the critic's
            gradient leads candidates off a winning policy (``MADDPGTrainer.paired_gate``;
            ``docs/maddpg.md``, "The champion gate"). With it, ``gate_actor_lr`` is that floor
            rather than the rate from the first rejection on.
        gate_population: not in the paper (off with ``0``): from the gate's first rejection on,
            at every gate evaluation this many more candidates, the incumbent with ``N(0, gate_sigma²)`` noise on each actor
            parameter, are played beside the incumbent and the trained candidate, all on the
            same fresh battles (``eval_battles`` each, seed ``eval_seed`` + the gate's number);
            a perturbed candidate that beats both becomes the incumbent, otherwise the usual
            gate decides on the trained one (:mod:`uavswarm.maddpg.population`). Needs
            ``revert_margin``.
        gate_sigma: the noise std per actor parameter of those candidates (``> 0``).
        gate_rule: not in the paper: how the gate scores a candidate. ``"best"`` (default):
            against the best success rate so far, on the same ``eval_seed`` battles every time.
            ``"paired"``: the candidate and the incumbent play the same fresh battles
            (``eval_battles`` each, seed ``eval_seed`` + the gate's number) and the candidate
            is accepted when it scores at least the incumbent's success rate minus
            ``revert_margin``: no selection on one fixed set of battles and no best-so-far
            maximum, whose selection bias a later candidate cannot meet (``docs/maddpg.md``,
            "The paired gate"). ``"champion"``: the same paired comparison against the
            incumbent as champion: a candidate that scores at least as high replaces it, one
            within ``revert_margin`` below trains on without being adopted, one further below
            is restored to it (``MADDPGTrainer.paired_gate``; ``docs/maddpg.md``, "The champion
            gate"). ``"line"``: a line search along the critic's gradient, judged by battles:
            the learner keeps copies of its actors after each of ``gate_snapshots`` updates
            since the last gate; the incumbent and those copies play the same fresh battles,
            and the copy with the largest gain becomes the incumbent — and the learner's
            actors, which train on from it — if it beats the incumbent in a paired test (no lower success rate, a per-battle reward gain that
            the spread across battles does not explain: ``trainer.paired_improvement``);
            otherwise the learner's actors are restored to the incumbent (before the incumbent
            wins any battle the last copy becomes the incumbent instead). ``gate_actor_lr`` applies from the first
            restore on (``MADDPGTrainer.line_gate``; ``docs/maddpg.md``, "The line-search
            gate"). Needs ``revert_margin`` (the switch of the gate; the line search itself has
            no margin) and ``gate_snapshots``.
        gate_snapshots: with ``gate_rule = "line"``: after how many updates since the last
            gate evaluation the learner's actors are copied as candidates, increasing, each at
            most ``eval_every × maddpg.updates_per_batch`` (e.g. ``[4, 16, 64]``).
        checkpoint_every: save a checkpoint every this many iterations; 0 disables.
        keep_checkpoints: how many complete checkpoints to keep.
        progress_bar: show a tqdm bar.
        collector: TorchRL's collection backend: ``"direct"`` (default: one ``Collector`` in
            the training process), ``"process"`` (``Collector(backend="process")``, a
            ``MultiSyncCollector``: ``num_collectors`` worker processes, each with its own env
            of ``num_envs / num_collectors`` battles, the policy's weights pushed to them
            before every collection) or ``"ray"`` (``Collector(backend="ray")``, a
            ``RayCollector``: the same split over ``num_collectors`` Ray actors, on a local Ray
            or the cluster of ``ray_address``; needs the ``ray`` package, the ``distributed``
            extra). Resume is exact only for ``"direct"`` (``docs/maddpg.md``, "Collection
            backends").
        num_collectors: worker processes of the ``"process"`` backend, Ray actors of ``"ray"``
            (``1`` with ``"direct"``).
        ray_address: with ``collector = "ray"``: the Ray cluster to join, as ``ray.init(address=...)``
            takes it (``"auto"``, ``"<host>:<port>"`` or ``"ray://<host>:<port>"``); ``None``
            (default) starts a local Ray of ``num_collectors`` CPUs on the loopback interface,
            without dashboard, that the trainer's ``close()`` stops again (a Ray the program
            already started with ``ray.init`` is used as it is).
        ray_gpus_per_collector: with ``collector = "ray"``: the GPUs each Ray actor reserves
            (its ``ray.remote(num_gpus=...)``); ``None`` (default): ``1 / num_collectors`` with
            a ``cuda`` device (the actors share one GPU), none otherwise. ``1`` puts every
            actor on a GPU of its own, where the cluster has that many.
    """

    scenario: str = "train-1"
    num_envs: int = 64
    frames_per_batch: int = 1024
    total_frames: int = 1_000_000
    init_random_frames: int = 0
    warmup_frames: int = 1024
    device: str = "cpu"
    seed: int = 0
    eval_every: int = 50
    eval_battles: int = 64
    eval_seed: int | None = None
    revert_margin: float | None = None
    gate_actor_lr: float | None = None
    gate_lr_factor: float | None = None
    gate_population: int = 0
    gate_sigma: float = 3e-4
    gate_rule: str = "best"
    gate_snapshots: tuple[int, ...] | list[int] = ()
    checkpoint_every: int = 100
    keep_checkpoints: int = 2
    progress_bar: bool = True
    collector: str = "direct"
    num_collectors: int = 1
    ray_address: str | None = None
    ray_gpus_per_collector: float | None = None

    def check(self) -> None:
        _check_scenario("scenario", self.scenario)
        check_range("num_envs", self.num_envs, 1)
        check_range("frames_per_batch", self.frames_per_batch, 1)
        if self.frames_per_batch % self.num_envs:
            raise ConfigError(
                f"frames_per_batch={self.frames_per_batch} must be a multiple of num_envs={self.num_envs}"
            )
        check_range("total_frames", self.total_frames, 1)
        check_range("init_random_frames", self.init_random_frames, 0)
        check_range("warmup_frames", self.warmup_frames, 0)
        check_range("eval_every", self.eval_every, 0)
        check_range("eval_battles", self.eval_battles, 1)
        if self.revert_margin is not None:
            check_range("revert_margin", self.revert_margin, 0.0, 100.0)
            if not self.eval_every:
                raise ConfigError(f"revert_margin={self.revert_margin} needs eval_every > 0 (the evaluations it gates on)")
        if self.gate_actor_lr is not None:
            check_range("gate_actor_lr", self.gate_actor_lr, 0.0, 1.0, low_open=True)
            if self.revert_margin is None:
                raise ConfigError(f"gate_actor_lr={self.gate_actor_lr} needs revert_margin (the gate whose rejections switch it on)")
        check_range("gate_population", self.gate_population, 0)
        check_range("gate_sigma", self.gate_sigma, 0.0, 1.0, low_open=True)
        if self.gate_population and self.revert_margin is None:
            raise ConfigError(f"gate_population={self.gate_population} needs revert_margin (the gate it adds candidates to)")
        check_choice("gate_rule", self.gate_rule, ("best", "paired", "champion", "line"))
        self.gate_snapshots = tuple(self.gate_snapshots)
        for k in self.gate_snapshots:
            check_range("gate_snapshots", k, 1)
        if list(self.gate_snapshots) != sorted(set(self.gate_snapshots)):
            raise ConfigError(f"gate_snapshots={list(self.gate_snapshots)} must be increasing update counts")
        if self.gate_rule == "line" and not self.gate_snapshots:
            raise ConfigError("gate_rule='line' needs gate_snapshots (update counts after which the actors are copied)")
        if self.gate_snapshots and self.gate_rule != "line":
            raise ConfigError(f"gate_snapshots={list(self.gate_snapshots)} needs gate_rule = 'line' (got {self.gate_rule!r})")
        if self.gate_rule != "best" and self.revert_margin is None:
            raise ConfigError(f"gate_rule={self.gate_rule!r} needs revert_margin (the gate it scores for)")
        if self.gate_rule != "best" and self.gate_population:
            raise ConfigError(f"gate_rule={self.gate_rule!r} and gate_population={self.gate_population} are two gates; choose one")
        if self.gate_lr_factor is not None:
            check_range("gate_lr_factor", self.gate_lr_factor, 1.0, 1e3, low_open=True)
            if self.gate_rule not in ("paired", "champion"):
                raise ConfigError(f"gate_lr_factor={self.gate_lr_factor} needs gate_rule 'paired' or 'champion' "
                                  f"(got {self.gate_rule!r})")
        check_range("checkpoint_every", self.checkpoint_every, 0)
        check_range("keep_checkpoints", self.keep_checkpoints, 1)
        check_device("device", self.device)
        check_choice("collector", self.collector, ("direct", "process", "ray"))
        check_range("num_collectors", self.num_collectors, 1)
        if self.collector == "direct" and self.num_collectors != 1:
            raise ConfigError(
                f"num_collectors={self.num_collectors} needs collector = 'process' or 'ray' (the direct backend is one collector)"
            )
        check_ray_options(self.collector, self.ray_address, self.ray_gpus_per_collector)
        if self.ray_gpus_per_collector is not None:
            if self.ray_gpus_per_collector > 0 and not self.device.startswith("cuda"):
                raise ConfigError(
                    f"ray_gpus_per_collector={self.ray_gpus_per_collector} needs a cuda device (device={self.device!r})"
                )
        if self.num_envs % self.num_collectors:
            raise ConfigError(
                f"num_envs={self.num_envs} must be a multiple of num_collectors={self.num_collectors} (battles per worker)"
            )


@dataclasses.dataclass
class LoggerConfig(Config):
    """Where metrics go (:mod:`torchrl.record.loggers`).

    Args:
        backend: ``"csv"`` (default, no network), ``"wandb"`` or ``"none"``.
        log_dir: root folder of runs (CSV files, W&B offline files, checkpoints).
        exp_name: run name; empty means ``<scenario>-<replay arm>-seed<seed>``.
        wandb_mode: ``"offline"`` (default) or ``"online"``.
        wandb_project: W&B project name.
    """

    backend: str = "csv"
    log_dir: str = "runs"
    exp_name: str = ""
    wandb_mode: str = "offline"
    wandb_project: str = "uavswarm"

    def check(self) -> None:
        check_choice("backend", self.backend, ("csv", "wandb", "none"))
        check_choice("wandb_mode", self.wandb_mode, ("offline", "online"))


@dataclasses.dataclass
class EvalConfig(Config):
    """Final evaluation of a recipe (Table 4 metrics).

    Args:
        scenarios: scenario names to evaluate on after training.
        battles: battles per scenario.
        seed: evaluation seed (separate from the training seed).
    """

    scenarios: tuple[str, ...] | list[str] = ("train-1", "train-2", "test-1", "test-2")
    battles: int = 256
    seed: int = 12345

    def check(self) -> None:
        self.scenarios = tuple(self.scenarios)
        for name in self.scenarios:
            _check_scenario("scenarios", name)
        check_range("battles", self.battles, 1)


@dataclasses.dataclass
class RecipeConfig(Config):
    """A whole MADDPG experiment: one TOML file in ``recipes/``.

    Tables: ``[train]``, ``[maddpg]``, ``[network]``, ``[exploration]``, ``[replay]``,
    ``[logger]``, ``[eval]``; ``name`` and ``description`` at top level.

    Examples:
        >>> cfg = RecipeConfig.from_dict({"replay": {"sampler": "uniform", "writer": "fifo"}})
        >>> cfg.replay.sampler, cfg.maddpg.gamma
        ('uniform', 0.95)
    """

    name: str = "maddpg"
    description: str = ""
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
    maddpg: MADDPGConfig = dataclasses.field(default_factory=MADDPGConfig)
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    exploration: ExplorationConfig = dataclasses.field(default_factory=ExplorationConfig)
    replay: ReplayConfig = dataclasses.field(default_factory=ReplayConfig)
    logger: LoggerConfig = dataclasses.field(default_factory=LoggerConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)

    def check(self) -> None:
        if self.replay.capacity < self.maddpg.minibatch_size:
            raise ConfigError(
                f"replay.capacity={self.replay.capacity} is smaller than maddpg.minibatch_size={self.maddpg.minibatch_size}"
            )
        steps = self.train.frames_per_batch // self.train.num_envs
        if self.maddpg.n_step > steps:
            raise ConfigError(
                f"maddpg.n_step={self.maddpg.n_step} is more than the {steps} steps per battle of a collected batch "
                f"(train.frames_per_batch / train.num_envs), where k-step targets are cut"
            )
        interval = self.train.eval_every * self.maddpg.updates_per_batch
        if self.train.gate_snapshots and self.train.gate_snapshots[-1] > interval:
            raise ConfigError(
                f"train.gate_snapshots={list(self.train.gate_snapshots)} goes past the {interval} updates between two gate "
                f"evaluations (train.eval_every x maddpg.updates_per_batch)"
            )


#: The recipe ``examples/maddpg.py`` and ``benchmarks/learning_maddpg.py`` run when none is
#: given, a file of the repository's ``recipes/`` folder: the paper's replay (Reward-TD
#: prioritized + forgetting) and Table 3 numbers, plus the options of ``docs/maddpg.md``
#: ("Options beyond the paper") without which MADDPG does not learn train-1 on a CPU budget.
DEFAULT_RECIPE = "maddpg_rper_forget_ego_gated.toml"
#: The same replay and Table 3 numbers with no option beyond the paper (the "RPER" arm of
#: Fig. 8-9); on train-1 it wins no battle within 30 minutes of a 2-core CPU.
PAPER_RECIPE = "maddpg_rper_forget.toml"


def load_recipe(path: str | Path) -> RecipeConfig:
    """Read and validate a MADDPG recipe TOML file (``recipes/maddpg*.toml``).

    Every unknown key, wrong type or out-of-range value raises a one-line
    :class:`~uavswarm.config.ConfigError` naming the file and the dotted key, before
    anything is built.

    Args:
        path: the ``.toml`` file.

    Examples:
        >>> cfg = load_recipe("recipes/maddpg_rper_forget.toml")  # doctest: +SKIP
        >>> cfg.replay.sampler, cfg.maddpg.tau                       # doctest: +SKIP
        ('rtd', 0.01)
    """
    return load_toml(path, RecipeConfig)
