"""Actor and centralized-critic builders for the two UAV groups (paper §4.1, eq. 10–13).

Decentralized execution: each group's actor maps every UAV's *local* observation to its own
action in the ``[-1, 1]`` box (``MultiAgentMLP`` + tanh). Centralized training: each group's
critic scores, for every UAV of that group, the *global* ``"state"`` together with the actions
of **all** UAVs of **both** groups — unlike TorchRL's multi-agent DDPG tutorial, whose critic
sees only its own group. These modules are consumed by :mod:`uavswarm.maddpg.losses` and by
the collector (through :mod:`uavswarm.maddpg.exploration`).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MultiAgentMLP

from uavswarm.maddpg.config import NetworkConfig
from uavswarm.maddpg.ego_native import ego_observation, ego_state
from uavswarm.scenario.config import N_FIRE_UNITS, N_UAV
from uavswarm.scenario.observe import (
    FIRE_UNIT_DIM,
    FIRE_UNIT_STATE_DIM,
    OTHER_DIM,
    OWN_DIM,
    STRATEGIC_DIM,
    UAV_STATE_DIM,
)

__all__ = [
    "MOTION_DIM",
    "BatchedMultiAgentMLP",
    "GroupSpec",
    "JointStateAction",
    "EgocentricObservation",
    "MotionTargetHead",
    "StackedCritics",
    "EGO_DIM",
    "build_actor",
    "build_critic",
    "group_specs_from_env",
]

#: Leading action columns that are continuous controls (turn rate, acceleration) in every
#: group; an attack UAV's remaining columns are its target-number columns (argmax in the env).
MOTION_DIM = 2

# Where the geometry sits in an observation row and in the global state (uavswarm.scenario.observe).
_OBS_CP = OWN_DIM  # command post x, y; the airport's follow 3 columns later
_OBS_FU = OWN_DIM + STRATEGIC_DIM + (N_UAV - 1) * OTHER_DIM  # fire-unit blocks: known, x, y, ...
_STATE_FU = N_UAV * UAV_STATE_DIM  # fire-unit blocks: x, y, radar on, radar destroyed, known, ...
_STATE_CP = _STATE_FU + N_FIRE_UNITS * FIRE_UNIT_STATE_DIM
_N_EGO_TARGETS = 2 + N_FIRE_UNITS
#: Egocentric features per UAV: (cos, sin) of the bearing and distance of each target.
EGO_DIM = 3 * _N_EGO_TARGETS


def egocentric_features(
    pos: torch.Tensor, cos_sin: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Body-frame geometry of targets: ``(cos β, sin β, 4·d)`` per target, flattened.

    ``β`` is the target's bearing relative to the UAV's heading (positive to the left) and
    ``d`` its distance, both in the observation's map units (``4·d = 1`` at a quarter map,
    60 km). A UAV turns toward a target by the sign of ``sin β``, a function an MLP can read
    directly instead of reconstructing it from absolute coordinates and a heading.

    Args:
        pos: ``(*B, 2)`` own position; cos_sin: ``(*B, 2)`` own ``(cos φ, sin φ)``.
        targets: ``(*B, T, 2)`` target positions.
        mask: optional ``(*B, T)`` 0/1 (unknown targets give zeros).

    Examples:
        >>> f = egocentric_features(torch.zeros(2), torch.tensor([0.0, 1.0]), torch.tensor([[0.0, 0.25]]))
        >>> [round(v, 4) for v in f.tolist()]   # heading north, target straight ahead at 60 km
        [1.0, 0.0, 1.0]
    """
    d = targets - pos.unsqueeze(-2)
    c, s = cos_sin[..., :1], cos_sin[..., 1:]
    fwd = d[..., 0] * c + d[..., 1] * s
    left = d[..., 1] * c - d[..., 0] * s
    dist = torch.sqrt(fwd * fwd + left * left + 1e-12)
    feats = torch.stack((fwd / dist, left / dist, 4.0 * dist), dim=-1)  # (*B, T, 3)
    if mask is not None:
        feats = feats * mask.unsqueeze(-1)
    return feats.flatten(-2)


