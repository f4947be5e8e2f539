"""ScanNet v2, read from the ``.sens`` streams directly (no SensReader export).

``--root`` holds ``scans/<scene>/<scene>.sens`` (and ``scans_test/<scene>/<scene>.sens``) and,
optionally, the official split lists ``scannetv2_{train,val,test}.txt`` (at the root or under
``Tasks/Benchmark/``). Training uses the scenes of the train and val lists (all of ``scans/``
without lists), evaluation those of the test list (all of ``scans_test/`` without one).

A ``.sens`` file (version 4, little-endian): a header (sensor name, colour and depth intrinsics
and extrinsics as 4x4 float32, compression types, sizes, ``depth_shift``, frame count) and then
per frame a camera-to-world pose (4x4 float32), two timestamps, the sizes, the colour JPEG and the
zlib-compressed uint16 depth (``depth / depth_shift`` = metres). As the UnCLe setup script: the
colour image is resized to 640x480 (area), both are centre-cropped to 448x608, K is the colour
intrinsics scaled by 640/W and 480/H with the principal point shifted by (-16, -16); sparse depth
is 1,500 FAST corners (threshold 1, no non-maximum suppression) drawn at random (seeded), kept
where the depth is valid; training frames with fewer than 800 points are dropped, evaluation
frames with fewer than 100. Training triplets are frames t-1, t, t+1; every ``train_subsample``-th
(official: 10) is used, and every ``test_subsample``-th frame (10) of the test scenes. The sparse
points are computed once by ``prepare`` and stored as PNGs in the prepared folder; the poses give
the relative poses.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path
from typing import Any, BinaryIO, ClassVar

import cv2
import numpy as np
from pydantic import Field

from uncle_bench.api import EvalProtocol, derive_seed

from ..file_lists import ScanNet as ScanNetLists
from .base import (
    DatasetError,
    Frames,
    Prep,
    PublisherAdapter,
    PublisherOptions,
    read_depth_png,
    read_rgb,
    relative_pose,
    write_depth_png,
)
from .file_checks import read_text

SIZE = (480, 640)
CROP = (448, 608)
FRAME_HEADER = struct.Struct("<16fQQQQ")


class ScanNetOptions(PublisherOptions):
    points: int = Field(1500, ge=1, description="FAST corners drawn per frame")
    min_points_train: int = Field(800, ge=0, description="training frames with fewer are dropped")
    min_points_test: int = Field(100, ge=0, description="evaluation frames with fewer are dropped")
    train_subsample: int = Field(10, ge=1, description="use every N-th training triplet")
    test_subsample: int = Field(10, ge=1, description="use every N-th test frame")
    point_seed: int = Field(1, ge=0, description="seed of the random draw of corners")


def _read(fh: BinaryIO, n: int, path: Path, what: str) -> bytes:
    data = fh.read(n)
    if len(data) != n:
        raise DatasetError(f"{path}: truncated .sens file: {what} needs {n} bytes at offset "
                           f"{fh.tell() - len(data)}, {len(data)} left")
    return data


def read_sens_header(fh: BinaryIO, path: Path) -> dict[str, Any]:
    version, = struct.unpack("<I", _read(fh, 4, path, "version"))
    if version != 4:
        raise DatasetError(f"{path}: .sens version {version}; expected 4")
    length, = struct.unpack("<Q", _read(fh, 8, path, "sensor name length"))
    if length > 1 << 16:
        raise DatasetError(f"{path}: not a .sens file (sensor name of {length} bytes)")
    name = _read(fh, length, path, "sensor name").decode("utf-8", "replace")
    mats = np.frombuffer(_read(fh, 256, path, "intrinsics/extrinsics"), "<f4").reshape(4, 4, 4)
    ccomp, dcomp, cw, ch, dw, dh = struct.unpack("<iiIIII", _read(fh, 24, path, "sizes"))
    shift, = struct.unpack("<f", _read(fh, 4, path, "depth shift"))
    count, = struct.unpack("<Q", _read(fh, 8, path, "frame count"))
    if dcomp != 1:
        raise DatasetError(f"{path}: depth compression type {dcomp}; this reader reads 1 (zlib)")
    if ccomp not in (1, 2):
        raise DatasetError(f"{path}: colour compression type {ccomp}; expected 1 (PNG) or 2 (JPEG)")
    if shift <= 0:
        raise DatasetError(f"{path}: depth shift {shift}; expected > 0 (1000 for millimetres)")
    return {"sensor": name, "intrinsic_color": mats[0].ravel().tolist(),
            "intrinsic_depth": mats[2].ravel().tolist(), "color_size": [ch, cw],
            "depth_size": [dh, dw], "depth_shift": float(shift), "num_frames": int(count)}


def index_sens(path: Path) -> tuple[dict[str, Any], list[list]]:
    """The header and, per frame, ``[colour offset, colour bytes, depth offset, depth bytes,
    camera-to-world (16 floats or None)]``; a truncated file is an error naming it."""
    size = path.stat().st_size
    frames = []
    with open(path, "rb") as fh:
        header = read_sens_header(fh, path)
        for i in range(header["num_frames"]):
            values = FRAME_HEADER.unpack(_read(fh, FRAME_HEADER.size, path, f"frame {i} header"))
            pose = np.asarray(values[:16], np.float64)
            csize, dsize = values[18], values[19]
            start = fh.tell()
            if start + csize + dsize > size:
                raise DatasetError(f"{path}: truncated .sens file: frame {i} needs "
                                   f"{csize + dsize} bytes at offset {start}, {size - start} left")
            frames.append([start, csize, start + csize, dsize,
                           pose.tolist() if np.isfinite(pose).all() else None])
            fh.seek(csize + dsize, 1)
    return header, frames


def decode_frame(path: Path, header: dict, colour: tuple[int, int], depth: tuple[int, int]):
    """``(rgb (448, 608, 3) uint8, depth (448, 608) metres)`` of one frame, cropped."""
    with open(path, "rb") as fh:
        fh.seek(colour[0])
        cdata = _read(fh, colour[1], path, "colour")
        fh.seek(depth[0])
        ddata = _read(fh, depth[1], path, "depth")
    rgb = read_rgb(f"{path} (colour at offset {colour[0]})", cdata)
    try:
        raw = np.frombuffer(zlib.decompress(ddata), "<u2")
    except zlib.error as exc:
        raise DatasetError(f"{path}: depth at offset {depth[0]} is not a zlib stream: {exc}") from None
    dh, dw = header["depth_size"]
    if raw.size != dh * dw:
        raise DatasetError(f"{path}: depth at offset {depth[0]} holds {raw.size} values, "
                           f"expected {dh}x{dw}")
    depth_m = raw.reshape(dh, dw).astype(np.float32) / header["depth_shift"]
    if (dh, dw) != SIZE:
        raise DatasetError(f"{path}: depth is {dh}x{dw}; expected 480x640")
    if rgb.shape[:2] != SIZE:
        rgb = cv2.resize(rgb, (SIZE[1], SIZE[0]), interpolation=cv2.INTER_AREA)
    y0, x0 = (SIZE[0] - CROP[0]) // 2, (SIZE[1] - CROP[1]) // 2
    return (np.ascontiguousarray(rgb[y0:y0 + CROP[0], x0:x0 + CROP[1]]),
            np.ascontiguousarray(depth_m[y0:y0 + CROP[0], x0:x0 + CROP[1]]))


def scannet_intrinsics(header: dict) -> np.ndarray:
    k = np.asarray(header["intrinsic_color"], np.float64).reshape(4, 4)[:3, :3].copy()
    ch, cw = header["color_size"]
    k[0] *= SIZE[1] / cw
    k[1] *= SIZE[0] / ch
    k[2] = [0, 0, 1]
    k[0, 2] -= (SIZE[1] - CROP[1]) // 2
    k[1, 2] -= (SIZE[0] - CROP[0]) // 2
    return k.astype(np.float32)


def fast_points(rgb: np.ndarray, depth: np.ndarray, count: int, seed: int) -> np.ndarray:
    """Sparse depth: ``count`` random FAST corners (threshold 1, no NMS) where depth > 0."""
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    detector = cv2.FastFeatureDetector_create(threshold=1, nonmaxSuppression=False)
    points = np.array([kp.pt for kp in detector.detect(gray, None)], np.float64).reshape(-1, 2)
    order = np.random.default_rng(seed).permutation(len(points))[:count]
    xs = np.clip(np.round(points[order, 0]).astype(int), 0, depth.shape[1] - 1)
    ys = np.clip(np.round(points[order, 1]).astype(int), 0, depth.shape[0] - 1)
    sparse = np.zeros_like(depth)
    sparse[ys, xs] = depth[ys, xs]
    return sparse


def _split_list(root: Path, name: str) -> list[str] | None:
    for cand in (root / f"scannetv2_{name}.txt", root / "Tasks" / "Benchmark" / f"scannetv2_{name}.txt"):
        if cand.is_file():
            text = read_text(cand, "ScanNet split list", "one scene name (sceneXXXX_XX) per line")
            return [ln.strip() for ln in text.splitlines() if ln.strip()]
    return None


class ScanNet(PublisherAdapter):
    """ScanNet v2 from its .sens streams."""

    name = "scannet"
    setting = "indoor"
    protocol = EvalProtocol(0.2, 5.0, None)
    train_crop = (416, 512)
    Options: ClassVar = ScanNetOptions
    file_lists = ScanNetLists
    source = ("the ScanNet v2 release (www.scan-net.org): scans/<scene>/<scene>.sens, "
              "scans_test/<scene>/<scene>.sens and scannetv2_{train,val,test}.txt")

    def _scenes(self, root: Path) -> dict[str, list[str]]:
        train = (_split_list(root, "train") or []) + (_split_list(root, "val") or [])
        test = _split_list(root, "test")
        out = {}
        for split, names, folders in (("train", train, ["scans"]), ("test", test, ["scans_test", "scans"])):
            found = []
            if names:
                for scene in names:
                    path = next((f"{d}/{scene}/{scene}.sens" for d in folders
                                 if (root / d / scene / f"{scene}.sens").is_file()), None)
                    if path:
                        found.append(path)
            else:
                folder = root / folders[0]
                found = sorted(p.relative_to(root).as_posix() for p in folder.glob("*/*.sens"))
            out[split] = found
        return out

    def scan(self, prep: Prep) -> dict[str, Any]:
        root, opts = prep.root, self.parsed
        splits: dict[str, list[dict]] = {"train": [], "test": []}
        files, headers = {}, {}
        for split, sens_list in self._scenes(root).items():
            for rel in sens_list:
                path = root / rel
                try:
                    header, frames = index_sens(path)
                except DatasetError as exc:
                    prep.bad(path, str(exc).split(": ", 1)[-1])
                    continue
                scene = Path(rel).stem
                headers[rel] = {**header, "K": scannet_intrinsics(header).ravel().tolist()}
                files[rel] = path.stat().st_size
                if split == "train":
                    centres = list(range(1, len(frames) - 1))[::opts.train_subsample]
                    minimum = opts.min_points_train
                else:
                    centres = list(range(0, len(frames)))[::opts.test_subsample]
                    minimum = opts.min_points_test
                prep.say(f"scannet: {scene}: {len(centres)} {split} frames")
                for t in centres:
                    key = f"{scene}/{t:06d}"
                    out_rel = f"{split}/{scene}/{t:06d}.png"
                    out = prep.derived_path(out_rel)
                    fr = frames[t]
                    if out.is_file():
                        sparse = read_depth_png(out)
                    else:
                        rgb, depth = decode_frame(path, header, fr[0:2], fr[2:4])
                        seed = derive_seed(opts.point_seed, "scannet-fast", key)
                        sparse = fast_points(rgb, depth, opts.points, seed)
                        write_depth_png(sparse, out)
                    count = int((sparse > 0).sum())
                    if count < minimum:
                        prep.drop(f"{path} frame {t}", f"{count} sparse points < {minimum}")
                        continue
                    name = prep.derived_name(out_rel)
                    files[name] = out.stat().st_size
                    sample = {"key": key, "sens": rel, "frame": fr[:4], "sparse_depth": name,
                              "pose": fr[4]}
                    if split == "train":
                        sample["prev"], sample["next"] = frames[t - 1][:4], frames[t + 1][:4]
                        sample["pose_prev"], sample["pose_next"] = frames[t - 1][4], frames[t + 1][4]
                    splits[split].append(sample)
        return {"layout": "scannet-v2-sens", "splits": splits, "files": files,
                "tables": {"sens": headers}}

    def load(self, split, sample) -> Frames:
        path = self.resolve(sample["sens"])
        header = self.manifest["tables"]["sens"][sample["sens"]]
        fr = sample["frame"]
        rgb, depth = decode_frame(path, header, fr[0:2], fr[2:4])
        frames = Frames(image=rgb, ground_truth=depth,
                        sparse_depth=read_depth_png(self.resolve(sample["sparse_depth"])),
                        intrinsics=np.asarray(header["K"], np.float32).reshape(3, 3))
        if split == "train":
            frames.prev = decode_frame(path, header, sample["prev"][0:2], sample["prev"][2:4])[0]
            frames.next = decode_frame(path, header, sample["next"][0:2], sample["next"][2:4])[0]
            poses = (sample["pose"], sample["pose_prev"], sample["pose_next"])
            if all(p is not None for p in poses):
                here, prev, nxt = (np.asarray(p, np.float64).reshape(4, 4) for p in poses)
                frames.pose_prev, frames.pose_next = relative_pose(prev, here), relative_pose(nxt, here)
        return frames
