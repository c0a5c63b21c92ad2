"""Eq. 21–25: the sampler's distribution, its empirical frequencies, its limits and its ties."""

import numpy as np
import pytest
import torch
from scipy.stats import chisquare

from uavswarm.replay import RewardTDPrioritizedSampler
from uavswarm.replay._order import native_available


@pytest.mark.parametrize("rho,eta", [(0.4, 1.0), (0.0, 1.0), (1.0, 1.0), (0.7, 0.5), (0.4, 2.0), (0.25, 0.0)])
def test_probabilities_equal_eq25(rho, eta, rng, eq25, buffer_factory):
    """probabilities() is eq. 25 of the stored |δ| and rewards, for the paper's and extreme ρ, η."""
    n = 300
    reward = rng.normal(size=n).round(1)  # rounded: many reward ties
    td_abs = rng.exponential(size=n)
    td_abs[:20] = td_abs[20]  # and some TD ties
    _, sampler = buffer_factory(reward, td_abs, rho=rho, eta=eta, psi=np.inf)
    expected = eq25(td_abs, reward, rho=rho, eta=eta)
    got = sampler.probabilities().numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-12)


@pytest.mark.parametrize("engine", ["C", "PyTorch"])
def test_empirical_frequencies_match_eq25_chi_square(engine, rng, eq25, buffer_factory, monkeypatch):
    """200k seeded draws through ReplayBuffer.sample are distributed as eq. 25 (chi-square), with
    the C engine and with the PyTorch one (UAVSWARM_NATIVE=0)."""
    if engine == "PyTorch":
        monkeypatch.setenv("UAVSWARM_NATIVE", "0")
    elif not native_available():
        pytest.skip("the C engine is not built here")
    n = 40
    reward = rng.normal(size=n)
    td_abs = rng.exponential(size=n)
    rb, sampler = buffer_factory(reward, td_abs, psi=np.inf, batch_size=1000, seed=3)
    assert sampler.native == (engine == "C")
    counts = np.zeros(n)
    for _ in range(200):
        _, info = rb.sample(return_info=True)
        counts += np.bincount(info["index"].numpy(), minlength=n)
    expected = eq25(td_abs, reward) * counts.sum()
    assert chisquare(counts, expected).pvalue > 1e-3
    # The test has power: the same counts reject a near miss (ρ = 0.5 instead of 0.4).
    wrong = eq25(td_abs, reward, rho=0.5) * counts.sum()
    assert chisquare(counts, wrong).pvalue < 1e-6


def test_rho_zero_ranks_by_td_only_and_rho_one_by_reward_only(rng, eq25, buffer_factory):
    """ρ = 0: rewards do not matter; ρ = 1: TD errors do not matter (paper, below eq. 23)."""
    n = 50
    reward, td_abs = rng.normal(size=n), rng.exponential(size=n)
    _, s0 = buffer_factory(reward, td_abs, rho=0.0, psi=np.inf)
    _, s0_shuffled_reward = buffer_factory(rng.permutation(reward), td_abs, rho=0.0, psi=np.inf)
    torch.testing.assert_close(s0.probabilities(), s0_shuffled_reward.probabilities())
    p_td = 1.0 / s0.ranks()["rank_td"].double()
    torch.testing.assert_close(s0.probabilities(), p_td / p_td.sum())

    _, s1 = buffer_factory(reward, td_abs, rho=1.0, psi=np.inf)
    _, s1_shuffled_td = buffer_factory(reward, rng.permutation(td_abs), rho=1.0, psi=np.inf)
    torch.testing.assert_close(s1.probabilities(), s1_shuffled_td.probabilities())
    np.testing.assert_allclose(s1.probabilities().numpy(), eq25(np.zeros(n), reward, rho=1.0), rtol=1e-6)


def test_eta_zero_is_uniform_over_unforgotten(rng, buffer_factory):
    """η = 0 gives uniform sampling (paper, below eq. 24), also after some items are forgotten."""
    n = 30
    rb, sampler = buffer_factory(rng.normal(size=n), rng.exponential(size=n), eta=0.0, psi=0, batch_size=5)
    torch.testing.assert_close(sampler.probabilities(), torch.full((n,), 1.0 / n, dtype=torch.float64))
    _, info = rb.sample(return_info=True)  # psi=0: every drawn item is forgotten at once
    drawn = info["index"].unique()
    p = sampler.probabilities()
    assert torch.all(p[drawn] == 0)
    rest = torch.ones(n, dtype=torch.bool)
    rest[drawn] = False
    torch.testing.assert_close(p[rest], torch.full((int(rest.sum()),), 1.0 / int(rest.sum()), dtype=torch.float64))


