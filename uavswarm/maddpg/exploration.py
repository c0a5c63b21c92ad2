"""Ornstein–Uhlenbeck exploration per agent group (Algorithm 2 line 8: ``a = μ(o) + N_t``).

TorchRL's :class:`~torchrl.modules.OrnsteinUhlenbeckProcessModule` keeps its noise state in
fixed root keys (``"_ou_prev_noise"``, ``"_ou_steps"``), so two groups with different action
shapes would overwrite each other's process. :class:`GroupOUNoise` names that state per group
(``"_ou_prev_noise_<group>"``; root keys, because TorchRL tests their presence with
``key in td.keys()``, which rejects nested keys) and anneals ``eps`` in closed form instead of one Python
iteration per frame. The noise is reset where the env's ``"is_init"`` flag (TorchRL's
``InitTracker``) marks a new battle, and the process only acts in exploration mode RANDOM —
evaluation under ``set_exploration_type(DETERMINISTIC)`` is noise-free.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import TensorSpec
from torchrl.modules import OrnsteinUhlenbeckProcessModule

from uavswarm.maddpg.config import ExplorationConfig

__all__ = ["GroupOUNoise", "build_exploration_policy"]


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

    def step(self, frames: int = 1) -> None:
        """Anneal ``eps`` by ``frames`` collected frames (closed form, same result as TorchRL's loop)."""
        if not self.anneal:
            return
        decrement = (self.eps_init - self.eps_end) * (frames / self.annealing_num_steps)
        self.eps.data.copy_(torch.maximum(self.eps_end, self.eps - decrement))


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
        actors' parameters.
    """
    policy = TensorDictSequential(*actors.values())
    noises = {g: GroupOUNoise(action_specs[g], g, cfg, device=device) for g in actors}
    exploration_policy = TensorDictSequential(policy, *noises.values())
    return policy, exploration_policy, noises
