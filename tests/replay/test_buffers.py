"""The sampler in TorchRL's buffers: ReplayBuffer, TensorDictReplayBuffer, RewardTDReplayBuffer,
TD errors from real TorchRL losses, nested and multi-agent reward / TD keys."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded, LazyTensorStorage, OneHot, PrioritizedSampler, ReplayBuffer, TensorDictReplayBuffer
from torchrl.data.replay_buffers import RemoteTensorDictReplayBuffer
from torchrl.modules import Actor, QValueActor, ValueOperator
from torchrl.objectives import DDPGLoss, DQNLoss

from uavswarm.replay import RewardTDPrioritizedSampler, RewardTDReplayBuffer

N_OBS, N_ACT = 3, 2


def _transitions(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    action = torch.nn.functional.one_hot(torch.randint(0, N_ACT, (n,), generator=g), N_ACT)
    return TensorDict(
        {
            "observation": torch.randn(n, N_OBS, generator=g),
            "action": action,
            ("next", "observation"): torch.randn(n, N_OBS, generator=g),
            ("next", "reward"): torch.randn(n, 1, generator=g),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        },
        [n],
    )


@pytest.mark.parametrize("buffer_cls", [ReplayBuffer, TensorDictReplayBuffer, RewardTDReplayBuffer])
def test_works_in_each_buffer_class_with_lazy_tensor_storage(buffer_cls, eq25):
    """Extend, sample (with weights), update_priority: the sampler's distribution is eq. 25 of
    the stored ("next", "reward") and the |δ| passed, whatever the buffer class."""
    n = 64
    data = _transitions(n)
    sampler = RewardTDPrioritizedSampler(n, reward_key=("next", "reward"), beta=0.5, psi=np.inf)
    rb = buffer_cls(storage=LazyTensorStorage(n), sampler=sampler, batch_size=8)
    rb.extend(data)
    batch, info = rb.sample(return_info=True)
    assert batch.shape == (8,) and info["priority_weight"].shape == (8,)
    if buffer_cls is not ReplayBuffer:
        assert torch.equal(batch["priority_weight"], info["priority_weight"])
    td_abs = torch.rand(n)
    rb.update_priority(torch.arange(n), td_abs)
    reward = data["next", "reward"].squeeze(-1).numpy()
    np.testing.assert_allclose(sampler.probabilities().numpy(), eq25(td_abs.numpy(), reward), rtol=1e-5)


@pytest.mark.parametrize("buffer_cls", [TensorDictReplayBuffer, RemoteTensorDictReplayBuffer, RewardTDReplayBuffer])
def test_update_tensordict_priority_reaches_the_sampler_in_every_tensordict_buffer(buffer_cls):
    """TorchRL's TensorDictReplayBuffer hands update_tensordict_priority only to a
    PrioritizedSampler; ours is registered as one, so a sampled batch's "td_error" becomes the
    TD priority |td_error| + ε of its slots in TorchRL's classes as in ours."""
    sampler = RewardTDPrioritizedSampler(32, reward_key=("next", "reward"), psi=np.inf)
    assert isinstance(sampler, PrioritizedSampler)
    rb = buffer_cls(storage=LazyTensorStorage(32), sampler=sampler, batch_size=16)
    rb.extend(_transitions(32))
    before = sampler.probabilities().clone()
    batch = rb.sample()
    batch["td_error"] = torch.linspace(0.0, 5.0, 16)
    rb.update_tensordict_priority(batch)
    index = batch["index"]
    last = {int(i): float(v) for i, v in zip(index, batch["td_error"])}  # repeated slots: the last wins
    got = sampler.priorities()["td"]
    for slot, td in last.items():
        assert got[slot].item() == pytest.approx(td + 1e-4)
    assert not torch.equal(before, sampler.probabilities())


def _dqn():
    value_net = nn.Linear(N_OBS, N_ACT)
    actor = QValueActor(value_net, in_keys=["observation"], spec=OneHot(N_ACT))
    return DQNLoss(actor, action_space="one-hot", delay_value=False)


