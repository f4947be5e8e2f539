"""The training loop's collapse guard and scaffold-unet's output clamp.

A CMP run on the quick preset collapsed in stage 2: 99.4 % of the predicted pixels at
``min_depth`` and a depth-net gradient of exactly zero, because ``torch.clamp`` passes no
gradient outside its range. These tests pin the two fixes: scaffold-unet's clamp keeps a gradient
(``clamp_gradient="straight_through"``) and the training loop reports saturation and warns.
"""

from __future__ import annotations

import warnings

import pytest
import torch

import fake_datasets
from uncle_bench.engine.config import TrainConfig
from uncle_bench.engine.stream import BatchStream, make_batch
from uncle_bench.engine.training import CollapseWarning, saturated_share, train_stage
from uncle_bench.interfaces import StageContext
from uncle_bench.ops.losses import LossWeights, unsupervised_loss
from uncle_bench_plugins.datasets.synthetic import SyntheticNYUv2
from uncle_bench_plugins.models.scaffold_unet import ScaffoldUNet
from uncle_bench_plugins.strategies import Finetune


def _model(mode: str, bias: float | None = None, seed: int = 0) -> ScaffoldUNet:
    torch.manual_seed(seed)
    model = ScaffoldUNet("indoor", clamp_gradient=mode)
    with torch.no_grad():  # a non-zero head, so the residual varies over the image
        model.depth_net.head.weight.normal_(0.0, 0.05)
        if bias is not None:
            model.depth_net.head.bias.fill_(bias)
    return model


@pytest.fixture(scope="module")
def nyu_batch(tmp_path_factory):
    root = tmp_path_factory.mktemp("twin")
    adapter = SyntheticNYUv2(str(root), {"height": 48, "width": 64, "num_train": 4, "num_eval": 2})
    return make_batch(adapter, [0, 1, 2, 3])


# --------------------------------------------------------------------------------------------
# scaffold-unet's output clamp
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bias", [-3.0, 0.0, 3.0])
def test_both_clamp_modes_give_the_same_depth(nyu_batch, bias):
    b = nyu_batch
    a = _model("straight_through", bias)(b.image, b.sparse_depth, b.validity, b.intrinsics)
    z = _model("zero", bias)(b.image, b.sparse_depth, b.validity, b.intrinsics)
    assert torch.equal(a, z)
    assert float(a.detach().min()) >= 0.1 and float(a.detach().max()) <= 8.0


def test_straight_through_gradient_is_the_depth_also_at_the_bounds(nyu_batch):
    b = nyu_batch
    model = _model("straight_through", bias=-5.0)  # depth = scaffold * e^-5: at 0.1 m almost everywhere
    depth = model(b.image, b.sparse_depth, b.validity, b.intrinsics)
    assert saturated_share(model, depth) > 0.9
    depth.sum().backward()
    # depth = held + r * held with r = net(...) * (1 - v), so d sum(depth) / d head.bias = sum(depth * (1 - v))
    # (float32 sums in another order: 1.2e-4 apart at 1 thread, so compare to 1e-3; the zero
    # mode's gradient below is ~0, far outside that)
    expected = (depth.detach().double() * (1.0 - b.validity.double())).sum().float()
    torch.testing.assert_close(model.depth_net.head.bias.grad[0], expected, rtol=1e-3, atol=0.0)

    zero = _model("zero", bias=-5.0)
    depth = zero(b.image, b.sparse_depth, b.validity, b.intrinsics)
    depth.sum().backward()
    at_bound = (depth.detach() <= 0.1) | (depth.detach() >= 8.0)
    # the clamped pixels add nothing
    expected = (depth.detach().double() * (1.0 - b.validity.double()) * ~at_bound).sum().float()
    torch.testing.assert_close(zero.depth_net.head.bias.grad[0], expected, rtol=1e-3, atol=1e-6)


def test_a_collapsed_output_is_pulled_back_by_the_loss(nyu_batch):
    """At min depth the photometric loss asks for more depth; under torch.clamp it cannot say so."""
    loss_weights = LossWeights()
    model = _model("straight_through", bias=-5.0)
    loss, _, depth = unsupervised_loss(model, nyu_batch, loss_weights, pose_source="dataset")
    assert saturated_share(model, depth) > 0.9
    loss.backward()
    assert float(model.depth_net.head.bias.grad) < 0  # gradient descent raises the depth

    dead = _model("zero", bias=-5.0)
    loss, _, _ = unsupervised_loss(dead, nyu_batch, loss_weights, pose_source="dataset")
    loss.backward()
    grads = [p.grad for p in dead.depth_parameters()]
    assert all(g is None or float(g.abs().max()) == 0.0 for g in grads)


# --------------------------------------------------------------------------------------------
# The training loop's saturation read-out and collapse warning
# --------------------------------------------------------------------------------------------


def _stage(model, steps=4):
    adapter = fake_datasets.FakeA(None, {"num_train": 8})
    ctx = StageContext(
        stage=1, model=model, dataset=adapter, previous=[], device=torch.device("cpu"), seed=0,
        batch_size=4, loss_fn=lambda m, b: unsupervised_loss(m, b, LossWeights(), pose_source="dataset"),
        make_optimizer=None, make_batch=lambda a, idx: make_batch(a, idx), config=None,
    )
    train = TrainConfig(unit="steps", schedule=[{"lr": 1e-4, "until": steps}], batch_size=4, log_every=2)
    optimizer = torch.optim.Adam(model.depth_parameters(), lr=1e-4)
    return train_stage(model, Finetune(), ctx, BatchStream(adapter, 4, 0, 1, None), optimizer, train)


def test_saturation_is_in_the_loss_history_and_a_collapse_warns_once():
    with pytest.warns(CollapseWarning, match=r"stage 1 \(fake-a\).*at the output bounds") as record:
        log = _stage(_model("zero", bias=-30.0))
    assert len([w for w in record if issubclass(w.category, CollapseWarning)]) == 1  # once per stage
    assert [step for step, _ in log.loss_history] == [2, 4]
    assert all(values["saturated"] > 0.9 for _, values in log.loss_history)


def test_a_healthy_model_reports_little_saturation_and_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error", CollapseWarning)
        log = _stage(_model("straight_through"))
    assert all(0.0 <= values["saturated"] < 0.1 for _, values in log.loss_history)


def test_saturated_share_uses_the_models_prediction_range():
    model = _model("straight_through")
    depth = torch.tensor([0.1, 0.10005, 0.2, 4.0, 7.9999, 8.0]).view(1, 1, 2, 3)
    assert float(saturated_share(model, depth)) == pytest.approx(4 / 6)


class _Diverged(ScaffoldUNet):
    def forward_depth(self, image, sparse_depth, validity, intrinsics):
        depth = super().forward_depth(image, sparse_depth, validity, intrinsics)
        return depth * float("nan")


def test_a_non_finite_loss_stops_the_stage_with_a_named_error():
    torch.manual_seed(0)
    with pytest.raises(FloatingPointError, match=r"stage 1 \(fake-a\), steps 1-2: the loss is not finite"):
        _stage(_Diverged("indoor"))
