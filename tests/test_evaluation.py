"""Tests of uncle_bench.evaluation.errors against hand computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from uncle_bench.evaluation.errors import (
    METRICS,
    UNITS,
    bottom_center_crop,
    error_metrics,
    evaluate,
)
from uncle_bench.interfaces import DatasetAdapter, DepthModel, EvalProtocol, EvalSample

OPEN = EvalProtocol(min_depth=0.0, max_depth=100.0)


def test_metrics_hand_computation():
    gt = torch.tensor([[1.0, 2.0]])
    pred = torch.tensor([[1.1, 1.8]])
    m = error_metrics(pred, gt, OPEN)
    assert set(m) == set(METRICS)
    assert m["mae"] == pytest.approx(150.0)
    assert m["rmse"] == pytest.approx(math.sqrt((100.0**2 + 200.0**2) / 2))
    inv = [1000.0 - 1 / 0.0011, 500.0 - 1 / 0.0018]  # 1/(0.001 gt) - 1/(0.001 pred), 1/km
    assert m["imae"] == pytest.approx((abs(inv[0]) + abs(inv[1])) / 2)
    assert m["irmse"] == pytest.approx(math.sqrt((inv[0] ** 2 + inv[1] ** 2) / 2))
    assert m["imae"] == pytest.approx(73.2323, abs=1e-3)
    # (1, H, W) and numpy inputs give the same numbers.
    m3 = error_metrics(pred.numpy()[None], gt.numpy()[None], OPEN)
    assert m3 == pytest.approx(m)
    assert UNITS == {"mae": "mm", "rmse": "mm", "imae": "1/km", "irmse": "1/km"}


def test_strict_min_max_mask_and_zero_gt():
    gt = torch.tensor([[0.2, 0.5, 5.0, 0.0, 3.0]])
    pred = torch.tensor([[9.0, 0.6, 9.0, 9.0, 3.0]])
    protocol = EvalProtocol(min_depth=0.2, max_depth=5.0)
    # Only 0.5 and 3.0 are strictly inside (0.2, 5.0): errors 100 mm and 0.
    assert error_metrics(pred, gt, protocol)["mae"] == pytest.approx(50.0)


def test_nan_without_valid_pixel():
    m = error_metrics(torch.ones(1, 3, 3), torch.zeros(1, 3, 3), OPEN)
    assert all(math.isnan(v) for v in m.values())


def test_bottom_center_crop():
    x = np.arange(6 * 8).reshape(6, 8)
    crop = bottom_center_crop(x, (2, 4))
    # start_y = 6 - 2 = 4, start_x = 8 // 2 - 4 // 2 = 2
    assert np.array_equal(crop, x[4:6, 2:6])
    odd = np.arange(5 * 7).reshape(1, 5, 7)
    # start_x = 7 // 2 - 3 // 2 = 2
    assert np.array_equal(bottom_center_crop(odd, (2, 3)), odd[:, 3:5, 2:5])
    # Smaller than the crop along an axis: the whole axis stays (no wrap-around).
    small = torch.arange(3 * 10).reshape(3, 10)
    assert torch.equal(bottom_center_crop(small, (4, 6)), small[:, 2:8])
    assert torch.equal(bottom_center_crop(small, (2, 16)), small[1:3, :])
    assert bottom_center_crop(small, None) is small


def test_crop_applied_before_masking():
    gt = torch.ones(4, 6) * 2.0
    pred = gt.clone()
    pred[:2] = 1.0  # large errors only in the top rows, which the crop removes
    protocol = EvalProtocol(min_depth=0.0, max_depth=10.0, crop=(2, 4))
    assert error_metrics(pred, gt, protocol)["mae"] == pytest.approx(0.0)
    assert error_metrics(pred, gt, OPEN)["mae"] == pytest.approx(500.0)


class ListAdapter(DatasetAdapter):
    name = "list"
    setting = "outdoor"
    protocol = EvalProtocol(min_depth=0.0, max_depth=100.0)

    def __init__(self, samples):
        super().__init__()
        self.samples = samples

    def num_train(self):
        return 0

    def train_sample(self, index):
        raise IndexError(index)

    def num_eval(self):
        return len(self.samples)

    def eval_sample(self, index):
        return self.samples[index]


class SparseCopy(DepthModel):
    """Predicts 2 m everywhere plus a per-image offset stored in the sparse map's first pixel."""

    name = "sparse-copy"

    def __init__(self):
        super().__init__("outdoor", 0.1, 100.0)
        self.depth_net = nn.BatchNorm2d(1)
        self.pose_net = nn.Identity()
        self.calls: list[tuple[int, bool, bool]] = []

    def forward_depth(self, image, sparse_depth, validity, intrinsics):
        self.calls.append((image.shape[0], self.training, torch.is_grad_enabled()))
        return 2.0 + sparse_depth[:, :, :1, :1].expand_as(sparse_depth)

    def forward_pose(self, image_t, image_tau):
        raise NotImplementedError


