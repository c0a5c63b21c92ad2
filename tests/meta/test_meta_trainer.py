"""Tests of uavswarm.meta.trainer.MetaTrainer: Algorithm 1, MAML equivalence, restore, end to end."""

import io
import math

import pytest
import torch
from torch import nn

from uavswarm.config import ConfigError
from uavswarm.meta import MetaTrainer, MetaWeights, adapt, functional_call, params_of, weighted_meta_loss

DT = torch.float64


def _linear_tasks(n, seed):
    """1-D linear regression tasks y = a x + b: (x_s, y_s, x_q, y_q)."""
    gen = torch.Generator().manual_seed(seed)
    tasks = []
    for _ in range(n):
        a, b = torch.rand(2, generator=gen, dtype=DT) * 4 - 2
        xs, xq = torch.randn(8, 1, generator=gen, dtype=DT), torch.randn(8, 1, generator=gen, dtype=DT)
        tasks.append((xs, a * xs + b, xq, a * xq + b))
    return tasks


def _mse_pair(net):
    def support(params, task):
        return (functional_call(net, params, task[0]) - task[1]).pow(2).mean()

    def query(params, task):
        return (functional_call(net, params, task[2]) - task[3]).pow(2).mean()

    return support, query


class SeededTaskSampler:
    """A stateful task sampler with its own RNG, as a recipe would write one."""

    def __init__(self, seed):
        self.gen = torch.Generator().manual_seed(seed)

    def __call__(self, K):
        return _linear_tasks(K, int(torch.randint(0, 2**31 - 1, (1,), generator=self.gen)))

    def state_dict(self):
        return {"rng": self.gen.get_state()}

    def load_state_dict(self, state):
        self.gen.set_state(state["rng"])


def test_uniform_weights_reproduce_hand_written_maml():
    """weighting='uniform' + SGD meta step = textbook MAML (mean of post-adaptation query losses), 3 iterations."""
    torch.manual_seed(0)
    net = nn.Linear(1, 1).to(DT)
    tasks = _linear_tasks(3, seed=5)
    alpha, beta = 0.1, 0.05
    # Hand-written MAML on raw tensors, no uavswarm code.
    w = net.weight.detach().clone().requires_grad_(True)
    b = net.bias.detach().clone().requires_grad_(True)
    support, query = _mse_pair(net)
    trainer = MetaTrainer(net, tasks, support, query, num_tasks=3, inner_lr=alpha, meta_lr=beta, weighting="uniform")
    for _ in range(3):
        losses = []
        for xs, ys, xq, yq in tasks:
            ls = (xs @ w.T + b - ys).pow(2).mean()
            gw, gb = torch.autograd.grad(ls, (w, b), create_graph=True)
            w2, b2 = w - alpha * gw, b - alpha * gb
            losses.append((xq @ w2.T + b2 - yq).pow(2).mean())
        meta = torch.stack(losses).mean()
        gw, gb = torch.autograd.grad(meta, (w, b))
        with torch.no_grad():
            w -= beta * gw
            b -= beta * gb
        metrics = trainer.step()
        torch.testing.assert_close(net.weight.detach(), w.detach(), rtol=1e-12, atol=1e-14)
        torch.testing.assert_close(net.bias.detach(), b.detach(), rtol=1e-12, atol=1e-14)
        assert metrics["meta_loss"] == pytest.approx(meta.item(), rel=1e-12)
        assert [metrics[f"W_{k}"] for k in range(3)] == pytest.approx([1 / 3] * 3, rel=1e-12)