def test_ties_share_the_smallest_rank_and_slot_order_does_not_matter(rng, buffer_factory):
    """Equal priorities get equal rank and probability; the per-item distribution is the same
    whatever the slots the items are stored in (deterministic, order-free tie-breaking)."""
    reward = np.array([1.0, 3.0, 1.0, 2.0, 3.0, 1.0])
    td_abs = np.array([0.5, 0.5, 0.5, 0.1, 0.9, 0.1])
    _, sampler = buffer_factory(reward, td_abs, psi=np.inf)
    ranks = sampler.ranks()
    assert ranks["rank_reward"].tolist() == [4, 1, 4, 3, 1, 4]
    assert ranks["rank_td"].tolist() == [2, 2, 2, 5, 1, 5]
    p = sampler.probabilities()
    assert p[0] == p[2]  # same reward, same TD
    perm = rng.permutation(len(reward))
    _, permuted = buffer_factory(reward[perm], td_abs[perm], psi=np.inf)
    torch.testing.assert_close(permuted.probabilities(), p[torch.as_tensor(perm)], rtol=0, atol=0)


def test_same_seed_same_samples(rng, buffer_factory):
    """Two buffers built the same way with the same generator seed draw the same indices."""
    reward, td_abs = rng.normal(size=100), rng.exponential(size=100)
    rb_a, _ = buffer_factory(reward, td_abs, seed=7, psi=3)
    rb_b, _ = buffer_factory(reward, td_abs, seed=7, psi=3)
    for _ in range(20):
        _, info_a = rb_a.sample(return_info=True)
        _, info_b = rb_b.sample(return_info=True)
        assert torch.equal(info_a["index"], info_b["index"])


def test_new_items_enter_with_the_maximum_td_priority(make_td):
    """Default TD priority: an empty buffer gives 1 + ε; later items get the current max P_T."""
    sampler = RewardTDPrioritizedSampler(10, eps=1e-4)
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    rb = ReplayBuffer(storage=LazyTensorStorage(10), sampler=sampler, batch_size=2)
    rb.extend(make_td(torch.zeros(4)))
    torch.testing.assert_close(sampler.probabilities(rb.storage).sum().double(), torch.tensor(1.0, dtype=torch.float64))
    assert torch.allclose(sampler.priorities()["td"][:4], torch.tensor(1.0 + 1e-4))
    assert sampler.default_priority == pytest.approx(1.0)
    rb.update_priority(torch.arange(4), torch.tensor([0.5, 3.0, 0.2, 0.1]))
    assert sampler.default_priority == pytest.approx(3.0)
    rb.extend(make_td(torch.zeros(2)))
    sampler.probabilities(rb.storage)
    torch.testing.assert_close(sampler.priorities()["td"][4:6], torch.full((2,), 3.0 + 1e-4))
    assert sampler.ranks()["rank_td"][4:6].tolist() == [1, 1]  # tied with the old maximum


@pytest.mark.parametrize("beta", [0.0, 0.4, 1.0])
def test_importance_weights_follow_torchrl_per_formula(beta, rng, eq25, buffer_factory):
    """priority_weight = (p_i / min_j p_j)^-β over the sampleable items, as TorchRL's PER."""
    n = 60
    reward, td_abs = rng.normal(size=n), rng.exponential(size=n)
    rb, _ = buffer_factory(reward, td_abs, beta=beta, psi=np.inf, batch_size=64, eta=0.8)
    _, info = rb.sample(return_info=True)
    p = eq25(td_abs, reward, eta=0.8)
    expected = (p[info["index"].numpy()] / p.min()) ** (-beta)
    np.testing.assert_allclose(info["priority_weight"].numpy(), expected, rtol=1e-5)
    assert info["priority_weight"].max() <= 1.0 + 1e-6


def test_no_weights_without_beta(rng, buffer_factory):
    """beta=None (default): info has only the index, like a non-weighted sampler."""
    rb, _ = buffer_factory(rng.normal(size=10))
    _, info = rb.sample(return_info=True)
    assert set(info) == {"index"}