class EgocentricObservation(nn.Module):
    """Append :func:`egocentric_features` of the command post, airport and known fire units to an observation.

    A fixed (parameter-free) function of the UAV's own observation row, so execution stays
    decentralized; ``(*B, n, OBS_DIM) → (*B, n, OBS_DIM + EGO_DIM)``. A destroyed UAV's
    all-zero row gives zero features.

    Examples:
        >>> from uavswarm.scenario.observe import OBS_DIM
        >>> EgocentricObservation()(torch.zeros(5, 3, OBS_DIM)).shape[-1] == OBS_DIM + EGO_DIM
        True
    """

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        native = ego_observation(obs)  # the same bits from the C kernel, where it applies
        if native is not None:
            return native
        fu = obs[..., _OBS_FU : _OBS_FU + N_FIRE_UNITS * FIRE_UNIT_DIM].unflatten(-1, (N_FIRE_UNITS, FIRE_UNIT_DIM))
        targets = torch.cat((obs[..., _OBS_CP : _OBS_CP + 2].unsqueeze(-2), obs[..., _OBS_CP + 3 : _OBS_CP + 5].unsqueeze(-2), fu[..., 1:3]), -2)
        alive = obs[..., OWN_DIM - 2 : OWN_DIM - 1]  # the own block's alive column
        mask = torch.cat((alive.expand(*alive.shape[:-1], 2), fu[..., 0]), -1)
        return torch.cat((obs, egocentric_features(obs[..., 0:2], obs[..., 2:4], targets, mask)), -1)


