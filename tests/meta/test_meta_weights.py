"""Tests of uavswarm.meta.weights: eq. 20, the Adam-like step, positivity, uniform mode, restore."""

import doctest
import io
import math

import pytest
import torch

import uavswarm.meta.config
import uavswarm.meta.functional
import uavswarm.meta.trainer
import uavswarm.meta.weights
from uavswarm.config import ConfigError
from uavswarm.meta import MetaTrainerConfig, MetaWeights, MetaWeightsConfig, weight_gradient


def _eq19(w, losses):
    return (w / w.sum() * losses).sum()


@pytest.mark.parametrize("K", [1, 2, 5])
def test_eq20_equals_autograd_of_eq19(K):
    """Eq. 20's g_k is exactly ∂(Σ_i W_i L_i)/∂w_k with W = w/Σw (autograd, float64)."""
    gen = torch.Generator().manual_seed(K)
    w = (torch.rand(K, generator=gen, dtype=torch.float64) + 0.1).requires_grad_(True)
    losses = torch.randn(K, generator=gen, dtype=torch.float64) * 3
    (expected,) = torch.autograd.grad(_eq19(w, losses), w)
    got = weight_gradient(w.detach(), losses)
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)
    mw = MetaWeights(K)
    mw.load_state_dict({**mw.state_dict(), "weights": w.detach()})
    torch.testing.assert_close(mw.gradient(losses), expected, rtol=1e-12, atol=1e-12)


def test_eq20_literal_double_sum_and_scale_invariance():
    """g_k = Σ_i w_i (L_k − L_i)/(Σw)^2 term by term; Σ_k w_k g_k = 0 (eq. 19 is scale-free)."""
    w = [0.5, 1.5, 2.0]
    L = [1.0, -2.0, 4.0]
    S = sum(w)
    literal = [sum(w[i] * (L[k] - L[i]) for i in range(3)) / S**2 for k in range(3)]
    g = weight_gradient(torch.tensor(w, dtype=torch.float64), torch.tensor(L, dtype=torch.float64))
    assert g.tolist() == pytest.approx(literal, rel=1e-12)
    assert float((torch.tensor(w, dtype=torch.float64) * g).sum()) == pytest.approx(0.0, abs=1e-12)
    # The worse-than-average task gets a positive gradient: its weight will go down.
    assert g[2] > 0 and g[1] < 0


def _reference_steps(losses_seq, lr, b1, b2, eps, init, floor, K):
    """Adam-like update of Algorithm 1 with (1 − β^t) bias correction, in plain Python floats."""
    w, m, v = [init] * K, [0.0] * K, [0.0] * K
    out = []
    for t, losses in enumerate(losses_seq, start=1):
        S = sum(w)
        g = [sum(w[i] * (losses[k] - losses[i]) for i in range(K)) / S**2 for k in range(K)]
        for k in range(K):
            m[k] = b1 * m[k] + (1 - b1) * g[k]
            v[k] = b2 * v[k] + (1 - b2) * g[k] ** 2
            m_hat = m[k] / (1 - b1**t)
            v_hat = v[k] / (1 - b2**t)
            w[k] = max(w[k] - lr * m_hat / (math.sqrt(v_hat) + eps), floor)
        out.append((list(w), list(m), list(v)))
    return out


def test_step_matches_independent_reference_with_bias_correction():
    """Several steps match a Python-float reference of m, v, (1−β^t)-corrected step, and torch Adam."""
    K, lr = 3, 0.05
    gen = torch.Generator().manual_seed(0)
    losses_seq = (torch.randn(8, K, generator=gen, dtype=torch.float64) + torch.tensor([0.0, 1.0, -1.0])).tolist()
    ref = _reference_steps(losses_seq, lr, 0.9, 0.999, 1e-8, 1.0, 1e-3, K)
    mw = MetaWeights(K, lr=lr, init=1.0, min_weight=1e-3)
    # torch.optim.Adam on the raw weights, fed eq. 20 as the gradient: a second, independent reference.
    w_adam = torch.ones(K, dtype=torch.float64, requires_grad=True)
    adam = torch.optim.Adam([w_adam], lr=lr, betas=(0.9, 0.999), eps=1e-8)
    for t, (losses, (w_ref, m_ref, v_ref)) in enumerate(zip(losses_seq, ref), start=1):
        W = mw.step(torch.tensor(losses, dtype=torch.float64))
        assert mw.step_count == t
        assert mw.weights.tolist() == pytest.approx(w_ref, rel=1e-12, abs=1e-15)
        m, v = mw.moments
        assert m.tolist() == pytest.approx(m_ref, rel=1e-12, abs=1e-15)
        assert v.tolist() == pytest.approx(v_ref, rel=1e-12, abs=1e-18)
        assert W.tolist() == pytest.approx([x / sum(w_ref) for x in w_ref], rel=1e-12)
        w_adam.grad = weight_gradient(w_adam.detach(), torch.tensor(losses, dtype=torch.float64))
        adam.step()
        torch.testing.assert_close(mw.weights, w_adam.detach(), rtol=1e-10, atol=1e-12)


