"""Adapters for the six real datasets in the common UnCLe on-disk format.

Every official setup script converts its dataset to parallel **file lists** (one path per line,
line i of each list describing the same sample; paths absolute or relative to ``root``):

* training: ``*_image*.txt`` (a PNG triplet ``[I_{t-1} | I_t | I_{t+1}]`` side by side, width 3W),
  ``*_sparse_depth*.txt`` (uint16 PNG, metres x 256, 0 = none), ``*_intrinsics*.txt`` (``.npy``
  3x3, 4x4 accepted and sliced);
* evaluation: single images, sparse depth, intrinsics and ``*_ground_truth*.txt`` (uint16 PNG /256).

List locations differ between the setup scripts and the training scripts of the official code
(``shared/spec/official-code.md`` §1.3), so each list is looked up among several candidates, the
short names the training scripts read first; ``options`` may name any list explicitly
(``train_image``, ``train_sparse_depth``, ``train_intrinsics``, ``eval_image``,
``eval_sparse_depth``, ``eval_intrinsics``, ``eval_ground_truth``). A missing list or file is an
error naming it.

Subsets: ``max_train`` / ``max_eval`` keep only the first lines; ``num_train`` / ``num_eval`` then
keep a seeded random subset of that many entries (all of them when there are fewer), drawn from
``subset_seed`` (default 0, independent of the run seed) and the dataset name, kept in list order.
The same options give the same entries in any process, a larger ``num_train`` keeps the smaller
one's entries, and the presets scale real datasets this way (``data.common_options``), as they
scale the synthetic twins. Sample keys carry the entry's line number in its list.

Depth files (sparse depth and ground truth) must be single-channel 16-bit PNGs (metres x 256):
an 8-bit or colour file is an error naming it (``prepare`` checks the first entry of each depth
list, every read checks its file).
"""

from __future__ import annotations

import hashlib
from functools import lru_cache
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from pydantic import Field, StrictInt

from uncle_bench.api import (
    DatasetAdapter,
    EvalProtocol,
    EvalSample,
    Options,
    TrainSample,
    derive_seed,
    parse_options,
)
from uncle_bench.api.io import read_image, read_intrinsics
from uncle_bench.api.io import read_sparse_depth as read_depth

ROLES = {
    "train_image": ("training", "train", "image"),
    "train_sparse_depth": ("training", "train", "sparse_depth"),
    "train_intrinsics": ("training", "train", "intrinsics"),
    "eval_image": ("testing", "test", "image"),
    "eval_sparse_depth": ("testing", "test", "sparse_depth"),
    "eval_intrinsics": ("testing", "test", "intrinsics"),
    "eval_ground_truth": ("testing", "test", "ground_truth"),
}
OPTIONS = set(ROLES) | {"max_train", "max_eval", "num_train", "num_eval", "subset_seed"}
#: the depth roles and what their errors call them
DEPTH_ROLES = {
    "train_sparse_depth": "sparse depth",
    "eval_sparse_depth": "sparse depth",
    "eval_ground_truth": "ground truth",
}


def subset_indices(total: int, count: int | None, seed: int, *parts: object) -> list[int]:
    """``count`` of ``range(total)`` drawn by ``derive_seed(seed, *parts)``, in increasing order
    (all of them when ``count`` is ``None`` or at least ``total``). The first ``count`` of one
    seeded permutation: a larger ``count`` keeps a smaller one's indices."""
    if count is None or count >= total:
        return list(range(total))
    order = np.random.default_rng(derive_seed(seed, *parts)).permutation(total)
    return sorted(int(i) for i in order[:count])


def _image_tensor(rgb: np.ndarray) -> torch.Tensor:
    """``(H, W, 3)`` float RGB in [0, 1] -> ``(3, H, W)`` tensor."""
    return torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float()


