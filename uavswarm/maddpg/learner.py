"""The MADDPG learner: networks, target networks, optimisers, noise, one gradient step.

:class:`MADDPGLearner` owns everything that is *learned* (actors, centralized critics, their
targets, Adam optimisers, the OU exploration state) and exposes the three operations the rest
of the package builds on: :meth:`MADDPGLearner.loss` (the summed MADDPG losses of all groups,
optionally on *functional* parameters — what the meta-trainer differentiates),
:meth:`MADDPGLearner.update` (one optimiser step on a minibatch, then the soft target update,
writing TD errors into the batch for the prioritized sampler), and the policies used by the
collector (:attr:`exploration_policy`) and by evaluation (:attr:`policy`). The loop around it
(collector, replay buffer, logging, checkpoints) is :mod:`uavswarm.maddpg.trainer`.
"""

from __future__ import annotations

import copy
from typing import Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import TensorSpec

from uavswarm.maddpg.config import ExplorationConfig, MADDPGConfig, NetworkConfig
from uavswarm.maddpg.exploration import build_exploration_policy
from uavswarm.maddpg.losses import MADDPGLoss
from uavswarm.maddpg.models import GroupSpec, build_actor, build_critic, group_specs_from_env

__all__ = ["MADDPGLearner", "clip_grad_norms"]


