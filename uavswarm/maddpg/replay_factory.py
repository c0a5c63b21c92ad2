"""Build the replay buffer of one of the paper's four replay arms (Fig. 8–9) from a config.

=================  =======================================  ===================
arm                sampler                                  writer (when full)
=================  =======================================  ===================
rtd+forgetting     ``uavswarm.replay.RewardTDPrioritizedSampler``  ``ForgettingWriter`` (lowest priority out)
rtd+fifo           ``RewardTDPrioritizedSampler``           ``RoundRobinWriter`` (FIFO)
per                ``torchrl PrioritizedSampler`` (α = 0.6)  ``RoundRobinWriter``
uniform            ``torchrl RandomSampler``                ``RoundRobinWriter``
=================  =======================================  ===================

Every arm stores *joint* transitions (both groups, all UAVs) in one ``LazyTensorStorage``, so
each minibatch carries the joint action the centralized critics need, and one priority per
transition (the root ``"td_error"`` written by :class:`uavswarm.maddpg.losses.MADDPGLoss`).
The Reward-TD sampler reads :data:`TEAM_REWARD_KEY`, the sum over all UAVs of the step's
rewards, which the trainer adds to each collected batch.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase, is_tensor_collection
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import PrioritizedSampler, RandomSampler, RoundRobinWriter

from uavswarm.maddpg.config import ReplayConfig
from uavswarm.maddpg.nstep import STEPS_KEY, n_step_transitions

__all__ = ["make_replay_buffer", "add_team_reward", "transition_keys", "stored_transitions", "TEAM_REWARD_KEY",
           "PRIORITY_KEY", "ReplayStorage"]

#: Reward the Reward-TD sampler ranks (eq. 22): the team's summed reward of the transition.
TEAM_REWARD_KEY = ("next", "team_reward")
#: One ``|δ|`` per transition, written by the loss.
PRIORITY_KEY = "td_error"


def transition_keys(groups: Sequence[str], n_step: int = 1) -> list:
    """The keys of a collected transition that replay stores: what the MADDPG losses and the
    Reward-TD sampler read (episode outcomes, OU state and collector ids are left out).

    Args:
        groups: the agent groups, e.g. ``["detect", "attack"]``.
        n_step: ``maddpg.n_step``; above 1 the transitions also carry each group's ``k``
            (:data:`uavswarm.maddpg.nstep.STEPS_KEY`).

    Examples:
        >>> len(transition_keys(["detect", "attack"]))
        19
    """
    keys: list = ["state", ("next", "state"), TEAM_REWARD_KEY]
    for g in groups:
        keys += [(g, "observation"), (g, "action"), (g, "alive")]
        keys += [("next", g, k) for k in ("observation", "reward", "done", "terminated", "alive")]
    if n_step > 1:
        keys += [(g, STEPS_KEY) for g in groups]
    return keys


def stored_transitions(batch: TensorDictBase, groups: Sequence[str], n_step: int = 1, gamma: float = 0.95) -> TensorDictBase:
    """What replay stores of a collected ``(envs, T)`` batch: its ``k``-step transitions when
    ``n_step > 1`` (:func:`uavswarm.maddpg.nstep.n_step_transitions`), flattened, with the team
    reward added and only :func:`transition_keys` kept.

    Args:
        batch: the collector's batch, time in dimension 1.
        groups: the agent groups.
        n_step: ``maddpg.n_step``.
        gamma: ``maddpg.gamma``.

    Returns:
        the transitions, batch ``(envs · T,)``.

    Examples:
        >>> # batch = next(iter(collector))                      # (num_envs, T)
        >>> # buffer.extend(stored_transitions(batch, ["detect", "attack"], n_step=8, gamma=0.95))
    """
    kept = [k for k in transition_keys(groups, n_step) if k != TEAM_REWARD_KEY]
    if n_step > 1:
        one_step = [k for k in transition_keys(groups) if k != TEAM_REWARD_KEY]
        batch = n_step_transitions(batch.select(*one_step, ("next", "done")), n_step, gamma, groups)
    flat = batch.select(*kept).reshape(-1)  # select first: only the stored keys are reshaped
    return add_team_reward(flat, list(groups))


def add_team_reward(data: TensorDictBase, groups: Sequence[str] | None = None) -> TensorDictBase:
    """Write :data:`TEAM_REWARD_KEY` ``(*B, 1)``: the step's reward summed over all UAVs of all groups.

    Destroyed UAVs contribute zero (the env's contract), so this is the team's reward of the
    transition — the ``r_i`` the Reward-TD sampler ranks (eq. 22).

    Args:
        data: collected transitions with ``("next", group, "reward")`` ``(*B, n_group, 1)``.
        groups: groups to sum (default: every sub-tensordict of ``data["next"]`` holding a
            ``"reward"``).

    Returns:
        ``data`` itself, modified in place.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"next": {"detect": {"reward": torch.ones(5, 4, 1)},
        ...                           "attack": {"reward": torch.ones(5, 3, 1)}}}, [5])
        >>> add_team_reward(td)["next", "team_reward"][0]
        tensor([7.])
    """
    nxt = data.get("next")
    if groups is None:
        groups = [k for k in nxt.keys() if isinstance(k, str) and (k, "reward") in nxt.keys(include_nested=True)]
    if not groups:
        raise KeyError("add_team_reward: no ('next', <group>, 'reward') entry in the data")
    batch_dims = data.ndim
    team = sum(nxt.get((g, "reward")).flatten(batch_dims).sum(-1) for g in groups)  # (*B,)
    data.set(TEAM_REWARD_KEY, team.unsqueeze(-1))
    return data


class ReplayStorage(LazyTensorStorage):
    """TorchRL's ``LazyTensorStorage``, reading a minibatch with one index while it fills up.

    Before the storage is full, ``LazyTensorStorage.get`` first slices every leaf to the
    written length and then indexes the slice: two passes over a nested tensordict per
    minibatch. Non-negative integer indices (what every sampler draws) address the same items
    in the unsliced storage, so on CPU this class indexes it directly; every other index, and
    every other method, is the parent's.

    Args:
        *args, **kwargs: those of ``LazyTensorStorage``.

    Examples:
        >>> from tensordict import TensorDict
        >>> storage = ReplayStorage(100)
        >>> storage.set(torch.arange(10), TensorDict({"x": torch.arange(10.0)}, [10]))
        >>> storage.get(torch.tensor([3, 7]))["x"].tolist()
        [3.0, 7.0]
    """

    def get(self, index):
        if (
            isinstance(index, torch.Tensor) and not index.is_floating_point() and index.dtype is not torch.bool
            and index.device.type == "cpu" and self.initialized and not self._is_full
            and is_tensor_collection(self._storage) and index.numel() > 0 and int(index.min()) >= 0
        ):
            return self._storage[index]
        return super().get(index)


def make_replay_buffer(
    cfg: ReplayConfig,
    *,
    batch_size: int,
    device: torch.device | str = "cpu",
    generator: torch.Generator | None = None,
) -> TensorDictReplayBuffer:
    """The replay buffer of one arm, ready for ``extend``/``sample``/``update_tensordict_priority``.

    Args:
        cfg: sampler, writer, capacity and the sampler's parameters.
        batch_size: minibatch size of ``sample()``.
        device: storage device.
        generator: RNG of the buffer (for reproducible sampling).

    Returns:
        A ``TensorDictReplayBuffer`` (or the replay package's subclass for the Reward-TD arms)
        whose ``update_tensordict_priority`` reaches the sampler for prioritized arms.

    Examples:
        >>> rb = make_replay_buffer(ReplayConfig.arm("per"), batch_size=32)
        >>> type(rb.sampler).__name__
        'PrioritizedSampler'
    """
    storage = ReplayStorage(cfg.capacity, device=device)
    if cfg.sampler == "uniform":
        rb = TensorDictReplayBuffer(
            storage=storage, sampler=RandomSampler(), writer=RoundRobinWriter(), batch_size=batch_size,
            priority_key=PRIORITY_KEY,
        )
    elif cfg.sampler == "per":
        sampler = PrioritizedSampler(cfg.capacity, alpha=cfg.alpha, beta=cfg.per_beta, eps=cfg.per_eps)
        rb = TensorDictReplayBuffer(
            storage=storage, sampler=sampler, writer=RoundRobinWriter(), batch_size=batch_size,
            priority_key=PRIORITY_KEY,
        )
    else:
        rb = _make_rtd_buffer(cfg, storage, batch_size)
    if generator is not None:
        rb.set_rng(generator)
    return rb


def _make_rtd_buffer(cfg: ReplayConfig, storage, batch_size: int) -> TensorDictReplayBuffer:
    from uavswarm import replay

    sampler = replay.RewardTDPrioritizedSampler(
        cfg.capacity,
        rho=cfg.rho,
        eta=cfg.eta,
        eps=cfg.eps,
        psi=cfg.psi,
        beta=cfg.rtd_beta,
        reward_key=TEAM_REWARD_KEY,
    )
    writer = replay.ForgettingWriter() if cfg.writer == "forgetting" else RoundRobinWriter()
    return replay.RewardTDReplayBuffer(
        storage=storage, sampler=sampler, writer=writer, batch_size=batch_size, priority_key=PRIORITY_KEY
    )
