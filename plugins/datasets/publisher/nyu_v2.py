"""NYU Depth v2: the labeled ``.mat`` for evaluation, the raw scene dumps for training.

``--root`` holds ``nyu_depth_v2_labeled.mat`` (MATLAB v7.3 = HDF5, read with h5py: the extra
``uncle-bench[nyu]``), ``splits.mat`` (``testNdxs``, 1-based, MATLAB v5) and the raw scene
folders as the raw archives unpack (``<scene>/r-<ts>-<n>.ppm`` RGB, ``<scene>/d-<ts>-<n>.pgm``
16-bit Kinect values, anywhere below the root).

* Evaluation: the 654 ``testNdxs`` frames of the labeled set. h5py sees MATLAB's arrays
  transposed: ``images[i]`` (3, 640, 480) -> ``transpose(2, 1, 0)``, ``depths[i]`` (640, 480)
  -> ``.T`` (metres, in-painted).
* Training: per raw scene, each depth frame paired with the RGB frame nearest in time
  (``get_synched_frames``), raw values -> metres as ``351.3 / (1092.5 - raw)`` (2047 = none,
  clipped to [0, 10]), projected into the RGB camera with the toolbox's ``camera_params``
  (depth intrinsics, rotation, translation; lens distortion ignored), nearest depth per pixel;
  triplets t-10, t, t+10 in that synchronised order.
* Both are centre-cropped from 480x640 to 416x576 (the white border), K = (518.8579, 519.4696,
  325.5824 - 32, 253.7362 - 32). Sparse depth, as the UnCLe setup script: Harris response
  (block 5, aperture 3, k 0.04) of the pixels with depth, the 30,000 *lowest* responses (the
  official ascending ``argsort``, kept; the official code multiplies by ``depth > 0`` instead, so
  on depth with holes its sort picks the holes' zeros first: here only valid pixels compete,
  which is the same on the dense labeled depth), 1,500 k-means centres of their coordinates (2 iterations) as
  pixels, kept where the depth is valid; frames with fewer than 1,100 points are dropped. The
  k-means is this module's own (seeded Lloyd iterations), not scikit-learn's MiniBatchKMeans, so
  the points are of the same kind but not the same pixels. ``prepare`` computes them once and
  stores PNGs in the prepared folder.
"""

from __future__ import annotations

import bisect
import os
import re
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
from pydantic import Field
from scipy.spatial import cKDTree

from uncle_bench.api import EvalProtocol, derive_seed

from ..file_lists import NYUv2 as NYUv2Lists
from .base import (
    DatasetError,
    Frames,
    Prep,
    PublisherAdapter,
    PublisherOptions,
    read_depth_png,
    read_rgb,
    read_uint16,
    require,
    write_depth_png,
)
from .manifest import file_sizes

SIZE = (480, 640)
CROP = (416, 576)
K_RGB = np.array([[518.8579, 0.0, 325.5824], [0.0, 519.4696, 253.7362], [0.0, 0.0, 1.0]])
#: camera_params.m of the NYU toolbox: depth intrinsics, depth -> RGB rotation (listed by rows)
#: and translation (metres)
FX_D, FY_D, CX_D, CY_D = 582.62448167737955, 582.69103270988637, 313.04475870804731, 238.44389626620386
R_LISTED = np.array([[9.9997798940829263e-01, 5.0518419386157446e-03, 4.3011152014118693e-03],
                     [-5.0359919480810989e-03, 9.9998051861143999e-01, -3.6879781309514218e-03],
                     [-4.3196624923060242e-03, 3.6662365748484798e-03, 9.9998394948385538e-01]])
T_DEPTH_TO_RGB = np.array([2.5031875059141302e-02, 6.6238747008330102e-04, -2.9342312935846411e-04])
RAW_NAME = re.compile(r"^([rd])-(\d+(?:\.\d+)?)-(\d+)\.(ppm|pgm)$")


def crop_intrinsics() -> np.ndarray:
    k = K_RGB.copy()
    k[0, 2] -= (SIZE[1] - CROP[1]) // 2
    k[1, 2] -= (SIZE[0] - CROP[0]) // 2
    return k.astype(np.float32)


