"""Ornstein–Uhlenbeck exploration per agent group (Algorithm 2 line 8: ``a = μ(o) + N_t``).

TorchRL's :class:`~torchrl.modules.OrnsteinUhlenbeckProcessModule` keeps its noise state in
fixed root keys (``"_ou_prev_noise"``, ``"_ou_steps"``), so two groups with different action
shapes would overwrite each other's process. :class:`GroupOUNoise` names that state per group
(``"_ou_prev_noise_<group>"``; root keys, because TorchRL tests their presence with
``key in td.keys()``, which rejects nested keys) and anneals ``eps`` in closed form instead of one Python
iteration per frame. The noise is reset where the env's ``"is_init"`` flag (TorchRL's
``InitTracker``) marks a new battle, and the process only acts in exploration mode RANDOM —
evaluation under ``set_exploration_type(DETERMINISTIC)`` is noise-free.
:class:`TargetChoiceNoise` (``target_flip > 0``) adds discrete exploration of the attack UAVs'
target number on top: with probability ``target_flip·eps`` a UAV's target columns become the
``±1`` one-hot of a uniformly random target. ``greedy_envs > 0`` keeps the first rows of the
collector's batch (a share of the parallel battles) free of both noises, as Ape-X's noise-free
actors (:func:`greedy_rows`). :class:`JointPolicy` runs the joint policy (actors, then these
noises) in plain tensor code when every module is one of this package's, with the same
outputs and the same random draws as the module-by-module sequence: the collector's policy
is called once per env step, and at a few dozen battles per call the modules' tensordict
bookkeeping costs several times the arithmetic.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import expand_as_right, expand_right
from torch import nn
from torchrl.data import Bounded, TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import OrnsteinUhlenbeckProcessModule

from uavswarm.maddpg.config import ExplorationConfig
from uavswarm.maddpg.models import MOTION_DIM

__all__ = ["GroupOUNoise", "JointPolicy", "TargetChoiceNoise", "build_exploration_policy", "build_noise_modules", "greedy_rows"]


def greedy_rows(tensordict: TensorDictBase, fraction: float) -> torch.Tensor | None:
    """Which rows of a batched tensordict play noise-free under ``greedy_envs = fraction``.

    The first ``round(fraction · B)`` of the ``B`` rows of the leading batch dimension (the
    collector's parallel battles), as a bool tensor of shape ``[B]``; ``None`` when no row is
    greedy, when the tensordict has no batch dimension, or outside exploration mode RANDOM.

    Args:
        tensordict: the collector's step tensordict.
        fraction: share of noise-free battles, in ``[0, 1]``.

    Examples:
        >>> from tensordict import TensorDict
        >>> greedy_rows(TensorDict({}, [8]), 0.25).tolist()
        [True, True, False, False, False, False, False, False]
    """
    if fraction <= 0 or tensordict.batch_dims == 0:
        return None
    if not (exploration_type() == ExplorationType.RANDOM or exploration_type() is None):
        return None
    n = tensordict.batch_size[0]
    k = int(round(fraction * n))
    if k == 0:
        return None
    return torch.arange(n, device=tensordict.device) < k


class GroupOUNoise(OrnsteinUhlenbeckProcessModule):
    """OU noise on ``(group, "action")`` with its own per-group process state.

    Args:
        spec: the group's action spec (``Bounded`` in ``[-1, 1]``); the noisy action is
            projected back into it.
        group: the agent group.
        cfg: OU parameters and annealing.
        device: device of the noise buffers.

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from tensordict import TensorDict
        >>> noise = GroupOUNoise(Bounded(-1, 1, (3, 6)), "attack")
        >>> td = TensorDict({"attack": TensorDict({"action": torch.zeros(5, 3, 6)}, [5, 3]),
        ...                  "is_init": torch.ones(5, 1, dtype=torch.bool)}, [5])
        >>> noise(td)["_ou_prev_noise_attack"].shape
        torch.Size([5, 3, 6])
    """

    def __init__(
        self,
        spec: TensorSpec,
        group: str,
        cfg: ExplorationConfig | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        cfg = cfg or ExplorationConfig()
        super().__init__(
            spec,
            eps_init=cfg.eps_init,
            eps_end=cfg.eps_end,
            annealing_num_steps=max(cfg.annealing_frames, 1),
            theta=cfg.theta,
            mu=cfg.mu,
            sigma=cfg.sigma,
            dt=cfg.dt,
            action_key=(group, "action"),
            device=device,
        )
        self.group = group
        self.anneal = cfg.annealing_frames > 0
        # The only way to key the process state per group: the names are plain attributes.
        self.ou._noise_key = f"_ou_prev_noise_{group}"
        self.ou._steps_key = f"_ou_steps_{group}"
        self.ou.out_keys = [self.ou.noise_key, self.ou.steps_key]
        self.out_keys = [self.ou.key] + self.ou.out_keys
        self.greedy_envs = float(cfg.greedy_envs)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        rows = greedy_rows(tensordict, self.greedy_envs)
        if rows is None:
            return super().forward(tensordict)
        clean = tensordict.get(self.ou.key).clone()
        tensordict = super().forward(tensordict)
        noisy = tensordict.get(self.ou.key)
        rows = rows.view(-1, *([1] * (noisy.dim() - 1)))
        return tensordict.set(self.ou.key, torch.where(rows, clean, noisy))

    def step(self, frames: int = 1) -> None:
        """Anneal ``eps`` by ``frames`` collected frames (closed form, same result as TorchRL's loop)."""
        if not self.anneal:
            return
        decrement = (self.eps_init - self.eps_end) * (frames / self.annealing_num_steps)
        self.eps.data.copy_(torch.maximum(self.eps_end, self.eps - decrement))


class TargetChoiceNoise(TensorDictModuleBase):
    """Random target choices for a group's target columns during collection (ε-greedy on the argmax).

    Each UAV's target columns (after the first ``n_motion``) are, with probability
    ``prob·eps``, replaced by ``2·onehot(k) − 1`` for a uniformly random target ``k``;
    otherwise by the ``±1`` one-hot of their current argmax (the choice the env makes anyway,
    so the critic sees what was engaged). ``eps`` is the group's OU noise scale, annealed with
    it. Acts only in exploration mode RANDOM (the collector), like the OU noise.

    Args:
        group: the agent group with target columns.
        prob: flip probability at ``eps = 1``.
        ou: the group's :class:`GroupOUNoise`, whose ``eps`` scales ``prob``.
        n_motion: leading continuous columns, left untouched.

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from tensordict import TensorDict
        >>> ou = GroupOUNoise(Bounded(-1, 1, (3, 8)), "attack")
        >>> flip = TargetChoiceNoise("attack", 1.0, ou)
        >>> td = TensorDict({"attack": TensorDict({"action": torch.zeros(4, 3, 8)}, [4, 3])}, [4])
        >>> out = flip(td)["attack", "action"]
        >>> sorted(out[..., 2:].unique().tolist()), (out[..., 2:] > 0).sum(-1).unique().tolist()
        ([-1.0, 1.0], [1])
    """

    def __init__(self, group: str, prob: float, ou: GroupOUNoise, n_motion: int = MOTION_DIM) -> None:
        super().__init__()
        self.group = group
        self.prob = float(prob)
        self.n_motion = int(n_motion)
        self.__dict__["_ou"] = ou  # not a submodule: its eps is checkpointed with the OU noise
        self.in_keys = [(group, "action")]
        self.out_keys = [(group, "action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not (exploration_type() == ExplorationType.RANDOM or exploration_type() is None):
            return tensordict
        key = (self.group, "action")
        return tensordict.set(key, self.flip(tensordict, tensordict.get(key)))

    def flip(self, tensordict: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        """The group's ``action`` with its target columns flipped (what :meth:`forward` writes).

        Args:
            tensordict: the step's tensordict (its batch decides the noise-free battles).
            action: the group's action ``(*B, n, n_motion + targets)``.
        """
        motion, logits = action[..., : self.n_motion], action[..., self.n_motion :]
        k = logits.shape[-1]
        flip = torch.rand(logits.shape[:-1], device=action.device) < self.prob * float(self._ou.eps)
        rows = greedy_rows(tensordict, self._ou.greedy_envs)
        if rows is not None:
            flip &= ~rows.view(-1, *([1] * (flip.dim() - 1)))
        choice = torch.where(flip, torch.randint_like(flip, k, dtype=torch.long), logits.argmax(-1))
        one_hot = nn.functional.one_hot(choice, k).to(action.dtype) * 2 - 1
        return torch.cat((motion, one_hot), dim=-1)


class JointPolicy(TensorDictSequential):
    """A ``TensorDictSequential`` of group actors and exploration steps, run as one tensor program.

    Built from the same modules as a ``TensorDictSequential`` (nested sequences are fine) and
    it *is* one: keys, specs, ``state_dict`` and every other use are the sequence's. Its
    forward computes the same outputs without visiting the modules one by one when every
    module is a :func:`~uavswarm.maddpg.models.build_actor` actor, a :class:`GroupOUNoise` or
    a :class:`TargetChoiceNoise`: the actors' batched MLPs straight on their parameters, the
    egocentric inputs of all groups in one call, the OU step of TorchRL's
    ``OrnsteinUhlenbeckProcessModule`` (its formula, its process keys, its projection into the
    action spec) and the target flips, drawing the same random numbers in the same order, so
    that a seed gives bit-for-bit the rollout of the module-by-module path. Anything else
    (other modules, ``tensordict_out``, keyword inputs, a missing ``"is_init"``) runs the
    sequence as usual. The actors' parameter tensors are looked up at every call, so
    parameters swapped into the actors (``TensorDict.to_module``, as the meta-trainer does with
    its adapted ``ξ'``) act as well as those changed in place.

    Args:
        *modules: the actors (or a sequence of them), then the exploration steps.

    Examples:
        >>> from torchrl.data import Bounded
        >>> from uavswarm.maddpg.models import GroupSpec, build_actor
        >>> from tensordict import TensorDict
        >>> actors = {"detect": build_actor("detect", GroupSpec(4, 10, 2))}
        >>> noises, steps = build_noise_modules({"detect": Bounded(-1, 1, (4, 2))})
        >>> policy = JointPolicy(*actors.values(), *steps)
        >>> td = TensorDict({"detect": TensorDict({"observation": torch.zeros(5, 4, 10)}, [5, 4]),
        ...                  "is_init": torch.ones(5, 1, dtype=torch.bool)}, [5])
        >>> policy(td)["detect", "action"].shape, policy.fast
        (torch.Size([5, 4, 2]), True)
    """

    def __init__(self, *modules) -> None:
        super().__init__(*modules)
        self._program = _JointProgram.build(list(_leaves(self)))

    @property
    def fast(self) -> bool:
        """Whether the forward runs as one tensor program (else module by module)."""
        return self._program is not None

    def forward(self, tensordict=None, tensordict_out=None, **kwargs):
        program = self._program
        if program is None or tensordict_out is not None or kwargs or not isinstance(tensordict, TensorDictBase):
            return super().forward(tensordict, tensordict_out, **kwargs)
        # looked up per call (≈ 30 µs an actor): swapped-in parameters must act too
        layers = [actor.slot[0].layer_params() for actor in program.actors.values()]
        out = program(tensordict, layers)
        return super().forward(tensordict) if out is None else out


def _leaves(module):
    for m in module.module:
        if isinstance(m, TensorDictSequential):
            yield from _leaves(m)
        else:
            yield m


class _JointProgram:
    """What :class:`JointPolicy` runs: its actors, OU noises and target flips, recognised."""

    def __init__(self, actors: dict, noises: list, flips: list) -> None:
        self.actors, self.noises, self.flips = actors, noises, flips
        # the egocentric inputs are row-wise: all groups' observation rows can go through one call
        self.pre = next(iter(actors.values())).pre
        self.pre_together = len(actors) > 1 and all(
            a.row_wise_pre and [type(m) for m in a.pre] == [type(m) for m in self.pre] for a in actors.values()
        )

    @classmethod
    def build(cls, modules: list) -> "_JointProgram | None":
        from uavswarm.maddpg.fused import UnsupportedNetwork, _Actor

        actors, noises, flips = {}, [], []
        for m in modules:
            if isinstance(m, GroupOUNoise) and not flips:
                if m.ou.key not in actors or m.is_init_key != "is_init" or m.ou.x0 != 0.0:
                    return None
                spec = m.spec[m.ou.key] if m.safe else None
                if spec is not None and not isinstance(spec, Bounded):
                    return None
                noises.append((m, spec))
            elif isinstance(m, TargetChoiceNoise):
                if m.in_keys[0] not in actors:
                    return None
                flips.append(m)
            elif isinstance(m, TensorDictModule) and not noises and not flips:
                key = tuple(m.out_keys[0]) if len(m.out_keys) == 1 else None
                if key is None or len(key) != 2 or key[1] != "action" or list(m.in_keys) != [(key[0], "observation")]:
                    return None
                try:
                    actors[key] = _Actor(m)
                except UnsupportedNetwork:
                    return None
            else:
                return None
        if not actors:
            return None
        return cls(actors, noises, flips)

    def __call__(self, td: TensorDictBase, layers: list):
        keys = list(self.actors)
        obs = [td.get((k[0], "observation")) for k in keys]
        if self.pre_together and len({o.shape[-1] for o in obs}) == 1:
            x = torch.cat(obs, -2)
            for layer in self.pre:
                x = layer(x)
            inputs = x.split([o.shape[-2] for o in obs], -2)
        else:
            inputs = [a.inputs(o) for a, o in zip(self.actors.values(), obs)]
        actions = {k: a(x, lay) for (k, a), x, lay in zip(self.actors.items(), inputs, layers)}
        if (self.noises or self.flips) and (exploration_type() == ExplorationType.RANDOM or exploration_type() is None):
            is_init = td.get("is_init", None)
            if self.noises and is_init is None:
                return None  # TorchRL's module warns about it: leave that to it
            for noise, spec in self.noises:
                actions[noise.ou.key] = _ou_step(noise, spec, td, actions[noise.ou.key], is_init)
            for flip in self.flips:
                actions[flip.in_keys[0]] = flip.flip(td, actions[flip.in_keys[0]])
        for key, action in actions.items():
            td.set(key, action)
        return td


def _ou_step(noise: GroupOUNoise, spec, td: TensorDictBase, action: torch.Tensor, is_init: torch.Tensor) -> torch.Tensor:
    """``GroupOUNoise(td)`` on ``action`` (writes the process keys into ``td``, returns the noisy action).

    The operations of TorchRL's ``_OrnsteinUhlenbeckProcess.add_sample`` in their order, then
    the greedy rows and the spec projection of the module's forward hook.
    """
    ou = noise.ou
    batch = action.shape[:-1]  # the group tensordict's batch (*B, n)
    if is_init.ndim > 1 and is_init.shape[-1] == 1:
        is_init = is_init.squeeze(-1)
    is_init = expand_right(is_init, batch) if len(batch) >= is_init.ndim else is_init.sum(
        tuple(range(len(batch), is_init.ndim)), dtype=torch.bool)
    if ou.steps_key not in td.keys():
        prev = torch.zeros(action.shape, device=action.device)
        steps = torch.zeros(batch, dtype=torch.long, device=action.device)
    else:
        prev, steps = td.get(ou.noise_key), td.get(ou.steps_key)
    prev = torch.masked_fill(prev, expand_right(is_init, prev.shape), 0)
    steps = torch.masked_fill(steps, expand_right(is_init, steps.shape), 0)
    prev = prev + ou.x0
    new = (
        prev
        + ou.theta * (ou.mu - prev) * ou.dt
        + ou.current_sigma(expand_as_right(steps, prev)) * math.sqrt(ou.dt) * torch.randn_like(prev)
    )
    td.set(ou.noise_key, new - ou.x0)
    td.set(ou.steps_key, steps + 1)
    noisy = action + noise.eps * new
    rows = greedy_rows(td, noise.greedy_envs)
    if rows is not None:
        noisy = torch.where(rows.view(-1, *([1] * (noisy.dim() - 1))), action, noisy)
    if spec is not None:
        noisy = torch.clamp(noisy, spec.space.low, spec.space.high)
    return noisy


def build_exploration_policy(
    actors: dict[str, TensorDictModule],
    action_specs: dict[str, TensorSpec],
    cfg: ExplorationConfig | None = None,
    device: torch.device | str | None = None,
) -> tuple[TensorDictSequential, TensorDictSequential, dict[str, GroupOUNoise]]:
    """The deterministic joint policy, its noisy version for the collector, and the noises.

    Args:
        actors: ``{group: actor}``.
        action_specs: ``{group: action spec}`` (``env.full_action_spec[group, "action"]``).
        cfg: OU parameters.
        device: device of the noise buffers.

    Returns:
        ``(policy, exploration_policy, {group: GroupOUNoise})``; both policies share the
        actors' parameters. With ``cfg.target_flip > 0`` the exploration policy ends with a
        :class:`TargetChoiceNoise` for each group that has target columns.
    """
    policy = JointPolicy(*actors.values())
    noises, steps = build_noise_modules({g: action_specs[g] for g in actors}, cfg, device=device)
    exploration_policy = JointPolicy(policy, *steps)
    return policy, exploration_policy, noises


def build_noise_modules(
    action_specs: dict[str, TensorSpec],
    cfg: ExplorationConfig | None = None,
    device: torch.device | str | None = None,
) -> tuple[dict[str, GroupOUNoise], list[TensorDictModuleBase]]:
    """The exploration modules to append to any joint policy: OU noise per group, then flips.

    Args:
        action_specs: ``{group: action spec}``, in the order the noises are applied.
        cfg: OU parameters, ``target_flip`` and ``greedy_envs``.
        device: device of the noise buffers.

    Returns:
        ``({group: GroupOUNoise}, modules)``: ``modules`` are the noises followed, when
        ``cfg.target_flip > 0``, by a :class:`TargetChoiceNoise` for each group with target
        columns.

    Examples:
        >>> from torchrl.data import Bounded
        >>> noises, steps = build_noise_modules({"detect": Bounded(-1, 1, (4, 2)), "attack": Bounded(-1, 1, (3, 8))},
        ...                                     ExplorationConfig(target_flip=0.3))
        >>> [type(m).__name__ for m in steps]
        ['GroupOUNoise', 'GroupOUNoise', 'TargetChoiceNoise']
    """
    cfg = cfg or ExplorationConfig()
    noises = {g: GroupOUNoise(spec, g, cfg, device=device) for g, spec in action_specs.items()}
    steps: list[TensorDictModuleBase] = list(noises.values())
    if cfg.target_flip > 0:
        steps += [
            TargetChoiceNoise(g, cfg.target_flip, noises[g])
            for g, spec in action_specs.items()
            if spec.shape[-1] > MOTION_DIM
        ]
    return noises, steps
