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
