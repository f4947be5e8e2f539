"""Can a twin be learned without ground truth? Four probes per synthetic twin.

1. **Loss of the truth against the loss of the interpolation** (spec/synthetic-feasibility.md):
   the unsupervised loss (given poses; the ``quick`` preset's loss for the twin's setting, its
   ``loss.per_setting`` entry applied, or ``--w-smoothness`` / ``--smoothness``) of fixed depth
   maps on the first 16 training triplets: the rendered depth (sky set to the setting's maximum prediction depth; the
   measured values at the sparse points, as ``scaffold-unet`` keeps them), the nearest-filled
   linear scaffold that ``scaffold-unet`` starts from, that scaffold scaled by 0.8 and 1.25, and
   a collapsed ``scaffold-unet`` (its minimum depth everywhere but at the measurements, which its
   masked residual keeps). If the truth does not score lower than the scaffold there is nothing
   to learn; if the collapsed map scores lower than the scaffold, collapse is downhill.
2. **Flat maps**: the photometric loss of depth maps that are constant (the measurements kept)
   at 1, 3, 10 and 30 times the minimum depth, with the share of pixels projecting into the next
   frame. A loss lower at the minimum than above it is a basin a collapsed model can sit in.
3. **Photometric sensitivity by depth**: how much the photometric terms (color + structure) rise
   when the true depth of the pixels in one depth bin is scaled by 0.8 or 1.25, divided by the
   bin's pixel share. Near zero means the images do not constrain those pixels.
4. With ``--steps N``: train ``scaffold-unet`` for N steps (batch 8, Adam ``--lr``, given poses),
   then the MAE per depth bin of the untrained model (the scaffold) and the trained one, both on
   the evaluation ground truth inside the protocol's crop and on the dense rendered depth of every
   12th training triplet. The two sets of pixels differ: an outdoor twin's evaluation ground
   truth, like KITTI's, exists only where the lidar sees.

Usage::

    python bench/feasibility.py [--twins synthetic-kitti ...] [--w-smoothness 0.1]
        [--smoothness metric|mean_normalised|mean_normalised_inverse] [--steps 200]
        [--lr 1e-3] [--option height=96 ...] [--threads 2] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from uncle_bench.api import load_registry  # noqa: E402
from uncle_bench.engine.config import PRESETS  # noqa: E402
from uncle_bench.engine.stream import BatchStream, make_batch  # noqa: E402
from uncle_bench.evaluation.errors import bottom_center_crop, evaluate  # noqa: E402
from uncle_bench.ops.geometry import warp  # noqa: E402
from uncle_bench.ops.losses import LossWeights, unsupervised_loss  # noqa: E402
from uncle_bench.ops.scaffold import scaffold_batch  # noqa: E402

BINS = {"indoor": [0.0, 1.5, 3.0, 5.0, 10.0], "outdoor": [0.0, 5.0, 10.0, 20.0, 40.0, 100.0]}


class FixedDepth:
    """Stands in for a model in :func:`unsupervised_loss`: returns a given depth map."""

    def __init__(self, depth: torch.Tensor, max_depth: float, setting: str | None = None):
        self.depth = depth
        self.max_depth = max_depth
        self.setting = setting  # the loss's per-setting weights follow it

    def forward_depth(self, *inputs):
        return self.depth

    def extra_losses(self, *inputs):
        return {}


def _triplets(adapter, indices):
    """The training triplets (their given poses included) and the dense depth of frame t."""
    batch = make_batch(adapter, indices)
    truth = torch.stack([adapter.train_depth(i) for i in indices])
    return batch, truth


def probe_losses(
    adapter, weights: LossWeights, depth_range: tuple[float, float], n: int = 16
) -> dict[str, dict[str, float]]:
    """``{label: {"total": ..., term: ...}}`` on the first ``n`` training triplets of ``adapter``
    (given poses) for the truth, the scaffold, the scaled scaffolds and a collapsed map;
    ``depth_range`` is scaffold-unet's prediction range (sky -> its maximum)."""
    min_depth, max_depth = depth_range
    batch, truth = _triplets(adapter, range(min(n, adapter.num_train())))
    measured = batch.validity > 0
    truth = torch.where(truth > 0, truth, torch.full_like(truth, max_depth))
    # the measured values where there are measurements, as scaffold-unet's output keeps them
    truth = torch.where(measured, batch.sparse_depth, truth)
    scaffold = scaffold_batch(batch.sparse_depth, fill="nearest")
    # a collapsed scaffold-unet: the minimum depth everywhere but at the measurements
    collapsed = torch.where(measured, batch.sparse_depth, torch.full_like(truth, min_depth))
    out = {}
    for label, depth in [
        ("truth", truth),
        ("scaffold", scaffold),
        ("scaffold x 0.8", scaffold * 0.8),
        ("scaffold x 1.25", scaffold * 1.25),
        ("collapsed", collapsed),
    ]:
        total, terms, _ = unsupervised_loss(
            FixedDepth(depth, max_depth, adapter.setting), batch, weights, pose_source="dataset"
        )
        out[label] = {"total": float(total), **{k: float(v) for k, v in terms.items()}}
    return out


