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

    The heads of the K critics of every group (``K·N`` of them for ``N`` UAVs, 14 for twin
    critics over 7 UAVs) read inputs of one width and have layers of one shape, so each layer
    is a single ``baddbmm`` over the heads' stacked weights, critic-major (first every group's
    critic 1, then every group's critic 2): the first critics alone, which the actor losses
    read, are a leading slice. Otherwise each critic runs on its own. Inputs and outputs cover
    all UAVs of all groups, in group order: ``(B, N, D) → (B, N, K)``.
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
        self.sizes = [c.slots[0][0].n_agents for c in critics.values()]
        self.heads = sum(self.sizes)  # of one critic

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

    def __call__(self, x: torch.Tensor, prepared, k: int | None = None) -> torch.Tensor:
        """``(B, N, D)`` critic inputs of all UAVs → ``(B, N, K)`` values (``K = k`` when given)."""
        k = self.k if k is None else k
        if not self.banked:
            return torch.cat(
                [
                    torch.cat([slot[0].forward_with(x_g, lay) for slot, lay in zip(self.critics[g].slots, prepared[g][:k])], -1)
                    for g, x_g in zip(self.critics, x.split(self.sizes, dim=-2))
                ],
                dim=-2,
            )
        values = self.mlp.forward_with(x if k == 1 else torch.cat([x] * k, dim=-2), prepared)  # (B, k·N, 1)
        return values.view(x.shape[0], k, self.heads).transpose(1, 2)


def _layout(mlp: BatchedMultiAgentMLP) -> list:
    """The layer sequence of an MLP: Linear keys and the types of the parameter-free layers."""
    return [step if isinstance(step, str) else type(step) for step in mlp._steps]


def _joint_input(state: torch.Tensor, actions: Sequence[torch.Tensor], sizes: Sequence[int], features) -> torch.Tensor:
    """``JointStateAction.join`` for all UAVs at once: ``(B, N, S + Σ n_k A_k [+ EGO_DIM])``.

    ``actions`` is the joint action every head sees, or, as a list of joint actions (one per
    group), what that group's heads see.
    """
    if isinstance(actions[0], torch.Tensor):
        joint = torch.cat([state, *[a.flatten(-2) for a in actions]], dim=-1)
        x = joint.unsqueeze(-2).expand(joint.shape[0], sum(sizes), joint.shape[-1])
    else:
        joints = [torch.cat([state, *[a.flatten(-2) for a in acts]], dim=-1) for acts in actions]
        x = torch.cat([j.unsqueeze(-2).expand(j.shape[0], n, j.shape[-1]) for j, n in zip(joints, sizes)], dim=-2)
    return x if features is None else torch.cat((x, features), -1)


def _split_pair(fn, x: torch.Tensor, y: torch.Tensor, together: bool):
    """``(fn(x), fn(y))``, computed as one call on the two stacked along the batch when ``together``."""
    if not together:
        return fn(x), fn(y)
    return fn(torch.cat((x, y))).split((x.shape[0], y.shape[0]))


#: The options of a group loss the fused computation reads; every group must share them.
_OPTIONS = ("loss_function", "target_noise", "target_noise_clip", "actor_preact_l2", "n_motion", "use_prioritized_weights")