def test_bias_correction_is_standard_not_the_papers_one_minus_beta():
    """From step 2 on, (1 − β^t) and the paper's literal (1 − β) give different weights; we follow Adam."""
    K, lr = 2, 0.05
    losses_seq = [[2.0, 1.0], [1.5, 1.0], [3.0, 0.0]]
    mw = MetaWeights(K, lr=lr, init=1.0, min_weight=1e-3)
    for losses in losses_seq:
        mw.step(torch.tensor(losses))
    standard = _reference_steps(losses_seq, lr, 0.9, 0.999, 1e-8, 1.0, 1e-3, K)[-1][0]
    # The paper's text, literally: m̂ = m/(1−β1), v̂ = v/(1−β2).
    w, m, v = [1.0, 1.0], [0.0, 0.0], [0.0, 0.0]
    for losses in losses_seq:
        g = weight_gradient(torch.tensor(w, dtype=torch.float64), torch.tensor(losses, dtype=torch.float64)).tolist()
        for k in range(K):
            m[k] = 0.9 * m[k] + 0.1 * g[k]
            v[k] = 0.999 * v[k] + 0.001 * g[k] ** 2
            w[k] -= lr * (m[k] / 0.1) / (math.sqrt(v[k] / 0.001) + 1e-8)
    assert mw.weights.tolist() == pytest.approx(standard, rel=1e-12)
    assert abs(mw.weights[0].item() - w[0]) > 1e-3


def test_weights_stay_positive_and_mass_moves_to_lower_loss_task():
    """With a persistently worse task and a large lr, w never drops below min_weight and W sums to 1."""
    mw = MetaWeights(3, lr=0.3, init=1.0, min_weight=1e-2)
    for step in range(50):
        W = mw.step(torch.tensor([5.0, 1.0, 2.0]))
        w = mw.weights
        assert (w >= 1e-2).all() and (w > 0).all()
        assert float(W.sum()) == pytest.approx(1.0, abs=1e-12)
        if step == 1:
            assert W[1] > W[2] > W[0]  # ordered by loss, lowest loss heaviest
    # Every task above the weighted mean loses weight until the floor binds: only the best is left.
    assert mw.weights[0].item() == pytest.approx(1e-2) and mw.weights[2].item() == pytest.approx(1e-2)
    assert W[1] > 0.99


def test_default_weighting_leaves_the_middle_band_within_the_default_run_when_losses_differ():
    """With the default init/lr, a task whose loss is above the other's by 0.01 (the per-step
    spread of the MADDPG query losses measured on train-1 and train-2), under noise of half
    that, loses weight: W leaves [0.4, 0.6] within the 20 meta steps of the default example run
    (5 iterations x 4 meta steps). Reset every iteration (the weights restarting every 4 steps)
    or started at init = 1, it would not."""
    gen = torch.Generator().manual_seed(0)
    noise = 0.005 * torch.randn(20, 2, generator=gen, dtype=torch.float64)
    losses = noise + torch.tensor([0.01, 0.0], dtype=torch.float64)  # task 0 worse
    mw = MetaWeights(2)
    W = torch.stack([mw.step(l) for l in losses])
    assert mw.step_count == 20
    assert W[-1, 0] < 0.2 and W[-1, 1] > 0.8
    assert (W[1:, 0] < 0.5).all()  # from the second step on, task 0 stays below its uniform share

    def band(make, reset_every=None):
        mw, out = make(), []
        for t, l in enumerate(losses):
            if reset_every and t % reset_every == 0:
                mw = make()
            out.append(mw.step(l)[0].item())
        return min(out), max(out)

    lo, hi = band(lambda: MetaWeights(2), reset_every=4)
    assert 0.4 < lo and hi < 0.6
    lo, hi = band(lambda: MetaWeights(2, init=1.0))
    assert 0.4 < lo and hi < 0.6


def test_weights_are_keyed_to_their_tasks():
    """keys name the K tasks in the state dict; loading the weights of other tasks is refused."""
    a = MetaWeights(2, keys=["train-1", "train-2"])
    a.step(torch.tensor([1.0, 0.0]))
    assert a.state_dict()["keys"] == ["train-1", "train-2"]
    b = MetaWeights(2, keys=["train-1", "train-2"])
    b.load_state_dict(a.state_dict())
    assert torch.equal(b.weights, a.weights) and b.step_count == 1
    with pytest.raises(ValueError, match=r"weights of tasks \['train-1', 'train-2'\], not of \['train-2', 'train-1'\]"):
        MetaWeights(2, keys=["train-2", "train-1"]).load_state_dict(a.state_dict())
    MetaWeights(2).load_state_dict(a.state_dict())  # anonymous slots accept any
    with pytest.raises(ValueError, match="must name each of the 2 tasks once"):
        MetaWeights(2, keys=["train-1", "train-1"])