def _sample(h, w, offset, n_gt):
    gt = torch.zeros(1, h, w)
    gt.view(-1)[:n_gt] = 2.0
    sparse = torch.zeros(1, h, w)
    sparse[0, 0, 0] = offset
    return EvalSample(torch.rand(3, h, w), sparse, torch.eye(3), gt)


@pytest.mark.parametrize("batch_size", [1, 2, 4])
def test_evaluate_averages_per_image(batch_size):
    # Image A: error 0.1 m on 1 pixel; image B: error 0.5 m on 5 pixels; C: another size, error 0.3.
    # The pooled pixel mean would be (100 + 5*500 + 2*300)/8 mm; the per-image mean is 300 mm.
    samples = [
        _sample(4, 5, 0.1, 1),
        _sample(4, 5, 0.5, 5),
        _sample(3, 6, 0.3, 2),
        _sample(3, 6, 0.0, 0),  # no ground truth: NaN, ignored by nanmean
    ]
    model = SparseCopy()
    model.train()
    progress_calls = []

    def progress(iterable, desc, total):
        progress_calls.append((desc, total))
        return iterable

    result = evaluate(model, ListAdapter(samples), batch_size=batch_size, progress=progress)
    assert result["mae"] == pytest.approx((100 + 500 + 300) / 3)
    assert result["rmse"] == pytest.approx((100 + 500 + 300) / 3)
    assert result["num_images"] == 4
    assert progress_calls == [("evaluate list", 4)]
    # Ran in eval mode without gradients, restored train mode afterwards.
    assert all(not training and not grad for _, training, grad in model.calls)
    assert model.training and model.depth_net.training
    # Batches never mix image sizes and never exceed batch_size.
    sizes = [n for n, _, _ in model.calls]
    assert sum(sizes) == 4 and max(sizes) <= min(batch_size, 2)


def test_evaluate_restores_per_module_modes_and_handles_empty():
    model = SparseCopy()
    model.train()
    model.depth_net.eval()  # e.g. a frozen prior kept in eval mode
    evaluate(model, ListAdapter([_sample(4, 5, 0.1, 1)]))
    assert model.training and not model.depth_net.training
    empty = evaluate(model, ListAdapter([]))
    assert empty["num_images"] == 0 and all(math.isnan(empty[k]) for k in METRICS)


def test_mask_uses_ground_truth_precision_and_half_inputs():
    # A float32 ground truth of exactly 0.2 m is not strictly above min_depth = 0.2.
    gt32 = torch.tensor([0.2, 1.0], dtype=torch.float32)
    pred = torch.tensor([5.0, 1.0], dtype=torch.float32)
    protocol = EvalProtocol(min_depth=0.2, max_depth=5.0)
    assert error_metrics(pred, gt32, protocol)["mae"] == pytest.approx(0.0)
    gt64 = torch.tensor([0.2, 1.0], dtype=torch.float64)
    assert error_metrics(pred.double(), gt64, protocol)["mae"] == pytest.approx(0.0)
    # Half-precision inputs are accepted (converted to float32 first).
    m = error_metrics(pred.bfloat16(), torch.tensor([2.0, 1.0]).bfloat16(), protocol)
    assert m["mae"] == pytest.approx(1500.0)