def centre_crop(a: np.ndarray) -> np.ndarray:
    y0, x0 = (SIZE[0] - CROP[0]) // 2, (SIZE[1] - CROP[1]) // 2
    return np.ascontiguousarray(a[y0:y0 + CROP[0], x0:x0 + CROP[1]])


class NYUOptions(PublisherOptions):
    points: int = Field(1500, ge=1, description="k-means centres (sparse points) per frame")
    min_points: int = Field(1100, ge=0, description="frames with fewer sparse points are dropped")
    candidates: int = Field(30000, ge=1, description="lowest Harris responses clustered")
    kmeans_iterations: int = Field(2, ge=1, description="Lloyd iterations of the k-means")
    gap: int = Field(10, ge=1, description="triplet gap: synchronised frames t-gap, t, t+gap")
    train_subsample: int = Field(1, ge=1, description="use every N-th training triplet")
    point_seed: int = Field(1, ge=0, description="seed of the k-means initialisation")
    labeled: str = Field("nyu_depth_v2_labeled.mat", description="the labeled .mat, under the root")
    splits: str = Field("splits.mat", description="the official splits .mat, under the root")


def raw_to_metres(raw: np.ndarray) -> np.ndarray:
    raw = raw.astype(np.float64)
    with np.errstate(divide="ignore"):
        depth = 351.3 / (1092.5 - raw)
    depth[(raw >= 2047) | (raw <= 0)] = 0.0
    return np.clip(depth, 0.0, 10.0)


def project_to_rgb(depth: np.ndarray) -> np.ndarray:
    """Kinect depth (metres, depth camera) -> depth in the RGB camera (480x640, 0 = none)."""
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    points = np.stack([(u - CX_D) * z / FX_D, (v - CY_D) * z / FY_D, z])
    # the toolbox's R = inv((-R_listed)'), p = R x + t, projected by x/z (sign-invariant) and
    # read as positive depth: p = inv(R_listed) x - t
    p = np.linalg.inv(R_LISTED) @ points - T_DEPTH_TO_RGB[:, None]
    front = p[2] > 1e-6
    p = p[:, front]
    x = np.round(K_RGB[0, 0] * p[0] / p[2] + K_RGB[0, 2]).astype(int)
    y = np.round(K_RGB[1, 1] * p[1] / p[2] + K_RGB[1, 2]).astype(int)
    inside = (x >= 0) & (x < SIZE[1]) & (y >= 0) & (y < SIZE[0])
    x, y, zz = x[inside], y[inside], p[2, inside]
    order = np.argsort(-zz)  # far first, so the nearest point at a pixel is written last
    out = np.zeros(SIZE, np.float32)
    out[y[order], x[order]] = zz[order]
    return out


def corner_points(rgb: np.ndarray, depth: np.ndarray, *, points: int, candidates: int,
                  iterations: int, seed: int) -> np.ndarray:
    """UnCLe's ``corner`` sparse depth (see the module docstring)."""
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    valid = np.flatnonzero(depth.ravel() > 0)
    if not len(valid):
        return np.zeros_like(depth, dtype=np.float32)
    response = cv2.cornerHarris(gray, blockSize=5, ksize=3, k=0.04).ravel()[valid]
    # candidates among the valid pixels only: the official product with (depth > 0) gives the
    # holes a response of 0, which the ascending sort would pick before any positive corner
    flat = valid[np.argsort(response, kind="stable")[:candidates]]
    coords = np.stack(np.unravel_index(flat, depth.shape), axis=1).astype(np.float64)
    k = min(points, len(coords))
    rng = np.random.default_rng(seed)
    centres = coords[rng.choice(len(coords), size=k, replace=False)]
    for _ in range(iterations):
        labels = cKDTree(centres).query(coords, k=1)[1]  # the nearest centre of each point
        sums = np.zeros_like(centres)
        np.add.at(sums, labels, coords)
        counts = np.bincount(labels, minlength=k)
        moved = counts > 0
        centres[moved] = sums[moved] / counts[moved, None]
    ys, xs = centres.astype(np.uint16).T.astype(int)  # as the official cast to uint16
    sparse = np.zeros_like(depth, dtype=np.float32)
    sparse[ys, xs] = depth[ys, xs]
    return sparse