def test_dqn_loss_step_changes_priorities_through_update_tensordict_priority():
    """sample -> DQNLoss (writes "td_error" in place) -> update_tensordict_priority: the sampled
    slots' stored TD priorities become |td_error| + ε and the distribution changes."""
    torch.manual_seed(0)
    n = 128
    sampler = RewardTDPrioritizedSampler(n, reward_key=("next", "reward"), beta=0.4, psi=np.inf)
    rb = RewardTDReplayBuffer(storage=LazyTensorStorage(n), sampler=sampler, batch_size=32)
    rb.extend(_transitions(n))
    before = sampler.probabilities().clone()
    loss_fn = _dqn()
    batch = rb.sample()
    loss = loss_fn(batch)
    loss["loss"].backward()
    rb.update_tensordict_priority(batch)
    td_error = batch["td_error"].reshape(32)
    index = batch["index"]
    stored = sampler.priorities()["td"]
    # Duplicated indices keep the last value.
    last = {int(i): float(e) for i, e in zip(index, td_error)}
    for slot, value in last.items():
        assert stored[slot].item() == pytest.approx(abs(value) + 1e-4, rel=1e-5)
    assert not torch.equal(before, sampler.probabilities())


def test_dqn_loss_uses_priority_weight():
    """DQNLoss reads our "priority_weight" from the sampled batch: its loss is the weighted mean
    sum(w·l) / sum(w) of the per-item losses, not the plain mean."""
    torch.manual_seed(0)
    n = 32
    sampler = RewardTDPrioritizedSampler(n, reward_key=("next", "reward"), beta=1.0, psi=np.inf)
    rb = RewardTDReplayBuffer(storage=LazyTensorStorage(n), batch_size=16, sampler=sampler)
    rb.extend(_transitions(n))
    rb.update_priority(torch.arange(n), torch.rand(n))  # distinct ranks: non-uniform weights
    loss_fn = _dqn()
    batch = rb.sample()
    weight = batch["priority_weight"]
    assert weight.std() > 0
    per_item = _dqn_like(loss_fn, reduction="none")(batch.exclude("priority_weight"))["loss"]
    expected = (per_item * weight).sum() / weight.sum()
    got = loss_fn(batch)["loss"]
    torch.testing.assert_close(got, expected)
    assert not torch.isclose(got, per_item.mean())


def _dqn_like(loss_fn, reduction):
    return DQNLoss(loss_fn.value_network, action_space="one-hot", delay_value=False, reduction=reduction)


def test_ddpg_loss_step_changes_priorities():
    """The same path with TorchRL's DDPGLoss (continuous actions)."""
    torch.manual_seed(0)
    n = 64
    spec = Bounded(-torch.ones(N_ACT), torch.ones(N_ACT), (N_ACT,))
    actor = Actor(spec=spec, module=nn.Linear(N_OBS, N_ACT))

    class Critic(nn.Module):
        def __init__(self):
            super().__init__()
            self.linear = nn.Linear(N_OBS + N_ACT, 1)

        def forward(self, obs, act):
            return self.linear(torch.cat([obs, act], -1))

    loss_fn = DDPGLoss(actor, ValueOperator(Critic(), in_keys=["observation", "action"]))
    data = _transitions(n)
    data["action"] = spec.rand((n,))
    sampler = RewardTDPrioritizedSampler(n, reward_key=("next", "reward"), psi=np.inf)
    rb = RewardTDReplayBuffer(storage=LazyTensorStorage(n), sampler=sampler, batch_size=16)
    rb.extend(data)
    before = sampler.priorities()["td"].clone()
    batch = rb.sample()
    loss_fn(batch)
    rb.update_tensordict_priority(batch)
    changed = (sampler.priorities()["td"] != before).nonzero().squeeze(1)
    assert set(changed.tolist()) == set(batch["index"].tolist())


def test_multi_agent_rewards_and_td_errors_are_averaged(eq25):
    """Per-agent rewards (B, n_agents, 1) under a group key, and one TD key per group: one priority
    per transition, the mean over agents, then the mean over keys (documented aggregation)."""
    n = 20
    g = torch.Generator().manual_seed(1)
    detect_reward = torch.randn(n, 4, 1, generator=g)
    attack_reward = torch.randn(n, 3, 1, generator=g)
    data = TensorDict({("next", "detect", "reward"): detect_reward, ("next", "attack", "reward"): attack_reward}, [n])
    sampler = RewardTDPrioritizedSampler(
        n, reward_key=[("next", "detect", "reward"), ("next", "attack", "reward")], psi=np.inf
    )
    rb = RewardTDReplayBuffer(
        storage=LazyTensorStorage(n), sampler=sampler, batch_size=n,
        priority_key=[("detect", "td_error"), ("attack", "td_error")],
    )
    rb.extend(data)
    td = TensorDict(
        {
            "index": torch.arange(n),
            ("detect", "td_error"): -torch.rand(n, 4, 1, generator=g),  # signs do not matter: |δ|
            ("attack", "td_error"): torch.rand(n, 3, 1, generator=g),
        },
        [n],
    )
    rb.update_tensordict_priority(td)
    reward = (detect_reward.mean((1, 2)) + attack_reward.mean((1, 2))) / 2
    td_abs = (td["detect", "td_error"].abs().mean((1, 2)) + td["attack", "td_error"].abs().mean((1, 2))) / 2
    torch.testing.assert_close(sampler.priorities()["reward"], reward + 1e-4)
    torch.testing.assert_close(sampler.priorities()["td"], td_abs + 1e-4)
    np.testing.assert_allclose(sampler.probabilities().numpy(), eq25(td_abs.numpy(), reward.numpy()), rtol=1e-5)