def probe_weights(
    setting: str, w_smoothness: float | None = None, smoothness: str | None = None
) -> LossWeights:
    """The ``quick`` preset's loss weights for ``setting`` (its ``per_setting`` entry applied),
    with ``w_smoothness`` / ``smoothness`` replaced where given."""
    weights = LossWeights(**PRESETS["quick"]["loss"]).for_setting(setting)
    changes = {k: v for k, v in (("w_smoothness", w_smoothness), ("smoothness", smoothness))
               if v is not None}
    return weights.model_copy(update=changes) if changes else weights


def loss_probe(adapter, depth_range: tuple[float, float], weights: LossWeights) -> None:
    print(
        f"  loss at w_smoothness {weights.w_smoothness} on {weights.smoothness} depth, edge "
        f"weight exp(-{weights.edge_sharpness:g} |grad I|) (16 training triplets, given poses):"
    )
    for label, terms in probe_losses(adapter, weights, depth_range).items():
        parts = "  ".join(f"{k} {v:.4f}" for k, v in terms.items() if k != "total")
        print(f"    {label:16s} total {terms['total']:.4f}   ({parts})")


def flat_probe(adapter, min_depth: float, max_depth: float, n: int = 16) -> None:
    """Photometric loss of flat maps (depth ``d`` everywhere but at the measurements) from the
    minimum depth up: a loss that falls towards the minimum means a collapsed model sits in a
    basin (most pixels then project out of the adjacent frames and read their border)."""
    batch, _ = _triplets(adapter, range(min(n, adapter.num_train())))
    photometric = LossWeights(w_sparse_depth=0.0, w_smoothness=0.0)
    free = batch.validity == 0
    print("  flat maps (the measurements kept), photometric loss / share projecting into t+1:")
    for factor in (1, 3, 10, 30):
        level = min(min_depth * factor, max_depth)
        depth = torch.where(free, torch.full_like(batch.sparse_depth, level), batch.sparse_depth)
        total, _, _ = unsupervised_loss(
            FixedDepth(depth, max_depth, adapter.setting), batch, photometric, pose_source="dataset"
        )
        _, inside = warp(batch.next, depth, batch.intrinsics, batch.pose_next)
        print(f"    {level:6.2f} m   {float(total):.4f}   {float(inside[free].mean()):.3f}")


def photometric_probe(adapter, max_depth: float, bins: list[float]) -> None:
    batch, truth = _triplets(adapter, range(min(32, adapter.num_train())))
    truth = torch.where(truth > 0, truth, torch.full_like(truth, max_depth))
    photometric = LossWeights(w_sparse_depth=0.0, w_smoothness=0.0)

    def loss(depth):
        total, _, _ = unsupervised_loss(
            FixedDepth(depth, max_depth, adapter.setting), batch, photometric, pose_source="dataset"
        )
        return float(total)

    base = loss(truth)
    motion = float(batch.pose_prev[:, :3, 3].norm(dim=1).median())
    print(f"  photometric rise per unit pixel share (median motion {motion:.2f} m per frame):")
    for lo, hi in zip(bins[:-1], bins[1:]):
        inside = (truth >= lo) & (truth < hi)
        share = float(inside.float().mean())
        if share == 0:
            continue
        rises = [(loss(torch.where(inside, truth * f, truth)) - base) / share for f in (0.8, 1.25)]
        print(
            f"    {lo:5.1f}-{hi:5.1f} m  share {share:.3f}   x0.8 {rises[0]:+.3f}   x1.25 {rises[1]:+.3f}"
        )