class FileListOptions(Options):
    """Options of a real dataset read from UnCLe file lists (``data.datasets.NAME.options``)."""

    train_image: str | None = Field(None, description="file list of the training triplet images")
    train_sparse_depth: str | None = Field(None, description="file list of the training sparse depth maps")
    train_intrinsics: str | None = Field(None, description="file list of the training intrinsics")
    eval_image: str | None = Field(None, description="file list of the evaluation images")
    eval_sparse_depth: str | None = Field(None, description="file list of the evaluation sparse depth maps")
    eval_intrinsics: str | None = Field(None, description="file list of the evaluation intrinsics")
    eval_ground_truth: str | None = Field(None, description="file list of the evaluation ground truth")
    max_train: StrictInt | None = Field(None, ge=1, description="use only the first N training entries")
    max_eval: StrictInt | None = Field(None, ge=1, description="use only the first N evaluation entries")
    num_train: StrictInt | None = Field(
        None, ge=1,
        description="use a seeded random subset of N training entries, in list order (after "
        "max_train; all when there are fewer; the presets set it)",
    )
    num_eval: StrictInt | None = Field(
        None, ge=1,
        description="use a seeded random subset of N evaluation entries, in list order (after "
        "max_eval; all when there are fewer; the presets set it)",
    )
    subset_seed: StrictInt = Field(
        0, ge=0, description="seed of the num_train / num_eval subsets (not the run seed)"
    )


