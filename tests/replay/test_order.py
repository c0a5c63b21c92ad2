"""The rank/draw engine (uavswarm.replay._order): exact ranks after any history, and the C engine
bit for bit the PyTorch code (both builds), with a clean fallback where it cannot be used."""

import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy.stats import rankdata
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

import uavswarm.replay._order as order
from uavswarm._native import FLAGS, build_library
from uavswarm.replay import ForgettingWriter, RewardTDPrioritizedSampler
from uavswarm.replay._order import OrderEngine, descending_key, exact_ranks

needs_kernel = pytest.mark.skipif(not order.native_available(), reason=f"C engine not built: {order.native_build_error()}")


def _bits(t: torch.Tensor) -> torch.Tensor:
    if t.dtype == torch.float32:
        return t.view(torch.int32)
    if t.dtype == torch.float64:
        return t.view(torch.int64)
    return t


def _state(e: OrderEngine) -> dict:
    n, nb = e.n, e.nb
    return {
        "td.vkey": e.td.vkey[:n], "td.slot": e.td.slot[:n], "base": e.base[:n], "reward.vkey": e.reward.vkey[:n],
        "reward.slot": e.reward.slot[:n], "p": e.p[: (nb + 1) * 32], "block_sum": e.block_sum[:nb],
        "cum": e.cum[: nb + 1], "rank_r": e.rank_r, "count": e.count, "td_value": e.td_value,
        "reward_value": e.reward_value, "occupied": e.occupied,
    }


def _assert_same_state(a: OrderEngine, b: OrderEngine, where) -> None:
    assert (a.n, a.nb) == (b.n, b.nb), where
    for (name, x), y in zip(_state(a).items(), _state(b).values()):
        assert torch.equal(_bits(x), _bits(y)), (where, name)
    assert a.total == b.total and (a.rc_max == b.rc_max or math.isinf(a.rc_max) and math.isinf(b.rc_max)), where


def _history(engines, *, seed, rho, eta, ties, steps=30):
    """The same random history on every engine: writes (fills, then overwrites), TD updates
    (with repeated slots; half of them of the batch just drawn), draws with forgetting."""
    g = torch.Generator().manual_seed(seed)
    cap = engines[0].capacity
    filled = 0
    for step in range(steps):
        op = int(torch.randint(0, 3, (1,), generator=g))
        if op == 0 or filled == 0:
            k = int(torch.randint(1, cap + 1, (1,), generator=g))
            if filled < cap:
                slots = torch.arange(filled, min(cap, filled + k))
                filled = min(cap, filled + k)
            else:
                slots = torch.randperm(cap, generator=g)[:k]
            if ties:
                reward = torch.randint(-3, 4, (slots.numel(),), generator=g).float() / 2
            else:
                reward = torch.randn(slots.numel(), generator=g)
            for e in engines:
                e.write(slots, reward, torch.full((slots.numel(),), 1.5))
                e.distribution()
        else:
            m = int(torch.randint(1, 2 * filled + 1, (1,), generator=g))
            index = torch.randint(0, filled, (m,), generator=g)
            if ties:
                value = torch.randint(0, 4, (m,), generator=g).float() / 4 + 1e-4
            else:
                value = torch.rand(m, generator=g) + 1e-4
            for e in engines:
                e.update_td(index, value)
        yield step, "change"
        if engines[0].total > 0:
            m = int(torch.randint(1, 80, (1,), generator=g))
            u = torch.rand(m, dtype=torch.float64, generator=g) * engines[0].total
            u[:2] = engines[0].total  # u rounded up to the total: the end of the mass
            draws = [e.draw(u.clone()) for e in engines]
            for pos, slot in draws[1:]:
                assert torch.equal(pos, draws[0][0]) and torch.equal(slot, draws[0][1]), (seed, step)
            forgotten = [e.count_and_forget(*d) for e, d in zip(engines, draws)]
            assert all(f == forgotten[0] for f in forgotten), (seed, step)
            yield step, "draw"
            if step % 2:  # the TD update of the batch just drawn (the C engine's fast path)
                value = torch.rand(m, generator=g) + 1e-4
                for e, (_, slot) in zip(engines, draws):
                    e.update_td(slot, value)
                yield step, "update of the draw"
            for e in engines:
                e.recompute_rc_max()
            yield step, "rc_max"