def _raw_scenes(root: Path) -> dict[str, list[tuple[str, str]]]:
    """``{scene folder (relative): [(rgb, depth) file names, synchronised]}``."""
    out = {}
    for folder, dirs, names in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        rgb, dep = [], []
        for name in names:
            m = RAW_NAME.match(name)
            if m:
                (rgb if m.group(1) == "r" else dep).append((float(m.group(2)), name))
        if not rgb or not dep:
            continue
        rgb.sort()
        dep.sort()
        stamps = [t for t, _ in rgb]
        pairs = []
        for t, dname in dep:  # each depth frame with the RGB frame nearest in time
            i = bisect.bisect_left(stamps, t)
            best = min((j for j in (i - 1, i) if 0 <= j < len(stamps)),
                       key=lambda j: abs(stamps[j] - t))
            pairs.append((rgb[best][1], dname))
        out[Path(folder).relative_to(root).as_posix()] = pairs
    return out


class NYUv2(PublisherAdapter):
    """NYU Depth v2: labeled .mat (evaluation) and raw scene dumps (training)."""

    name = "nyu_v2"
    setting = "indoor"
    protocol = EvalProtocol(0.2, 5.0, None)
    train_crop = (416, 512)
    Options: ClassVar = NYUOptions
    file_lists = NYUv2Lists
    source = ("nyu_depth_v2_labeled.mat and splits.mat plus the raw scene dumps "
              "(cs.nyu.edu/~silberman/datasets/nyu_depth_v2.html)")

    def _labeled(self):
        handles = self.__dict__.setdefault("_handles", {})
        if handles.get("pid") != os.getpid():  # a forked DataLoader worker opens its own handle
            handles.clear()
            handles["pid"] = os.getpid()
        if "mat" not in handles:
            h5py = require("h5py", "nyu", "reading the NYUv2 labeled .mat (HDF5)")
            path = self.resolve(self.parsed.labeled)
            if not path.is_file():
                raise DatasetError(f"NYUv2 labeled file not found: {path}")
            try:
                f = h5py.File(path, "r")
            except OSError as exc:
                raise DatasetError(f"{path}: not an HDF5 (MATLAB v7.3) file: {exc}") from None
            for key in ("images", "depths"):
                if key not in f:
                    raise DatasetError(f"{path}: no dataset {key!r}; expected the labeled NYUv2 .mat")
            handles["mat"] = f
        return handles["mat"]

    def labeled_frame(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        f = self._labeled()
        image = np.asarray(f["images"][index]).transpose(2, 1, 0)
        depth = np.asarray(f["depths"][index], np.float32).T
        if image.shape != (*SIZE, 3) or depth.shape != SIZE:
            raise DatasetError(f"{self.resolve(self.parsed.labeled)}: frame {index} is "
                               f"{image.shape} / {depth.shape}; expected (480, 640, 3) / (480, 640)")
        return np.ascontiguousarray(image.astype(np.uint8)), depth

    def test_indices(self) -> list[int]:
        path = self.resolve(self.parsed.splits)
        if not path.is_file():
            raise DatasetError(f"NYUv2 splits file not found: {path} (splits.mat with testNdxs)")
        from scipy.io import loadmat

        try:
            ndx = np.asarray(loadmat(str(path))["testNdxs"]).ravel()
        except (KeyError, ValueError, OSError) as exc:
            raise DatasetError(f"{path}: no testNdxs ({exc})") from None
        return [int(i) for i in ndx]

    def raw_frame(self, scene: str, rgb: str, dep: str) -> tuple[np.ndarray, np.ndarray]:
        root = self.root_path()
        image = read_rgb(root / scene / rgb)
        if image.shape[:2] != SIZE:
            raise DatasetError(f"{root / scene / rgb}: {image.shape[0]}x{image.shape[1]}, expected 480x640")
        raw = read_uint16(root / scene / dep, "NYUv2 raw depth (16-bit PGM)")
        if raw.shape != SIZE:
            raise DatasetError(f"{root / scene / dep}: {raw.shape}, expected 480x640")
        return image, project_to_rgb(raw_to_metres(raw))

    def _sparse(self, prep: Prep, rel: str, key: str, rgb: np.ndarray, depth: np.ndarray):
        out = prep.derived_path(rel)
        if out.is_file():
            return read_depth_png(out)
        o = self.parsed
        sparse = corner_points(rgb, depth, points=o.points, candidates=o.candidates,
                               iterations=o.kmeans_iterations,
                               seed=derive_seed(o.point_seed, "nyu-corner", key))
        write_depth_png(sparse, out)
        return sparse

    def scan(self, prep: Prep) -> dict[str, Any]:
        root, opts = prep.root, self.parsed
        files: dict[str, int] = {}
        test = []
        mat = root / opts.labeled
        indices = self.test_indices()
        count = self._labeled()["images"].shape[0]
        for number in indices:
            if not 1 <= number <= count:
                raise DatasetError(f"{root / opts.splits}: test index {number} outside 1..{count}")
            key = f"labeled/{number:04d}"
            image, depth = self.labeled_frame(number - 1)
            rel = f"test/{number:04d}.png"
            sparse = self._sparse(prep, rel, key, centre_crop(image), centre_crop(depth))
            n = int((sparse > 0).sum())
            if n < opts.min_points:
                prep.drop(f"{mat} frame {number}", f"{n} sparse points < {opts.min_points}")
                continue
            name = prep.derived_name(rel)
            files[name] = prep.derived_path(rel).stat().st_size
            test.append({"key": key, "index": number - 1, "sparse_depth": name})
        files.update(file_sizes({opts.labeled: mat, opts.splits: root / opts.splits}))
        train = []
        for scene, pairs in sorted(_raw_scenes(root).items()):
            centres = list(range(opts.gap, len(pairs) - opts.gap))[::opts.train_subsample]
            prep.say(f"nyu_v2: {scene}: {len(centres)} training frames")
            for t in centres:
                rgb, dep = pairs[t]
                key = f"{scene}/{Path(rgb).stem}"
                rel = f"train/{scene}/{Path(rgb).stem}.png"
                try:
                    image, depth = self.raw_frame(scene, rgb, dep)
                except DatasetError as exc:
                    prep.bad(root / scene / rgb, str(exc))
                    continue
                sparse = self._sparse(prep, rel, key, centre_crop(image), centre_crop(depth))
                n = int((sparse > 0).sum())
                if n < opts.min_points:
                    prep.drop(root / scene / rgb, f"{n} sparse points < {opts.min_points}")
                    continue
                name = prep.derived_name(rel)
                files[name] = prep.derived_path(rel).stat().st_size
                sample = {"key": key, "scene": scene, "image": rgb, "depth": dep,
                          "prev": pairs[t - opts.gap][0], "next": pairs[t + opts.gap][0],
                          "sparse_depth": name}
                train.append(sample)
                for f in (rgb, dep, sample["prev"], sample["next"]):
                    files[f"{scene}/{f}"] = (root / scene / f).stat().st_size
        return {"layout": "nyu-v2-labeled+raw", "splits": {"train": train, "test": test},
                "files": files}

    def load(self, split, sample) -> Frames:
        sparse = read_depth_png(self.resolve(sample["sparse_depth"]))
        k = crop_intrinsics()
        if split == "test":
            image, depth = self.labeled_frame(sample["index"])
            return Frames(image=centre_crop(image), sparse_depth=sparse,
                          ground_truth=centre_crop(depth), intrinsics=k)
        root, scene = self.root_path(), sample["scene"]
        if self.want_ground_truth:  # the projected raw depth: only inspect shows it
            image, depth = self.raw_frame(scene, sample["image"], sample["depth"])
            depth = centre_crop(depth)
        else:
            image, depth = read_rgb(root / scene / sample["image"]), None
        return Frames(image=centre_crop(image), sparse_depth=sparse, intrinsics=k,
                      ground_truth=depth,
                      prev=centre_crop(read_rgb(root / scene / sample["prev"])),
                      next=centre_crop(read_rgb(root / scene / sample["next"])))
