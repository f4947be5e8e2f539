"""Virtual KITTI 2 (2.0.3), read from its archives extracted into one tree.

``--root`` holds the rgb, depth and textgt archives (merged, or each in its own
``vkitti_2.0.3_{rgb,depth,textgt}/`` folder)::

    SceneXX/<variation>/frames/rgb/Camera_{0,1}/rgb_%05d.jpg       1242x375
    SceneXX/<variation>/frames/depth/Camera_{0,1}/depth_%05d.png   uint16 centimetres
    SceneXX/<variation>/intrinsic.txt   frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]
    SceneXX/<variation>/extrinsic.txt   frame cameraID r1,1 r1,2 r1,3 t1 ... 0 0 0 1 (world -> camera)

Depth is ``I / 100`` metres; >= 650 m is sky and becomes 0 (invalid) in the ground truth and the
sparse depth. VKITTI has no lidar: as the UnCLe setup script, sparse depth is the ground truth
sampled by a KITTI ``velodyne_raw`` mask (its nonzero pixels rescaled to the VKITTI size), from
the 2011_09_28 drives of the KITTI root (``kitti_root`` / ``--kitti-root`` /
``$UNCLE_BENCH_KITTI_ROOT``); each frame gives ``masks_per_frame`` training samples (official:
50) and ``test_masks_per_frame`` evaluation samples (official: 5), each with a mask drawn by a
seeded generator and recorded in the manifest, so the sparse depth is made when read, exactly
the same each time. Training triplets are frames t-1, t, t+1 of one camera, kept when the camera
moved between 0.1 and 5.0 m to each neighbour; ``Scene02`` is the test scene. The relative poses
come from the extrinsics.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from uncle_bench.api import EvalProtocol, derive_seed

from ..file_lists import VirtualKITTI as VKITTILists
from .base import (
    DatasetError,
    Frames,
    Prep,
    PublisherAdapter,
    PublisherOptions,
    read_rgb,
    read_uint16,
)
from .file_checks import check_samples, depth_problem, read_text
from .manifest import file_sizes

VARIATIONS = ("15-deg-left", "15-deg-right", "30-deg-left", "30-deg-right", "clone", "fog",
              "morning", "overcast", "rain", "sunset")
SKY_M = 650.0
KITTI_PREFIX = "@kitti/"


class VKITTIOptions(PublisherOptions):
    kitti_root: str | None = Field(None, description="the KITTI root whose velodyne_raw maps "
                                   "give the lidar masks (default $UNCLE_BENCH_KITTI_ROOT)")
    mask_drives: str = Field("2011_09_28_drive_*", description="glob of the KITTI train drives "
                             "whose image_02 velodyne_raw maps are the mask pool")
    masks_per_frame: int = Field(50, ge=1, description="training samples (masks) per frame")
    test_masks_per_frame: int = Field(5, ge=1, description="evaluation samples per test frame")
    test_scenes: list[str] = Field(["Scene02"], description="scenes used for evaluation")
    mask_seed: int = Field(0, ge=0, description="seed of the mask draws")
    min_motion: float = Field(0.1, ge=0, description="least camera motion (m) to each neighbour")
    max_motion: float = Field(5.0, gt=0, description="most camera motion (m) to each neighbour")


def read_table(path: Path, columns: int) -> dict[tuple[int, int], np.ndarray]:
    """``{(frame, camera): values}`` of a VKITTI text table with a header line."""
    if not path.is_file():
        raise DatasetError(f"VKITTI file not found: {path} (from vkitti_2.0.3_textgt.tar)")
    lines = read_text(path, "VKITTI table", f"a header line, then rows of {columns} numbers "
                      "(from vkitti_2.0.3_textgt.tar)").splitlines()
    out = {}
    for number, line in enumerate(lines[1:], start=2):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != columns:
            raise DatasetError(f"{path}, line {number}: {len(parts)} columns, expected {columns}")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise DatasetError(f"{path}, line {number}: not numbers: {line!r}") from None
        out[(int(values[0]), int(values[1]))] = np.array(values[2:], dtype=np.float64)
    return out


def _base(root: Path, kind: str) -> Path:
    """The folder whose ``Scene*/`` holds ``kind`` (rgb, depth, textgt)."""
    for cand in (root, root / f"vkitti_2.0.3_{kind}", root / "vkitti_2.0.3"):
        if any(cand.glob("Scene*/*/frames/rgb" if kind == "rgb" else
                         "Scene*/*/frames/depth" if kind == "depth" else "Scene*/*/intrinsic.txt")):
            return cand
    raise DatasetError(f"dataset 'vkitti': no {kind} under {root} (expected Scene*/<variation>/"
                       f"{'frames/' + kind if kind != 'textgt' else 'intrinsic.txt'}, from "
                       f"vkitti_2.0.3_{kind}.tar)")


@lru_cache(maxsize=512)
def _mask_points(path: str) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    raw = read_uint16(path, "KITTI velodyne_raw mask")
    ys, xs = np.nonzero(raw)
    return ys, xs, raw.shape


class VirtualKITTI(PublisherAdapter):
    """Virtual KITTI 2 with sparse depth from KITTI lidar masks."""

    name = "vkitti"
    setting = "outdoor"
    protocol = EvalProtocol(1e-3, 100.0, (240, 1216))
    train_crop = (320, 768)
    Options: ClassVar = VKITTIOptions
    file_lists = VKITTILists
    source = ("the Virtual KITTI 2 archives vkitti_2.0.3_{rgb,depth,textgt}.tar extracted into "
              "one tree (europe.naverlabs.com/proxy-virtual-worlds-vkitti-2), plus a KITTI root "
              "for the lidar masks")

    def _given_kitti_root(self) -> str | None:
        return self.parsed.kitti_root or os.environ.get("UNCLE_BENCH_KITTI_ROOT") or None

    def kitti_root(self) -> Path:
        """The option ``kitti_root``, else ``$UNCLE_BENCH_KITTI_ROOT``, else the KITTI root the
        manifest records from ``prepare``."""
        recorded = (self._manifest or {}).get("local", {}).get("kitti_root")
        value = self._given_kitti_root() or recorded
        if not value:
            raise DatasetError("dataset 'vkitti' samples its sparse depth with KITTI lidar masks: "
                               "name the KITTI root with --kitti-root, the option kitti_root or "
                               "$UNCLE_BENCH_KITTI_ROOT")
        return Path(value).expanduser()

    def local_paths(self) -> dict[str, str]:
        given = self._given_kitti_root()
        return {"kitti_root": os.path.abspath(Path(given).expanduser())} if given else {}

    def manifest_params(self) -> dict[str, Any]:
        params = super().manifest_params()
        params.pop("kitti_root", None)  # where KITTI is does not change the data
        return params

    def resolve(self, name: str) -> Path:
        if name.startswith(KITTI_PREFIX):
            return self.kitti_root() / name[len(KITTI_PREFIX):]
        return super().resolve(name)

    def scan(self, prep: Prep) -> dict[str, Any]:
        root, opts = prep.root, self.parsed
        rgb, depth, text = _base(root, "rgb"), _base(root, "depth"), _base(root, "textgt")
        kroot = self.kitti_root()
        pool = sorted(p.relative_to(kroot).as_posix() for p in kroot.glob(
            f"train/{opts.mask_drives}/proj_depth/velodyne_raw/image_02/*.png"))
        if not pool:
            raise DatasetError(f"dataset 'vkitti': no KITTI velodyne_raw masks under {kroot}/train/"
                               f"{opts.mask_drives}/proj_depth/velodyne_raw/image_02/")
        splits: dict[str, list[dict]] = {"train": [], "test": []}
        used: dict[str, Path] = {}
        for scene_dir in sorted(rgb.glob("Scene*")):
            scene = scene_dir.name
            split = "test" if scene in opts.test_scenes else "train"
            for variation in sorted(p.name for p in scene_dir.iterdir() if p.is_dir()):
                rel = f"{scene}/{variation}"
                intr = read_table(text / rel / "intrinsic.txt", 6)
                extr = read_table(text / rel / "extrinsic.txt", 18)
                for camera in (0, 1):
                    cam_dir = rgb / rel / "frames" / "rgb" / f"Camera_{camera}"
                    frames = sorted(int(p.stem[4:]) for p in cam_dir.glob("rgb_*.jpg"))
                    have = set(frames)
                    for f in frames:
                        img = cam_dir / f"rgb_{f:05d}.jpg"
                        dep = depth / rel / "frames" / "depth" / f"Camera_{camera}" / f"depth_{f:05d}.png"
                        if not dep.is_file():
                            prep.bad(dep, "depth map of this rgb frame is missing")
                            continue
                        if (f, camera) not in intr or (f, camera) not in extr:
                            prep.bad(text / rel / "intrinsic.txt",
                                     f"no row for frame {f} camera {camera}")
                            continue
                        fx, fy, cx, cy = intr[(f, camera)]
                        sample = {"key": f"{rel}/Camera_{camera}/{f:05d}",
                                  "image": self._name(root, img), "ground_truth": self._name(root, dep),
                                  "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]}
                        if split == "train":
                            if f - 1 not in have or f + 1 not in have:
                                prep.drop(img, "no frame t-1 or t+1")
                                continue
                            poses = [extr.get((g, camera)) for g in (f - 1, f, f + 1)]
                            if any(p is None for p in poses):
                                prep.drop(img, "no extrinsics for t-1 or t+1")
                                continue
                            e_prev, e_t, e_next = (p.reshape(4, 4) for p in poses)
                            moves = [np.linalg.norm(_centre(e_t) - _centre(e)) for e in (e_prev, e_next)]
                            if not all(opts.min_motion <= m <= opts.max_motion for m in moves):
                                prep.drop(img, f"camera motion {moves[0]:.3f} / {moves[1]:.3f} m "
                                          f"outside [{opts.min_motion}, {opts.max_motion}]")
                                continue
                            sample["prev"] = self._name(root, cam_dir / f"rgb_{f - 1:05d}.jpg")
                            sample["next"] = self._name(root, cam_dir / f"rgb_{f + 1:05d}.jpg")
                            sample["pose_prev"] = (e_prev @ np.linalg.inv(e_t)).ravel().tolist()
                            sample["pose_next"] = (e_next @ np.linalg.inv(e_t)).ravel().tolist()
                        count = opts.masks_per_frame if split == "train" else opts.test_masks_per_frame
                        rng = np.random.default_rng(derive_seed(opts.mask_seed, "vkitti-mask",
                                                                sample["key"]))
                        draws = rng.integers(0, len(pool), size=count)
                        for j, m in enumerate(draws):
                            entry = {**sample, "key": f"{sample['key']}/{j:02d}",
                                     "mask": KITTI_PREFIX + pool[int(m)]}
                            splits[split].append(entry)
                        for k in ("image", "ground_truth", "prev", "next"):
                            if k in sample:
                                used[sample[k]] = root / sample[k]
        check_samples(prep, splits, self.resolve, {"mask": depth_problem})
        for s in splits["train"] + splits["test"]:
            used[s["mask"]] = kroot / s["mask"][len(KITTI_PREFIX):]
        return {"layout": "vkitti-2.0.3", "splits": splits, "files": file_sizes(used)}

    @staticmethod
    def _name(root: Path, path: Path) -> str:
        return path.relative_to(root).as_posix()

    def load(self, split, sample) -> Frames:
        r = self.resolve
        image = read_rgb(r(sample["image"]))
        gt = read_uint16(r(sample["ground_truth"]), "VKITTI depth (centimetres)").astype(np.float32) / 100.0
        gt[gt >= SKY_M] = 0.0  # sky
        ys, xs, (hk, wk) = _mask_points(str(r(sample["mask"])))
        h, w = gt.shape
        yv = np.minimum((ys * h) // hk, h - 1)
        xv = np.minimum((xs * w) // wk, w - 1)
        sparse = np.zeros_like(gt)
        sparse[yv, xv] = gt[yv, xv]
        frames = Frames(image=image, sparse_depth=sparse, ground_truth=gt,
                        intrinsics=np.asarray(sample["K"], np.float32).reshape(3, 3))
        if split == "train":
            frames.prev, frames.next = read_rgb(r(sample["prev"])), read_rgb(r(sample["next"]))
            frames.pose_prev = np.asarray(sample["pose_prev"], np.float32).reshape(4, 4)
            frames.pose_next = np.asarray(sample["pose_next"], np.float32).reshape(4, 4)
        return frames


def _centre(world_to_camera: np.ndarray) -> np.ndarray:
    """The camera centre in world coordinates."""
    rot, t = world_to_camera[:3, :3], world_to_camera[:3, 3]
    return -rot.T @ t
