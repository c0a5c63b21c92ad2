"""The sampler, ForgettingWriter and RewardTDReplayBuffer across TorchRL's storages, writers and
buffers: every combination that TorchRL's own PrioritizedSampler serves for TensorDict data.

Matrix: storages {LazyTensorStorage, LazyMemmapStorage, TensorStorage (built on data),
ListStorage of TensorDicts, LazyStackStorage, CompressedListStorage} (and the tensor storages on
CUDA, where a GPU is present) × writers {RoundRobinWriter, TensorDictRoundRobinWriter,
TensorDictMaxValueWriter, ForgettingWriter} × buffers {ReplayBuffer, TensorDictReplayBuffer,
RemoteTensorDictReplayBuffer, RewardTDReplayBuffer}. Each combination writes past capacity,
samples, updates priorities (and tensordict priorities where the buffer has them), round-trips
its state and prints; the distribution is checked against the independent eq. 21–26 reference
of what the storage holds. Not in the matrix, with the reason: PrioritizedReplayBuffer and
TensorDictPrioritizedReplayBuffer build their own PrioritizedSampler (they take no sampler);
StoreStorage needs a Redis server; RayReplayBuffer needs ray (tested below where installed);
HERReplayBuffer and ReplayBufferEnsemble need data or members of their own (tested below).
"""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import (
    LazyMemmapStorage,
    LazyStackStorage,
    LazyTensorStorage,
    ListStorage,
    RandomSampler,
    ReplayBuffer,
    RoundRobinWriter,
    TensorDictMaxValueWriter,
    TensorDictReplayBuffer,
    TensorDictRoundRobinWriter,
    TensorStorage,
)
from torchrl.data.replay_buffers import CompressedListStorage, RemoteTensorDictReplayBuffer

from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler, RewardTDReplayBuffer

CAPACITY, BATCH, EPS, PSI = 12, 6, 1e-4, 3
REWARD = ("next", "reward")
cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")


def _transitions(n, offset=0, device="cpu"):
    g = torch.Generator().manual_seed(offset)
    return TensorDict(
        {
            "observation": torch.arange(offset, offset + n, dtype=torch.float32).unsqueeze(-1),
            ("next", "reward"): torch.randn(n, 1, generator=g).round(decimals=1),  # some ties
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        },
        [n],
        device=device,
    )


def _storage(name, tmp_path):
    device = "cuda" if name.endswith("-cuda") else "cpu"
    base = name.removesuffix("-cuda")
    if base == "LazyTensorStorage":
        return LazyTensorStorage(CAPACITY, device=device)
    if base == "LazyMemmapStorage":
        return LazyMemmapStorage(CAPACITY, scratch_dir=tmp_path / "memmap", device=device)
    if base == "TensorStorage":  # preallocated: it holds CAPACITY (zero) items from the start
        return TensorStorage(_transitions(CAPACITY, device=device).zero_(), max_size=CAPACITY)
    return {"ListStorage": ListStorage, "LazyStackStorage": LazyStackStorage,
            "CompressedListStorage": CompressedListStorage}[base](CAPACITY)


STORAGES = [
    "LazyTensorStorage", "LazyMemmapStorage", "TensorStorage", "ListStorage", "LazyStackStorage",
    "CompressedListStorage",
    pytest.param("LazyTensorStorage-cuda", marks=cuda), pytest.param("LazyMemmapStorage-cuda", marks=cuda),
    pytest.param("TensorStorage-cuda", marks=cuda),
]
WRITERS = {
    "RoundRobinWriter": RoundRobinWriter,
    "TensorDictRoundRobinWriter": TensorDictRoundRobinWriter,
    "TensorDictMaxValueWriter": TensorDictMaxValueWriter,  # keeps the items of highest ("next", "reward")
    "ForgettingWriter": ForgettingWriter,
}
BUFFERS = {
    "ReplayBuffer": ReplayBuffer,
    "TensorDictReplayBuffer": TensorDictReplayBuffer,
    "RemoteTensorDictReplayBuffer": RemoteTensorDictReplayBuffer,
    "RewardTDReplayBuffer": RewardTDReplayBuffer,
}


