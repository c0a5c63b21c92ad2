"""refresh_every = k: TD updates reach the distribution at most k - 1 update calls late (the
documented, bounded staleness of the fast mode); forgetting and writes stay exact."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict


@pytest.mark.parametrize("k", [2, 4])
def test_td_updates_are_applied_within_k_calls(k, rng, eq25, buffer_factory):
    """Between refreshes draws follow eq. 25 of the priorities at the last refresh; the k-th
    update_priority call makes the next draw exact again."""
    n = 40
    reward, td_abs = rng.normal(size=n), rng.exponential(size=n)
    rb, sampler = buffer_factory(reward, td_abs, refresh_every=k, psi=np.inf)
    sampler.refresh()
    current = td_abs.copy()
    at_refresh = current.copy()
    for call in range(1, 3 * k + 1):
        slots = rng.choice(n, size=8, replace=False)
        current[slots] = rng.exponential(size=8)
        rb.update_priority(torch.as_tensor(slots), torch.as_tensor(current[slots], dtype=torch.float32))
        if call % k == 0:
            at_refresh = current.copy()
        np.testing.assert_allclose(sampler.probabilities().numpy(), eq25(at_refresh, reward), rtol=1e-5)
        rb.sample()  # draws do not refresh early


def test_forgetting_is_exact_while_td_is_stale(rng, buffer_factory):
    """Even with TD updates held back, an item past ψ is never drawn again."""
    n = 30
    rb, sampler = buffer_factory(rng.normal(size=n), rng.exponential(size=n), refresh_every=10, psi=1,
                                 batch_size=10)
    counts = np.zeros(n, dtype=int)
    for _ in range(5):
        forgotten = counts > 1
        if forgotten.all():
            break
        _, info = rb.sample(return_info=True)
        assert not forgotten[info["index"].numpy()].any()
        np.add.at(counts, info["index"].numpy(), 1)
        rb.update_priority(info["index"], torch.rand(10))
    assert sampler._pending_td  # some TD updates were still held back


def test_a_write_applies_pending_td_updates_first(rng, buffer_factory, eq25):
    """Writes refresh at once: the new items get the max of the *updated* TD priorities."""
    n = 10
    reward = rng.normal(size=n)
    rb, sampler = buffer_factory(reward, np.ones(n), refresh_every=100, psi=np.inf)
    rb.update_priority(torch.tensor([3]), torch.tensor([50.0]))
    rb.extend(TensorDict({"observation": torch.zeros(1, 1), "reward": torch.zeros(1)}, [1]))
    sampler.probabilities(rb.storage)
    assert sampler.priorities()["td"][3].item() == pytest.approx(50.0 + 1e-4)
    assert sampler.priorities()["td"][0].item() == pytest.approx(50.0 + 1e-4)  # slot 0 rewritten


def _stale_reference(rb, sampler, reward, td_at_refresh, eq25, psi):
    """p' of the next draw: eq. 25 of the refresh's TD priorities, eq. 26 of the current counts."""
    counts = sampler.ranks()["count"].numpy()
    return eq25(td_at_refresh, reward, counts=counts, psi=psi), counts


def test_stale_draws_are_eq25_of_the_refresh_with_exact_forgetting(rng, eq25, buffer_factory):
    """Between refreshes, batches are i.i.d. from eq. 25 of the priorities at the last refresh,
    restricted to the items not yet past ψ *now* (items forgotten since the refresh have mass 0
    at once): a chi-square over 40 batches against the per-batch reference."""
    n, batch, psi = 120, 64, 30
    reward, td_abs = rng.normal(size=n).round(1), rng.exponential(size=n)
    rb, sampler = buffer_factory(reward, td_abs, refresh_every=10_000, psi=psi, batch_size=batch, beta=0.5)
    sampler.refresh()
    observed, expected = np.zeros(n), np.zeros(n)
    forgotten_since_refresh = 0
    for _ in range(40):
        p_ref, counts = _stale_reference(rb, sampler, reward, td_abs, eq25, psi)
        np.testing.assert_allclose(sampler.probabilities().numpy(), p_ref, rtol=1e-5, atol=1e-12)
        _, info = rb.sample(return_info=True)
        index = info["index"].numpy()
        assert (counts[index] <= psi).all()  # never an item already past ψ
        np.add.at(observed, index, 1)
        expected += batch * p_ref
        # The weights: (p_i / min over sampleable p_j)^-β of the same (stale) distribution.
        live = counts <= psi
        w_ref = (p_ref[index] / p_ref[live].min()) ** -0.5
        np.testing.assert_allclose(info["priority_weight"].numpy(), w_ref, rtol=1e-4)
        # TD updates arrive but must not change the draws before the next refresh.
        rb.update_priority(info["index"], torch.rand(batch))
        forgotten_since_refresh = int((sampler.ranks()["count"] > psi).sum())
    assert forgotten_since_refresh > 10  # forgetting between refreshes really was exercised
    keep = expected > 0
    assert observed[~keep].sum() == 0
    chi2 = ((observed[keep] - expected[keep]) ** 2 / expected[keep]).sum()
    dof = keep.sum() - 1
    assert chi2 < dof + 5 * np.sqrt(2 * dof), (chi2, dof)  # ~5 sigma of a chi-square(dof)


@pytest.mark.parametrize("rule", ["reset", "raise"])
def test_all_forgotten_rule_is_exact_in_stale_mode(rule, rng, buffer_factory):
    """psi=0: every drawn item is forgotten at once, between refreshes;
    once none is left, 'reset' starts a new round and 'raise' raises, never a forgotten item."""
    n = 12
    rb, sampler = buffer_factory(rng.normal(size=n), rng.exponential(size=n), refresh_every=50, psi=0,
                                 batch_size=3, when_all_forgotten=rule)
    seen = np.zeros(n, dtype=int)
    raised = False
    for step in range(12):
        before = sampler.ranks()["count"].numpy().copy()
        try:
            _, info = rb.sample(return_info=True)
        except RuntimeError as err:
            assert rule == "raise" and "forgotten" in str(err)
            assert (before > 0).all()  # only when really every item is forgotten
            raised = True
            break
        index = info["index"].numpy()
        if (before > 0).all():  # a new round: every count was reset first
            assert rule == "reset"
            before[:] = 0
        assert (before[index] == 0).all()
        np.add.at(seen, index, 1)
        rb.update_priority(info["index"], torch.rand(3))
    assert raised == (rule == "raise")


def test_stale_checkpoint_restores_the_same_draws(rng, buffer_factory):
    """A checkpoint taken between refreshes, with items forgotten since the refresh, continues
    with exactly the same draws and weights."""
    n = 40
    rb, sampler = buffer_factory(rng.normal(size=n), rng.exponential(size=n), refresh_every=7, psi=1,
                                 batch_size=8, beta=0.4)
    for _ in range(5):
        _, info = rb.sample(return_info=True)
        rb.update_priority(info["index"], torch.rand(8))
    assert sampler._pending_td
    state = sampler.state_dict()
    gen_state = rb._rng.get_state()
    restored_rb, restored = buffer_factory(rng.normal(size=n), np.ones(n), refresh_every=7, psi=1, batch_size=8,
                                           beta=0.4)
    restored_rb.storage.load_state_dict(rb.storage.state_dict())
    restored.load_state_dict(state)
    restored_rb._rng.set_state(gen_state)
    for _ in range(9):
        _, a = rb.sample(return_info=True)
        _, b = restored_rb.sample(return_info=True)
        assert torch.equal(a["index"], b["index"]) and torch.equal(a["priority_weight"], b["priority_weight"])
        td = torch.rand(8)
        rb.update_priority(a["index"], td)
        restored_rb.update_priority(b["index"], td)


def test_state_fits_the_memory_budget():
    """Both modes hold the same state: at most 64 bytes per slot at the paper's capacity."""
    from uavswarm.replay import RewardTDPrioritizedSampler

    for k in (1, 16):
        assert RewardTDPrioritizedSampler(100_000, refresh_every=k).nbytes_per_slot() <= 64