def test_exact_ranks_is_scipy_min_rank_of_the_negated_values():
    """Rank 1 = largest, ties share the smallest rank (scipy's "min" method on -v)."""
    v = torch.tensor([0.5, 2.0, 0.5, -1.0, 2.0, 2.0])
    assert exact_ranks(v).tolist() == rankdata(-v.numpy(), method="min").tolist() == [4, 1, 4, 6, 1, 1]


@pytest.mark.parametrize("values", ["continuous", "ties", "signed_zeros"])
def test_descending_key_orders_like_the_values(values):
    """Ascending int32 keys = descending floats; equal floats (also -0.0 vs 0.0) = equal keys."""
    g = torch.Generator().manual_seed(3)
    if values == "continuous":
        v = torch.randn(500, generator=g) * torch.logspace(-20, 20, 500)
    elif values == "ties":
        v = torch.randint(-3, 4, (500,), generator=g).float() / 2
    else:
        v = torch.tensor([0.0, -0.0, 1e-45, -1e-45, 2.0, -2.0, 0.0, -0.0])
    key = descending_key(v)
    i, j = torch.triu_indices(v.numel(), v.numel(), 1)
    assert torch.equal(key[i] < key[j], v[i] > v[j])
    assert torch.equal(key[i] == key[j], v[i] == v[j])
    positive = v.abs() + 1e-30
    assert torch.equal(descending_key(positive, positive=True).argsort(stable=True),
                       descending_key(positive).argsort(stable=True))


@pytest.mark.parametrize("native", [False, pytest.param(True, marks=needs_kernel)], ids=["torch", "C"])
@pytest.mark.parametrize("ties", [False, True], ids=["continuous", "ties"])
def test_orders_give_exact_ranks_after_any_history(native, ties):
    """After every write, TD update and draw, both orders are sorted (value descending, slot
    ascending) and their competition ranks equal scipy's ranks of the stored values."""
    for trial in range(12):
        cap = int(torch.randint(1, 150, (1,), generator=torch.Generator().manual_seed(trial)))
        engine = OrderEngine(cap, rho=0.4, eta=1.0, limit=3, native=native)
        for step, _ in _history([engine], seed=trial, rho=0.4, eta=1.0, ties=ties, steps=20):
            occupied = engine.occupied
            td = engine.td_value[occupied].numpy()
            reward = engine.reward_value[occupied].numpy()
            assert engine.td_ranks_by_slot(cap)[occupied].tolist() == rankdata(-td, method="min").tolist()
            assert engine.rank_r[occupied].tolist() == rankdata(-reward, method="min").tolist()
            keys = engine.td.composite(engine.n)
            assert bool((keys[1:] > keys[:-1]).all()), (trial, step)


@needs_kernel
@pytest.mark.parametrize(
    "rho,eta,limit", [(0.4, 1.0, 10), (0.0, 1.0, 0), (1.0, 0.0, 2), (0.7, 0.5, 2**31 - 1), (0.25, 2.0, 1)]
)
@pytest.mark.parametrize("ties", [False, True], ids=["continuous", "ties"])
def test_native_engine_equals_torch_bit_for_bit(rho, eta, limit, ties):
    """The C engine and the PyTorch code hold the same bits (orders, base, P_C, block sums, CDF,
    counts, ranks) after every step of random histories, and draw and forget identically."""
    for trial in range(8):
        cap = int(torch.randint(1, 400, (1,), generator=torch.Generator().manual_seed(100 + trial)))
        engines = [OrderEngine(cap, rho=rho, eta=eta, limit=limit, native=native) for native in (True, False)]
        assert engines[0].native and not engines[1].native
        for where in _history(engines, seed=trial, rho=rho, eta=eta, ties=ties):
            _assert_same_state(*engines, (trial, *where))