class FusedMADDPGLoss:
    """Every group's MADDPG losses of a :class:`~uavswarm.maddpg.losses.MADDPGLoss`, fused.

    All UAVs of all groups are computed together: one critic input for every head, one
    batched MLP call per role (targets, predictions, actor values), the TD targets, losses and
    per-group masked means on ``(B, N)`` tensors. Reads the keys and options of the loss's
    group losses at each call (when the groups' options differ it returns ``None`` and the
    loss takes its reference path). The layer tensors of the modules' own and target
    parameters are looked up once and kept: optimiser steps, soft updates and
    ``load_state_dict`` change them in place, so they are always seen; :meth:`invalidate`
    (called by ``MADDPGLoss`` on ``.to()``) drops them. Functional parameters passed to a call
    are read from that call's tensordict.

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
        self.sizes = self.bank.sizes
        # the state-only critic columns of every head from one call (egocentric geometry of its UAV)
        joints = [c.joint for c in self.critics.values()]
        if all(j.egocentric_uavs is None for j in joints):
            self.state_joint = None
        elif all(j.egocentric_uavs is not None for j in joints):
            self.state_joint = JointStateAction(self.bank.heads, [u for j in joints for u in j.egocentric_uavs])
        else:
            raise UnsupportedNetwork("some critics have egocentric state columns and others not")
        # the actors' parameter-free input layers are row-wise: all groups' o and o' in one call
        pre = next(iter(self.actors.values())).pre
        self.pre_together = all(a.row_wise_pre and [type(m) for m in a.pre] == [type(m) for m in pre] for a in self.actors.values())
        self._segments = None
        self._own: dict | None = None

    def invalidate(self) -> None:
        """Forget the kept layer tensors (after the parameters moved to new storage)."""
        self._own = None
        self._segments = None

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
            self._own["target_critic_prepared"] = self._seat_targets(self._own["target_critic"])
        return self._own

    def _seat_targets(self, per_group: dict) -> list | None:
        """The banked target critics' stacked layers, with every group's target tensors re-seated
        as slices of them (``None`` when not banked).

        The target critics take no gradient and change only in place (soft updates, loads), so
        their stacked copy need not be rebuilt by concatenation at every call: each target
        tensor becomes a view of its rows of the stack (same values, same object, same shape),
        and whatever writes into it writes into the stack.
        """
        if not self.bank.banked:
            return None
        per_critic = [per_group[g][k] for k in range(self.bank.k) for g in self.groups]
        if any(t.requires_grad for layers in per_critic for pair in layers for t in pair):
            return None  # not plain target copies: leave them alone
        with torch.no_grad():
            stacked = [(w.detach(), b.detach()) for w, b in self.bank.prepare(per_group)]  # new tensors (cat)
            for layer, (w_stack, b_stack) in enumerate(stacked):
                row = 0
                for layers in per_critic:
                    w, b = layers[layer]
                    n = w.shape[0]
                    w.data, b.data = w_stack[row : row + n], b_stack[row : row + n]
                    row += n
        return stacked

    def uniform(self) -> bool:
        """Whether every group loss has the same options, discount and estimator (what the fused math needs)."""
        losses = list(self.group_losses.values())
        first = losses[0]
        key = lambda loss: (  # noqa: E731
            tuple(getattr(loss, name) for name in _OPTIONS),
            type(loss.value_estimator),
            float(loss.value_estimator.gamma),
            loss.loss_mask_key is None,
        )
        return all(key(loss) == key(first) for loss in losses[1:])

    def __call__(self, tensordict: TensorDictBase, params: TensorDictBase | None = None, td_error_reduction: str = "max"):
        """The output of :meth:`MADDPGLoss.forward` (same keys, same side effects on ``tensordict``),
        or ``None`` when the group losses' options differ (see :meth:`uniform`)."""
        if not self.uniform():
            return None
        groups = self.groups
        own = self._own_layers()
        if params is None:
            a_layers, v_layers = own["actor"], own["critic"]
        else:
            a_layers = {g: _layers(self.actors[g].slot, params.get(("actor", g))) for g in groups}
            v_layers = {g: [_layers(s, params.get(("critic", g))) for s in self.critics[g].slots] for g in groups}
        batch = self._gather(tensordict)
        out, td_errors = self.compute(batch, a_layers, v_layers, own["target_actor"], own["target_critic"],
                                      target_v_prepared=own["target_critic_prepared"])
        weight = batch["weight"]
        for g, loss in self.group_losses.items():
            if weight is not None:  # as the reference path leaves it in the batch
                tensordict.set((g, "priority_weight"), weight.reshape(-1, 1).expand(weight.shape[0], td_errors[g].shape[-1]))
            tensordict.set(loss.tensor_keys.priority, td_errors[g].unsqueeze(-1))
        td_error = td_errors["all"]  # (B, N) over all UAVs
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

    def _per_uav(self, batch: dict, name: str, shape, fill=None) -> torch.Tensor | None:
        """Entry ``name`` of every group side by side ``(B, N, 1)``; a group without it gets ``fill``
        (``None``: the result is ``None`` when no group has it)."""
        parts = [batch[g][name] for g in self.groups]
        if all(p is None for p in parts):
            return None
        parts = [p.reshape(shape[0], n, 1) if p is not None else torch.full((shape[0], n, 1), fill, device=shape[1])
                 for p, n in zip(parts, self.sizes)]
        return torch.cat(parts, dim=-2)

    def _group_matrix(self, like: torch.Tensor) -> torch.Tensor:
        """``(N, G)`` 0/1: which group each UAV column belongs to (sums per group by one product)."""
        if self._segments is None or self._segments.dtype != like.dtype or self._segments.device != like.device:
            rows = torch.repeat_interleave(torch.arange(len(self.sizes)), torch.tensor(self.sizes))
            self._segments = nn.functional.one_hot(rows, len(self.sizes)).to(dtype=like.dtype, device=like.device)
        return self._segments

    def compute(self, batch: dict, a_layers: dict, v_layers: dict, target_a_layers: dict, target_v_layers: dict,
                target_v_prepared: list | None = None):
        """The losses from plain tensors: ``batch`` as :meth:`_gather` makes it, layers per group
        (``target_v_prepared``: the target critics' layers already stacked, if at hand).

        Returns:
            ``(scalars, {group: |δ| (B, n_g), "all": |δ| (B, N)})`` with the scalars of
            :meth:`MADDPGLoss.forward`.
        """
        groups, sizes = self.groups, self.sizes
        first = self.group_losses[groups[0]]
        v_prepared = self.bank.prepare(v_layers)
        weight = batch["weight"]
        state = batch["state"].detach()
        next_state = batch["next_state"]
        n_batch = state.shape[0]
        actions = [batch[g]["action"].detach() for g in groups]

        # parameter-free inputs: the actors' on o and o', the critics' on s and s' (one call each)
        obs = [batch[g]["obs"].detach() for g in groups]
        next_obs = [batch[g]["next_obs"] for g in groups]
        if self.pre_together and len({o.shape[-1] for o in obs + next_obs}) == 1:
            x = torch.cat((torch.cat(obs, -2), torch.cat(next_obs, -2)))
            for layer in next(iter(self.actors.values())).pre:
                x = layer(x)
            cur, nxt = x.split(n_batch)
            actor_inputs, next_inputs = cur.split(sizes, -2), nxt.split(sizes, -2)
        else:
            pairs = [_split_pair(self.actors[g].inputs, o, o2, self.actors[g].row_wise_pre) for g, o, o2 in zip(groups, obs, next_obs)]
            actor_inputs, next_inputs = [p[0] for p in pairs], [p[1] for p in pairs]
        features = next_features = None
        if self.state_joint is not None:
            features, next_features = self.state_joint.state_features(torch.cat((state, next_state))).split(n_batch)

        with torch.no_grad():
            # every group's target action μ'_g(o'_g), with TD3's smoothing noise when set
            next_actions = []
            for g, inputs in zip(groups, next_inputs):
                action = self.actors[g](inputs, target_a_layers[g])
                if first.target_noise > 0:
                    noise = (torch.randn_like(action) * first.target_noise).clamp(-first.target_noise_clip, first.target_noise_clip)
                    action = (action + noise).clamp(-1.0, 1.0)
                next_actions.append(action)
            if target_v_prepared is None:
                target_v_prepared = self.bank.prepare(target_v_layers)
            next_values = self.bank(_joint_input(next_state, next_actions, sizes, next_features), target_v_prepared)
        preds = self.bank(_joint_input(state, actions, sizes, features), v_prepared)  # (B, N, K)
        # the actor losses' critic inputs: each group's own action from its current actor
        new_actions = [self.actors[g](inputs, a_layers[g]) for g, inputs in zip(groups, actor_inputs)]
        own_swapped = [[new if h == i else a for h, a in enumerate(actions)] for i, new in enumerate(new_actions)]
        actor_values = self.bank(_joint_input(state, own_swapped, sizes, features), self.bank.detached_first(v_prepared), k=1)

        shape = (n_batch, state.device)
        alive = self._per_uav(batch, "alive", shape, True)  # (B, N, 1) or None
        # critic: (Q_i(s, a) - y_i)^2, y_i = r_i + γ^k (1 - terminated_i) min_k Q'_k(s', μ'(o'))
        with torch.no_grad():
            next_value = mask_dead_next_value(next_values.amin(-1, keepdim=True), self._per_uav(batch, "next_alive", shape, True))
            target = _td0_target(first, {
                "reward": self._per_uav(batch, "reward", shape),
                "terminated": self._per_uav(batch, "terminated", shape),
                "steps": self._per_uav(batch, "steps", shape, 1),
            }, next_value)  # (B, N, 1)
        loss_value = distance_loss(preds, target.expand_as(preds), loss_function=first.loss_function).sum(-1)  # (B, N)
        pred0 = preds[..., 0]
        td_error = (pred0 - target.squeeze(-1)).detach().abs()  # (B, N), |δ| of the first critic
        if alive is not None:
            td_error = torch.where(alive.squeeze(-1), td_error, torch.zeros_like(td_error))

        # actor: -Q_i(s, a_1, ..., μ_g(o_g), ..., a_N), critic parameters detached
        loss_actor = -actor_values[..., 0]
        if first.actor_preact_l2 > 0:
            motion = torch.cat([a[..., : first.n_motion] for a in new_actions], dim=-2)
            bound = 1.0 - torch.finfo(motion.dtype).eps
            loss_actor = loss_actor + first.actor_preact_l2 * torch.atanh(motion.clamp(-bound, bound)).pow(2).mean(-1)

        # per-group masked means (masked_mean's reduction): per UAV column, then per group by one product
        w = None
        if weight is not None and first.use_prioritized_weights in (True, "auto"):
            w = weight.reshape(-1, 1).expand(n_batch, self.bank.heads)
        mask = None if alive is None else alive.squeeze(-1)
        if mask is not None:
            denom = mask.to(loss_value.dtype) if w is None else w * mask.to(w.dtype)
        else:
            denom = torch.ones_like(loss_value) if w is None else w
        segments = self._group_matrix(loss_value)
        floor = 1.0 if w is None else torch.finfo(denom.dtype).tiny
        count = (denom.sum(0) @ segments).clamp_min(floor)  # (G,)

        def group_means(loss: torch.Tensor) -> torch.Tensor:  # the actor and critic losses stay apart in autograd
            if mask is not None:
                loss = torch.where(mask, loss, torch.zeros_like(loss))
            return ((loss * denom).sum(0) @ segments) / count

        actor_means, value_means = group_means(loss_actor), group_means(loss_value)
        pred_means = (pred0.detach().sum(0) @ segments) / (n_batch * torch.tensor(sizes, dtype=pred0.dtype, device=pred0.device))

        out: dict[str, torch.Tensor] = {}
        for g, a, v, p in zip(groups, actor_means.unbind(), value_means.unbind(), pred_means.unbind()):
            out[f"loss_actor_{g}"], out[f"loss_value_{g}"], out[f"pred_value_{g}"] = a, v, p
        out["loss_actor"] = actor_means.sum()
        out["loss_value"] = value_means.sum()
        out["loss"] = out["loss_actor"] + out["loss_value"]
        td_errors = dict(zip(groups, td_error.split(sizes, dim=1)))
        td_errors["all"] = td_error
        return out, td_errors


def _td0_target(loss, data: dict, next_value: torch.Tensor) -> torch.Tensor:
    """TorchRL's TD(0) estimate ``r + γ^k·(1 - terminated)·Q'`` with the loss's own ``γ``."""
    reward = data["reward"]
    gamma = loss.value_estimator.gamma.to(reward.device)
    if data["steps"] is not None:
        gamma = gamma ** data["steps"].view_as(reward)
    return reward + gamma * (~data["terminated"]).int() * next_value
