"""n-step transitions for the critics (an option beyond the paper, ``maddpg.n_step``).

The paper's critics regress to the one-step target ``r + γ(1 - terminated)Q'(s', μ'(o'))``
(Algorithm 2). With ``n_step = n > 1`` the trainers turn every collected transition into a
``k``-step one before it is stored: the rewards of the next ``k`` steps, discounted, replace
its reward, the ``"next"`` entries become those ``k - 1`` steps later, and
``(group, STEPS_KEY)`` holds ``k`` for each UAV: TorchRL's ``steps_to_next_obs``, which the
TD(0) estimator of :class:`~uavswarm.maddpg.losses.MADDPGGroupLoss` turns into ``γ^k`` (as
for TorchRL's own ``MultiStepTransform``). ``k = n``, except that it is cut at the end of an episode (done,
so also at a truncation, which then bootstraps from its last observation) and at the end of
the collected batch, so no state is carried between batches and checkpoints are unaffected.
The Reward-TD sampler then ranks the ``k``-step team reward.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase

__all__ = ["n_step_transitions", "STEPS_KEY"]

#: Per group, ``k`` of a ``k``-step transition, int64 ``(*B, n_group, 1)`` (TorchRL's key, read by
#: its value estimators); absent for one-step transitions.
STEPS_KEY = "steps_to_next_obs"


def n_step_transitions(batch: TensorDictBase, n: int, gamma: float, groups: Sequence[str]) -> TensorDictBase:
    """``k``-step transitions (``k ≤ n``) of a collected batch of shape ``(envs, T)``.

    Args:
        batch: collected transitions, time in dimension 1, with ``("next", "done")`` and
            ``("next", group, "reward")`` for each group; every other ``"next"`` entry is taken
            from the last of the ``k`` steps.
        n: the largest number of steps per transition (``1`` returns ``batch`` itself).
        gamma: discount.
        groups: the agent groups whose rewards are summed.

    Returns:
        a new tensordict of the same shape (``batch`` is not modified) with the ``k``-step
        rewards and ``"next"`` entries and ``(group, STEPS_KEY) = k``.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"next": {"done": torch.tensor([[[False], [True], [False]]]),
        ...                           "obs": torch.tensor([[[1.0], [2.0], [3.0]]]),
        ...                           "g": {"reward": torch.ones(1, 3, 2, 1)}}}, [1, 3])
        >>> out = n_step_transitions(td, 3, 0.5, ["g"])
        >>> out["next", "g", "reward"][0, :, 0, 0].tolist(), out["next", "obs"][0, :, 0].tolist()
        ([1.5, 1.0, 1.0], [2.0, 2.0, 3.0])
        >>> out["g", "steps_to_next_obs"][0, :, 0, 0].tolist()
        [2, 1, 1]
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n={n!r} must be a positive int")
    if n == 1:
        return batch
    if batch.ndim != 2:
        raise ValueError(f"n_step_transitions needs a batch of shape (envs, T), got {tuple(batch.shape)}")
    e, t_len = batch.shape
    nxt = batch.get("next")
    device = batch.device if batch.device is not None else nxt.get("done").device
    done = nxt.get("done").reshape(e, t_len)
    time = torch.arange(t_len, device=device)
    # k of row t: n steps, cut after the first done at or after t and at the end of the batch
    first_done = torch.where(done, time, t_len).flip(1).cummin(1).values.flip(1)  # (E, T)
    steps = torch.minimum(first_done - time + 1, t_len - time).clamp_max(n)
    last = time + steps - 1  # the step whose "next" entries row t takes
    rows = torch.arange(e, device=device).unsqueeze(1)
    reward_keys = [(g, "reward") for g in groups]
    # discounted k-step rewards: one (T, T) weight matrix per battle, γ^(s - t) for t <= s <= last(t)
    offset = time.view(1, 1, t_len) - time.view(1, t_len, 1)  # s - t
    inside = (offset >= 0) & (time.view(1, 1, t_len) <= last.unsqueeze(-1))
    discount = torch.tensor(gamma, dtype=torch.float64, device=device) ** offset.clamp_min(0).double()
    out_next = nxt.clone(False)  # new structure, shared leaves; every leaf is replaced below
    for key in nxt.keys(include_nested=True, leaves_only=True):
        src = nxt.get(key)
        if (key if isinstance(key, tuple) else (key,)) in reward_keys:
            weights = torch.where(inside, discount, 0.0).to(src.dtype)
            out_next.set(key, torch.bmm(weights, src.reshape(e, t_len, -1)).reshape(src.shape))
        else:
            out_next.set(key, src[rows, last])
    out = batch.clone(False)  # new structure, shared leaves; "next" is replaced below
    out.set("next", out_next)
    for g in groups:  # one k per UAV: the estimator raises γ to it in the reward's shape
        n_agents = nxt.get((g, "reward")).shape[2]
        out.set((g, STEPS_KEY), steps.view(e, t_len, 1, 1).expand(e, t_len, n_agents, 1).clone())
    return out