@needs_kernel
def test_the_portable_build_equals_torch_too():
    """The build without -mavx2 (any x86-64 or other CPU) gives the same bits as well."""
    lib = build_library(order._SOURCE, "native_order", FLAGS)
    for name, (argtypes, restype) in order._SIGNATURES.items():
        getattr(lib, name).argtypes, getattr(lib, name).restype = argtypes, restype
    engines = [OrderEngine(300, rho=0.4, eta=1.0, limit=10, native=native) for native in (True, False)]
    engines[0]._lib = lib
    for where in _history(engines, seed=7, rho=0.4, eta=1.0, ties=False):
        _assert_same_state(*engines, where)


@needs_kernel
def test_prepare_td_checks_like_torch():
    """|priority| + ε and the update checks (index range, NaN/inf, empty slots) agree."""
    engines = [OrderEngine(10, rho=0.4, eta=1.0, limit=10, native=native) for native in (True, False)]
    for e in engines:
        e.write(torch.arange(6), torch.zeros(6), torch.ones(6))
    eps32 = float(torch.tensor(1e-4, dtype=torch.float32))
    cases = [
        (torch.tensor([3, 0, 5]), torch.tensor([-0.5, 2.0, -0.0])),
        (torch.tensor([-1, 4, 9]), torch.tensor([1.0, float("nan"), 3.0])),
        (torch.tensor([7, 2, 12]), torch.tensor([1.0, float("inf"), 3.0])),
    ]
    for index, priority in cases:
        (v0, c0), (v1, c1) = (e.prepare_td(index, priority, eps32) for e in engines)
        assert c0 == c1
        assert torch.equal(_bits(v0), _bits(v1))
    assert engines[0].prepare_td(*cases[0], eps32)[1] == (0, 5, False, -1)
    assert engines[0].prepare_td(*cases[2], eps32)[1] == (2, 12, True, 7)