def test_meta_step_changes_xi_by_the_weighted_meta_gradient():
    """After step(): ξ_new = ξ − β ∇Σ_k W_k L_q,k(ξ'_k), with W the weights after their own update (Alg. 1 line 15→17)."""
    torch.manual_seed(1)
    net = nn.Sequential(nn.Linear(1, 4), nn.Tanh(), nn.Linear(4, 1)).to(DT)
    tasks = _linear_tasks(2, seed=3)
    support, query = _mse_pair(net)
    trainer = MetaTrainer(net, tasks, support, query, num_tasks=2, inner_lr=0.1, meta_lr=0.01, weights={"lr": 0.2})
    before = [p.detach().clone() for p in net.parameters()]
    # Independent: query losses at the adapted params, weights stepped on them, then the gradient.
    q = torch.stack([query(adapt(net, lambda p, t=t: support(p, t), lr=0.1), t) for t in tasks])
    reference_weights = MetaWeights(2, lr=0.2)
    W = reference_weights.step(q.detach())
    grads = torch.autograd.grad(weighted_meta_loss(q, W), list(net.parameters()))
    metrics = trainer.step()
    for p, p0, g in zip(net.parameters(), before, grads):
        torch.testing.assert_close(p.detach(), p0 - 0.01 * g, rtol=1e-12, atol=1e-14)
        assert not torch.equal(p.detach(), p0)
    assert [metrics["W_0"], metrics["W_1"]] == pytest.approx(W.tolist(), rel=1e-12)
    assert metrics["meta_loss"] == pytest.approx(float((W * q.detach()).sum()), rel=1e-12)
    assert W[0] != W[1]  # the weights did move: the tasks' losses differ


def test_first_order_trainer_uses_query_gradient_at_adapted_params():
    """first_order=True steps ξ by β Σ W_k ∇L_q,k(ξ'_k) and ends elsewhere than the second-order trainer."""
    tasks = _linear_tasks(2, seed=7)

    def make():
        torch.manual_seed(2)
        return nn.Sequential(nn.Linear(1, 4), nn.Tanh(), nn.Linear(4, 1)).to(DT)

    results = {}
    for first_order in (True, False):
        net = make()
        support, query = _mse_pair(net)
        trainer = MetaTrainer(net, tasks, support, query, num_tasks=2, inner_lr=0.3, meta_lr=0.1, first_order=first_order, weighting="uniform")
        if first_order:
            xi = params_of(net).detach()
            expected = [torch.zeros_like(p) for p in net.parameters()]
            for t in tasks:
                adapted = adapt(xi.clone().apply(lambda x: x.requires_grad_(True)), lambda p, t=t: support(p, t), lr=0.3)
                adapted = adapted.detach().apply(lambda x: x.requires_grad_(True))
                leaves = [adapted.get(k) for k, _ in xi.items(include_nested=True, leaves_only=True)]
                for e, g in zip(expected, torch.autograd.grad(query(adapted, t), leaves)):
                    e += 0.5 * g
            before = [p.detach().clone() for p in net.parameters()]
        trainer.step()
        results[first_order] = [p.detach().clone() for p in net.parameters()]
        if first_order:
            for p, p0, g in zip(results[True], before, expected):
                torch.testing.assert_close(p, p0 - 0.1 * g, rtol=1e-12, atol=1e-14)
    assert any(not torch.allclose(a, b, rtol=1e-6, atol=1e-9) for a, b in zip(results[True], results[False]))


def test_meta_weights_logged_and_follow_the_losses():
    """W_k is logged each iteration (history, weights_history, logger) and mass moves to the easier task slot."""

    class ListLogger:
        def __init__(self):
            self.records = []

        def log_scalar(self, name, value, step=None):
            self.records.append((name, value, step))

    torch.manual_seed(3)
    net = nn.Linear(1, 1).to(DT)
    easy, hard = _linear_tasks(2, seed=11)
    hard = (hard[0], hard[1] * 5, hard[2], hard[3] * 5)  # same inputs, much larger targets
    support, query = _mse_pair(net)
    trainer = MetaTrainer(net, [easy, hard], support, query, num_tasks=2, inner_lr=0.05, meta_lr=1e-3, weights={"lr": 0.05})
    logger = ListLogger()
    out = trainer.train(5, logger=logger)
    assert len(out) == 5 and len(trainer.history) == 5 and trainer.iteration == 5
    W = trainer.weights_history
    assert W.shape == (5, 2)
    torch.testing.assert_close(W.sum(-1), torch.ones(5, dtype=W.dtype))
    assert (W[1:, 0] > W[:-1, 0]).all()  # the easy slot gains weight every iteration
    torch.testing.assert_close(W[-1], trainer.meta_weights.normalized().to(W.dtype))
    logged = {(n, s) for n, _, s in logger.records}
    assert ("meta/W_0", 5) in logged and ("meta/query_loss_1", 1) in logged