def _make(storage_name, writer_name, buffer_name, tmp_path, seed=0):
    sampler = RewardTDPrioritizedSampler(CAPACITY, reward_key=REWARD, beta=0.5, psi=PSI)
    writer = ForgettingWriter(sampler) if writer_name == "ForgettingWriter" else WRITERS[writer_name]()
    rb = BUFFERS[buffer_name](storage=_storage(storage_name, tmp_path), sampler=sampler, writer=writer,
                              batch_size=BATCH, generator=torch.Generator().manual_seed(seed))
    return rb, sampler


def _write_past_capacity(rb, device):
    """8 + 8 items by extend, then two by add: 18 writes into 12 slots (the writer picks them)."""
    rb.extend(_transitions(8, 0, device))
    rb.extend(_transitions(8, 100, device))
    rb.add(_transitions(1, 200, device)[0])
    rb.add(_transitions(1, 300, device)[0])


def _stored_reward(storage, slot):
    item = storage[int(slot)]
    return float(item.get(REWARD).reshape(-1).float().mean())


def _eq25(sampler, storage, eq25):
    """The reference distribution of what the sampler holds, with the rewards read back from the
    storage (not from the sampler) and TD priorities |δ| from the sampler's state."""
    occupied = sampler.ranks()["rank_td"] > 0
    slots = occupied.nonzero().squeeze(1)
    td = sampler.priorities()["td"][slots].double().numpy() - EPS
    reward = np.array([_stored_reward(storage, s) for s in slots])
    counts = sampler.ranks()["count"][slots].numpy()
    expected = np.zeros(occupied.numel())
    expected[slots.numpy()] = eq25(td, reward, counts=counts, psi=PSI)
    return expected


@pytest.mark.parametrize("buffer_name", list(BUFFERS))
@pytest.mark.parametrize("writer_name", list(WRITERS))
@pytest.mark.parametrize("storage_name", STORAGES)
def test_every_storage_writer_and_buffer(storage_name, writer_name, buffer_name, tmp_path, eq25):
    """Writes past capacity, sampling, update_priority, update_tensordict_priority, a state round
    trip and repr in one TorchRL combination: the distribution is eq. 25–26 of the stored rewards
    and TD priorities all along, and a restored sampler draws exactly the same next batches."""
    device = "cuda" if storage_name.endswith("-cuda") else "cpu"
    rb, sampler = _make(storage_name, writer_name, buffer_name, tmp_path)
    _write_past_capacity(rb, device)
    storage = rb.storage
    held = sampler.ranks()["rank_td"] > 0
    assert int(held.sum()) == len(storage) == CAPACITY  # every slot holds an item, each known
    np.testing.assert_allclose(sampler.probabilities().numpy(), _eq25(sampler, storage, eq25), rtol=1e-5, atol=1e-12)
    # Rewards the sampler holds are those of the stored items (the writer chose the slots).
    stored = np.array([_stored_reward(storage, s) for s in range(CAPACITY)], dtype=np.float32)
    np.testing.assert_allclose(sampler.priorities()["reward"].numpy(), stored + np.float32(EPS), rtol=1e-6)

    for step in range(4):
        batch, info = rb.sample(return_info=True)
        index = info["index"]
        assert index.shape == (BATCH,) and bool(held[index.cpu()].all())
        weight = info["priority_weight"]
        assert weight.shape == (BATCH,) and bool((weight > 0).all()) and float(weight.max()) <= 1 + 1e-6
        if buffer_name != "ReplayBuffer":
            assert torch.equal(batch["priority_weight"].cpu(), weight.cpu())
            assert torch.equal(batch["observation"].cpu(), torch.stack([storage[int(i)]["observation"] for i in index]).cpu())
        td = torch.rand(BATCH, generator=torch.Generator().manual_seed(step)) * 3
        if step % 2 == 0 or buffer_name == "ReplayBuffer":
            rb.update_priority(index, td)
        else:
            batch["td_error"] = td.to(batch.device)
            rb.update_tensordict_priority(batch)
        last = {int(i): float(v) for i, v in zip(index, td)}
        got = sampler.priorities()["td"]
        for slot, value in last.items():
            assert got[slot].item() == pytest.approx(value + EPS, rel=1e-6)
        np.testing.assert_allclose(sampler.probabilities().numpy(), _eq25(sampler, storage, eq25), rtol=1e-5,
                                   atol=1e-12)

    # Round trip: the sampler's state (and the storage's) into fresh components, same next draws.
    restored, restored_sampler = _make(storage_name, writer_name, buffer_name, tmp_path / "restored", seed=9)
    restored.storage.load_state_dict(storage.state_dict())
    restored_sampler.load_state_dict(sampler.state_dict())
    restored.set_rng(torch.Generator().manual_seed(5))
    rb.set_rng(torch.Generator().manual_seed(5))
    for _ in range(3):
        _, a = rb.sample(return_info=True)
        _, b = restored.sample(return_info=True)
        assert torch.equal(a["index"], b["index"]) and torch.equal(a["priority_weight"], b["priority_weight"])

    text = repr(sampler)
    assert text.startswith("RewardTDPrioritizedSampler(max_capacity=12") and "stored=12" in text
    assert "RewardTDPrioritizedSampler" in repr(rb)


