"""The MAS plugin's own tests: the public contract suite, and the importance and the penalty
against their definitions (computed here another way: ``torch.func`` per-sample gradients)."""

from __future__ import annotations

import pytest
import torch
from torch.func import functional_call, grad
from uncle_bench_mas import MAS, mas_importance

from uncle_bench.api import named_depth_parameters
from uncle_bench.api.testing import TinyA, TinyB, TinyC, check_strategy, make_context


def test_mas_honours_the_contract(tmp_path):
    check_strategy(MAS, tmp_path)


def test_mas_honours_the_contract_with_other_params(tmp_path):
    check_strategy(MAS, tmp_path, params={"lambda_mas": 10.0, "output_norm": "mean",
                                          "omega_decay": 0.5, "mas_samples": 3})


def _by_definition(model, ctx, indices, reduce):
    """1/N sum_i |d ||f(x_i)||^2 / d theta| with torch.func (one sample at a time)."""
    params = {n: p.detach() for n, p in named_depth_parameters(model).items()}

    def squared_norm(p, batch):
        depth = functional_call(model, p, (batch.image, batch.sparse_depth, batch.validity,
                                           batch.intrinsics))
        return reduce(depth.pow(2))

    total = {n: torch.zeros_like(p) for n, p in params.items()}
    model.eval()
    for i in indices:
        g = grad(squared_norm)(params, ctx.make_batch(ctx.dataset, [i]))
        for n in total:
            total[n] += g[n].abs()
    model.train()
    return {n: t / len(indices) for n, t in total.items()}


@pytest.mark.parametrize("output_norm", ["sum", "mean"])
def test_importance_is_the_mean_absolute_gradient_of_the_squared_output_norm(output_norm):
    ctx = make_context(stage=1)
    omega, info = mas_importance(ctx.model, ctx.dataset, ctx, output_norm=output_norm)
    reduce = torch.sum if output_norm == "sum" else torch.mean
    expected = _by_definition(ctx.model, ctx, range(ctx.dataset.num_train()), reduce)
    assert set(omega) == set(expected) and info["samples"] == ctx.dataset.num_train()
    for name in omega:
        torch.testing.assert_close(omega[name], expected[name], rtol=1e-5, atol=1e-7)
    assert all(bool((o >= 0).all()) for o in omega.values())
    assert sum(float(o.sum()) for o in omega.values()) > 0


def test_a_capped_importance_pass_uses_a_seeded_subset():
    ctx = make_context(stage=1)
    a, info = mas_importance(ctx.model, ctx.dataset, ctx, max_samples=3)
    b, _ = mas_importance(ctx.model, ctx.dataset, ctx, max_samples=3)
    assert info["samples"] == 3
    assert all(torch.equal(a[n], b[n]) for n in a)


def test_penalty_is_half_lambda_omega_weighted_squared_distance_from_stage_two_on():
    datasets = [TinyA(), TinyB(), TinyC()]
    strategy = MAS({"lambda_mas": 3.0})
    ctx1 = make_context(stage=1, datasets=datasets)
    model = ctx1.model
    strategy.before_stage(ctx1)
    batch = ctx1.make_batch(ctx1.dataset, [0, 1])
    assert strategy.loss_terms([batch], [model(batch.image, batch.sparse_depth, batch.validity,
                                               batch.intrinsics)], ctx1) == {}
    strategy.after_stage(ctx1)
    ctx2 = make_context(model, stage=2, datasets=datasets)
    strategy.before_stage(ctx2)
    params = named_depth_parameters(model)
    anchor = {n: p.detach().clone() for n, p in params.items()}
    assert float(strategy.loss_terms([], [], ctx2)["mas"]) == 0.0  # at the anchor
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in params.values():
            p.add_(0.01 * torch.randn(p.shape, generator=g))
    term = strategy.loss_terms([], [], ctx2)["mas"]
    expected = 3.0 / 2 * sum((strategy.omega[n] * (p - anchor[n]) ** 2).sum()
                             for n, p in params.items())
    torch.testing.assert_close(term, expected)
    assert term.requires_grad and term.dim() == 0


def test_importance_accumulates_with_the_decay():
    datasets = [TinyA(), TinyB(), TinyC()]
    strategy = MAS({"omega_decay": 0.5})
    ctx1 = make_context(stage=1, datasets=datasets)
    strategy.before_stage(ctx1)
    strategy.after_stage(ctx1)
    first = {n: o.clone() for n, o in strategy.omega.items()}
    ctx2 = make_context(ctx1.model, stage=2, datasets=datasets)
    strategy.before_stage(ctx2)
    strategy.after_stage(ctx2)
    second, _ = mas_importance(ctx1.model, datasets[1], ctx2)
    for n in first:
        torch.testing.assert_close(strategy.omega[n], 0.5 * first[n] + second[n])
    assert strategy.omega_stages == [1, 2]


def test_a_mid_stage_state_resumes_with_its_anchor():
    datasets = [TinyA(), TinyB(), TinyC()]
    strategy = MAS()
    ctx1 = make_context(stage=1, datasets=datasets)
    strategy.before_stage(ctx1)
    strategy.after_stage(ctx1)
    ctx2 = make_context(ctx1.model, stage=2, datasets=datasets)
    strategy.before_stage(ctx2)
    with torch.no_grad():
        for p in named_depth_parameters(ctx1.model).values():
            p.add_(0.01)
    expected = strategy.loss_terms([], [], ctx2)["mas"]
    fresh = MAS()
    fresh.load_state_dict(strategy.state_dict())
    torch.testing.assert_close(fresh.loss_terms([], [], ctx2)["mas"], expected)