class FileListAdapter(DatasetAdapter):
    """Base class: a subclass sets ``name``, ``setting``, ``protocol``, ``train_crop`` and the list
    ``candidates`` (per role, paths relative to ``root``). Options: :class:`FileListOptions`."""

    Options = FileListOptions
    candidates: ClassVar[dict[str, list[str]]] = {}

    def __init__(self, root=None, options=None):
        super().__init__(root, options)
        unknown = set(self.options) - OPTIONS
        if unknown:
            raise ValueError(f"dataset {self.name!r}: unknown option(s) {sorted(unknown)}; expected {sorted(OPTIONS)}")
        self._parsed = parse_options(self.Options, self.options, kind="dataset", name=self.name,
                                     field=f"data.datasets.{self.name}.options")
        self._lists: dict[str, list[Path]] | None = None
        #: per split, the line number (in its lists) of each entry used
        self._lines: dict[str, list[int]] = {}

    def _default_candidates(self, role: str) -> list[str]:
        split_dir, split, kind = ROLES[role]
        short = self.name
        return [f"{split_dir}/{short}/{short}_{split}_{kind}.txt", *self.candidates.get(role, [])]

    def _find(self, role: str) -> Path:
        if self.root is None:
            raise FileNotFoundError(
                f"dataset {self.name!r} needs a data root: set data.datasets.{self.name}.root"
            )
        root = Path(self.root)
        if role in self.options:
            path = Path(self.options[role])
            path = path if path.is_absolute() else root / path
            if not path.is_file():
                raise FileNotFoundError(f"dataset {self.name!r}: list {role} not found at {path}")
            return path
        tried = [root / c for c in self._default_candidates(role)]
        for path in tried:
            if path.is_file():
                return path
        raise FileNotFoundError(
            f"dataset {self.name!r}: no {role} list under {root}; tried "
            + ", ".join(str(t) for t in tried)
        )

    def _read_list(self, path: Path, limit: int | None) -> list[Path]:
        root = Path(self.root)
        lines = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
        if limit:
            lines = lines[:limit]
        return [Path(ln) if Path(ln).is_absolute() else root / ln for ln in lines]

    def prepare(self) -> None:
        if self._lists is not None:
            return
        opts = self._parsed
        lists = {}
        for role in ROLES:
            limit = opts.max_train if role.startswith("train") else opts.max_eval
            lists[role] = self._read_list(self._find(role), limit)
        lines = {}
        for split in ("train", "eval"):
            lengths = {r: len(v) for r, v in lists.items() if r.startswith(split)}
            if len(set(lengths.values())) != 1:
                raise ValueError(f"dataset {self.name!r}: {split} lists differ in length: {lengths}")
            count = opts.num_train if split == "train" else opts.num_eval
            total = next(iter(lengths.values()))
            lines[split] = subset_indices(total, count, opts.subset_seed, "file-list-subset",
                                          self.name, split)
        for role in ROLES:
            keep = lines["train" if role.startswith("train") else "eval"]
            lists[role] = [lists[role][i] for i in keep]
        for role, what in DEPTH_ROLES.items():  # a wrongly converted dataset fails here, not mid-run
            if lists[role]:
                read_depth(lists[role][0], what=what)
        self._lists, self._lines = lists, lines

    @property
    def lists(self) -> dict[str, list[Path]]:
        self.prepare()
        assert self._lists is not None
        return self._lists

    def num_train(self) -> int:
        return len(self.lists["train_image"])

    def num_eval(self) -> int:
        return len(self.lists["eval_image"])

    def train_sample(self, index: int) -> TrainSample:
        lists = self.lists
        triplet = read_image(lists["train_image"][index])
        if triplet.shape[1] % 3:
            raise ValueError(f"{lists['train_image'][index]}: triplet width {triplet.shape[1]} is not divisible by 3")
        prev, cur, nxt = np.split(triplet, 3, axis=1)
        sparse = read_depth(lists["train_sparse_depth"][index], what="sparse depth")
        _same_size(lists["train_sparse_depth"][index], sparse, lists["train_image"][index], cur)
        return TrainSample(
            image=_image_tensor(cur), prev=_image_tensor(prev), next=_image_tensor(nxt),
            sparse_depth=torch.from_numpy(sparse)[None],
            intrinsics=torch.from_numpy(_cached_intrinsics(str(lists["train_intrinsics"][index]))),
            key=f"train/{self._lines['train'][index]}", dataset=self.name,
        )

    def eval_sample(self, index: int) -> EvalSample:
        lists = self.lists
        image = read_image(lists["eval_image"][index])
        sparse = read_depth(lists["eval_sparse_depth"][index], what="sparse depth")
        gt = read_depth(lists["eval_ground_truth"][index], what="ground truth")
        _same_size(lists["eval_sparse_depth"][index], sparse, lists["eval_image"][index], image)
        _same_size(lists["eval_ground_truth"][index], gt, lists["eval_image"][index], image)
        return EvalSample(
            image=_image_tensor(image), sparse_depth=torch.from_numpy(sparse)[None],
            intrinsics=torch.from_numpy(_cached_intrinsics(str(lists["eval_intrinsics"][index]))),
            ground_truth=torch.from_numpy(gt)[None], key=f"eval/{self._lines['eval'][index]}",
            dataset=self.name,
        )

    def fingerprint(self):
        out = {"name": self.name, "root": str(self.root), "options": self.options,
               "num_train": self.num_train(), "num_eval": self.num_eval()}
        opts = self._parsed
        if opts.num_train is not None or opts.num_eval is not None:
            # which entries a subset holds: the seed, and a digest of the chosen line numbers
            out["subset"] = {"seed": opts.subset_seed,
                             **{split: _digest(self._lines[split]) for split in ("train", "eval")}}
        return out


def _digest(lines: list[int]) -> str:
    return hashlib.sha256(",".join(map(str, lines)).encode()).hexdigest()[:16]


def _same_size(depth_path: Path, depth: np.ndarray, image_path: Path, image: np.ndarray) -> None:
    if depth.shape != image.shape[:2]:
        raise ValueError(
            f"{depth_path}: size {depth.shape[0]}x{depth.shape[1]} differs from its image "
            f"{image_path} ({image.shape[0]}x{image.shape[1]})"
        )


@lru_cache(maxsize=4096)
def _cached_intrinsics(path: str) -> np.ndarray:
    return read_intrinsics(path)