@pytest.mark.parametrize("writer_name", ["RoundRobinWriter", "ForgettingWriter"])
def test_buffer_state_dict_round_trip_restores_the_draws(writer_name, tmp_path):
    """The whole buffer's state_dict (storage, sampler, writer) restores the same next draws
    (TensorDictMaxValueWriter has no state_dict in TorchRL; dumps/loads cover it below)."""
    rb, _ = _make("LazyTensorStorage", writer_name, "RewardTDReplayBuffer", tmp_path)
    _write_past_capacity(rb, "cpu")
    rb.sample()
    restored, _ = _make("LazyTensorStorage", writer_name, "RewardTDReplayBuffer", tmp_path, seed=3)
    restored.load_state_dict(rb.state_dict())
    for buffer in (rb, restored):
        buffer.set_rng(torch.Generator().manual_seed(1))
    for _ in range(3):
        a, b = rb.sample(), restored.sample()
        assert torch.equal(a["index"], b["index"])
    rb.extend(_transitions(3, 500))  # the writers continue alike
    restored.extend(_transitions(3, 500))
    assert torch.equal(rb.sample()["index"], restored.sample()["index"])


def test_dumps_loads_with_the_max_value_writer(tmp_path):
    """Buffer dumps/loads with TensorDictMaxValueWriter (which keeps its heap on disk) restores the
    sampler exactly: same probabilities, same next draws."""
    rb, sampler = _make("LazyTensorStorage", "TensorDictMaxValueWriter", "TensorDictReplayBuffer", tmp_path)
    _write_past_capacity(rb, "cpu")
    rb.dumps(tmp_path / "rb")
    restored, restored_sampler = _make("LazyTensorStorage", "TensorDictMaxValueWriter", "TensorDictReplayBuffer",
                                       tmp_path, seed=4)
    restored.loads(tmp_path / "rb")
    assert torch.equal(restored_sampler.probabilities(), sampler.probabilities())
    for buffer in (rb, restored):
        buffer.set_rng(torch.Generator().manual_seed(2))
    assert torch.equal(rb.sample()["index"], restored.sample()["index"])


def test_max_value_writer_skips_are_not_items(tmp_path):
    """TensorDictMaxValueWriter drops items below its heap's minimum (returning -1, or None from
    add): the sampler's items are exactly the kept ones, with their rewards."""
    rb, sampler = _make("LazyTensorStorage", "TensorDictMaxValueWriter", "ReplayBuffer", tmp_path)
    data = _transitions(CAPACITY, 0)
    data[REWARD] = torch.arange(CAPACITY, dtype=torch.float32).unsqueeze(-1) + 10  # all kept
    rb.extend(data)
    low = _transitions(4, 1)
    low[REWARD] = torch.zeros(4, 1)  # all below the kept minimum: dropped
    assert rb.extend(low).tolist() == [-1, -1, -1, -1]
    assert rb.add(low[0]) is None
    torch.testing.assert_close(sampler.priorities()["reward"], data[REWARD].squeeze(-1) + EPS)
    assert int((sampler.ranks()["count"] >= 0).sum()) == CAPACITY


@pytest.mark.parametrize(
    "data, kind",
    [
        (torch.arange(8.0), "Tensor"),
        ((torch.arange(8.0), torch.ones(8, 2)), "tuple"),
    ],
    ids=["tensor", "pytree"],
)
def test_data_without_tensordicts_are_refused_clearly(data, kind):
    """Plain tensors and pytrees have no reward key: the first read says what the storage holds."""
    rb = ReplayBuffer(storage=LazyTensorStorage(8), sampler=RewardTDPrioritizedSampler(8), batch_size=2)
    rb.extend(data)
    with pytest.raises(TypeError, match=f"reads rewards from stored TensorDicts; the storage holds {kind}"):
        rb.sample()


