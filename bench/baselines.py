"""No-learning baselines on the synthetic twins: interpolate the sparse depth, score it.

For each twin at its default size (or ``--height/--width``), on the evaluation split:

* ``linear``: piecewise-linear interpolation over the Delaunay triangulation of the sparse
  points, nearest point outside their convex hull (``uncle_bench.ops.scaffold.linear_interpolate``
  with ``fill="nearest"`` when available);
* ``nearest``: the nearest sparse point everywhere.

Metrics are those of each twin's protocol (``uncle_bench.evaluation.error_metrics``: MAE/RMSE in
mm, iMAE/iRMSE in 1/km, crop and range of the protocol), per image then averaged (NaN-mean), as
the official ``validate``. Usage::

    python bench/baselines.py [--root DIR] [--num-eval 64] [--seed 0] [--twins synthetic-kitti ...]

The ``gen s`` column is the CPU time spent generating the twin's data (both splits, default
sizes: 384 training triplets and the evaluation frames); ``cached`` when read from disk.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from uncle_bench_plugins.datasets.synthetic import CACHE_STATS, SYNTHETIC_TWINS  # noqa: E402

try:  # the harness's implementations when present
    from uncle_bench.evaluation.errors import error_metrics
except ImportError:  # pragma: no cover - standalone fallback
    error_metrics = None

try:
    from uncle_bench.ops.scaffold import linear_interpolate as _harness_linear
except ImportError:  # pragma: no cover
    _harness_linear = None


def _points(sparse: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ys, xs = np.nonzero(sparse > 0)
    return np.stack([ys, xs], 1).astype(np.float64), sparse[ys, xs].astype(np.float64)


def nearest_interpolate(sparse: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    pts, vals = _points(sparse)
    H, W = sparse.shape
    if len(pts) == 0:
        return np.zeros((H, W), np.float32)
    gy, gx = np.mgrid[0:H, 0:W]
    _, idx = cKDTree(pts).query(np.stack([gy.ravel(), gx.ravel()], 1))
    return vals[idx].reshape(H, W).astype(np.float32)


def linear_interpolate(sparse: np.ndarray) -> np.ndarray:
    if _harness_linear is not None:
        return _harness_linear(sparse, fill="nearest")
    from scipy.interpolate import LinearNDInterpolator

    pts, vals = _points(sparse)
    H, W = sparse.shape
    if len(pts) < 3:
        return nearest_interpolate(sparse)
    gy, gx = np.mgrid[0:H, 0:W]
    out = LinearNDInterpolator(pts, vals)(np.stack([gy.ravel(), gx.ravel()], 1)).reshape(H, W)
    near = nearest_interpolate(sparse)
    return np.where(np.isfinite(out), out, near).astype(np.float32)


def _metrics(pred: np.ndarray, gt: np.ndarray, protocol) -> dict[str, float]:
    if error_metrics is not None:
        return error_metrics(pred[None], gt[None], protocol)
    if protocol.crop is not None:  # pragma: no cover - standalone fallback
        ch, cw = protocol.crop
        H, W = gt.shape
        y0 = H - ch if H >= ch else 0
        x0 = W // 2 - cw // 2 if W >= cw else 0
        pred = pred[y0 : y0 + min(ch, H), x0 : x0 + min(cw, W)]
        gt = gt[y0 : y0 + min(ch, H), x0 : x0 + min(cw, W)]
    m = (gt > protocol.min_depth) & (gt < protocol.max_depth)
    if not m.any():
        return {k: math.nan for k in ("mae", "rmse", "imae", "irmse")}
    g, p = gt[m].astype(np.float64), pred[m].astype(np.float64)
    e = 1000.0 * g - 1000.0 * p
    with np.errstate(divide="ignore"):
        ie = 1.0 / (0.001 * g) - 1.0 / (0.001 * p)
    return {
        "mae": float(np.mean(np.abs(e))),
        "rmse": float(np.sqrt(np.mean(e**2))),
        "imae": float(np.mean(np.abs(ie))),
        "irmse": float(np.sqrt(np.mean(ie**2))),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default=None, help="cache folder (default: the adapters' default)")
    ap.add_argument("--num-eval", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--height", type=int, default=None)
    ap.add_argument("--width", type=int, default=None)
    ap.add_argument("--twins", nargs="*", default=None, help="names (default: all six)")
    args = ap.parse_args(argv)

    rows = []
    for cls in SYNTHETIC_TWINS:
        if args.twins and cls.name not in args.twins:
            continue
        options = {"num_eval": args.num_eval, "seed": args.seed}
        if args.height:
            options["height"] = args.height
        if args.width:
            options["width"] = args.width
        adapter = cls(args.root, options)
        generated = CACHE_STATS["generated"]
        t0 = time.process_time()
        adapter.prepare()
        gen = time.process_time() - t0
        gen_s = f"{gen:.1f}" if CACHE_STATS["generated"] > generated else "cached"
        per = {"linear": [], "nearest": []}
        density = []
        for i in range(adapter.num_eval()):
            s = adapter.eval_sample(i)
            sparse = s.sparse_depth[0].numpy()
            gt = s.ground_truth[0].numpy()
            density.append(float((sparse > 0).mean()))
            per["linear"].append(_metrics(linear_interpolate(sparse), gt, adapter.protocol))
            per["nearest"].append(_metrics(nearest_interpolate(sparse), gt, adapter.protocol))
        for method, ms in per.items():
            avg = {
                k: float(np.nanmean([m[k] for m in ms])) for k in ("mae", "rmse", "imae", "irmse")
            }
            rows.append(
                (
                    cls.name,
                    f"{adapter.height}x{adapter.width}",
                    method,
                    avg,
                    100 * np.mean(density),
                    gen_s,
                )
            )

    header = (
        "| twin | size | method | MAE mm | RMSE mm | iMAE 1/km | iRMSE 1/km | sparse % | gen s |"
    )
    print(header)
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")
    for name, size, method, m, dens, gen_s in rows:
        print(
            f"| {name} | {size} | {method} | {m['mae']:.1f} | {m['rmse']:.1f} | {m['imae']:.2f} | "
            f"{m['irmse']:.2f} | {dens:.2f} | {gen_s} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
