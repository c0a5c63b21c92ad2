"""The fused MADDPG loss: every group's critic and actor losses in plain tensor code.

:class:`~uavswarm.maddpg.losses.MADDPGLoss` is the public face of the losses (TorchRL's
``DDPGLoss`` per group, its keys, ``td_error`` and ``priority_weight``). Computed through
those modules, one update of two groups with twin critics runs ~30 TensorDict-module calls,
each swapping parameters in and out with ``to_module`` and copying tensordicts around tiny
tensors, and the arithmetic is a small part of the time (``docs/maddpg.md``, "Throughput"). :class:`FusedMADDPGLoss` computes the same
losses from the same parameters — read straight from the loss modules' parameter
tensordicts (or from functional ``ξ'`` passed by the meta-trainer) — with one batched
matrix product per layer (:meth:`BatchedMultiAgentMLP.forward_with`) and no tensordict in
between. ``MADDPGLoss`` runs it whenever its networks are the ones :func:`build_actor` and
:func:`build_critic` make, and otherwise (or with ``fused=False``) its reference path
through the ``DDPGLoss`` methods; the tests pin the two to each other.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.objectives.utils import distance_loss

from uavswarm.maddpg.models import BatchedMultiAgentMLP, EgocentricObservation, JointStateAction, StackedCritics

__all__ = ["FusedMADDPGLoss", "UnsupportedNetwork", "masked_mean", "mask_dead_next_value"]

Layers = list  # [(weight, bias), ...] of one BatchedMultiAgentMLP


class UnsupportedNetwork(ValueError):
    """A network the fused path cannot compute (the reference path then runs instead)."""


def masked_mean(loss: torch.Tensor, mask: torch.Tensor | None, weights: torch.Tensor | None) -> torch.Tensor:
    """Mean of a per-UAV loss ``(B, n)`` over the valid UAVs, weighted by importance weights.

    TorchRL's ``_reduce_loss`` for ``reduction="mean"`` (``Σ w·m·ℓ / Σ w·m``, ``Σ m·ℓ / Σ m``
    without weights; masked entries are selected away, never multiplied, so a non-finite
    value there cannot leak in), except that a minibatch with no valid UAV gives ``0``
    instead of ``0 / 0``.

    Args:
        loss: ``(B, n)`` per-UAV losses.
        mask: ``(B, n)`` or ``(B, n, 1)`` bool, ``True`` where the UAV counts; ``None``: all.
        weights: ``(B, n)`` importance weights or ``None``.

    Examples:
        >>> masked_mean(torch.tensor([[1.0, 5.0]]), torch.tensor([[True, False]]), None)
        tensor(1.)
        >>> masked_mean(torch.ones(1, 2), torch.zeros(1, 2, dtype=torch.bool), torch.ones(1, 2))
        tensor(0.)
    """
    if mask is None:
        return loss.mean() if weights is None else (loss * weights).sum() / weights.sum()
    mask = mask.reshape(loss.shape)
    loss = torch.where(mask, loss, torch.zeros_like(loss))
    denom = mask.to(loss.dtype) if weights is None else weights * mask.to(weights.dtype)
    num = loss.sum() if weights is None else (loss * denom).sum()
    return num / denom.sum().clamp_min(1.0 if weights is None else torch.finfo(denom.dtype).tiny)


def mask_dead_next_value(next_value: torch.Tensor, next_alive: torch.Tensor | None) -> torch.Tensor:
    """``Q'_i(s')`` with ``0`` for every UAV that is destroyed at ``s'``: its death is terminal for it.

    A destroyed UAV earns nothing afterwards (the env's contract), so its critic target at the
    step it dies is its reward alone, ``r + γ·0``; bootstrapping from ``Q'_i`` of a dead UAV
    would read an output the masked losses never train. Selected with ``torch.where``.

    Args:
        next_value: ``(B, n, 1)`` target values.
        next_alive: ``(B, n, 1)`` bool ``("next", group, "alive")``, or ``None`` (no change).

    Examples:
        >>> mask_dead_next_value(torch.ones(1, 2, 1), torch.tensor([[[True], [False]]])).flatten().tolist()
        [1.0, 0.0]
    """
    if next_alive is None:
        return next_value
    return torch.where(next_alive.reshape(next_value.shape), next_value, torch.zeros_like(next_value))


def _mlp_slot(mlp: nn.Module, prefix: tuple) -> tuple[BatchedMultiAgentMLP, tuple]:
    if not isinstance(mlp, BatchedMultiAgentMLP) or not mlp.batched:
        raise UnsupportedNetwork(f"{type(mlp).__name__} at {'.'.join(prefix)} is not a batched MultiAgentMLP")
    return mlp, (*prefix, "params")


def _layers(slot: tuple[BatchedMultiAgentMLP, tuple], params: TensorDictBase) -> Layers:
    mlp, prefix = slot
    return [(params.get((*prefix, k, "weight")), params.get((*prefix, k, "bias"))) for k in mlp.linear_keys]


class _Actor:
    """A group actor of :func:`build_actor`: parameter-free input layers, one batched MLP, output layers."""

    def __init__(self, actor: TensorDictModule) -> None:
        if not isinstance(actor, TensorDictModule) or not isinstance(actor.module, nn.Sequential):
            raise UnsupportedNetwork(f"actor {type(actor).__name__} is not a TensorDictModule over nn.Sequential")
        self.pre, self.post, self.slot = [], [], None
        for index, layer in enumerate(actor.module):
            if isinstance(layer, BatchedMultiAgentMLP) and self.slot is None:
                self.slot = _mlp_slot(layer, ("module", str(index)))
            elif next(layer.parameters(), None) is None and next(layer.buffers(), None) is None:
                (self.pre if self.slot is None else self.post).append(layer)
            else:
                raise UnsupportedNetwork(f"actor layer {index} ({type(layer).__name__}) is not parameter-free")
        if self.slot is None:
            raise UnsupportedNetwork("the fused path needs one MultiAgentMLP per actor")
        #: the input layers compute each UAV's row on its own, so o and o' can go through them together
        self.row_wise_pre = bool(self.pre) and all(isinstance(layer, EgocentricObservation) for layer in self.pre)

    def inputs(self, obs: torch.Tensor) -> torch.Tensor:
        """The MLP's input: ``obs`` through the parameter-free input layers."""
        for layer in self.pre:
            obs = layer(obs)
        return obs

    def __call__(self, inputs: torch.Tensor, layers: Layers) -> torch.Tensor:
        """The actions from :meth:`inputs` and the MLP's layers."""
        h = self.slot[0].forward_with(inputs, layers)
        for layer in self.post:
            h = layer(h)
        return h


class _Critic:
    """A centralized critic of :func:`build_critic`: ``JointStateAction`` then K batched MLPs."""

    def __init__(self, critic: TensorDictSequential, groups: Sequence[str]) -> None:
        mods = list(getattr(critic, "module", []))
        if not isinstance(critic, TensorDictSequential) or len(mods) != 2:
            raise UnsupportedNetwork("critic is not the TensorDictSequential(joint, head) of build_critic")
        joint, head = mods
        if not isinstance(joint.module, JointStateAction) or list(joint.in_keys) != ["state", *[(g, "action") for g in groups]]:
            raise UnsupportedNetwork("critic input is not JointStateAction over the state and every group's action")
        self.joint = joint.module
        net = head.module
        base = ("module", "1", "module")
        if isinstance(net, StackedCritics):
            self.slots = [_mlp_slot(m, (*base, "nets", str(k))) for k, m in enumerate(net.nets)]
        else:
            self.slots = [_mlp_slot(net, base)]


class _CriticBank:
    """Every group's critics, run as one batched MLP over all their heads where their shapes allow.

    The heads of the K critics of every group (``K·Σ_g n_g`` of them, 14 for twin critics over
    7 UAVs) read inputs of one width and have layers of one shape, so each layer is a single
    ``baddbmm`` over the heads' stacked weights, critic-major (first every group's critic 1,
    then every group's critic 2): the first critics alone, which the actor losses read, are a
    leading slice. Otherwise each critic runs on its own.
    """

    def __init__(self, critics: dict[str, _Critic]) -> None:
        self.critics = critics
        mlps = [slot[0] for c in critics.values() for slot in c.slots]
        first = mlps[0]
        shapes = {tuple(tuple(p.shape[1:]) for p in m.params.values(True, True)) for m in mlps}
        self.k = len(next(iter(critics.values())).slots)
        self.banked = len(shapes) == 1 and all(len(c.slots) == self.k for c in critics.values()) and all(
            not m.share_params and _layout(m) == _layout(first) for m in mlps
        )
        self.mlp = first
        self.heads = sum(slot[0].n_agents for c in critics.values() for slot in c.slots[:1])  # of one critic

    def prepare(self, per_group: dict[str, list[Layers]]) -> list:
        """``{group: [layers of critic k]}`` → what :meth:`__call__` takes (the stacked layers when banked)."""
        if not self.banked:
            return per_group
        per_critic = [per_group[g][k] for k in range(self.k) for g in self.critics]
        return [(torch.cat([w for w, _ in per_l]), torch.cat([b for _, b in per_l])) for per_l in zip(*per_critic)]

    def detached_first(self, prepared):
        """:meth:`prepare`'s output for the first critic of each group, detached (a fixed function)."""
        if self.banked:
            return [(w[: self.heads].detach(), b[: self.heads].detach()) for w, b in prepared]
        return {g: [[(w.detach(), b.detach()) for w, b in per_k[0]]] for g, per_k in prepared.items()}

    def __call__(self, inputs: dict[str, torch.Tensor], prepared, k: int | None = None) -> dict[str, torch.Tensor]:
        """``{group: (B, n_g, D) critic input}`` → ``{group: (B, n_g, K) values}`` (``K = k`` when given)."""
        if not self.banked:
            return {
                g: torch.cat([slot[0].forward_with(x, lay) for slot, lay in zip(self.critics[g].slots, prepared[g])], dim=-1)
                for g, x in inputs.items()
            }
        k = self.k if k is None else k
        x = torch.cat([inputs[g] for _ in range(k) for g in self.critics], dim=-2)
        values = self.mlp.forward_with(x, prepared)  # (B, k·Σ n_g, 1), critic-major
        per_critic = [dict(zip(self.critics, chunk.split([inputs[g].shape[-2] for g in self.critics], dim=-2)))
                      for chunk in values.split(self.heads, dim=-2)]
        return {g: torch.cat([c[g] for c in per_critic], dim=-1) for g in self.critics}


def _layout(mlp: BatchedMultiAgentMLP) -> list:
    """The layer sequence of an MLP: Linear keys and the types of the parameter-free layers."""
    return [step if isinstance(step, str) else type(step) for step in mlp._steps]


def _split_pair(fn, x: torch.Tensor, y: torch.Tensor, together: bool):
    """``(fn(x), fn(y))``, computed as one call on the two stacked along the batch when ``together``."""
    if not together:
        return fn(x), fn(y)
    return fn(torch.cat((x, y))).split((x.shape[0], y.shape[0]))


class FusedMADDPGLoss:
    """Every group's MADDPG losses of a :class:`~uavswarm.maddpg.losses.MADDPGLoss`, fused.

    Reads the keys and options of the loss's group losses at each call. The layer tensors of
    the modules' own and target parameters are looked up once and kept: optimiser steps, soft
    updates and ``load_state_dict`` change them in place, so they are always seen;
    :meth:`invalidate` (called by ``MADDPGLoss`` on ``.to()``) drops them. Functional
    parameters passed to a call are read from that call's tensordict.

    Args:
        group_losses: ``{group: MADDPGGroupLoss}`` in joint-action order.

    Raises:
        UnsupportedNetwork: the networks are not those of :func:`build_actor` /
            :func:`build_critic` (the caller then keeps the reference path).

    Examples:
        >>> from uavswarm.maddpg.losses import MADDPGLoss
        >>> from uavswarm.maddpg.models import GroupSpec, build_actor, build_critic
        >>> gs = {"detect": GroupSpec(4, 10, 2), "attack": GroupSpec(3, 12, 6)}
        >>> loss = MADDPGLoss({g: build_actor(g, s) for g, s in gs.items()},
        ...                   {g: build_critic(g, gs, 20) for g in gs})
        >>> isinstance(loss.fused_loss, FusedMADDPGLoss)
        True
    """

    def __init__(self, group_losses) -> None:
        self.group_losses = group_losses
        self.groups = list(group_losses)
        self.actors = {g: _Actor(loss.actor_network) for g, loss in group_losses.items()}
        self.critics = {g: _Critic(loss.value_network, self.groups) for g, loss in group_losses.items()}
        self.bank = _CriticBank(self.critics)
        self._own: dict | None = None

    def invalidate(self) -> None:
        """Forget the kept layer tensors (after the parameters moved to new storage)."""
        self._own = None

    def _own_layers(self) -> dict:
        """``{role: {group: layers}}`` of the modules' own and target parameters (kept, see above)."""
        if self._own is None:
            losses = self.group_losses
            self._own = {
                "actor": {g: _layers(self.actors[g].slot, l.actor_network_params) for g, l in losses.items()},
                "target_actor": {g: _layers(self.actors[g].slot, l.target_actor_network_params) for g, l in losses.items()},
                "critic": {g: [_layers(s, l.value_network_params) for s in self.critics[g].slots] for g, l in losses.items()},
                "target_critic": {
                    g: [_layers(s, l.target_value_network_params) for s in self.critics[g].slots] for g, l in losses.items()
                },
            }
        return self._own

    def __call__(self, tensordict: TensorDictBase, params: TensorDictBase | None = None, td_error_reduction: str = "max") -> TensorDict:
        """The output of :meth:`MADDPGLoss.forward` (same keys, same side effects on ``tensordict``)."""
        groups = self.groups
        own = self._own_layers()
        if params is None:
            a_layers, v_layers = own["actor"], own["critic"]
        else:
            a_layers = {g: _layers(self.actors[g].slot, params.get(("actor", g))) for g in groups}
            v_layers = {g: [_layers(s, params.get(("critic", g))) for s in self.critics[g].slots] for g in groups}
        batch = self._gather(tensordict)
        out, td_errors = self.compute(batch, a_layers, v_layers, own["target_actor"], own["target_critic"])
        weight = batch["weight"]
        for g, loss in self.group_losses.items():
            if weight is not None:  # as the reference path leaves it in the batch
                tensordict.set((g, "priority_weight"), weight.reshape(-1, 1).expand(weight.shape[0], td_errors[g].shape[-1]))
            tensordict.set(loss.tensor_keys.priority, td_errors[g].unsqueeze(-1))
        td_error = torch.cat([td_errors[g] for g in groups], dim=1)  # (B, N) over all UAVs
        tensordict.set("td_error", td_error.amax(1) if td_error_reduction == "max" else td_error.mean(1))
        return TensorDict(out, batch_size=[])

    def _gather(self, td: TensorDictBase) -> dict:
        """The minibatch's tensors the losses read, by the group losses' own keys."""
        batch = {"state": td.get("state"), "next_state": td.get(("next", "state")), "weight": td.get("priority_weight", None)}
        for g, loss in self.group_losses.items():
            keys = loss.value_estimator.tensor_keys
            terminated = td.get(("next", keys.terminated), None)
            batch[g] = {
                "obs": td.get((g, "observation")),
                "next_obs": td.get(("next", g, "observation")),
                "action": td.get((g, "action")),
                "alive": td.get(loss.loss_mask_key, None) if loss.loss_mask_key is not None else None,
                "next_alive": td.get(("next", g, "alive"), None),
                "reward": td.get(("next", keys.reward)),
                "terminated": terminated if terminated is not None else td.get(("next", keys.done)),
                "steps": td.get(keys.steps_to_next_obs, None),
            }
        return batch

    def compute(self, batch: dict, a_layers: dict, v_layers: dict, target_a_layers: dict, target_v_layers: dict):
        """The losses from plain tensors: ``batch`` as :meth:`_gather` makes it, layers per group.

        Returns:
            ``(scalars, {group: |δ| (B, n_g)})`` with the scalars of :meth:`MADDPGLoss.forward`.
        """
        groups = self.groups
        first = self.group_losses[groups[0]]
        v_prepared = self.bank.prepare(v_layers)
        weight = batch["weight"]
        state = batch["state"].detach()
        next_state = batch["next_state"]
        actions = [batch[g]["action"].detach() for g in groups]

        # parameter-free inputs: the actors' on o and o', the critics' on s and s' (one call for both)
        actor_inputs, next_inputs, features, next_features = {}, {}, {}, {}
        states = torch.cat((state, next_state))
        for g in groups:
            actor = self.actors[g]
            obs, next_obs = batch[g]["obs"].detach(), batch[g]["next_obs"]
            actor_inputs[g], next_inputs[g] = _split_pair(actor.inputs, obs, next_obs, actor.row_wise_pre)
            both = self.critics[g].joint.state_features(states)
            features[g], next_features[g] = (None, None) if both is None else both.split(state.shape[0])

        with torch.no_grad():
            # every group's target action μ'_g(o'_g), with TD3's smoothing noise when set
            next_actions = []
            for g in groups:
                action = self.actors[g](next_inputs[g], target_a_layers[g])
                if first.target_noise > 0:
                    noise = (torch.randn_like(action) * first.target_noise).clamp(-first.target_noise_clip, first.target_noise_clip)
                    action = (action + noise).clamp(-1.0, 1.0)
                next_actions.append(action)
            next_values = self.bank(
                {g: self.critics[g].joint.join(next_state, next_actions, next_features[g]) for g in groups},
                self.bank.prepare(target_v_layers),
            )
        preds = self.bank({g: self.critics[g].joint.join(state, actions, features[g]) for g in groups}, v_prepared)
        # the actor losses' critic inputs: the group's own action from its current actor
        new_actions = {g: self.actors[g](actor_inputs[g], a_layers[g]) for g in groups}
        actor_values = self.bank(
            {
                g: self.critics[g].joint.join(state, [new_actions[g] if h == g else a for h, a in zip(groups, actions)], features[g])
                for g in groups
            },
            self.bank.detached_first(v_prepared),
            k=1,  # the actor losses read the first critic only
        )

        out: dict[str, torch.Tensor] = {}
        td_errors = {}
        for g, loss in self.group_losses.items():
            data = batch[g]
            alive = data["alive"]
            pred = preds[g]  # (B, n, K)
            w = None
            if weight is not None and loss.use_prioritized_weights in (True, "auto"):
                w = weight.reshape(-1, 1).expand(weight.shape[0], pred.shape[-2])

            # critic: (Q_i(s, a) - y_i)^2, y_i = r_i + γ^k (1 - terminated_i) min_k Q'_k(s', μ'(o'))
            with torch.no_grad():
                next_value = mask_dead_next_value(next_values[g].amin(-1, keepdim=True), data["next_alive"])
                target = _td0_target(loss, data, next_value)  # (B, n, 1)
            loss_value = distance_loss(pred, target.expand_as(pred), loss_function=loss.loss_function).sum(-1)
            pred0, target0 = pred[..., 0], target.squeeze(-1)
            td_error = (pred0 - target0).detach().abs()  # (B, n), |δ| of the first critic
            if alive is not None:
                td_error = torch.where(alive.reshape(td_error.shape), td_error, torch.zeros_like(td_error))
            td_errors[g] = td_error

            # actor: -Q_i(s, a_1, ..., μ_g(o_g), ..., a_N), critic parameters detached
            loss_actor = -actor_values[g][..., 0]
            if loss.actor_preact_l2 > 0:
                motion = new_actions[g][..., : loss.n_motion]
                bound = 1.0 - torch.finfo(motion.dtype).eps
                loss_actor = loss_actor + loss.actor_preact_l2 * torch.atanh(motion.clamp(-bound, bound)).pow(2).mean(-1)

            out[f"loss_actor_{g}"] = masked_mean(loss_actor, alive, w)
            out[f"loss_value_{g}"] = masked_mean(loss_value, alive, w)
            out[f"pred_value_{g}"] = pred0.detach().mean()
        out["loss_actor"] = sum(out[f"loss_actor_{g}"] for g in groups)
        out["loss_value"] = sum(out[f"loss_value_{g}"] for g in groups)
        out["loss"] = out["loss_actor"] + out["loss_value"]
        return out, td_errors


def _td0_target(loss, data: dict, next_value: torch.Tensor) -> torch.Tensor:
    """TorchRL's TD(0) estimate ``r + γ^k·(1 - terminated)·Q'`` with the loss's own ``γ``."""
    reward = data["reward"]
    gamma = loss.value_estimator.gamma.to(reward.device)
    if data["steps"] is not None:
        gamma = gamma ** data["steps"].view_as(reward)
    return reward + gamma * (~data["terminated"]).int() * next_value