def test_per_agent_priority_through_the_sampler_api():
    """update_priority with a (B, n_agents) priority takes |·| then the mean over agents."""
    n = 6
    sampler = RewardTDPrioritizedSampler(n, psi=np.inf)
    rb = ReplayBuffer(storage=LazyTensorStorage(n), sampler=sampler, batch_size=2)
    rb.extend(TensorDict({"reward": torch.zeros(n)}, [n]))
    rb.update_priority(torch.arange(n), torch.tensor([[1.0, -3.0]] * n))
    torch.testing.assert_close(sampler.priorities()["td"], torch.full((n,), 2.0 + 1e-4))


def test_extend_with_td_error_sets_priorities_and_baselines_use_the_same_class():
    """Data extended with a "td_error" entry enter with that TD priority; RewardTDReplayBuffer with
    TorchRL's PrioritizedSampler behaves like TensorDictReplayBuffer (same class for all arms)."""
    from torchrl.data import PrioritizedSampler

    n = 8
    data = TensorDict({"reward": torch.zeros(n), "td_error": torch.arange(n, dtype=torch.float32)}, [n])
    sampler = RewardTDPrioritizedSampler(n)
    rb = RewardTDReplayBuffer(storage=LazyTensorStorage(n), sampler=sampler, batch_size=4)
    rb.extend(data)
    torch.testing.assert_close(sampler.priorities()["td"], torch.arange(n, dtype=torch.float32) + 1e-4)

    per = PrioritizedSampler(n, alpha=0.6, beta=0.4)
    rb_per = RewardTDReplayBuffer(storage=LazyTensorStorage(n), sampler=per, batch_size=4)
    rb_per.extend(data.clone())
    batch = rb_per.sample()
    batch["td_error"] = torch.full((4,), 100.0)
    rb_per.update_tensordict_priority(batch)
    assert per._sum_tree[int(batch["index"][0])] == pytest.approx((100.0 + per._eps) ** 0.6, rel=1e-5)


def test_reward_key_missing_is_a_clear_error():
    """A reward key absent from the stored data raises a KeyError naming the key."""
    sampler = RewardTDPrioritizedSampler(4, reward_key=("next", "reward"))
    rb = ReplayBuffer(storage=LazyTensorStorage(4), sampler=sampler, batch_size=2)
    rb.extend(TensorDict({"reward": torch.zeros(4)}, [4]))
    with pytest.raises(KeyError, match=r"\('next', 'reward'\)"):
        rb.sample()


def test_add_single_items_empty_and_refill():
    """RewardTDReplayBuffer.add (one transition at a time), rb.empty() and writing again: the
    sampler follows the storage (no stale slots after empty())."""
    sampler = RewardTDPrioritizedSampler(4, psi=np.inf)
    rb = RewardTDReplayBuffer(storage=LazyTensorStorage(4), sampler=sampler, batch_size=2)
    for r in (0.0, 1.0, 2.0):
        rb.add(TensorDict({"reward": torch.tensor(r)}, []))
    assert sampler.priorities()["reward"].tolist() == pytest.approx([1e-4, 1.0001, 2.0001])
    rb.empty()
    assert sampler.probabilities().numel() == 0
    rb.extend(TensorDict({"reward": torch.tensor([5.0, 6.0])}, [2]))
    assert rb.sample(return_info=True)[1]["index"].max() <= 1
    assert sampler.ranks()["rank_reward"].tolist() == [2, 1]


def test_sampler_pickles_without_its_storage_reference():
    """The sampler pickles (multiprocessing, deepcopy) although it keeps a weak reference to the
    storage; the copy draws the same distribution."""
    import copy
    import pickle

    sampler = RewardTDPrioritizedSampler(8, psi=np.inf)
    rb = ReplayBuffer(storage=LazyTensorStorage(8), sampler=sampler, batch_size=2)
    rb.extend(TensorDict({"reward": torch.arange(8.0)}, [8]))
    p = sampler.probabilities()
    clone = pickle.loads(pickle.dumps(sampler))
    torch.testing.assert_close(clone.probabilities(), p)
    torch.testing.assert_close(copy.deepcopy(sampler).probabilities(), p)
