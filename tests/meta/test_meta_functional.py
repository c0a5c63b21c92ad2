"""Tests of uavswarm.meta.functional: inner adaptation, meta-gradients (2nd order vs FD, 1st order)."""

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from uavswarm.meta import adapt, functional_call, params_of, total_loss, weighted_meta_loss

DT = torch.float64


def _tiny_net(seed=0):
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(1, 3), nn.Tanh(), nn.Linear(3, 1)).to(DT)


def _tasks(n, seed=0):
    """Tiny 1-D regression tasks: (x_support, y_support, x_query, y_query)."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        a, b = torch.rand(2, generator=gen, dtype=DT) * 2 - 1
        xs = torch.randn(6, 1, generator=gen, dtype=DT)
        xq = torch.randn(6, 1, generator=gen, dtype=DT)
        out.append((xs, a * xs.sin() + b, xq, a * xq.sin() + b))
    return out


def _losses(net):
    def support(p, t):
        return (functional_call(net, p, t[0]) - t[1]).pow(2).mean()

    def query(p, t):
        return (functional_call(net, p, t[2]) - t[3]).pow(2).mean()

    return support, query


def _meta_objective(net, tasks, W, *, lr, steps, first_order, params=None):
    support, query = _losses(net)
    params = params_of(net) if params is None else params
    q = [query(adapt(params, lambda p, t=t: support(p, t), lr=lr, steps=steps, first_order=first_order), t) for t in tasks]
    return weighted_meta_loss(q, W)


def _flat(net):
    return torch.cat([p.detach().reshape(-1) for p in net.parameters()])


def _grad_flat(net):
    return torch.cat([p.grad.reshape(-1) for p in net.parameters()])


@pytest.mark.parametrize("first_order", [False, True])
def test_inner_adaptation_leaves_xi_untouched(first_order):
    """adapt() returns new params that improve the support loss; ξ's values, objects and .grad are unchanged."""
    net = _tiny_net()
    support, _ = _losses(net)
    task = _tasks(1)[0]
    before = {n: p.detach().clone() for n, p in net.named_parameters()}
    objects = [id(p) for p in net.parameters()]
    adapted = adapt(net, lambda p: support(p, task), lr=0.1, steps=3, first_order=first_order)
    for n, p in net.named_parameters():
        assert torch.equal(p.detach(), before[n]), n
        assert p.grad is None
        assert isinstance(p, nn.Parameter)
    assert [id(p) for p in net.parameters()] == objects
    assert not torch.equal(adapted["0", "weight"].detach(), before["0.weight"])
    assert support(adapted, task) < support(params_of(net), task)
    # The adapted params still depend on ξ: gradients flow back to the module's parameters.
    support(adapted, task).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters())


def test_inner_step_matches_closed_form_linear_regression():
    """For y ≈ w x + b with MSE, two inner steps equal hand-computed gradient descent."""
    net = nn.Linear(1, 1).to(DT)
    x = torch.tensor([[1.0], [2.0], [-1.0]], dtype=DT)
    y = torch.tensor([[2.0], [3.0], [0.5]], dtype=DT)
    w, b = net.weight.item(), net.bias.item()
    lr = 0.05
    for _ in range(2):
        r = [w * xi + b - yi for xi, yi in zip(x.flatten().tolist(), y.flatten().tolist())]
        gw = 2 * sum(ri * xi for ri, xi in zip(r, x.flatten().tolist())) / 3
        gb = 2 * sum(r) / 3
        w, b = w - lr * gw, b - lr * gb
    adapted = adapt(net, lambda p: (functional_call(net, p, x) - y).pow(2).mean(), lr=lr, steps=2)
    assert adapted["weight"].item() == pytest.approx(w, rel=1e-12)
    assert adapted["bias"].item() == pytest.approx(b, rel=1e-12)


def test_second_order_meta_gradient_matches_finite_differences():
    """∇_ξ Σ_k W_k L_q,k(ξ'_k(ξ)) by autograd (2 inner steps, 2nd order) equals central differences (float64)."""
    net = _tiny_net(1)
    tasks = _tasks(2, seed=1)
    W = torch.tensor([0.3, 0.7], dtype=DT)
    kw = dict(lr=0.2, steps=2, first_order=False)
    _meta_objective(net, tasks, W, **kw).backward()
    analytic = _grad_flat(net)
    xi = _flat(net)
    # The finite differences evaluate the objective at perturbed, detached parameter vectors.
    keys = [k for k, _ in params_of(net).items(include_nested=True, leaves_only=True)]
    shapes = [p.shape for p in net.parameters()]

    def objective(vec):
        params, i = TensorDict({}, batch_size=[]), 0
        for key, shape in zip(keys, shapes):
            n = shape.numel()
            params.set(key, vec[i : i + n].reshape(shape).clone().requires_grad_(True))
            i += n
        return _meta_objective(net, tasks, W, params=params, **kw).item()

    h = 1e-6
    numeric = torch.stack([
        torch.tensor((objective(xi + h * e) - objective(xi - h * e)) / (2 * h), dtype=DT)
        for e in torch.eye(xi.numel(), dtype=DT)
    ])
    torch.testing.assert_close(analytic, numeric, rtol=1e-6, atol=1e-8)


