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


def _random_sparse(n: int, seed: int, h: int = 12, w: int = 16) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    dense = 1.0 + 9.0 * torch.rand(n, 1, h, w, generator=g)
    keep = torch.rand(n, 1, h, w, generator=g) < 0.15
    return dense * keep


def test_scaffold_cache_returns_the_computed_maps_and_counts_hits():
    from uncle_bench.api.ops import ScaffoldCache

    sparse = _random_sparse(4, 0)
    cache = ScaffoldCache()
    first = scaffold_batch(sparse, fill="nearest", cache=cache)
    assert torch.equal(first, scaffold_batch(sparse, fill="nearest"))  # what no cache computes
    assert (cache.hits, cache.misses, len(cache)) == (0, 4, 4)
    mixed = torch.cat([sparse[2:], _random_sparse(2, 1)])
    again = scaffold_batch(mixed, fill="nearest", cache=cache)
    assert torch.equal(again, scaffold_batch(mixed, fill="nearest"))
    assert (cache.hits, cache.misses, len(cache)) == (2, 6, 6)
    # the fill is part of the key: a "zero" scaffold is not served from "nearest" maps
    zero = scaffold_batch(sparse, fill="zero", cache=cache)
    assert torch.equal(zero, scaffold_batch(sparse, fill="zero"))
    assert cache.hits == 2 and len(cache) == 10


def test_scaffold_cache_stays_within_its_bytes_and_copies_start_empty():
    import copy
    import pickle

    from uncle_bench.api.ops import ScaffoldCache

    one_map = 12 * 16 * 4
    cache = ScaffoldCache(max_bytes=3 * one_map)
    scaffold_batch(_random_sparse(5, 2), fill="nearest", cache=cache)
    assert len(cache) == 3  # the two oldest were evicted
    assert len(copy.deepcopy(cache)) == 0 and copy.deepcopy(cache).max_bytes == 3 * one_map
    assert len(pickle.loads(pickle.dumps(cache))) == 0
    off = ScaffoldCache(max_bytes=0)
    scaffold_batch(_random_sparse(2, 3), fill="nearest", cache=off)
    assert len(off) == 0
    with pytest.raises(ValueError, match="max_bytes"):
        ScaffoldCache(max_bytes=-1)