def test_state_dict_round_trip_makes_the_next_step_identical():
    """Restoring ξ, Adam state, weights + moments, counters and sampler RNG reproduces the next step bit for bit."""

    def build(seed_init):
        torch.manual_seed(seed_init)
        net = nn.Sequential(nn.Linear(1, 8), nn.Tanh(), nn.Linear(8, 1)).to(DT)
        support, query = _mse_pair(net)
        trainer = MetaTrainer(net, SeededTaskSampler(100), support, query, num_tasks=3, inner_lr=0.05, meta_optimizer="adam", meta_lr=0.01, weights={"lr": 0.05})
        return net, trainer

    net_a, a = build(0)
    a.train(3)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    net_b, b = build(1)  # different initialization and a sampler at a different point
    b.task_sampler(3)
    b.load_state_dict(torch.load(buf))
    assert b.iteration == 3 and b.history == a.history
    for pa, pb in zip(net_a.parameters(), net_b.parameters()):
        assert torch.equal(pa, pb)
    ma, mb = a.step(), b.step()
    assert ma == mb
    for pa, pb in zip(net_a.parameters(), net_b.parameters()):
        assert torch.equal(pa, pb)
    for key in ("weights", "exp_avg", "exp_avg_sq"):
        assert torch.equal(a.meta_weights.state_dict()[key], b.meta_weights.state_dict()[key])


def test_dict_of_modules_with_per_module_inner_lr():
    """A {name: module} dict is meta-trained as one ξ; inner_lr per name; callables get params[name]."""
    torch.manual_seed(4)
    nets = {"actor": nn.Linear(1, 1).to(DT), "critic": nn.Linear(1, 1).to(DT)}
    tasks = _linear_tasks(2, seed=13)

    def loss(params, task, i):
        pred = functional_call(nets["actor"], params["actor"], task[i]) + functional_call(nets["critic"], params["critic"], task[i])
        return {"loss_actor": (pred - task[i + 1]).pow(2).mean(), "loss_critic": 0.1 * pred.pow(2).mean()}

    before = {n: m.weight.detach().clone() for n, m in nets.items()}
    trainer = MetaTrainer(nets, tasks, lambda p, t: loss(p, t, 0), lambda p, t: loss(p, t, 2), num_tasks=2, inner_lr={"actor": 0.1, "critic": 0.0}, meta_lr=0.01)
    adapted = trainer.adapt(tasks[0])
    assert torch.equal(adapted["critic", "weight"], nets["critic"].weight)
    assert not torch.equal(adapted["actor", "weight"], nets["actor"].weight)
    trainer.step()
    assert all(not torch.equal(m.weight.detach(), before[n]) for n, m in nets.items())
    with pytest.raises(ConfigError, match="inner_lr has no rate for module 'critic'"):
        MetaTrainer(nets, tasks, lambda p, t: 0, lambda p, t: 0, num_tasks=2, inner_lr={"actor": 0.1})
    with pytest.raises(ConfigError, match="unknown module 'policy'"):
        MetaTrainer(nets, tasks, lambda p, t: 0, lambda p, t: 0, num_tasks=2, inner_lr={"actor": 0.1, "critic": 0.1, "policy": 0.1})


def test_bad_trainer_arguments_raise_before_work():
    """Mismatched task counts, per-module rates on one module, unknown overrides and bad samplers fail clearly."""
    net = nn.Linear(1, 1)
    tasks = _linear_tasks(2, seed=0)
    support, query = _mse_pair(net.to(DT))
    with pytest.raises(ConfigError, match="num_tasks=3 but the fixed task list has 2"):
        MetaTrainer(net, tasks, support, query, num_tasks=3)
    with pytest.raises(ConfigError, match="inner_lr=.* is per module"):
        MetaTrainer(net, tasks, support, query, inner_lr={"actor": 0.1})
    with pytest.raises(ConfigError, match="unknown key 'inner_lrs'"):
        MetaTrainer(net, tasks, support, query, inner_lrs=0.1)
    with pytest.raises(ConfigError, match="meta_weights has 3 weights"):
        MetaTrainer(net, tasks, support, query, num_tasks=2, meta_weights=MetaWeights(3))
    trainer = MetaTrainer(net, lambda K: tasks[:1], support, query, num_tasks=2)
    with pytest.raises(ValueError, match="returned 1 tasks, expected num_tasks=2"):
        trainer.step()
    with pytest.raises(ValueError, match="iterations=-1"):
        trainer.train(-1)