def test_uniform_mode_never_changes():
    """uniform=True (MAML): after any number of steps w = init, W = 1/K, moments zero, t = 0."""
    mw = MetaWeights(4, uniform=True, lr=0.5, init=1.0)
    for i in range(5):
        W = mw.step(torch.tensor([float(i), 0.0, 3.0, -1.0]))
        assert W.tolist() == [0.25] * 4
    assert mw.weights.tolist() == [1.0] * 4
    assert mw.step_count == 0
    assert all(torch.count_nonzero(t) == 0 for t in mw.moments)


def test_state_dict_round_trip_is_exact_and_next_step_identical():
    """Saving after some steps and loading into a fresh instance restores w, m, v, t; next steps match bit for bit."""
    gen = torch.Generator().manual_seed(1)
    seq = [torch.randn(3, generator=gen) for _ in range(6)]
    a = MetaWeights(3, lr=0.02)
    for losses in seq[:3]:
        a.step(losses)
    saved = a.state_dict()
    buf = io.BytesIO()
    torch.save(saved, buf)
    buf.seek(0)
    b = MetaWeights(3, lr=0.02)
    b.load_state_dict(torch.load(buf))
    for key in ("weights", "exp_avg", "exp_avg_sq"):
        assert torch.equal(b.state_dict()[key], a.state_dict()[key])
    assert b.step_count == a.step_count == 3
    for losses in seq[3:]:
        assert torch.equal(a.step(losses), b.step(losses))
    assert torch.equal(a.weights, b.weights)
    # The saved dict was a copy: later steps of `a` did not change it.
    assert saved["step"] == 3 and not torch.equal(saved["weights"], a.weights)


def test_bad_inputs_raise_clear_errors():
    """Wrong loss shapes, non-finite losses and mismatched state dicts raise one-line errors naming the problem."""
    mw = MetaWeights(3)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        mw.step(torch.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        mw.step(torch.tensor([0.0, float("nan"), 1.0]))
    with pytest.raises(ValueError, match="num_weights=0"):
        MetaWeights(0)
    with pytest.raises(ValueError, match=r"state_dict\['weights'\] has shape \(2,\)"):
        mw.load_state_dict(MetaWeights(2).state_dict())
    with pytest.raises(KeyError, match="exp_avg"):
        mw.load_state_dict({"weights": torch.ones(3), "step": 0})


@pytest.mark.parametrize(
    "cls, kwargs, key",
    [
        (MetaWeightsConfig, {"lr": -0.1}, "lr=-0.1"),
        (MetaWeightsConfig, {"beta1": 1.0}, "beta1=1.0"),
        (MetaWeightsConfig, {"beta2": -0.5}, "beta2=-0.5"),
        (MetaWeightsConfig, {"eps": 0.0}, "eps=0.0"),
        (MetaWeightsConfig, {"min_weight": 0.0}, "min_weight=0.0"),
        (MetaWeightsConfig, {"init": 1e-4}, "init=0.0001"),
        (MetaWeightsConfig, {"lr": "fast"}, "lr='fast'"),
        (MetaTrainerConfig, {"num_tasks": 0}, "num_tasks=0"),
        (MetaTrainerConfig, {"inner_steps": -1}, "inner_steps=-1"),
        (MetaTrainerConfig, {"inner_lr": -1e-3}, "inner_lr=-0.001"),
        (MetaTrainerConfig, {"inner_lr": {"actor": -1.0}}, "inner_lr.actor=-1.0"),
        (MetaTrainerConfig, {"meta_lr": 0.0}, "meta_lr=0.0"),
        (MetaTrainerConfig, {"meta_optimizer": "rmsprop"}, "meta_optimizer='rmsprop'"),
        (MetaTrainerConfig, {"weighting": "softmax"}, "weighting='softmax'"),
        (MetaTrainerConfig, {"max_grad_norm": -1.0}, "max_grad_norm=-1.0"),
    ],
)
def test_bad_config_values_raise_one_line_errors(cls, kwargs, key):
    """Every out-of-range or mistyped config value raises ConfigError with one line naming the key and value."""
    with pytest.raises(ConfigError) as err:
        cls(**kwargs)
    message = str(err.value)
    assert key in message and "\n" not in message


def test_unknown_config_keys_are_rejected():
    """An unknown key (in a recipe table, nested under `weights`, or as an override) fails before any work."""
    with pytest.raises(ConfigError, match="unknown key 'beta3'"):
        MetaTrainerConfig.from_dict({"weights": {"beta3": 0.9}})
    with pytest.raises(ConfigError, match="unknown key 'lr'"):
        MetaTrainerConfig.from_dict({"lr": 0.1})
    with pytest.raises(ConfigError, match="unknown key 'momentum'"):
        MetaWeights(2, momentum=0.9)


@pytest.mark.parametrize(
    "module",
    [uavswarm.meta.config, uavswarm.meta.weights, uavswarm.meta.functional, uavswarm.meta.trainer],
)
def test_docstring_examples_run(module):
    """The Examples blocks of the public API are correct (run as doctests)."""
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS, extraglobs={"torch": torch})
    assert result.attempted > 0 and result.failed == 0