class BatchedMultiAgentMLP(MultiAgentMLP):
    """TorchRL's ``MultiAgentMLP``, evaluated with batched matrix products instead of ``vmap``.

    Same parameters, same layout (``params.<layer>.weight`` is ``(n_agents, out, in)``, or
    ``(out, in)`` with ``share_params``), same state-dict keys and the same outputs as the
    parent — only the forward pass differs: one ``baddbmm`` per layer over all agents
    (``F.linear`` when the parameters are shared) instead of ``torch.vmap`` over a functional
    call, which costs far more than the arithmetic at the sizes of this package. Centralized
    networks and layers other than ``Linear`` and parameter-free activations fall back to the
    parent's forward. :meth:`forward_with` runs the same network on *given* layer parameters (target
    copies, adapted ``ξ'``) without swapping them into the module.

    Args:
        *args, **kwargs: those of :class:`torchrl.modules.MultiAgentMLP`.

    Examples:
        >>> net = BatchedMultiAgentMLP(n_agent_inputs=5, n_agent_outputs=2, n_agents=3,
        ...                            centralized=False, share_params=False, num_cells=[8])
        >>> x = torch.randn(4, 3, 5)
        >>> ref = MultiAgentMLP.forward(net, x)   # TorchRL's vmap path
        >>> torch.allclose(net(x), ref, atol=1e-6)
        True
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        steps: list = []
        for index, layer in enumerate(self._empty_net):
            if isinstance(layer, nn.Linear):
                steps.append(str(index))
            elif next(layer.parameters(), None) is None and next(layer.buffers(), None) is None:
                steps.append(layer)
            else:  # e.g. a norm layer: leave it to TorchRL's path
                steps = []
                break
        #: per layer of the MLP, the key of a Linear's parameters or a parameter-free module
        self._steps = steps
        self.batched = bool(steps) and not self.centralized
        self.linear_keys = [s for s in steps if isinstance(s, str)]

    def layer_params(self, params=None) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """``[(weight, bias), ...]`` of the Linear layers, from ``params`` (default: the module's own).

        Args:
            params: a TensorDict with the layout of ``self.params``.
        """
        params = self.params if params is None else params
        return [(params.get((k, "weight")), params.get((k, "bias"))) for k in self.linear_keys]

    def forward_with(self, x: torch.Tensor, layers: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        """The network on ``x`` ``(*B, n, in)`` with the given :meth:`layer_params`; ``(*B, n, out)``.

        Args:
            x: the input.
            layers: ``[(weight, bias), ...]`` per Linear layer, with ``n`` agents in their
                leading dimension (none with ``share_params``); ``n`` may differ from
                ``self.n_agents``, e.g. for the stacked layers of several critics of one shape.
        """
        if self.share_params:  # one network for every agent: plain Linear layers
            h, linear = x, nn.functional.linear
        else:  # (n, B, in): the agents as the batch of the matrix products
            h = x.reshape(math.prod(x.shape[:-2]), *x.shape[-2:]).transpose(0, 1)
            linear = lambda h, w, b: torch.baddbmm(b.unsqueeze(-2), h, w.transpose(-1, -2))  # noqa: E731
        it = iter(layers)
        for step in self._steps:
            if isinstance(step, str):
                h = linear(h, *next(it))
            elif type(step) is nn.ReLU and not step.inplace:  # the module's call overhead is most of its cost
                h = torch.relu(h)
            else:
                h = step(h)
        if self.share_params:
            return h
        return h.transpose(0, 1).reshape(*x.shape[:-2], x.shape[-2], h.shape[-1])

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        if not self.batched:
            return super().forward(*inputs)
        x = torch.cat(inputs, -1) if len(inputs) > 1 else inputs[0]
        self._pre_forward_check(x)
        return self.forward_with(x, self.layer_params())


class GroupSpec:
    """Sizes of one agent group: ``n_agents`` UAVs, ``obs_dim`` and ``action_dim`` per UAV.

    Examples:
        >>> GroupSpec(4, 30, 2)
        GroupSpec(n_agents=4, obs_dim=30, action_dim=2)
    """

    def __init__(self, n_agents: int, obs_dim: int, action_dim: int) -> None:
        self.n_agents, self.obs_dim, self.action_dim = int(n_agents), int(obs_dim), int(action_dim)

    def __repr__(self) -> str:
        return f"GroupSpec(n_agents={self.n_agents}, obs_dim={self.obs_dim}, action_dim={self.action_dim})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, GroupSpec) and vars(self) == vars(other)


def group_specs_from_env(env) -> tuple[dict[str, GroupSpec], int]:
    """Read group sizes and the global state size from a TorchRL multi-agent env's specs.

    Args:
        env: an env with ``group_map`` and ``(group, "observation")`` / ``(group, "action")``
            / ``"state"`` specs (``uavswarm.envs.SwarmEnv`` or a transformed one).

    Returns:
        ``({group: GroupSpec}, state_dim)`` in ``env.group_map`` order.
    """
    obs_spec = env.observation_spec
    act_spec = env.full_action_spec
    groups = {}
    for group in env.group_map:
        obs_shape = obs_spec[group, "observation"].shape  # (*B, n, obs_dim)
        act_shape = act_spec[group, "action"].shape  # (*B, n, act_dim)
        groups[group] = GroupSpec(obs_shape[-2], obs_shape[-1], act_shape[-1])
    state_dim = obs_spec["state"].shape[-1]
    return groups, state_dim


class MotionTargetHead(nn.Module):
    """Output layer of an attack actor: tanh motion columns, straight-through one-hot target columns.

    Forward: ``tanh`` on the first ``n_motion`` columns; on the rest, ``2·onehot(argmax) − 1``
    — the target the env will engage, as the critic should see it. Backward: the target
    columns pass the gradient of ``2·softmax − 1`` (the straight-through estimator), so the
    critic's preference between targets reaches the logits.

    Args:
        n_motion: number of leading continuous columns.

    Examples:
        >>> head = MotionTargetHead(2)
        >>> head(torch.tensor([[0.0, 10.0, 0.3, 2.0, -1.0]])).tolist()
        [[0.0, 1.0, -1.0, 1.0, -1.0]]
    """

    def __init__(self, n_motion: int = MOTION_DIM) -> None:
        super().__init__()
        self.n_motion = n_motion

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        motion, logits = x[..., : self.n_motion], x[..., self.n_motion :]
        hard = nn.functional.one_hot(logits.argmax(-1), logits.shape[-1]).to(x.dtype)
        if not (torch.is_grad_enabled() and x.requires_grad):
            # no gradient to carry: soft - soft.detach() is exactly 0 for finite logits
            return torch.cat((torch.tanh(motion), 2 * hard - 1), dim=-1)
        soft = torch.softmax(logits, dim=-1)
        return torch.cat((torch.tanh(motion), 2 * (hard + (soft - soft.detach())) - 1), dim=-1)


def build_actor(
    group: str, spec: GroupSpec, cfg: NetworkConfig | None = None, device: torch.device | str | None = None
) -> TensorDictModule:
    """A group's deterministic policy ``μ(o_i) ∈ [-1, 1]^A`` for each UAV ``i`` of the group.

    The output layer is ``tanh``, or :class:`MotionTargetHead` for a group with target columns
    when ``cfg.target_head == "straight_through"``.

    Args:
        group: group name (``"detect"`` or ``"attack"``).
        spec: the group's sizes.
        cfg: hidden widths and parameter sharing.
        device: where the parameters live.

    Returns:
        A ``TensorDictModule`` reading ``(group, "observation")`` ``(*B, n, obs_dim)`` and
        writing ``(group, "action")`` ``(*B, n, action_dim)``.

    Examples:
        >>> from tensordict import TensorDict
        >>> actor = build_actor("detect", GroupSpec(4, 10, 2))
        >>> td = TensorDict({"detect": TensorDict({"observation": torch.randn(5, 4, 10)}, [5, 4])}, [5])
        >>> actor(td)["detect", "action"].shape
        torch.Size([5, 4, 2])
    """
    cfg = cfg or NetworkConfig()
    has_targets = spec.action_dim > MOTION_DIM
    head = MotionTargetHead(MOTION_DIM) if cfg.target_head == "straight_through" and has_targets else nn.Tanh()
    layers = [EgocentricObservation()] if cfg.egocentric else []
    net = nn.Sequential(
        *layers,
        BatchedMultiAgentMLP(
            n_agent_inputs=spec.obs_dim + (EGO_DIM if cfg.egocentric else 0),
            n_agent_outputs=spec.action_dim,
            n_agents=spec.n_agents,
            centralized=False,
            share_params=cfg.share_actor_params,
            num_cells=list(cfg.hidden),
            activation_class=nn.ReLU,
            device=device,
        ),
        # tanh (or the straight-through head) maps onto the env's Bounded [-1, 1] box exactly.
        head,
    )
    return TensorDictModule(net, in_keys=[(group, "observation")], out_keys=[(group, "action")])


class JointStateAction(nn.Module):
    """Concatenate the global state with every UAV's action and copy it for each critic head.

    ``forward(state (*B, S), *actions (*B, n_k, A_k)) -> (*B, n_agents, S + Σ_k n_k A_k)``.
    With ``egocentric_uavs`` (the global UAV index of each head), head ``i`` also gets
    :func:`egocentric_features` of its own UAV (``+ EGO_DIM`` columns), read from the state.

    Args:
        n_agents: number of critic heads (UAVs of the group).
        egocentric_uavs: optional global UAV index per head.

    Examples:
        >>> m = JointStateAction(3)
        >>> m(torch.zeros(2, 5), torch.zeros(2, 4, 2), torch.zeros(2, 3, 6)).shape
        torch.Size([2, 3, 31])
    """

    def __init__(self, n_agents: int, egocentric_uavs: Sequence[int] | None = None) -> None:
        super().__init__()
        self.n_agents = n_agents
        if egocentric_uavs is not None and len(egocentric_uavs) != n_agents:
            raise ValueError(f"egocentric_uavs needs one UAV index per head ({n_agents}), got {list(egocentric_uavs)}")
        self.egocentric_uavs = None if egocentric_uavs is None else [int(i) for i in egocentric_uavs]

    def forward(self, state: torch.Tensor, *actions: torch.Tensor) -> torch.Tensor:
        return self.join(state, actions, self.state_features(state))

    def join(self, state: torch.Tensor, actions, features: torch.Tensor | None) -> torch.Tensor:
        """The critic input from the state, the actions and :meth:`state_features` of that state."""
        joint = torch.cat([state, *[a.flatten(-2) for a in actions]], dim=-1)  # (*B, S + Σ n_k A_k)
        joint = joint.unsqueeze(-2).expand(*joint.shape[:-1], self.n_agents, joint.shape[-1])
        return joint if features is None else torch.cat((joint, features), -1)

    def state_features(self, state: torch.Tensor) -> torch.Tensor | None:
        """The per-head columns that depend on the state alone (``None`` without ``egocentric_uavs``).

        A caller that scores several joint actions in one state computes them once.
        """
        if self.egocentric_uavs is None:
            return None
        native = ego_state(state, self.egocentric_uavs)  # the same bits from the C kernel, where it applies
        if native is not None:
            return native
        # head i also gets the body-frame geometry of its own UAV (global state layout)
        uav = state[..., :_STATE_FU].unflatten(-1, (N_UAV, UAV_STATE_DIM))[..., self.egocentric_uavs, :]
        fu = state[..., _STATE_FU:_STATE_CP].unflatten(-1, (N_FIRE_UNITS, FIRE_UNIT_STATE_DIM))
        targets = torch.cat((state[..., _STATE_CP : _STATE_CP + 2].unsqueeze(-2), state[..., _STATE_CP + 3 : _STATE_CP + 5].unsqueeze(-2), fu[..., 0:2]), -2)
        targets = targets.unsqueeze(-3).expand(*uav.shape[:-1], _N_EGO_TARGETS, 2)
        mask = uav[..., UAV_STATE_DIM - 1 :].expand(*uav.shape[:-1], _N_EGO_TARGETS)  # alive column
        return egocentric_features(uav[..., 0:2], uav[..., 2:4], targets, mask)


class StackedCritics(nn.Module):
    """Independent critics on the same input, their values side by side: ``(*B, n, 1)`` each → ``(*B, n, K)``.

    Twin critics (TD3) as one module, so the loss, the target copies and the soft update treat
    them like a single critic; column ``k`` is critic ``k``.

    Args:
        nets: the ``K`` critics, each mapping ``(*B, n, D)`` to ``(*B, n, 1)``.

    Examples:
        >>> twins = StackedCritics([nn.Linear(3, 1), nn.Linear(3, 1)])
        >>> twins(torch.zeros(5, 2, 3)).shape
        torch.Size([5, 2, 2])
    """

    def __init__(self, nets: Sequence[nn.Module]) -> None:
        super().__init__()
        self.nets = nn.ModuleList(nets)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([net(x) for net in self.nets], dim=-1)


def build_critic(
    group: str,
    groups: Mapping[str, GroupSpec],
    state_dim: int,
    cfg: NetworkConfig | None = None,
    device: torch.device | str | None = None,
) -> TensorDictSequential:
    """A group's centralized critic ``Q_i(s, a_1, …, a_N)`` for each UAV ``i`` of the group.

    Every head sees the global ``"state"`` and the actions of all UAVs of all groups, in
    ``groups`` order, so that ``∂Q_detect/∂a_attack`` is not zero (eq. 10–11).

    Args:
        group: the group whose UAVs the heads score.
        groups: all groups' sizes (the joint action is read for each of them).
        state_dim: size of the global state.
        cfg: hidden widths and parameter sharing.
        device: where the parameters live.

    Returns:
        A ``TensorDictSequential`` reading ``"state"`` and ``(g, "action")`` for every ``g``,
        writing ``(group, "state_action_value")`` ``(*B, n_group, K)``, ``K = cfg.num_critics``
        independent critics (``K = 2``: TD3's twins, see :class:`StackedCritics`).

    Examples:
        >>> from tensordict import TensorDict
        >>> gs = {"detect": GroupSpec(4, 10, 2), "attack": GroupSpec(3, 12, 6)}
        >>> critic = build_critic("detect", gs, state_dim=20)
        >>> td = TensorDict({"state": torch.randn(5, 20),
        ...     "detect": TensorDict({"action": torch.zeros(5, 4, 2)}, [5, 4]),
        ...     "attack": TensorDict({"action": torch.zeros(5, 3, 6)}, [5, 3])}, [5])
        >>> critic(td)["detect", "state_action_value"].shape
        torch.Size([5, 4, 1])
    """
    cfg = cfg or NetworkConfig()
    spec = groups[group]
    joint_dim = state_dim + sum(g.n_agents * g.action_dim for g in groups.values())
    in_keys: Sequence = ["state", *[(g, "action") for g in groups]]
    ego_uavs = None
    if cfg.egocentric:  # the groups' UAVs are numbered in ``groups`` order, as in the env
        first = sum(groups[g].n_agents for g in list(groups)[: list(groups).index(group)])
        ego_uavs = list(range(first, first + spec.n_agents))
        joint_dim += EGO_DIM
    joint = TensorDictModule(
        JointStateAction(spec.n_agents, ego_uavs), in_keys=in_keys, out_keys=[(group, "critic_input")]
    )
    def q_net() -> BatchedMultiAgentMLP:
        return BatchedMultiAgentMLP(
            n_agent_inputs=joint_dim,
            n_agent_outputs=1,
            n_agents=spec.n_agents,
            centralized=False,
            share_params=cfg.share_critic_params,
            num_cells=list(cfg.hidden),
            activation_class=nn.ReLU,
            device=device,
        )

    net = q_net() if cfg.num_critics == 1 else StackedCritics([q_net() for _ in range(cfg.num_critics)])
    head = TensorDictModule(net, in_keys=[(group, "critic_input")], out_keys=[(group, "state_action_value")])
    return TensorDictSequential(joint, head)
