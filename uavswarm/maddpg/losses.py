"""MADDPG losses: TorchRL's ``DDPGLoss`` per group, with joint-action targets (Algorithm 2).

:class:`MADDPGGroupLoss` is a thin :class:`torchrl.objectives.DDPGLoss` subclass for one
group, keyed by nested keys (``(group, "state_action_value")``, ``(group, "reward")``,
``(group, "done")``, ``priority_key=(group, "td_error")``). What it changes, and why:

* **Critic target** (Algorithm 2 line 17): ``DDPGLoss`` computes the next value by running
  *its own* actor and critic on the next step, which cannot produce the other group's next
  actions that our centralized critic reads. Here the next joint action is made by the
  **target actors of all groups** (the group losses are bound to each other), then scored by
  this group's target critic; TorchRL's TD(0) estimator forms ``r + γ(1-terminated)Q'``.
  A UAV's own death is terminal for its critic: ``Q'_i(s')`` is ``0`` for a UAV destroyed at
  ``s'`` (``("next", group, "alive")``), since a destroyed UAV earns nothing afterwards
  (:func:`~uavswarm.maddpg.fused.mask_dead_next_value`); the PettingZoo face terminates it too.
  For ``k``-step transitions (``maddpg.n_step > 1``, :mod:`uavswarm.maddpg.nstep`) the
  estimator reads ``k`` from ``(group, "steps_to_next_obs")`` and uses ``γ^k``.
* **Actor loss** (eq. 11/13): as in ``DDPGLoss`` — this group's action comes from its current
  actor, the other groups' actions from the sampled transition, the critic is detached.
* **Priorities**: ``(group, "td_error")`` holds ``|δ|`` per UAV (eq. 21 uses ``|δ|``;
  ``DDPGLoss`` writes ``δ²``, which ranks the same but weights PER differently); destroyed
  UAVs (masked out of the losses) get ``0``, so their untrained values never set a priority.
* **TD3 options** (off by default, the paper's MADDPG): a critic with ``K = 2`` value
  columns (:class:`uavswarm.maddpg.models.StackedCritics`) is a pair of twin critics — each
  regresses to ``r + γ·min_k Q'_k``, the actor and the priorities read ``Q_1``;
  ``target_noise`` adds clipped Gaussian noise to the target actions (target policy
  smoothing).
* **Actor pre-activation penalty** (``actor_preact_l2``, off by default): ``λ·mean(x²)`` of the
  pre-tanh motion outputs ``x = atanh(a)`` is added to the actor loss, so the policy does not
  drift onto the flat ends of tanh where the critic's gradient can no longer move it.
* **Functional parameters**: both losses accept explicit actor/critic parameters
  (``TensorDict.from_module`` layout) so the meta-trainer can differentiate through adapted
  parameters ``ξ'``.

:class:`MADDPGLoss` sums the groups' losses on one joint minibatch and writes the root
``"td_error"`` (one priority per transition) for ``update_tensordict_priority``. It computes
them through :class:`~uavswarm.maddpg.fused.FusedMADDPGLoss` — the same losses, from the
same parameters, in plain tensor code (about twice as fast at this package's sizes) — and through
the ``DDPGLoss`` methods below with ``fused=False`` or for networks the fused path does not
know; the tests hold the two to each other.
"""

from __future__ import annotations

from typing import Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators
from torchrl.objectives.utils import distance_loss

from uavswarm.maddpg.fused import FusedMADDPGLoss, UnsupportedNetwork, mask_dead_next_value, masked_mean
from uavswarm.maddpg.models import MOTION_DIM
from uavswarm.maddpg.nstep import STEPS_KEY

__all__ = ["MADDPGGroupLoss", "MADDPGLoss"]


