"""Actor and centralized-critic builders for the two UAV groups (paper §4.1, eq. 10–13).

Decentralized execution: each group's actor maps every UAV's *local* observation to its own
action in the ``[-1, 1]`` box (``MultiAgentMLP`` + tanh). Centralized training: each group's
critic scores, for every UAV of that group, the *global* ``"state"`` together with the actions
of **all** UAVs of **both** groups — unlike TorchRL's multi-agent DDPG tutorial, whose critic
sees only its own group. These modules are consumed by :mod:`uavswarm.maddpg.losses` and by
the collector (through :mod:`uavswarm.maddpg.exploration`).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MultiAgentMLP

from uavswarm.maddpg.config import NetworkConfig

__all__ = [
    "MOTION_DIM",
    "GroupSpec",
    "JointStateAction",
    "MotionTargetHead",
    "StackedCritics",
    "build_actor",
    "build_critic",
    "group_specs_from_env",
]

#: Leading action columns that are continuous controls (turn rate, acceleration) in every
#: group; an attack UAV's remaining columns are its target-number columns (argmax in the env).
MOTION_DIM = 2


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
        soft = torch.softmax(logits, dim=-1)
        hard = nn.functional.one_hot(logits.argmax(-1), logits.shape[-1]).to(soft.dtype)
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
    net = nn.Sequential(
        MultiAgentMLP(
            n_agent_inputs=spec.obs_dim,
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

    Examples:
        >>> m = JointStateAction(3)
        >>> m(torch.zeros(2, 5), torch.zeros(2, 4, 2), torch.zeros(2, 3, 6)).shape
        torch.Size([2, 3, 31])
    """

    def __init__(self, n_agents: int) -> None:
        super().__init__()
        self.n_agents = n_agents

    def forward(self, state: torch.Tensor, *actions: torch.Tensor) -> torch.Tensor:
        joint = torch.cat([state, *[a.flatten(-2) for a in actions]], dim=-1)  # (*B, S + Σ n_k A_k)
        return joint.unsqueeze(-2).expand(*joint.shape[:-1], self.n_agents, joint.shape[-1])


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
    joint = TensorDictModule(JointStateAction(spec.n_agents), in_keys=in_keys, out_keys=[(group, "critic_input")])
    def q_net() -> MultiAgentMLP:
        return MultiAgentMLP(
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