class MADDPGLearner(nn.Module):
    """Per-group actors and centralized critics with their losses, targets and optimisers.

    Args:
        groups: ``{group: GroupSpec}`` in joint-action order.
        state_dim: size of the global ``"state"``.
        action_specs: ``{group: action spec}`` for the exploration noise's projection.
        maddpg: losses/optimiser config (Table 3).
        network: actor/critic shapes.
        exploration: OU noise config.
        device: where parameters live.

    Examples:
        >>> from torchrl.data import Bounded
        >>> gs = {"detect": GroupSpec(4, 10, 2), "attack": GroupSpec(3, 12, 6)}
        >>> specs = {g: Bounded(-1, 1, (s.n_agents, s.action_dim)) for g, s in gs.items()}
        >>> learner = MADDPGLearner(gs, 20, specs)
        >>> sorted(learner.params().keys())
        ['actor', 'critic']
    """

    def __init__(
        self,
        groups: Mapping[str, GroupSpec],
        state_dim: int,
        action_specs: Mapping[str, TensorSpec],
        maddpg: MADDPGConfig | None = None,
        network: NetworkConfig | None = None,
        exploration: ExplorationConfig | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        self.cfg = maddpg or MADDPGConfig()
        self.network_cfg = network or NetworkConfig()
        self.groups = dict(groups)
        self.state_dim = state_dim
        self.device = torch.device(device)
        self.actors = nn.ModuleDict({g: build_actor(g, s, self.network_cfg, self.device) for g, s in groups.items()})
        self.critics = nn.ModuleDict(
            {g: build_critic(g, self.groups, state_dim, self.network_cfg, self.device) for g in groups}
        )
        self.loss_module = MADDPGLoss(
            dict(self.actors),
            dict(self.critics),
            gamma=self.cfg.gamma,
            loss_function=self.cfg.loss_function,
            td_error_reduction=self.cfg.td_error_reduction,
            tau=self.cfg.tau,
            target_noise=self.cfg.target_noise,
            target_noise_clip=self.cfg.target_noise_clip,
            actor_preact_l2=self.cfg.actor_preact_l2,
        )
        self.policy, self.exploration_policy, noises = build_exploration_policy(
            dict(self.actors), dict(action_specs), exploration, device=self.device
        )
        self.noises = nn.ModuleDict(noises)
        self.actor_optimizer = torch.optim.Adam(
            [p for a in self.actors.values() for p in a.parameters()], lr=self.cfg.actor_lr, **_adam_kernel(self.device)
        )
        self.critic_optimizer = torch.optim.Adam(
            [p for c in self.critics.values() for p in c.parameters()], lr=self.cfg.critic_lr, **_adam_kernel(self.device)
        )
        self.num_updates = 0

    @classmethod
    def from_env(cls, env, **kwargs) -> "MADDPGLearner":
        """Build a learner sized from an env's specs (``group_map``, observation/action/state).

        Args:
            env: a ``SwarmEnv`` (possibly transformed).
            **kwargs: ``maddpg``, ``network``, ``exploration``, ``device``.
        """
        groups, state_dim = group_specs_from_env(env)
        # per battle, without the env's batch: the noise's projection then fits any number of
        # battles (another env's, or a collector worker's share)
        specs = {g: env.full_action_spec_unbatched[g, "action"] for g in groups}
        return cls(groups, state_dim, specs, **kwargs)

    # ------------------------------------------------------------------ functional API
    def params(self) -> TensorDict:
        """The learnable parameters as one TensorDict ``{"actor": {g}, "critic": {g}}``.

        The leaves are the live ``nn.Parameter`` objects; pass a (possibly adapted,
        non-leaf) TensorDict of the same layout to :meth:`loss` or :meth:`policy_with`.
        """
        return TensorDict(
            {
                "actor": {g: TensorDict.from_module(a) for g, a in self.actors.items()},
                "critic": {g: TensorDict.from_module(c) for g, c in self.critics.items()},
            },
            batch_size=[],
        )

    def loss(self, batch: TensorDictBase, params: TensorDictBase | None = None) -> TensorDict:
        """Summed MADDPG losses of all groups on ``batch`` (differentiable in ``params``).

        Args:
            batch: a joint minibatch of transitions (batch ``(B,)``).
            params: ``None`` for the modules' own parameters, or a TensorDict with the
                layout of :meth:`params` (e.g. ``ξ' = ξ - α∇L``); gradients flow into it.

        Returns:
            TensorDict of scalars: ``loss`` (actors + critics of all groups), ``loss_actor``,
            ``loss_value`` and per group ``loss_actor_<g>`` / ``loss_value_<g>``. The batch
            receives ``(group, "td_error")`` and the root ``"td_error"``.

        Examples:
            >>> # out = learner.loss(batch, params=adapted); out["loss"].backward()
        """
        return self.loss_module(batch, params=params)

    # ------------------------------------------------------------------ training step
    def update(self, batch: TensorDictBase) -> TensorDict:
        """One gradient step of every critic on ``batch`` and, every ``policy_delay``-th call
        (each call with the paper's default of 1), of every actor followed by the soft update.

        The batch gets ``"td_error"`` (one ``|δ|`` per transition) so the caller can pass it
        to ``replay_buffer.update_tensordict_priority(batch)``.

        Returns:
            The detached loss scalars.
        """
        out = self.loss_module(batch)
        actor_step = (self.num_updates + 1) % self.cfg.policy_delay == 0
        optimizers = (self.actor_optimizer, self.critic_optimizer) if actor_step else (self.critic_optimizer,)
        for opt in optimizers:
            opt.zero_grad(set_to_none=True)
        # critic-only steps (policy_delay > 1) back-propagate the critic losses alone
        (out["loss"] if actor_step else out["loss_value"]).backward()
        if self.cfg.max_grad_norm > 0:
            clip_grad_norms([opt.param_groups[0]["params"] for opt in optimizers], self.cfg.max_grad_norm)
        self.critic_optimizer.step()
        self.num_updates += 1
        if actor_step:
            self.actor_optimizer.step()
            self.loss_module.update_targets()
        return out.detach()

    def step_exploration(self, frames: int) -> None:
        """Anneal every group's noise scale by ``frames`` collected frames."""
        for noise in self.noises.values():
            noise.step(frames)

    # ------------------------------------------------------------------ state
    def actor_state(self) -> dict:
        """A copy of everything on the actors' side: actors, target actors, actor optimizer.

        What :meth:`load_actor_state` restores (the trainer's ``revert_margin`` gate); the
        critics, their targets and optimizer are not in it.

        Examples:
            >>> # saved = learner.actor_state(); ...; learner.load_actor_state(saved)
        """
        return {
            "modules": {k: v.detach().clone() for k, v in self.state_dict().items() if self._is_actor_key(k)},
            "actor_optimizer": copy.deepcopy(self.actor_optimizer.state_dict()),
        }

    def _restore_adam_kernel(self) -> None:
        # A loaded optimizer state carries the kernel flags it was saved with: keep this device's.
        for opt in (self.actor_optimizer, self.critic_optimizer):
            for group in opt.param_groups:
                group.update(_adam_kernel(self.device))

    @staticmethod
    def _is_actor_key(key: str) -> bool:
        return key.startswith("actors.") or ".target_actor_network_params." in key

    def load_actor_state(self, state: Mapping) -> None:
        """Restore a copy made by :meth:`actor_state` (in place: policies built on the actors follow).

        Args:
            state: the output of :meth:`actor_state`.
        """
        missing = [k for k in self.state_dict() if self._is_actor_key(k) and k not in state["modules"]]
        result = self.load_state_dict(state["modules"], strict=False)
        if missing or result.unexpected_keys:
            raise KeyError(f"actor state does not fit these actors: missing {missing}, unexpected {result.unexpected_keys}")
        self.actor_optimizer.load_state_dict(copy.deepcopy(state["actor_optimizer"]))
        self._restore_adam_kernel()

    def full_state_dict(self) -> dict:
        """Networks, target networks, optimisers, noise scales and counters (tensors only)."""
        return {
            "modules": self.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "target_updaters": {g: u.state_dict() for g, u in self.loss_module.target_updaters.items()},
            "num_updates": self.num_updates,
        }

    def load_full_state_dict(self, state: Mapping) -> None:
        """Inverse of :meth:`full_state_dict`."""
        self.load_state_dict(state["modules"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self._restore_adam_kernel()
        for g, u in self.loss_module.target_updaters.items():
            u.load_state_dict(state["target_updaters"][g])
        self.num_updates = int(state["num_updates"])


@torch.no_grad()
def clip_grad_norms(param_sets, max_norm: float) -> list[torch.Tensor]:
    """``torch.nn.utils.clip_grad_norm_(params, max_norm)`` for each set of parameters, in one pass.

    Each set is clipped by its own total 2-norm (``coef = min(1, max_norm / (norm + 1e-6))``,
    as PyTorch does), but the per-tensor norms of all sets come from one foreach call.

    Args:
        param_sets: sequences of parameters (e.g. the actors' and the critics').
        max_norm: the largest total gradient norm of a set.

    Returns:
        The total norm of each set before clipping.

    Examples:
        >>> p = torch.nn.Parameter(torch.zeros(2)); p.grad = torch.tensor([3.0, 4.0])
        >>> [float(n) for n in clip_grad_norms([[p]], 1.0)], [round(g, 4) for g in p.grad.tolist()]
        ([5.0], [0.6, 0.8])
    """
    sets = [[p.grad for p in params if p.grad is not None] for params in param_sets]
    flat = [g for grads in sets for g in grads]
    norms = iter(torch._foreach_norm(flat, 2.0)) if flat else iter(())
    totals = []
    for grads in sets:
        if not grads:
            totals.append(torch.tensor(0.0))
            continue
        total = torch.linalg.vector_norm(torch.stack([next(norms) for _ in grads]), 2.0)
        torch._foreach_mul_(grads, torch.clamp(max_norm / (total + 1e-6), max=1.0))
        totals.append(total)
    return totals


def _adam_kernel(device: torch.device) -> dict:
    """Adam's fused kernel where PyTorch has one (CPU, CUDA), else its foreach one.

    The fused step is the same update as the per-tensor loop to float rounding (≈1e-7 after
    hundreds of steps) at a fraction of its cost for the ~50 small tensors of the networks.
    """
    if device.type in ("cpu", "cuda"):
        return {"fused": True, "foreach": None}
    return {"fused": None, "foreach": True}
