"""KITTI depth completion with KITTI raw, read as the archives unpack.

``--root`` holds the depth-completion archives and the raw drives unpacked into one folder::

    train/<date>_drive_<n>_sync/proj_depth/velodyne_raw/image_0{2,3}/<frame:010d>.png   (data_depth_velodyne)
    train/<drive>/proj_depth/groundtruth/image_0{2,3}/<frame:010d>.png                  (data_depth_annotated)
    depth_selection/val_selection_cropped/{image,velodyne_raw,groundtruth_depth,intrinsics}/...  (data_depth_selection)
    <date>/<drive>/image_0{2,3}/data/<frame:010d>.png, <date>/calib_cam_to_cam.txt      (KITTI raw)

Training: every ``train/`` frame with a velodyne_raw map whose raw frames t-1, t, t+1 exist, for
both colour cameras; K = ``P_rect_02`` / ``P_rect_03`` (first 3x3) of the date's
``calib_cam_to_cam.txt``; ground truth where the annotated map exists. Depth PNGs are uint16
metres x 256 (0 = none). Evaluation: the 1,000 frames of ``val_selection_cropped`` (352x1216,
with ground truth; the official test split has none), K from its ``intrinsics/*.txt`` (9 numbers).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from uncle_bench.api import EvalProtocol

from ..file_lists import KITTI as KITTILists
from .base import (
    DatasetError,
    Frames,
    Prep,
    PublisherAdapter,
    PublisherOptions,
    check_intrinsics,
    read_depth_png,
    read_rgb,
)
from .file_checks import check_samples, read_numbers, read_text
from .manifest import file_sizes

CAMERAS = ("image_02", "image_03")
SELECTION = "depth_selection/val_selection_cropped"


class KITTIOptions(PublisherOptions):
    cameras: list[str] = Field(list(CAMERAS), description="colour cameras used for training "
                               "(image_02 = left, image_03 = right)")


def parse_calib(path: Path) -> dict[str, np.ndarray]:
    """``KEY: numbers`` lines of a KITTI calibration file (``calib_time`` and other text keys
    are skipped)."""
    if not path.is_file():
        raise DatasetError(f"KITTI calibration file not found: {path} (from the raw archive "
                           "<date>_calib.zip)")
    out = {}
    text = read_text(path, "KITTI calibration file", "'KEY: numbers' lines (P_rect_02: 12 "
                     "numbers, ...) from <date>_calib.zip")
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            continue
        try:
            out[key.strip()] = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError:
            continue  # calib_time: 09-Jan-2012 13:57:47
    return out


def intrinsics_from_calib(path: Path, camera: str) -> np.ndarray:
    key = f"P_rect_{camera[-2:]}"
    calib = parse_calib(path)
    if key not in calib:
        raise DatasetError(f"{path}: no {key} line; expected 'P_rect_0x: 12 numbers'")
    if calib[key].size != 12:
        raise DatasetError(f"{path}: {key} holds {calib[key].size} numbers; expected 12 (3x4)")
    return calib[key].reshape(3, 4)[:, :3]


def _listdir(path: Path) -> list[str]:
    try:
        return sorted(os.listdir(path))
    except FileNotFoundError:
        return []


class KITTI(PublisherAdapter):
    """KITTI depth completion (velodyne_raw + groundtruth) with KITTI raw images."""

    name = "kitti"
    setting = "outdoor"
    protocol = EvalProtocol(1e-3, 100.0, (240, 1216))
    train_crop = (320, 768)
    Options: ClassVar = KITTIOptions
    file_lists = KITTILists
    source = ("the KITTI depth-completion archives (data_depth_velodyne, data_depth_annotated, "
              "data_depth_selection) and the KITTI raw drives with <date>/calib_cam_to_cam.txt, "
              "unpacked into one folder (www.cvlibs.net/datasets/kitti)")

    def scan(self, prep: Prep) -> dict[str, Any]:
        root = prep.root
        train, used, tables = [], set(), {}
        for drive in _listdir(root / "train"):
            date = drive[:10]
            for camera in self.parsed.cameras:
                if camera not in CAMERAS:
                    raise DatasetError(f"dataset 'kitti': camera {camera!r}; expected one of "
                                       f"{list(CAMERAS)}")
                lidar_dir = root / "train" / drive / "proj_depth" / "velodyne_raw" / camera
                names = [n for n in _listdir(lidar_dir) if n.endswith(".png")]
                if not names:
                    continue
                kkey = f"{date}/{camera}"
                if kkey not in tables:
                    k = intrinsics_from_calib(root / date / "calib_cam_to_cam.txt", camera)
                    tables[kkey] = check_intrinsics(k, str(root / date)).ravel().tolist()
                raw_dir = f"{date}/{drive}/{camera}/data"
                present = set(_listdir(root / raw_dir))
                for name in names:
                    frame = int(Path(name).stem)
                    sparse = f"train/{drive}/proj_depth/velodyne_raw/{camera}/{name}"
                    if name not in present:
                        prep.bad(root / raw_dir / name, "raw image of this velodyne_raw map is "
                                 "missing (KITTI raw drive not unpacked?)")
                        continue
                    prev, nxt = f"{frame - 1:010d}.png", f"{frame + 1:010d}.png"
                    if prev not in present or nxt not in present:
                        prep.drop(root / raw_dir / name, "no raw frame t-1 or t+1")
                        continue
                    sample = {"key": f"{drive}/{camera}/{frame:010d}", "k": kkey,
                              "image": f"{raw_dir}/{name}", "prev": f"{raw_dir}/{prev}",
                              "next": f"{raw_dir}/{nxt}", "sparse_depth": sparse}
                    gt = f"train/{drive}/proj_depth/groundtruth/{camera}/{name}"
                    if (root / gt).is_file():
                        sample["ground_truth"] = gt
                    train.append(sample)
                    used.update(v for k, v in sample.items() if k not in ("key", "k"))
        test = []
        image_dir = root / SELECTION / "image"
        for name in _listdir(image_dir):
            if not name.endswith(".png"):
                continue
            stem = name[:-4]
            if "_sync_image_" not in stem:
                prep.bad(image_dir / name, "not named <drive>_sync_image_<frame>_image_0x.png")
                continue
            sample = {
                "key": stem,
                "image": f"{SELECTION}/image/{name}",
                "sparse_depth": f"{SELECTION}/velodyne_raw/"
                                f"{stem.replace('_sync_image_', '_sync_velodyne_raw_', 1)}.png",
                "ground_truth": f"{SELECTION}/groundtruth_depth/"
                                f"{stem.replace('_sync_image_', '_sync_groundtruth_depth_', 1)}.png",
                "intrinsics": f"{SELECTION}/intrinsics/{stem}.txt",
            }
            missing = [v for k, v in sample.items() if k != "key" and not (root / v).is_file()]
            if missing:
                prep.bad(root / missing[0], "missing file of a val_selection_cropped frame")
                continue
            kpath = root / sample["intrinsics"]
            try:
                values = read_numbers(kpath, "intrinsics file", "9 numbers (a 3x3 matrix)")
            except OSError as exc:
                raise DatasetError(f"intrinsics file {kpath} cannot be read: {exc}") from None
            sample["K"] = check_intrinsics(values, str(kpath)).ravel().tolist()
            test.append(sample)
            used.update(v for k, v in sample.items() if k not in ("key", "K"))
        splits = {"train": train, "test": test}
        check_samples(prep, splits, lambda name: root / name)
        files = file_sizes({name: root / name for name in used})
        return {"layout": "kitti-depth-completion+raw", "splits": splits,
                "files": files, "tables": {"intrinsics": tables}}

    def load(self, split, sample) -> Frames:
        r = self.resolve
        image = read_rgb(r(sample["image"]))
        sparse = read_depth_png(r(sample["sparse_depth"]), "sparse depth (velodyne_raw)")
        gt = None
        if "ground_truth" in sample:
            gt = read_depth_png(r(sample["ground_truth"]), "ground truth")
        if split == "train":
            k = np.asarray(self.manifest["tables"]["intrinsics"][sample["k"]], np.float32)
            return Frames(image=image, sparse_depth=sparse, ground_truth=gt,
                          intrinsics=k.reshape(3, 3), prev=read_rgb(r(sample["prev"])),
                          next=read_rgb(r(sample["next"])))
        return Frames(image=image, sparse_depth=sparse, ground_truth=gt,
                      intrinsics=np.asarray(sample["K"], np.float32).reshape(3, 3))