def _sinusoid_sampler(seed):
    gen = torch.Generator().manual_seed(seed)

    def sample(K):
        amp = torch.rand(K, generator=gen) * 1.5 + 0.5
        phase = torch.rand(K, generator=gen) * math.pi
        out = []
        for a, p in zip(amp, phase):
            xs = torch.rand(10, 1, generator=gen) * 2 * math.pi - math.pi
            xq = torch.rand(10, 1, generator=gen) * 2 * math.pi - math.pi
            out.append((xs, a * torch.sin(xs + p), xq, a * torch.sin(xq + p)))
        return out

    return sample


@pytest.mark.parametrize("weighting", ["meta", "uniform"])
def test_end_to_end_meta_training_reduces_post_adaptation_query_loss(weighting):
    """On 1-D sinusoid regression tasks, 150 meta-iterations cut the held-out post-adaptation loss at least in half."""
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(1, 32), nn.Tanh(), nn.Linear(32, 32), nn.Tanh(), nn.Linear(32, 1))
    support, query = _mse_pair(net)
    held_out = _sinusoid_sampler(123)(30)
    trainer = MetaTrainer(net, _sinusoid_sampler(0), support, query, num_tasks=5, inner_lr=0.05, inner_steps=2, meta_optimizer="adam", meta_lr=0.005, weighting=weighting)
    before = trainer.evaluate(held_out)
    trainer.train(150)
    after = trainer.evaluate(held_out)
    assert after["post_adapt_loss"] < 0.5 * before["post_adapt_loss"]
    # The learned initialization is one that adapts: a few inner steps help it on new tasks.
    assert after["post_adapt_loss"] < after["pre_adapt_loss"]


def test_zero_inner_steps_is_weighted_joint_training():
    """inner_steps=0: no adaptation, the meta step is ξ − β Σ_k W_k ∇L_q,k(ξ) and no support loss is logged."""
    torch.manual_seed(5)
    net = nn.Linear(1, 1).to(DT)
    tasks = _linear_tasks(2, seed=17)
    support, query = _mse_pair(net)
    trainer = MetaTrainer(net, tasks, support, query, num_tasks=2, inner_steps=0, meta_lr=0.1, weighting="uniform")
    before = [p.detach().clone() for p in net.parameters()]
    grads = torch.autograd.grad(0.5 * (query(params_of(net), tasks[0]) + query(params_of(net), tasks[1])), list(net.parameters()))
    metrics = trainer.step()
    for p, p0, g in zip(net.parameters(), before, grads):
        torch.testing.assert_close(p.detach(), p0 - 0.1 * g, rtol=1e-12, atol=1e-14)
    assert "support_loss_mean" not in metrics and "support_loss_0" not in metrics


def test_maddpg_recipe_for_a_gated_recipe_drops_the_gate_with_its_evaluations():
    """The meta-test's MADDPG run has no periodic evaluations, so a gated recipe's gate goes too
    (left on, the recipe would be refused: a gate needs eval_every > 0)."""
    from pathlib import Path

    from uavswarm.maddpg.config import load_recipe
    from uavswarm.meta.meta_test import maddpg_recipe_for

    gated = load_recipe(Path(__file__).resolve().parents[2] / "recipes" / "maddpg_rper_forget_ego_gated.toml")
    assert gated.train.revert_margin is not None and gated.train.gate_actor_lr is not None
    r = maddpg_recipe_for(gated, "test-1", frames=1024, seed=3, device="cpu")
    assert r.train.eval_every == 0 and r.train.revert_margin is None and r.train.gate_actor_lr is None
    assert r.train.scenario == "test-1" and r.maddpg == gated.maddpg and r.network == gated.network
