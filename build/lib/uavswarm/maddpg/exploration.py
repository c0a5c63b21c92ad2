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
actors (:func:`greedy_rows`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import OrnsteinUhlenbeckProcessModule

from uavswarm.maddpg.config import ExplorationConfig
from uavswarm.maddpg.models import MOTION_DIM

__all__ = ["GroupOUNoise", "TargetChoiceNoise", "build_exploration_policy", "build_noise_modules", "greedy_rows"]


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
        action = tensordict.get(key)
        motion, logits = action[..., : self.n_motion], action[..., self.n_motion :]
        k = logits.shape[-1]
        flip = torch.rand(logits.shape[:-1], device=action.device) < self.prob * float(self._ou.eps)
        rows = greedy_rows(tensordict, self._ou.greedy_envs)
        if rows is not None:
            flip &= ~rows.view(-1, *([1] * (flip.dim() - 1)))
        choice = torch.where(flip, torch.randint_like(flip, k, dtype=torch.long), logits.argmax(-1))
        one_hot = nn.functional.one_hot(choice, k).to(action.dtype) * 2 - 1
        return tensordict.set(key, torch.cat((motion, one_hot), dim=-1))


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
    policy = TensorDictSequential(*actors.values())
    noises, steps = build_noise_modules({g: action_specs[g] for g in actors}, cfg, device=device)
    exploration_policy = TensorDictSequential(policy, *steps)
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