class MADDPGGroupLoss(DDPGLoss):
    """DDPG loss of one agent group whose critic target uses every group's target actor.

    Target actors and target critics are both created (``delay_actor=delay_value=True``),
    as MADDPG keeps target copies of both (Algorithm 2 line 38).

    Args:
        actor_network: the group's actor (reads ``(group, "observation")``, writes
            ``(group, "action")``).
        value_network: the group's centralized critic (reads ``"state"`` and all groups'
            actions, writes ``(group, "state_action_value")``).
        group: the group name, used for every nested key.
        gamma: discount factor of the TD(0) target.
        loss_function: ``"l2"``, ``"l1"`` or ``"smooth_l1"``.
        mask_key: per-UAV validity mask (destroyed UAVs contribute no loss); ``None``
            disables masking. Missing in a batch = no masking.
        target_noise: std of the clipped Gaussian noise on every target action in the critic
            target (TD3's target policy smoothing); ``0`` disables it.
        target_noise_clip: clip of that noise; the noisy action is clipped to ``[-1, 1]``.
        actor_preact_l2: weight of the L2 penalty on the pre-tanh motion columns (the first
            ``n_motion``) of this group's actions in the actor loss; ``0`` disables it.
        n_motion: number of leading continuous (tanh) action columns.

    Examples:
        >>> from uavswarm.maddpg.models import GroupSpec, build_actor, build_critic
        >>> gs = {"detect": GroupSpec(4, 10, 2), "attack": GroupSpec(3, 12, 6)}
        >>> losses = {g: MADDPGGroupLoss(build_actor(g, s), build_critic(g, gs, 20), group=g)
        ...           for g, s in gs.items()}
        >>> for l in losses.values():
        ...     l.bind(losses)
    """

    def __init__(
        self,
        actor_network: TensorDictModule,
        value_network: TensorDictModule,
        *,
        group: str,
        gamma: float = 0.95,
        loss_function: str = "l2",
        mask_key=("alive",),
        target_noise: float = 0.0,
        target_noise_clip: float = 0.5,
        actor_preact_l2: float = 0.0,
        n_motion: int = MOTION_DIM,
    ) -> None:
        super().__init__(
            actor_network,
            value_network,
            loss_function=loss_function,
            delay_actor=True,
            delay_value=True,
        )
        self.group = group
        self.target_noise = float(target_noise)
        self.target_noise_clip = float(target_noise_clip)
        self.actor_preact_l2 = float(actor_preact_l2)
        self.n_motion = int(n_motion)
        self.set_keys(
            state_action_value=(group, "state_action_value"),
            reward=(group, "reward"),
            done=(group, "done"),
            terminated=(group, "terminated"),
            priority=(group, "td_error"),
            priority_weight=(group, "priority_weight"),
        )
        if mask_key is not None:
            self.loss_mask_key = (group, *mask_key) if isinstance(mask_key, tuple) else (group, mask_key)
        else:
            self.loss_mask_key = None
        self.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
        self.value_estimator.set_keys(steps_to_next_obs=(group, STEPS_KEY))  # k-step transitions
        # Peers are stored outside _modules so that state_dict() does not duplicate them.
        self.__dict__["_peers"] = {group: self}

    def bind(self, losses: Mapping[str, "MADDPGGroupLoss"]) -> None:
        """Tell this loss about every group's loss (itself included), in joint-action order."""
        if self.group not in losses or losses[self.group] is not self:
            raise ValueError(f"bind() needs this loss under its own group {self.group!r}")
        self.__dict__["_peers"] = dict(losses)

    def _maybe_get_priority_weight(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        # DDPGLoss tests membership with ``key in td.keys()``, which raises for nested keys.
        if self.use_prioritized_weights in (True, "auto"):
            return tensordict.get(self.tensor_keys.priority_weight, None)
        return None

    @torch.no_grad()
    def next_target_actions(self, tensordict: TensorDictBase) -> TensorDictBase:
        """A shallow copy of ``tensordict["next"]`` with every group's *target* action ``μ'_g(o'_g)``.

        With ``target_noise > 0`` each action is ``clip(μ'_g(o'_g) + clip(ε, ±c), -1, 1)``,
        ``ε ~ N(0, target_noise²)``.
        """
        next_td = tensordict.get("next").copy()
        for peer in self._peers.values():
            with peer.target_actor_network_params.to_module(peer.actor_network, preserve_module_state=False):
                peer.actor_network(next_td)  # writes (peer_group, "action") under "next"
            if self.target_noise > 0:
                key = (peer.group, "action")
                action = next_td.get(key)
                noise = (torch.randn_like(action) * self.target_noise).clamp(-self.target_noise_clip, self.target_noise_clip)
                next_td.set(key, (action + noise).clamp(-1.0, 1.0))
        return next_td

    @torch.no_grad()
    def target_next_value(self, tensordict: TensorDictBase, next_td: TensorDictBase | None = None) -> torch.Tensor:
        """``Q'_i(s', μ'_1(o'_1), …, μ'_N(o'_N))`` for this group's UAVs, ``(B, n_group, 1)``.

        With twin critics it is the smaller of the two target critics' values.

        Args:
            tensordict: the joint minibatch.
            next_td: the output of :meth:`next_target_actions` when the caller has it already
                (it is the same for every group; :class:`MADDPGLoss` computes it once).
        """
        next_td = (self.next_target_actions(tensordict) if next_td is None else next_td).copy()
        with self.target_value_network_params.to_module(self.value_network, preserve_module_state=False):
            self.value_network(next_td)
        return next_td.get(self.tensor_keys.state_action_value).amin(-1, keepdim=True)

    def loss_value(
        self,
        tensordict: TensorDictBase,
        value_params: TensorDictBase | None = None,
        next_td: TensorDictBase | None = None,
    ) -> tuple[torch.Tensor, dict]:
        """Critic regression ``(Q_i(s, a) - y_i)²`` (Algorithm 2 lines 17–18, 35–36).

        Args:
            tensordict: joint minibatch; ``(group, "td_error")`` = ``|δ|`` is written into it.
            value_params: critic parameters to use instead of the module's own.
            next_td: precomputed :meth:`next_target_actions` (optional).
        """
        weights = self._maybe_get_priority_weight(tensordict)
        td_copy = tensordict.select(*self.value_network.in_keys, strict=False).detach()
        params = self.value_network_params if value_params is None else value_params
        with params.to_module(self.value_network, preserve_module_state=False):
            self.value_network(td_copy)
        pred_vals = td_copy.get(self.tensor_keys.state_action_value)  # (B, n, K): K critics
        next_value = self.target_next_value(tensordict, next_td)  # (B, n, 1)
        next_value = mask_dead_next_value(next_value, tensordict.get(("next", self.group, "alive"), None))
        target_value = self.value_estimator.value_estimate(tensordict, next_value=next_value)  # (B, n, 1)
        loss_value = distance_loss(
            pred_vals, target_value.expand_as(pred_vals), loss_function=self.loss_function
        ).sum(-1)  # (B, n): the critics' losses summed
        pred_val, target_value = pred_vals[..., 0], target_value.squeeze(-1)  # the first critic sets |δ|
        td_error = (pred_val - target_value).detach().abs()  # (B, n), |δ| as in eq. 21
        if self.loss_mask_key is not None:
            # A destroyed UAV's untrained (masked) Q must not set the transition's priority.
            alive = tensordict.get(self.loss_mask_key, None)
            if alive is not None:
                td_error = torch.where(alive.reshape(td_error.shape), td_error, torch.zeros_like(td_error))
        tensordict.set(self.tensor_keys.priority, td_error.unsqueeze(-1))
        metadata = {
            "pred_value": pred_val.detach().mean(),
            "target_value": target_value.detach().mean(),
        }
        return self._masked_mean(loss_value, tensordict, weights), metadata

    def loss_actor(
        self,
        tensordict: TensorDictBase,
        actor_params: TensorDictBase | None = None,
        value_params: TensorDictBase | None = None,
    ) -> tuple[torch.Tensor, dict]:
        """Policy loss ``-Q_i(s, a_1, …, μ_g(o_g), …, a_N)`` (eq. 11, 13).

        Only this group's action is recomputed; the critic's parameters are detached so this
        loss trains the actor alone.

        Args:
            tensordict: joint minibatch.
            actor_params, value_params: parameters to use instead of the modules' own.
        """
        weights = self._maybe_get_priority_weight(tensordict)
        td_copy = tensordict.select(*self.actor_in_keys, *self.value_exclusive_keys, strict=False).detach()
        a_params = self.actor_network_params if actor_params is None else actor_params
        with a_params.to_module(self.actor_network, preserve_module_state=False):
            td_copy = self.actor_network(td_copy)
        v_params = self._cached_detached_value_params if value_params is None else value_params.detach()
        with v_params.to_module(self.value_network, preserve_module_state=False):
            td_copy = self.value_network(td_copy)
        loss_actor = -td_copy.get(self.tensor_keys.state_action_value)[..., 0]  # (B, n): the first critic
        if self.actor_preact_l2 > 0:
            motion = td_copy.get((self.group, "action"))[..., : self.n_motion]
            bound = 1.0 - torch.finfo(motion.dtype).eps
            preact = torch.atanh(motion.clamp(-bound, bound))  # the MLP's output before tanh
            loss_actor = loss_actor + self.actor_preact_l2 * preact.pow(2).mean(-1)
        return self._masked_mean(loss_actor, tensordict, weights), {}

    def _masked_mean(self, loss: torch.Tensor, tensordict: TensorDictBase, weights: torch.Tensor | None) -> torch.Tensor:
        mask = tensordict.get(self.loss_mask_key, None) if self.loss_mask_key is not None else None
        return masked_mean(loss, mask, weights)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        loss_value, metadata = self.loss_value(tensordict)
        loss_actor, _ = self.loss_actor(tensordict)
        return TensorDict({"loss_actor": loss_actor, "loss_value": loss_value, **metadata}, batch_size=[])


class MADDPGLoss(nn.Module):
    """All groups' MADDPG losses on one joint minibatch, plus one priority per transition.

    Args:
        actors: ``{group: actor}`` in joint-action order.
        critics: ``{group: centralized critic}``.
        gamma: discount factor.
        loss_function: critic regression loss.
        td_error_reduction: ``"max"`` or ``"mean"`` over all UAVs of all groups of a
            transition's ``|δ|``, written to the root ``"td_error"``.
        tau: soft-update rate of the target networks.
        target_noise, target_noise_clip: TD3's target policy smoothing (see
            :class:`MADDPGGroupLoss`); ``0`` disables it.
        actor_preact_l2: the actors' pre-tanh motion penalty (see :class:`MADDPGGroupLoss`).
        fused: compute the losses with :class:`~uavswarm.maddpg.fused.FusedMADDPGLoss` when
            the networks allow it (those of ``build_actor`` / ``build_critic`` do); ``False``
            always runs the reference path through the ``DDPGLoss`` methods.

    Attributes:
        fused_loss: the fused path in use, or ``None`` (the reference path runs).

    Examples:
        >>> from uavswarm.maddpg.models import GroupSpec, build_actor, build_critic
        >>> gs = {"detect": GroupSpec(4, 10, 2), "attack": GroupSpec(3, 12, 6)}
        >>> loss = MADDPGLoss({g: build_actor(g, s) for g, s in gs.items()},
        ...                   {g: build_critic(g, gs, 20) for g in gs})
        >>> sorted(loss.group_losses), loss.fused_loss is not None
        (['attack', 'detect'], True)
    """

    def __init__(
        self,
        actors: Mapping[str, TensorDictModule],
        critics: Mapping[str, TensorDictModule],
        *,
        gamma: float = 0.95,
        loss_function: str = "l2",
        td_error_reduction: str = "max",
        tau: float = 0.01,
        target_noise: float = 0.0,
        target_noise_clip: float = 0.5,
        actor_preact_l2: float = 0.0,
        fused: bool = True,
    ) -> None:
        super().__init__()
        if list(actors) != list(critics):
            raise ValueError(f"actors and critics must cover the same groups, got {list(actors)} and {list(critics)}")
        if td_error_reduction not in ("max", "mean"):
            raise ValueError(f"td_error_reduction={td_error_reduction!r} is not one of 'max', 'mean'")
        self.groups = list(actors)
        self.group_losses = nn.ModuleDict(
            {
                g: MADDPGGroupLoss(
                    actors[g],
                    critics[g],
                    group=g,
                    gamma=gamma,
                    loss_function=loss_function,
                    target_noise=target_noise,
                    target_noise_clip=target_noise_clip,
                    actor_preact_l2=actor_preact_l2,
                )
                for g in self.groups
            }
        )
        for loss in self.group_losses.values():
            loss.bind(self.group_losses)
        self.td_error_reduction = td_error_reduction
        self.target_updaters = {g: SoftUpdate(self.group_losses[g], tau=tau) for g in self.groups}
        self.fused_loss = None
        if fused:
            try:
                self.fused_loss = FusedMADDPGLoss(self.group_losses)
            except UnsupportedNetwork:
                pass
        self._target_pairs = None  # built on first use (see update_targets)

    def forward(self, tensordict: TensorDictBase, params: TensorDictBase | None = None) -> TensorDict:
        """Compute every group's losses; write ``(group, "td_error")`` and root ``"td_error"``.

        Args:
            tensordict: joint minibatch (batch ``(B,)``), optionally with a root
                ``"priority_weight"`` ``(B,)`` from the sampler.
            params: optional functional parameters ``{"actor": {g: …}, "critic": {g: …}}``
                (the layout of :meth:`MADDPGLearner.params`); ``None`` uses the modules'.

        Returns:
            Scalars ``loss_actor_<g>``, ``loss_value_<g>``, their sums ``loss_actor``,
            ``loss_value`` and ``loss`` (everything; one backward trains actors and critics,
            as each loss only reaches its own parameters), and diagnostics.
        """
        if self.fused_loss is not None:
            out = self.fused_loss(tensordict, params=params, td_error_reduction=self.td_error_reduction)
            if out is not None:  # None: the groups' options differ, which the fused math does not cover
                return out
        weight = tensordict.get("priority_weight", None)
        out = {}
        td_errors = []
        # The next joint target action is the same for every group's target: compute it once.
        next_td = self.group_losses[self.groups[0]].next_target_actions(tensordict)
        for g, loss in self.group_losses.items():
            if weight is not None:
                n = tensordict.get((g, "observation")).shape[-2]
                tensordict.set((g, "priority_weight"), weight.reshape(-1, 1).expand(weight.shape[0], n))
            a_params = params.get(("actor", g)) if params is not None else None
            v_params = params.get(("critic", g)) if params is not None else None
            loss_value, meta = loss.loss_value(tensordict, value_params=v_params, next_td=next_td)
            loss_actor, _ = loss.loss_actor(tensordict, actor_params=a_params, value_params=v_params)
            out[f"loss_actor_{g}"] = loss_actor
            out[f"loss_value_{g}"] = loss_value
            out[f"pred_value_{g}"] = meta["pred_value"]
            td_errors.append(tensordict.get((g, "td_error")).flatten(1))  # (B, n_g)
        td_error = torch.cat(td_errors, dim=1)  # (B, N) over all UAVs
        td_error = td_error.amax(1) if self.td_error_reduction == "max" else td_error.mean(1)
        tensordict.set("td_error", td_error)
        out["loss_actor"] = sum(out[f"loss_actor_{g}"] for g in self.groups)
        out["loss_value"] = sum(out[f"loss_value_{g}"] for g in self.groups)
        out["loss"] = out["loss_actor"] + out["loss_value"]
        return TensorDict(out, batch_size=[])

    @torch.no_grad()
    def update_targets(self) -> None:
        """Soft-update every target actor and critic by ``τ`` (Algorithm 2 line 38).

        ``θ' ← θ' + τ(θ − θ')``: the ``lerp_`` of TorchRL's ``SoftUpdate``, for all target
        networks in one foreach call.
        """
        if self._target_pairs is None:  # (targets, sources): every target network's leaves
            pairs = [
                pair
                for loss in self.group_losses.values()
                for name in ("actor_network", "value_network")
                for pair in _leaf_pairs(getattr(loss, f"target_{name}_params"), getattr(loss, f"{name}_params"))
            ]
            self._target_pairs = tuple(list(x) for x in zip(*pairs))
        torch._foreach_lerp_(*self._target_pairs, 1.0 - self.target_updaters[self.groups[0]].eps)

    def _apply(self, fn, recurse=True):
        # .to() / .float() may give the parameters new storage: drop the kept leaves
        self._target_pairs = None
        if getattr(self, "fused_loss", None) is not None:
            self.fused_loss.invalidate()
        return super()._apply(fn, recurse)


def _leaf_pairs(target: TensorDictBase, source: TensorDictBase) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """``(target leaf, source leaf)`` for every parameter of a network and its target copy."""
    keys = list(source.keys(include_nested=True, leaves_only=True))
    # the target leaves themselves (not .data aliases): the fused loss may re-seat them into its
    # stacked critic storage, which an alias taken earlier would not follow
    return [(_no_grad_leaf(target.get(k)), source.get(k).data) for k in keys]


def _no_grad_leaf(t: torch.Tensor) -> torch.Tensor:
    return t.data if t.requires_grad else t