def test_a_list_storage_of_other_objects_is_refused_clearly():
    rb = ReplayBuffer(storage=ListStorage(4), sampler=RewardTDPrioritizedSampler(4), batch_size=2)
    rb.extend([1, 2, 3])
    with pytest.raises(TypeError, match="the storage holds int items"):
        rb.sample()


def test_her_replay_buffer_draws_by_the_stored_rewards(eq25):
    """HERReplayBuffer relabels goals of the drawn batch; the draws are ours (eq. 25 of the stored
    rewards and TD priorities), and TD updates reach the sampler."""
    from torchrl.data import HERReplayBuffer

    n = 16
    sampler = RewardTDPrioritizedSampler(n, reward_key=REWARD, psi=np.inf, beta=0.4)
    rb = HERReplayBuffer(
        reward_fn=lambda td: (td["achieved_goal"] - td["desired_goal"]).norm(dim=-1, keepdim=True).lt(0.5).float(),
        storage=LazyTensorStorage(n), sampler=sampler, batch_size=8, generator=torch.Generator().manual_seed(0),
    )
    data = _transitions(n)
    data["desired_goal"] = torch.zeros(n, 2)
    data["achieved_goal"] = torch.randn(n, 2, generator=torch.Generator().manual_seed(1))
    data[("next", "done")] = (torch.arange(n) % 4 == 3).unsqueeze(-1)
    rb.extend(data)
    batch = rb.sample()
    assert batch.shape == (8,) and "priority_weight" in batch.keys()
    rb.update_priority(batch["index"], torch.rand(8))
    td = sampler.priorities()["td"].double().numpy() - EPS
    reward = data[REWARD].squeeze(-1).numpy()
    np.testing.assert_allclose(sampler.probabilities().numpy(), eq25(td, reward), rtol=1e-5)


def test_in_a_replay_buffer_ensemble():
    """A member of a ReplayBufferEnsemble draws with our sampler; the ensemble's batches come
    from it and from a uniform member as asked."""
    from torchrl.data import ReplayBufferEnsemble

    ours = TensorDictReplayBuffer(storage=LazyTensorStorage(10), sampler=RewardTDPrioritizedSampler(10, reward_key=REWARD),
                                  batch_size=4)
    uniform = TensorDictReplayBuffer(storage=LazyTensorStorage(10), sampler=RandomSampler(), batch_size=4)
    ours.extend(_transitions(10))
    uniform.extend(_transitions(10, 50))
    ensemble = ReplayBufferEnsemble(ours, uniform, batch_size=8, sample_from_all=True)
    batch = ensemble.sample()  # (members, batch_size / members)
    assert batch.shape == (2, 4)
    assert bool((batch["observation"][0] < 10).all()) and bool((batch["observation"][1] >= 50).all())
    assert int(ours.sampler.ranks()["count"].sum()) == 4  # our member drew its share, with our sampler


def test_ray_replay_buffer_takes_the_sampler():
    """RayReplayBuffer runs the buffer in a Ray actor, built there from constructors: our sampler
    draws there like anywhere else (its state is plain tensors)."""
    ray = pytest.importorskip("ray", reason="ray is not installed here")
    from functools import partial

    from torchrl.data import RayReplayBuffer

    from uavswarm.maddpg.config import TrainConfig
    from uavswarm.maddpg.trainer import _init_ray

    # a local Ray on the loopback interface, as the trainer starts it (not ray.init's defaults,
    # which bind to the machine's address and start a dashboard)
    started = _init_ray(TrainConfig(collector="ray", num_collectors=1))

    rb = RayReplayBuffer(storage=partial(LazyTensorStorage, 10),
                         sampler=partial(RewardTDPrioritizedSampler, 10, reward_key=REWARD), batch_size=4,
                         remote_config={"num_cpus": 0})
    try:
        rb.extend(_transitions(10))
        batch, info = rb.sample(return_info=True)
        assert batch.shape == (4,)
        rb.update_priority(info["index"], torch.rand(4))
    finally:
        rb.shutdown()
        if started:
            ray.shutdown()