def _binned_mae(model, frames, bins) -> np.ndarray:
    """``[[sum |d - gt|, count] per bin]`` over ``frames``: (image, sparse, validity, K, gt, crop)."""
    sums = np.zeros((len(bins) - 1, 2))
    with torch.no_grad():
        for image, sparse, validity, K, gt, crop in frames:
            depth = model.forward_depth(image[None], sparse[None], validity[None], K[None])[0, 0]
            depth, gt = (
                bottom_center_crop(depth.numpy(), crop),
                bottom_center_crop(gt.numpy(), crop),
            )
            error = np.abs(depth - gt)
            for j, (lo, hi) in enumerate(zip(bins[:-1], bins[1:])):
                inside = (gt > 0) & (gt >= lo) & (gt < hi)
                sums[j] += [error[inside].sum(), inside.sum()]
    return sums


def training_probe(registry, adapter, bins, steps, lr, weights: LossWeights, seed) -> None:
    torch.manual_seed(seed)
    untrained = registry.model("scaffold-unet")(adapter.setting).eval()
    model = registry.model("scaffold-unet")(adapter.setting)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    stream = iter(BatchStream(adapter, 8, seed, 1, None))
    start = time.perf_counter()
    before = evaluate(untrained, adapter, batch_size=8)
    for _ in range(steps):
        loss, _, _ = unsupervised_loss(model, next(stream), weights, pose_source="dataset")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    model.eval()
    after = evaluate(model, adapter, batch_size=8)
    print(
        f"  {steps} steps at lr {lr} ({time.perf_counter() - start:.0f} s): evaluation MAE "
        f"{before['mae']:.1f} -> {after['mae']:.1f} mm, RMSE {before['rmse']:.1f} -> "
        f"{after['rmse']:.1f} mm"
    )
    crop = adapter.protocol.crop
    evaluation = [
        (s.image, s.sparse_depth, s.validity, s.intrinsics, s.ground_truth[0], crop)
        for s in adapter.iter_eval()
    ]
    training = []
    for i in range(0, adapter.num_train(), 12):
        s = adapter.train_sample(i)
        training.append(
            (s.image, s.sparse_depth, s.validity, s.intrinsics, adapter.train_depth(i)[0], None)
        )
    for label, frames in [
        ("evaluation ground truth, protocol crop", evaluation),
        ("dense depth of training frames", training),
    ]:
        a, b = _binned_mae(untrained, frames, bins), _binned_mae(model, frames, bins)
        total = a[:, 1].sum()
        print(f"  MAE by depth on the {label} (mm, untrained -> trained):")
        for j, (lo, hi) in enumerate(zip(bins[:-1], bins[1:])):
            n = max(a[j, 1], 1)
            print(
                f"    {lo:5.1f}-{hi:5.1f} m  share {a[j, 1] / total:.3f}   "
                f"{1000 * a[j, 0] / n:8.0f} -> {1000 * b[j, 0] / n:8.0f}"
            )
        print(
            f"    all            {1000 * a[:, 0].sum() / total:8.0f} -> "
            f"{1000 * b[:, 0].sum() / total:8.0f}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--twins", nargs="+", default=["synthetic-nyu_v2", "synthetic-kitti"])
    parser.add_argument("--w-smoothness", type=float, default=None,
                        help="smoothness weight (default: the quick preset's for the setting)")
    parser.add_argument("--smoothness", default=None,
                        choices=["metric", "mean_normalised", "mean_normalised_inverse"],
                        help="what smoothness acts on (default: the quick preset's)")
    parser.add_argument("--steps", type=int, default=0, help="training probe steps (0: skip)")
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--num-train", type=int, default=384)
    parser.add_argument("--num-eval", type=int, default=64)
    parser.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra twin option, e.g. height=96 (numbers are parsed as numbers)",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    registry = load_registry()
    for name in args.twins:
        options = {"num_train": args.num_train, "num_eval": args.num_eval}
        for item in args.option:
            key, _, value = item.partition("=")
            options[key] = float(value) if value.replace(".", "", 1).isdigit() else value
            if isinstance(options[key], float) and options[key].is_integer():
                options[key] = int(options[key])
        adapter = registry.dataset(name)(None, options)
        adapter.prepare()
        min_depth, max_depth = registry.model("scaffold-unet")(adapter.setting).prediction_range
        bins = BINS[adapter.setting]
        print(f"{name} ({adapter.setting}, {adapter.num_train()} training triplets)")
        weights = probe_weights(adapter.setting, args.w_smoothness, args.smoothness)
        loss_probe(adapter, (min_depth, max_depth), weights)
        flat_probe(adapter, min_depth, max_depth)
        photometric_probe(adapter, max_depth, bins)
        if args.steps > 0:
            training_probe(
                registry, adapter, bins, args.steps, args.lr, weights, args.seed
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