def _sampler_run(monkeypatch, native: bool):
    """Draws, weights and probabilities of a sampler through a buffer history with evictions."""
    if not native:
        monkeypatch.setenv("UAVSWARM_NATIVE", "0")
    sampler = RewardTDPrioritizedSampler(60, psi=3, beta=0.5)
    monkeypatch.delenv("UAVSWARM_NATIVE", raising=False)
    assert sampler.native == native
    rb = ReplayBuffer(storage=LazyTensorStorage(60), sampler=sampler, writer=ForgettingWriter(sampler),
                      batch_size=16, generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(1)
    out = []
    for step in range(40):
        if step % 4 == 0:
            rb.extend(TensorDict({"reward": torch.randint(-2, 3, (11,), generator=g).float()}, [11]))
        _, info = rb.sample(return_info=True)
        rb.update_priority(info["index"], torch.rand(16, generator=g).round(decimals=1))
        out.append((info["index"], info["priority_weight"], sampler.probabilities()))
    return out


@needs_kernel
def test_sampler_draws_the_same_with_and_without_the_kernel(monkeypatch):
    """UAVSWARM_NATIVE=0 switches the sampler to PyTorch; indices, importance weights and
    probabilities are bitwise those of the C engine along the same history."""
    with_kernel = _sampler_run(monkeypatch, native=True)
    without = _sampler_run(monkeypatch, native=False)
    for step, (a, b) in enumerate(zip(with_kernel, without)):
        for x, y in zip(a, b):
            assert torch.equal(_bits(x), _bits(y)), step


def test_sampler_ranks_equal_full_resort_through_a_buffer_history():
    """Through a real buffer (writes with evictions, draws, TD updates with duplicate indices),
    the sampler's TD and reward ranks always equal a re-sort of its stored priorities."""
    n = 60
    sampler = RewardTDPrioritizedSampler(n, psi=3)
    rb = ReplayBuffer(storage=LazyTensorStorage(n), sampler=sampler, writer=ForgettingWriter(sampler),
                      batch_size=16, generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(1)
    for step in range(60):
        if step % 4 == 0:
            reward = torch.randint(-2, 3, (11,), generator=g).float()  # many reward ties
            rb.extend(TensorDict({"reward": reward}, [11]))
        _, info = rb.sample(return_info=True)
        rb.update_priority(info["index"], torch.rand(16, generator=g).round(decimals=1))
        p = sampler.priorities()
        r = sampler.ranks()
        assert r["rank_td"].tolist() == rankdata(-p["td"].numpy(), method="min").tolist()
        assert r["rank_reward"].tolist() == rankdata(-p["reward"].numpy(), method="min").tolist()
        total = sampler.probabilities().sum().item()
        all_forgotten = bool((sampler.ranks()["count"] > 3).all())
        assert np.isclose(total, 0.0 if all_forgotten else 1.0)  # reset happens at the next draw


def test_engine_pickles_and_finds_its_kernel_again():
    """A pickled sampler (its engine's library handle is dropped) unpickles and goes on drawing."""
    import pickle

    rb = ReplayBuffer(storage=LazyTensorStorage(20), sampler=RewardTDPrioritizedSampler(20), batch_size=4,
                      generator=torch.Generator().manual_seed(0))
    rb.extend(TensorDict({"reward": torch.arange(20.0)}, [20]))
    rb.sample()
    sampler = pickle.loads(pickle.dumps(rb.sampler))
    assert sampler.native == rb.sampler.native
    assert torch.equal(sampler.probabilities(), rb.sampler.probabilities())
    assert rb.sampler._engine.__getstate__()["_lib"] is None  # nothing of ctypes is pickled


def test_falls_back_to_torch_with_one_warning_when_the_build_fails(tmp_path):
    """Without a working compiler the sampler runs its PyTorch code, after one RuntimeWarning."""
    code = (
        "import warnings, torch\n"
        "from tensordict import TensorDict\n"
        "from torchrl.data import LazyTensorStorage, ReplayBuffer\n"
        "from uavswarm.replay import RewardTDPrioritizedSampler\n"
        "import uavswarm.replay._order as order\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    samplers = [RewardTDPrioritizedSampler(8) for _ in range(2)]\n"
        "rb = ReplayBuffer(storage=LazyTensorStorage(8), sampler=samplers[0], batch_size=4)\n"
        "rb.extend(TensorDict({'reward': torch.arange(8.0)}, [8]))\n"
        "rb.update_priority(rb.sample(return_info=True)[1]['index'], torch.rand(4))\n"
        "assert abs(samplers[0].probabilities().sum().item() - 1) < 1e-6\n"
        "assert [str(x.message) for x in w if 'replay-sampler kernel' in str(x.message)].__len__() == 1, w\n"
        "assert not samplers[0].native and 'failed' in order.native_build_error()\n"
        "print('ok')\n"
    )
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path), "CC": shutil.which("false") or "false"}
    env.pop("UAVSWARM_NATIVE", None)
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip().splitlines()[-1] == "ok", done.stderr[-2000:]


@needs_kernel
def test_fast_update_path_survives_a_stale_search_index():
    """The C update of the batch just drawn trusts neither the draw's positions nor its search
    index without checking: after the order's tail changed behind its back, both engines still
    hold the same bits (and the exact ranks)."""
    n = 500
    engines = [OrderEngine(n, rho=0.4, eta=1.0, limit=10**6, native=native) for native in (True, False)]
    g = torch.Generator().manual_seed(3)
    td = torch.rand(n, generator=g) + 1.0
    td[-100:] = torch.rand(100, generator=g) * 1e-3  # the 100 smallest: the order's tail
    for e in engines:
        e.write(torch.arange(n), torch.randn(n, generator=torch.Generator().manual_seed(4)), td)
        e.distribution()
    u = torch.rand(64, dtype=torch.float64, generator=g) * engines[0].total * 0.5  # the head's items
    draws = [e.draw(u) for e in engines]
    tail, tail_td = torch.arange(n - 100, n), torch.rand(100, generator=g) * 1e-3
    for e in engines:  # the tail moves without a distribution pass: the search index is stale there
        e.update_td(tail, tail_td, distribution=False)
    new = torch.rand(64, generator=g) * 1e-3  # the drawn items go to the tail
    for e, (_, slot) in zip(engines, draws):
        e.update_td(slot, new)
    _assert_same_state(*engines, "after the stale index")
    occupied = engines[0].occupied
    ranks = engines[0].td_ranks_by_slot(n)[occupied].tolist()
    assert ranks == rankdata(-engines[0].td_value[occupied].numpy(), method="min").tolist()
