"""VOID (``alexklwong/void-dataset``), read from the ``void_release`` folder as shipped.

``--root`` is ``void_release/``, holding ``void_{150,500,1500}/`` with the release lists
``{train,test}_{image,sparse_depth,validity_map,ground_truth,absolute_pose,intrinsics}.txt``
(one path per line, relative to ``void_release/``) and the files they name: 640x480 RGB PNGs,
sparse depth and ground truth as uint16 PNG metres x 256, validity maps (nonzero = valid),
``K.txt`` (3x3 text) and ``absolute_pose/<ts>.txt`` (camera -> world, 3x4 or 4x4).

Training (as the UnCLe setup script): per training sequence, in list order, skip the first 30
frames (the sensor is still), then triplets t-10, t, t+10. Evaluation: the release's test lists.
A list whose length differs from the image list is an error naming both.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from uncle_bench.api import EvalProtocol

from ..file_lists import VOID as VOIDLists
from .base import (
    DatasetError,
    Frames,
    Prep,
    PublisherAdapter,
    PublisherOptions,
    check_intrinsics,
    read_depth_png,
    read_mask,
    read_rgb,
    relative_pose,
)
from .file_checks import check_samples, numbers_problem, read_numbers, read_text
from .manifest import file_sizes

KINDS = ("image", "sparse_depth", "validity_map", "ground_truth", "absolute_pose", "intrinsics")
REQUIRED = ("image", "sparse_depth", "ground_truth", "intrinsics")


class VOIDOptions(PublisherOptions):
    density: Literal[150, 500, 1500] = Field(1500, description="sparse points per frame (the "
                                             "benchmark uses 1500)")
    skip_first: int = Field(30, ge=0, description="frames skipped at the start of a training "
                            "sequence (the sensor is still)")
    gap: int = Field(10, ge=1, description="triplet gap: frames t-gap, t, t+gap")


POSE = "a 3x4 or 4x4 matrix (camera to world) as text"
INTRINSICS = "a 3x3 matrix (9 numbers) or 4x4 (16) as text"
LIST = "one path per line, relative to void_release/"


def read_pose(path: Path) -> np.ndarray:
    try:
        values = read_numbers(path, "pose file", POSE).ravel()
    except OSError as exc:
        raise DatasetError(f"pose file {path} cannot be read: {exc}") from None
    if values.size not in (12, 16):
        raise DatasetError(f"pose file {path}: {values.size} numbers; expected a 3x4 or 4x4 matrix")
    pose = np.eye(4)
    pose[:3] = values.reshape(-1, 4)[:3]
    return pose


def _pose_problem(path: Path) -> str | None:
    return numbers_problem(path, (12, 16), "pose", POSE)


def _intrinsics_problem(path: Path) -> str | None:
    return numbers_problem(path, (9, 16), "intrinsics", INTRINSICS)


class VOID(PublisherAdapter):
    """VOID as released (void_release/void_1500 lists)."""

    name = "void"
    setting = "indoor"
    protocol = EvalProtocol(0.2, 5.0, None)
    train_crop = (416, 512)
    Options: ClassVar = VOIDOptions
    file_lists = VOIDLists
    source = ("the void_release folder (github.com/alexklwong/void-dataset): void_1500/"
              "{train,test}_*.txt and void_1500/data/<sequence>/...")

    def _read_lists(self, root: Path, split: str) -> dict[str, list[str]]:
        density = self.parsed.density
        folder = root / f"void_{density}"
        lists: dict[str, list[str]] = {}
        for kind in KINDS:
            path = folder / f"{split}_{kind}.txt"
            if not path.is_file():
                if kind in REQUIRED:
                    raise DatasetError(f"dataset 'void': list {path} not found; expected "
                                       f"{self.source}")
                continue
            text = read_text(path, "dataset 'void': list", LIST)
            lists[kind] = [ln.strip() for ln in text.splitlines() if ln.strip()]
        n = len(lists["image"])
        for kind, lines in lists.items():
            if len(lines) != n:
                raise DatasetError(
                    f"dataset 'void': {folder / f'{split}_{kind}.txt'} has {len(lines)} lines, "
                    f"{folder / f'{split}_image.txt'} has {n}: the lists must be parallel")
        return lists

    @staticmethod
    def _sequence(line: str) -> str:
        parts = Path(line).parts
        try:
            return parts[parts.index("data") + 1]
        except (ValueError, IndexError):
            return str(Path(line).parent.parent)

    def scan(self, prep: Prep) -> dict[str, Any]:
        root = prep.root
        opts = self.parsed
        splits: dict[str, list[dict]] = {"train": [], "test": []}
        used: set[str] = set()
        for split in ("train", "test"):
            lists = self._read_lists(root, split)
            rows = [{k: lists[k][i] for k in lists} for i in range(len(lists["image"]))]
            if split == "test":
                for row in rows:
                    splits["test"].append({"key": row["image"], **row})
                continue
            by_sequence: dict[str, list[dict]] = defaultdict(list)
            for row in rows:
                by_sequence[self._sequence(row["image"])].append(row)
            for seq_rows in by_sequence.values():
                frames = seq_rows[opts.skip_first:]
                for t in range(opts.gap, len(frames) - opts.gap):
                    row = frames[t]
                    splits["train"].append({
                        "key": row["image"], **row,
                        "prev": frames[t - opts.gap]["image"],
                        "next": frames[t + opts.gap]["image"],
                        "pose_prev_file": frames[t - opts.gap].get("absolute_pose"),
                        "pose_next_file": frames[t + opts.gap].get("absolute_pose"),
                    })
        for samples in splits.values():
            for s in samples:
                used.update(v for k, v in s.items() if k != "key" and isinstance(v, str))
        files = {}
        for name in sorted(used):
            try:
                files.update(file_sizes({name: root / name}))
            except DatasetError as exc:
                prep.bad(root / name, str(exc))
        if prep.skipped:  # drop the samples that name a missing file
            missing = {Path(s["path"]).relative_to(root).as_posix() for s in prep.skipped}
            for split in splits:
                splits[split] = [s for s in splits[split]
                                 if not missing & {v for v in s.values() if isinstance(v, str)}]
        check_samples(prep, splits, lambda name: root / name, {
            "intrinsics": _intrinsics_problem, "absolute_pose": _pose_problem,
            "pose_prev_file": _pose_problem, "pose_next_file": _pose_problem})
        return {"layout": f"void_release/void_{opts.density}", "splits": splits, "files": files}

    def load(self, split, sample) -> Frames:
        r = self.resolve
        image = read_rgb(r(sample["image"]))
        sparse = read_depth_png(r(sample["sparse_depth"]), "sparse depth")
        validity = None
        if "validity_map" in sample:
            validity = (read_mask(r(sample["validity_map"]), "validity map") > 0).astype(np.float32)
        gt = read_depth_png(r(sample["ground_truth"]), "ground truth")
        k_path = r(sample["intrinsics"])
        try:
            k = read_numbers(k_path, "intrinsics file", INTRINSICS)
        except OSError as exc:
            raise DatasetError(f"intrinsics file {k_path} cannot be read: {exc}") from None
        frames = Frames(image=image, sparse_depth=sparse, validity=validity, ground_truth=gt,
                        intrinsics=check_intrinsics(k, str(k_path)))
        if split == "train":
            frames.prev, frames.next = read_rgb(r(sample["prev"])), read_rgb(r(sample["next"]))
            if sample.get("absolute_pose") and sample.get("pose_prev_file"):
                here = read_pose(r(sample["absolute_pose"]))
                frames.pose_prev = relative_pose(read_pose(r(sample["pose_prev_file"])), here)
                frames.pose_next = relative_pose(read_pose(r(sample["pose_next_file"])), here)
        return frames