class NYUv2(FileListAdapter):
    name = "nyu_v2"
    setting = "indoor"
    protocol = EvalProtocol(0.2, 5.0, None)
    train_crop = (416, 512)
    candidates = {
        f"{s}_{k}": [f"{d}/nyu_v2/{'unsupervised/' if s == 'train' else ''}nyu_v2_{t}_{k}_corner.txt"]
        for s, d, t in (("train", "training", "train"), ("eval", "testing", "test"))
        for k in ("image", "sparse_depth", "intrinsics", "ground_truth")
    }


class ScanNet(FileListAdapter):
    name = "scannet"
    setting = "indoor"
    protocol = EvalProtocol(0.2, 5.0, None)
    train_crop = (416, 512)
    candidates = {
        "train_image": ["training/scannet/unsupervised/scannet_train_images_fast-subset.txt",
                        "training/scannet/unsupervised/scannet_train_images_fast.txt"],
        "train_sparse_depth": ["training/scannet/unsupervised/scannet_train_sparse_depth_fast-subset.txt",
                               "training/scannet/unsupervised/scannet_train_sparse_depth_fast.txt"],
        "train_intrinsics": ["training/scannet/unsupervised/scannet_train_intrinsics_fast-subset.txt",
                             "training/scannet/unsupervised/scannet_train_intrinsics_fast.txt"],
        **{f"eval_{k}": [f"testing/scannet/scannet_test_{k}_fast.txt", f"testing/scannet/scannet_test_{k}s_fast.txt"]
           for k in ("image", "sparse_depth", "intrinsics", "ground_truth")},
    }


class VOID(FileListAdapter):
    name = "void"
    setting = "indoor"
    protocol = EvalProtocol(0.2, 5.0, None)
    train_crop = (416, 512)
    candidates = {
        **{f"train_{k}": [f"training/void/unsupervised/void_train_{k}_1500.txt"] for k in ("image", "sparse_depth", "intrinsics")},
        **{f"eval_{k}": [f"testing/void/void_test_{k}_1500.txt"] for k in ("image", "sparse_depth", "intrinsics", "ground_truth")},
    }


class KITTI(FileListAdapter):
    name = "kitti"
    setting = "outdoor"
    protocol = EvalProtocol(1e-3, 100.0, (240, 1216))
    train_crop = (320, 768)
    candidates = {
        "train_image": ["training/kitti/unsupervised/kitti_train_images.txt"],
        "train_sparse_depth": ["training/kitti/unsupervised/kitti_train_sparse_depth.txt"],
        "train_intrinsics": ["training/kitti/unsupervised/kitti_train_intrinsics.txt"],
        # KITTI's test split has no ground truth: evaluation uses the 1000 val_selection_cropped
        **{f"eval_{k}": [f"validation/kitti/kitti_val_{k}.txt"] for k in ("image", "sparse_depth", "intrinsics", "ground_truth")},
    }


class VirtualKITTI(FileListAdapter):
    name = "vkitti"
    setting = "outdoor"
    protocol = EvalProtocol(1e-3, 100.0, (240, 1216))
    train_crop = (320, 768)
    candidates = {
        **{f"train_{k}": [f"training/virtual_kitti-kitti/unsupervised/vkitti_train_{k}-all.txt"] for k in ("image", "sparse_depth", "intrinsics")},
        **{f"eval_{k}": [f"testing/virtual_kitti-kitti/vkitti_test_{k}-all.txt"] for k in ("image", "sparse_depth", "intrinsics", "ground_truth")},
    }


class Waymo(FileListAdapter):
    """Waymo has no official setup script: provide lists in the common format yourself."""

    name = "waymo"
    setting = "outdoor"
    protocol = EvalProtocol(1e-3, 80.0, (768, 1920))
    train_crop = (800, 640)


REAL_DATASETS = [NYUv2, ScanNet, VOID, KITTI, VirtualKITTI, Waymo]
