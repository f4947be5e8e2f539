"""Benchmark of the paper models: parameters, GFLOPs, train-step time, inference time.

For each model (``voiced``, ``fusionnet``, ``kbnet``) and each row:

* ``indoor``: the paper crop 416 x 512 with the paper batch 12 (NYUv2 base/finetune scripts);
* ``outdoor``: the paper crop 320 x 768 with the paper batch 8 (CL scripts: 4 new + 4 replay);
* ``synthetic``: the synthetic-twin size 48 x 64, batch 8 (indoor setting);
* ``synthetic-outdoor``: 48 x 160, batch 8 (outdoor setting);

it prints the parameter counts (trainable depth / frozen / pose), the forward GFLOPs per frame
of the depth network and of the pose network (``torch.utils.flop_counter.FlopCounterMode``; 1 FLOP
= 1 multiply or add; VOICED's CPU scaffolding is not a FLOP), the seconds of one training step
(depth forward, two pose forwards, the unsupervised loss with warping
(:func:`uncle_bench.ops.losses.unsupervised_loss`, incl. the model's extra terms), backward, Adam
step) and the inference milliseconds per frame (eval mode, no gradients). It runs on CUDA when
available. On a CPU the paper-crop rows default to a batch of 2 (``--batch`` to change it; the
batch used is printed); ``--scaffold`` adds the VOICED scaffolding timings.

    python bench/models.py                           # synthetic + paper rows, all models
    python bench/models.py --rows synthetic --repeats 5
    python bench/models.py --rows indoor --batch 12 --models kbnet
    python bench/models.py --scaffold-only
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from typing import Any

import numpy as np
import torch
from scipy.interpolate import LinearNDInterpolator
from scipy.spatial import Delaunay
from torch.utils.flop_counter import FlopCounterMode

from uncle_bench.api import Batch
from uncle_bench.ops.losses import LossWeights, unsupervised_loss
from uncle_bench.ops.scaffold import linear_interpolate
from uncle_bench_plugins.models import build_fusionnet, build_kbnet, build_voiced
from uncle_bench_plugins.models.fusionnet import ScaffNetInitWarning
from uncle_bench_plugins.models.voiced import Scaffolder

BUILDERS = {"voiced": build_voiced, "fusionnet": build_fusionnet, "kbnet": build_kbnet}
ROWS = {
    # name: (setting, height, width, paper batch, points per frame)
    "synthetic": ("indoor", 48, 64, 8, 150),
    "synthetic-outdoor": ("outdoor", 48, 160, 8, 600),
    "indoor": ("indoor", 416, 512, 12, 1500),
    "outdoor": ("outdoor", 320, 768, 8, 12000),
}
PAPER_ROWS = ("indoor", "outdoor")


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def lidar_like(height: int, width: int, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """A sparse map with ~n_points on 64 scan lines in the lower 70% of the image."""
    sparse = np.zeros((height, width), np.float32)
    rows = np.unique(np.linspace(int(height * 0.3), height - 1, 64).astype(int))
    per_row = max(1, min(width, n_points // len(rows)))
    for r in rows:
        cols = rng.choice(width, size=per_row, replace=False)
        sparse[r, cols] = rng.uniform(2.0, 80.0, size=cols.size)
    return sparse


def scattered(
    height: int, width: int, n_points: int, rng: np.random.Generator, far: float
) -> np.ndarray:
    sparse = np.zeros((height, width), np.float32)
    idx = rng.choice(height * width, size=min(n_points, height * width), replace=False)
    sparse.flat[idx] = rng.uniform(0.3, far, size=idx.size)
    return sparse


def make_batch(
    setting: str, height: int, width: int, batch: int, points: int, device, seed=0
) -> Batch:
    rng = np.random.default_rng(seed)
    if setting == "outdoor" and height * width >= 100_000:
        maps = [lidar_like(height, width, points, rng) for _ in range(batch)]
    else:
        maps = [
            scattered(height, width, points, rng, 7.0 if setting == "indoor" else 80.0)
            for _ in range(batch)
        ]
    sparse = torch.from_numpy(np.stack(maps)[:, None])
    g = torch.Generator().manual_seed(seed)
    image = torch.rand(batch, 3, height, width, generator=g)
    k = torch.tensor(
        [[0.8 * width, 0.0, width / 2], [0.0, 0.8 * width, height / 2], [0.0, 0.0, 1.0]]
    )
    b = Batch(
        image=image,
        prev=torch.rand(batch, 3, height, width, generator=g),
        next=torch.rand(batch, 3, height, width, generator=g),
        sparse_depth=sparse,
        validity=(sparse > 0).float(),
        intrinsics=k.repeat(batch, 1, 1),
    )
    return b.to(device)


def gflops(fn) -> float:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops() / 1e9


def bench_model(
    name: str, row: str, batch: int, repeats: int, warmup: int, device
) -> dict[str, Any]:
    setting, height, width, _, points = ROWS[row]
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ScaffNetInitWarning)
        model = BUILDERS[name](setting).to(device)
    info = model.describe()
    data = make_batch(setting, height, width, batch, points, device)
    one = make_batch(setting, height, width, 1, points, device, seed=1)

    model.eval()
    with torch.no_grad():
        depth_gflops = gflops(
            lambda: model.forward_depth(one.image, one.sparse_depth, one.validity, one.intrinsics)
        )
        pose_gflops = gflops(lambda: model.forward_pose(one.image, one.prev))
        prior = getattr(model, "prior_net", None)
        prior_gflops = gflops(lambda: prior(one.sparse_depth)) if prior is not None else None

    # training step
    model.train()
    optimizer = torch.optim.Adam(
        [
            {"params": model.depth_parameters()},
            {"params": model.pose_parameters()},
        ],
        lr=1e-4,
    )
    weights = LossWeights()

    def step():
        optimizer.zero_grad(set_to_none=True)
        total, _, _ = unsupervised_loss(model, data, weights)
        total.backward()
        optimizer.step()

    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    for _ in range(warmup):
        step()
    _sync(device)
    step_times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        _sync(device)
        step_times.append(time.perf_counter() - t0)
    train_s = min(step_times)
    peak_gb = torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None

    # inference (a fresh sparse map each repeat would defeat VOICED's cache: clear it)
    model.eval()
    with torch.no_grad():
        for _ in range(warmup):
            model.forward_depth(data.image, data.sparse_depth, data.validity, data.intrinsics)
        _sync(device)
        times = []
        for _ in range(repeats):
            if hasattr(model, "scaffolder"):
                model.scaffolder.clear()
            t0 = time.perf_counter()
            model.forward_depth(data.image, data.sparse_depth, data.validity, data.intrinsics)
            _sync(device)
            times.append(time.perf_counter() - t0)
    infer_ms = 1000 * min(times) / batch
    return {
        "model": name,
        "row": row,
        "setting": setting,
        "size": f"{height}x{width}",
        "batch": batch,
        "points": points,
        "depth_params": info["depth_parameters"],
        "frozen_params": info["frozen_parameters"],
        "pose_params": info["pose_parameters"],
        "depth_gflops": depth_gflops,
        "pose_gflops": pose_gflops,
        "prior_gflops_of_depth": prior_gflops,
        "train_step_s": train_s,
        "train_step_s_all": step_times,
        "infer_ms_per_frame": infer_ms,
        "peak_gpu_gb": peak_gb,
        "repeats": repeats,
        "warmup": warmup,
    }


def _best(fn, n: int) -> float:
    """Minimum wall time of ``n`` calls ``fn(i)`` (robust to a busy machine)."""
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t0)
    return min(times)


def _scaffold_case(label: str, maps: list[np.ndarray], n: int) -> dict[str, Any]:
    h, w = maps[0].shape
    gy, gx = np.mgrid[0:h, 0:w]
    query = np.stack([gy.ravel(), gx.ravel()], axis=1)

    def official(m):
        ys, xs = np.nonzero(m)
        interpolator = LinearNDInterpolator(np.stack([ys, xs], 1), m[ys, xs], fill_value=0)
        return interpolator(query).reshape(h, w)

    def point_location(m):  # the previous uncle_bench.ops.scaffold: find_simplex per pixel
        ys, xs = np.nonzero(m)
        points = np.stack([ys, xs], 1).astype(np.float64)
        tri = Delaunay(points)
        simplex = tri.find_simplex(query.astype(np.float64))
        inside = simplex >= 0
        trans = tri.transform[simplex[inside]]
        bary2 = np.einsum("mij,mj->mi", trans[:, :2], query[inside] - trans[:, 2])
        bary = np.concatenate([bary2, 1.0 - bary2.sum(axis=1, keepdims=True)], axis=1)
        flat = np.zeros(h * w)
        flat[inside] = (bary * m[ys, xs][tri.simplices[simplex[inside]]]).sum(axis=1)
        return flat.reshape(h, w)

    sparse = torch.from_numpy(np.stack(maps)[:, None])
    validity = (sparse > 0).float()
    cache = Scaffolder(cache_bytes=1 << 30)
    cache(sparse, validity)
    k = len(maps)
    return {
        "case": label,
        "points": int(np.mean([(m > 0).sum() for m in maps])),
        "official_LinearNDInterpolator_ms": 1000 * _best(lambda i: official(maps[i % k]), n),
        "find_simplex_ms": 1000 * _best(lambda i: point_location(maps[i % k]), n),
        "rasterised_ms": 1000 * _best(lambda i: linear_interpolate(maps[i % k], "zero"), n),
        "scaffolder_batch8_threads_ms_per_frame": 1000
        * _best(lambda i: Scaffolder(cache_bytes=0)(sparse, validity), n)
        / k,
        "scaffolder_cache_hit_ms_per_frame": 1000 * _best(lambda i: cache(sparse, validity), n) / k,
    }


def bench_scaffold(repeats: int) -> list[dict[str, Any]]:
    """VOICED scaffolding per frame (min over ``repeats``): the official LinearNDInterpolator vs
    the rasterising ``linear_interpolate``, plus the model's Scaffolder on a batch of 8 (thread
    pool, no cache) and on a cache hit."""
    rng = np.random.default_rng(0)
    cases = [
        ("48x64, 150 pts", [scattered(48, 64, 150, rng, 7.0) for _ in range(8)]),
        ("416x512, 1500 pts", [scattered(416, 512, 1500, rng, 7.0) for _ in range(8)]),
        ("320x768, ~12000 lidar pts", [lidar_like(320, 768, 12000, rng) for _ in range(8)]),
    ]
    return [_scaffold_case(label, maps, max(1, repeats)) for label, maps in cases]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--models", default="voiced,fusionnet,kbnet")
    parser.add_argument(
        "--rows", default="synthetic,indoor,outdoor", help=f"comma list of {sorted(ROWS)}"
    )
    parser.add_argument(
        "--batch",
        type=int,
        default=None,
        help="batch for the paper-crop rows (default: paper batch on CUDA, 2 on CPU)",
    )
    parser.add_argument(
        "--repeats", type=int, default=None, help="timed steps (default 5 on CUDA, 1 on CPU)"
    )
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--device", default=None, help="cuda or cpu (default: cuda if available)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--scaffold", action="store_true", help="also time VOICED scaffolding")
    parser.add_argument("--scaffold-only", action="store_true")
    parser.add_argument("--json", default=None, help="write the results to this JSON file")
    args = parser.parse_args(argv)

    device = torch.device(args.device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if args.threads:
        torch.set_num_threads(args.threads)
    repeats = args.repeats or (5 if device.type == "cuda" else 1)
    name = (
        torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else f"CPU ({torch.get_num_threads()} threads)"
    )
    print(
        f"device: {device} [{name}]  torch {torch.__version__}  repeats {repeats}  warmup {args.warmup}"
    )
    results: dict[str, Any] = {
        "device": str(device),
        "device_name": name,
        "rows": [],
        "scaffold": [],
    }

    if not args.scaffold_only:
        header = (
            f"{'model':<10}{'row':<18}{'size':>9}{'batch':>6}{'depth params':>14}{'frozen':>10}"
            f"{'pose':>10}{'GFLOPs d/f':>11}{'GFLOPs p/f':>11}{'train s':>9}{'infer ms/f':>11}"
        )
        print(header)
        print("-" * len(header))
        for row in args.rows.split(","):
            row = row.strip()
            if row not in ROWS:
                raise SystemExit(f"unknown row {row!r}; known: {sorted(ROWS)}")
            paper_batch = ROWS[row][3]
            if row in PAPER_ROWS:
                batch = args.batch or (paper_batch if device.type == "cuda" else 2)
            else:
                batch = paper_batch
            for model_name in args.models.split(","):
                r = bench_model(model_name.strip(), row, batch, repeats, args.warmup, device)
                r["paper_batch"] = paper_batch
                results["rows"].append(r)
                note = "" if batch == paper_batch else f"  (paper batch {paper_batch})"
                mem = f"  peak {r['peak_gpu_gb']:.1f} GiB" if r["peak_gpu_gb"] is not None else ""
                if r["prior_gflops_of_depth"] is not None:
                    note += f"  (ScaffNet {r['prior_gflops_of_depth']:.2f} of the GFLOPs)"
                print(
                    f"{r['model']:<10}{row:<18}{r['size']:>9}{batch:>6}{r['depth_params']:>14,}"
                    f"{r['frozen_params']:>10,}{r['pose_params']:>10,}{r['depth_gflops']:>11.2f}"
                    f"{r['pose_gflops']:>11.2f}{r['train_step_s']:>9.3f}{r['infer_ms_per_frame']:>11.1f}"
                    f"{note}{mem}",
                    flush=True,
                )
    if args.scaffold or args.scaffold_only:
        print(
            "\nVOICED scaffolding, ms per frame on the CPU (min over repeats): official ="
            " LinearNDInterpolator (the official VOICED code), simplex = find_simplex per pixel"
            " (uncle_bench.ops.scaffold before), raster = uncle_bench.ops.scaffold now, batch8 = the"
            " model's Scaffolder on 8 frames (thread pool), cached = a cache hit"
        )
        print(
            f"{'case':<28}{'points':>7}{'official':>10}{'simplex':>9}{'raster':>9}"
            f"{'batch8':>9}{'cached':>9}"
        )
        for s in bench_scaffold(max(3, repeats)):
            results["scaffold"].append(s)
            print(
                f"{s['case']:<28}{s['points']:>7}{s['official_LinearNDInterpolator_ms']:>10.1f}"
                f"{s['find_simplex_ms']:>9.1f}{s['rasterised_ms']:>9.1f}{s['scaffolder_batch8_threads_ms_per_frame']:>9.1f}"
                f"{s['scaffolder_cache_hit_ms_per_frame']:>9.2f}"
            )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
