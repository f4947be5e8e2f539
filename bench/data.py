"""Loading throughput of the six real-dataset adapters on fixture trees at realistic sizes.

For each adapter it writes a tree in the publisher's own format (``tests/publisher_fixtures.py``)
at the real frame sizes (KITTI raw 1242x375 triplets with 1216x352 validation frames, Virtual
KITTI 2 1242x375, Waymo FRONT 1920x1280 with a 64-beam TOP lidar, NYUv2 640x480, ScanNet colour
1296x968 in a ``.sens``, VOID 640x480), prepares it (timed once), then reads every training and
evaluation sample through a ``torch.utils.data.DataLoader`` with ``--workers`` worker processes
(training samples cropped to the dataset's training crop in the worker and collated into batches,
as the run's batch stream does) and prints samples per second.
It then times one training step of each paper model (``bench/models.py``'s ``bench_model``, the
outdoor row 320x768, ``--batch``) and prints what the slowest consumes, and the ratio.

    python bench/data.py                              # all six, 2 workers
    python bench/data.py --datasets kitti waymo --workers 4 --frames 32
    python bench/data.py --no-models                  # loading only
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent / "tests"), str(HERE)]

import publisher_fixtures as fx  # noqa: E402

from uncle_bench.api import collate  # noqa: E402
from uncle_bench.core.loader import get_registry  # noqa: E402
from uncle_bench.engine.stream import crop_sample  # noqa: E402


class _Split(Dataset):
    """Training samples cropped in the worker to the dataset's training crop at a seeded random
    place, as the run's batch stream does (``uncle_bench.engine.stream``); evaluation samples
    whole."""

    def __init__(self, adapter, train: bool):
        self.adapter, self.train = adapter, train

    def __len__(self):
        return self.adapter.num_train() if self.train else self.adapter.num_eval()

    def __getitem__(self, i):
        if not self.train:
            return self.adapter.eval_sample(i)
        sample = self.adapter.train_sample(i)
        crop = self.adapter.train_crop
        h, w = sample.image.shape[-2:]
        if crop is None or crop[0] > h or crop[1] > w:
            return sample
        rng = np.random.default_rng(i)
        return crop_sample(sample, crop, int(rng.integers(0, w - crop[1] + 1)), h - crop[0])


def _first(batch):
    return batch


def write_tree(name: str, root: Path, frames: int) -> dict:
    """A realistic-size tree of ``name``; returns the adapter options."""
    opts: dict = {"format": "publisher"}
    if name == "kitti":
        fx.write_kitti(root, h=375, w=1242, frames=tuple(range(5, 5 + frames)), n_val=frames,
                       val_size=(352, 1216))
    elif name == "vkitti":
        fx.write_vkitti(root, h=375, w=1242, n_frames=frames // 2 + 2, step=0.5)
        fx.write_kitti_masks(root.parent / "vkitti-masks", h=375, w=1242, n=8)
        opts.update(kitti_root=str(root.parent / "vkitti-masks"), masks_per_frame=1,
                    test_masks_per_frame=1)
    elif name == "waymo":
        n = max(frames // 2, 3)
        for split in ("training", "validation"):
            scene = fx.waymo_scene(n_frames=n, size=(1280, 1920), top_shape=(64, 1200))
            fx.write_tfrecord(root / split / "segment-1.tfrecord",
                              [fx.waymo_frame_bytes(scene, fr) for fr in scene["frames"]])
        opts["test_subsample"] = 1
    elif name == "nyu_v2":
        fx.write_nyu(root, n_labeled=frames, test=tuple(range(1, frames + 1)), n_raw=frames + 20)
    elif name == "scannet":
        fx.write_scannet(root, n_frames=frames + 2)
        opts.update(train_subsample=1, test_subsample=1, min_points_train=10, min_points_test=10)
    elif name == "void":
        fx.write_void(root, h=480, w=640, n_train=30 + 20 + frames, n_test=frames)
    else:
        raise SystemExit(f"unknown dataset {name}")
    return opts


def throughput(adapter, train: bool, workers: int, batch: int, epochs: int) -> tuple[int, float]:
    loader = DataLoader(_Split(adapter, train), batch_size=batch, num_workers=workers,
                        collate_fn=collate if train else _first,
                        persistent_workers=workers > 0)
    next(iter(loader))  # start the workers, warm caches
    count, t0 = 0, time.perf_counter()
    for _ in range(epochs):
        for b in loader:
            count += len(b)
    return count, count / (time.perf_counter() - t0)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", nargs="+",
                    default=["kitti", "vkitti", "waymo", "nyu_v2", "scannet", "void"])
    ap.add_argument("--frames", type=int, default=16, help="training frames per tree (about)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batch", type=int, default=4, help="loader batch and model batch")
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--no-models", action="store_true")
    ap.add_argument("--keep", help="write the trees here (default: a temporary folder)")
    args = ap.parse_args(argv)
    torch.set_num_threads(max(1, os.cpu_count() or 1))
    print(f"cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}, workers {args.workers}, "
          f"loader batch {args.batch}")
    base = Path(args.keep or tempfile.mkdtemp(prefix="uncle-bench-data-"))
    rates = {}
    for name in args.datasets:
        root = base / name
        root.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        opts = write_tree(name, root, args.frames)
        written = time.perf_counter() - t0
        adapter = get_registry().dataset(name)(str(root), opts)
        t0 = time.perf_counter()
        summary = adapter.prepare_dataset(force=True)
        prepared = time.perf_counter() - t0
        adapter.prepare()
        s = adapter.train_sample(0)
        e = adapter.eval_sample(0)
        n_tr, r_tr = throughput(adapter, True, args.workers, args.batch, args.epochs)
        n_ev, r_ev = throughput(adapter, False, args.workers, args.batch, args.epochs)
        rates[name] = r_tr
        print(f"{name:8s} train {tuple(s.image.shape[1:])} x{summary['num_train']:<4d} "
              f"{r_tr:7.1f} samples/s | eval {tuple(e.image.shape[1:])} x{summary['num_eval']:<4d} "
              f"{r_ev:7.1f} samples/s | write {written:5.1f} s, prepare {prepared:5.1f} s "
              f"({n_tr} + {n_ev} samples read)", flush=True)
    if args.no_models:
        return
    from models import bench_model

    steps = {}
    for model in ("voiced", "fusionnet", "kbnet"):
        r = bench_model(model, "outdoor", args.batch, repeats=2, warmup=1, device=torch.device("cpu"))
        steps[model] = r["train_step_s"]
        print(f"{model:9s} training step 320x768 batch {args.batch}: {r['train_step_s']:.2f} s "
              f"= {args.batch / r['train_step_s']:.2f} samples/s", flush=True)
    slowest = max(steps, key=steps.get)
    need = args.batch / steps[slowest]
    fastest = min(steps, key=steps.get)
    print(f"slowest model {slowest} consumes {need:.2f} samples/s; loading / consumption: "
          + ", ".join(f"{n} {r / need:.1f}x" for n, r in rates.items()))
    print(f"(against the fastest, {fastest} at {args.batch / steps[fastest]:.2f} samples/s: "
          + ", ".join(f"{n} {r * steps[fastest] / args.batch:.1f}x" for n, r in rates.items()) + ")")


if __name__ == "__main__":
    main()
