"""Piecewise-linear scaffold of sparse points."""

import numpy as np
import pytest
import torch

from uncle_bench.ops.scaffold import linear_interpolate, scaffold_batch


def test_reproduces_a_plane_inside_the_hull_and_zero_outside():
    h, w = 20, 30
    yy, xx = np.mgrid[0:h, 0:w]
    plane = 1.0 + 0.05 * xx + 0.02 * yy
    sparse = np.zeros((h, w), np.float32)
    for y, x in [(2, 3), (2, 25), (17, 4), (16, 27), (9, 14)]:
        sparse[y, x] = plane[y, x]
    dense = linear_interpolate(sparse, fill="zero")
    assert dense[9, 14] == pytest.approx(plane[9, 14], rel=1e-5)
    assert dense[10, 10] == pytest.approx(plane[10, 10], rel=1e-5)  # inside the hull
    assert dense[0, 0] == 0.0  # outside the hull
    near = linear_interpolate(sparse, fill="nearest")
    assert near[0, 0] == pytest.approx(plane[2, 3])
    assert (near > 0).all()


def test_degenerate_inputs():
    empty = np.zeros((5, 6), np.float32)
    assert (linear_interpolate(empty) == 0).all()
    two = empty.copy()
    two[1, 1], two[3, 4] = 2.0, 4.0
    out = linear_interpolate(two, fill="nearest")
    assert out[1, 0] == 2.0 and out[4, 5] == 4.0
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        linear_interpolate(np.zeros((1, 5, 6)))


def test_scaffold_batch_shape_dtype():
    sparse = torch.zeros(2, 1, 8, 9)
    sparse[:, :, 1, 1] = 1.0
    sparse[:, :, 6, 7] = 3.0
    sparse[:, :, 6, 1] = 2.0
    out = scaffold_batch(sparse, fill="nearest")
    assert out.shape == sparse.shape and out.dtype == sparse.dtype
    assert torch.equal(out[0], out[1])