def test_first_order_gradient_is_query_gradient_at_adapted_params_without_hessian_term():
    """FOMAML's meta-gradient is Σ W_k ∇L_q,k(ξ'_k); 2nd order adds −α Σ W_k H_s,k(ξ) ∇L_q,k(ξ'_k) (one step)."""
    net = _tiny_net(2)
    tasks = _tasks(2, seed=2)
    W = torch.tensor([0.6, 0.4], dtype=DT)
    lr = 0.3
    support, query = _losses(net)
    shapes = [p.shape for p in net.parameters()]
    keys = [k for k, _ in params_of(net).items(include_nested=True, leaves_only=True)]

    def unflat(vec):
        params, i = TensorDict({}, batch_size=[]), 0
        for key, shape in zip(keys, shapes):
            params.set(key, vec[i : i + shape.numel()].reshape(shape))
            i += shape.numel()
        return params

    xi = _flat(net)
    expected_fo = torch.zeros_like(xi)
    hessian_term = torch.zeros_like(xi)
    for Wk, t in zip(W, tasks):
        # Independent computation: the adapted point by plain autograd on a flat vector.
        v = xi.clone().requires_grad_(True)
        (gs,) = torch.autograd.grad(support(unflat(v), t), v)
        xi_k = (xi - lr * gs).detach().requires_grad_(True)
        (gq,) = torch.autograd.grad(query(unflat(xi_k), t), xi_k)
        H = torch.autograd.functional.hessian(lambda u: support(unflat(u), t), xi)
        expected_fo += Wk * gq
        hessian_term += Wk * (H @ gq)

    _meta_objective(net, tasks, W, lr=lr, steps=1, first_order=True).backward()
    first = _grad_flat(net)
    net.zero_grad(set_to_none=True)
    _meta_objective(net, tasks, W, lr=lr, steps=1, first_order=False).backward()
    second = _grad_flat(net)

    torch.testing.assert_close(first, expected_fo, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(second, expected_fo - lr * hessian_term, rtol=1e-9, atol=1e-12)
    # The two differ by exactly the Hessian term, which is not negligible here.
    assert (first - second).norm() > 1e-3 * first.norm()


def test_per_module_inner_lr_and_buffers():
    """A {module: lr} table adapts each module at its own rate; lr 0 freezes one; buffers pass through."""
    nets = {"actor": nn.Linear(2, 1), "critic": nn.Linear(2, 1)}
    nets["critic"].register_buffer("count", torch.tensor(3.0))
    x = torch.randn(5, 2)

    def loss(p):
        return functional_call(nets["actor"], p["actor"], x).pow(2).mean() + functional_call(
            nets["critic"], p["critic"], x
        ).pow(2).mean()

    adapted = adapt(nets, loss, lr={"actor": 0.1, "critic": 0.0}, steps=1)
    assert not torch.equal(adapted["actor", "weight"], nets["actor"].weight)
    assert torch.equal(adapted["critic", "weight"], nets["critic"].weight)
    assert adapted["critic", "count"] is nets["critic"].count
    with pytest.raises(KeyError, match="'critic'"):
        adapt(nets, loss, lr={"actor": 0.1}, steps=1)


def test_zero_steps_returns_xi_and_bad_steps_raise():
    """steps=0 gives ξ itself (the module's parameters); a negative step count is rejected."""
    net = nn.Linear(1, 1)
    same = adapt(net, lambda p: functional_call(net, p, torch.ones(1, 1)).sum(), lr=0.1, steps=0)
    assert same["weight"] is net.weight
    with pytest.raises(ValueError, match="steps=-1"):
        adapt(net, lambda p: torch.zeros(()), lr=0.1, steps=-1)


def test_total_loss_sums_torchrl_loss_terms():
    """TorchRL loss outputs: 'loss*' entries are summed, diagnostics ignored; non-scalars rejected."""
    out = TensorDict({"loss_actor": torch.tensor(1.5), "loss_value": torch.tensor(2.0), "td_error": torch.ones(4)})
    assert total_loss(out).item() == 3.5
    assert total_loss({"loss": torch.tensor([2.0])}).item() == 2.0
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        total_loss(torch.ones(4))
    with pytest.raises(ValueError, match="no 'loss\\*' entry"):
        total_loss({"td_error": torch.ones(())})


def test_weighted_meta_loss_is_eq19_and_treats_weights_as_constants():
    """Σ_k W_k L_k, with no gradient flowing into W."""
    W = torch.tensor([0.25, 0.75], requires_grad=True)
    L = torch.tensor([4.0, 2.0], requires_grad=True)
    out = weighted_meta_loss(L, W)
    assert out.item() == pytest.approx(2.5)
    out.backward()
    assert W.grad is None and L.grad.tolist() == [0.25, 0.75]
    with pytest.raises(ValueError, match="3 losses for 2 weights"):
        weighted_meta_loss(torch.ones(3), W)
