"""What the six publisher-layout adapters share: options, the ``format`` switch, the manifest's
life cycle (prepare once, reuse, verify), sample selection, bad-sample handling, fingerprints.

A subclass implements ``scan(prep)`` (read the download once, return the lists) and
``load(split, sample)`` (one manifest entry -> arrays), and declares its ``Options``.
"""

from __future__ import annotations

import os
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import cv2
import numpy as np
import torch
from pydantic import Field

from uncle_bench.api import DatasetAdapter, EvalSample, TrainSample, parse_options
from uncle_bench.api.io import atomic_write_bytes

from ..file_lists import FileListOptions, subset_indices
from . import manifest as mf
from .manifest import PREPARED, DatasetError

Split = Literal["train", "test"]


class PublisherOptions(FileListOptions):
    """Options of a real dataset (``data.datasets.NAME.options``). ``format`` picks the reader:
    the publisher's own layout (``publisher``) or the UnCLe file lists (``uncle``)."""

    format: Literal["auto", "publisher", "uncle"] = Field(
        "auto",
        description="publisher: read the dataset as its publisher ships it (prepared once into a "
        "manifest); uncle: read the file lists the official UnCLe setup scripts write; auto: "
        "uncle when the root holds those lists, else publisher",
    )
    prepared: str | None = Field(
        None, description="folder of the prepared manifest and derived files (default "
        "ROOT/.uncle-bench/NAME)",
    )
    on_bad_sample: Literal["error", "skip"] = Field(
        "error",
        description="a sample whose files are missing or malformed: error stops (naming the "
        "file); skip leaves it out at prepare time and, when read, uses the next good sample, "
        "counting it (adapter.bad_samples) and warning with its path",
    )


def missing_extra(module: str, extra: str, what: str) -> DatasetError:
    return DatasetError(
        f"{what} needs the Python package {module!r}, which is not installed: "
        f"pip install 'uncle-bench[{extra}]' (or pip install {module})"
    )


def require(module: str, extra: str, what: str):
    """Import ``module`` or raise an error that names the extra to install."""
    try:
        return __import__(module)
    except ImportError:
        raise missing_extra(module, extra, what) from None


# -- file helpers ---------------------------------------------------------------------------


def read_rgb(path: Path | str, data: bytes | None = None) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB from an image file (or its bytes)."""
    if data is None:
        if not os.path.isfile(path):
            raise DatasetError(f"image file not found: {path}")
        raw = cv2.imread(str(path), cv2.IMREAD_COLOR)
    else:
        raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if raw is None:
        raise DatasetError(f"{path}: cannot be decoded as an image")
    return cv2.cvtColor(raw, cv2.COLOR_BGR2RGB)


def read_uint16(path: Path | str, what: str) -> np.ndarray:
    """A single-channel 16-bit PNG (or PGM) as uint16; anything else is an error naming it."""
    if not os.path.isfile(path):
        raise DatasetError(f"{what} file not found: {path}")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DatasetError(f"{what} file {path} cannot be read as an image")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        channels = 1 if raw.ndim == 2 else raw.shape[2]
        raise DatasetError(f"{what} file {path}: expected a single-channel 16-bit image, got "
                           f"{raw.dtype} with {channels} channel(s)")
    return raw


def read_mask(path: Path | str, what: str) -> np.ndarray:
    """A single-channel 8- or 16-bit PNG (nonzero = set)."""
    if not os.path.isfile(path):
        raise DatasetError(f"{what} file not found: {path}")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2:
        raise DatasetError(f"{what} file {path}: expected a single-channel PNG")
    return raw


def write_depth_png(depth: np.ndarray, path: Path) -> None:
    """Metres -> uint16 PNG x 256, atomically (the derived files of a prepare)."""
    encoded = np.clip(np.round(np.asarray(depth, np.float64) * 256.0), 0, 65535).astype(np.uint16)
    ok, buf = cv2.imencode(".png", encoded)
    if not ok:
        raise DatasetError(f"{path}: PNG encoding failed")
    atomic_write_bytes(buf.tobytes(), path)


def read_depth_png(path: Path | str, what: str = "sparse depth") -> np.ndarray:
    return read_uint16(path, what).astype(np.float32) / 256.0


def same_size(what: str, path: Any, array: np.ndarray, shape: tuple[int, int]) -> None:
    if array.shape[:2] != tuple(shape):
        raise DatasetError(f"{what} {path}: size {array.shape[0]}x{array.shape[1]}, expected "
                           f"{shape[0]}x{shape[1]} (the size of its image)")


def check_intrinsics(k: Any, where: str) -> np.ndarray:
    k = np.asarray(k, dtype=np.float64)
    if k.size == 9:
        k = k.reshape(3, 3)
    elif k.size == 16:
        k = k.reshape(4, 4)[:3, :3]
    else:
        raise DatasetError(f"{where}: intrinsics hold {k.size} numbers; expected a 3x3 matrix "
                           "(9 numbers) or 4x4 (16)")
    if not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise DatasetError(f"{where}: intrinsics {k.tolist()} are not a finite camera matrix")
    return k.astype(np.float32)


def relative_pose(to_world_tau: np.ndarray, to_world_t: np.ndarray) -> np.ndarray:
    """``g_{tau t}`` (camera t -> camera tau) from two camera-to-world poses."""
    return (np.linalg.inv(to_world_tau) @ to_world_t).astype(np.float32)


@dataclass
class Frames:
    """What ``load`` returns: uint8 images, metres, 3x3 K, optional relative poses."""

    image: np.ndarray
    sparse_depth: np.ndarray
    intrinsics: np.ndarray
    prev: np.ndarray | None = None
    next: np.ndarray | None = None
    ground_truth: np.ndarray | None = None
    validity: np.ndarray | None = None
    pose_prev: np.ndarray | None = None
    pose_next: np.ndarray | None = None

    def check(self, where: str) -> "Frames":
        shape = self.image.shape[:2]
        for name in ("prev", "next"):
            frame = getattr(self, name)
            if frame is not None:
                same_size(f"{name} frame of", where, frame, shape)
        for name in ("sparse_depth", "ground_truth", "validity"):
            depth = getattr(self, name)
            if depth is not None:
                same_size(name.replace("_", " ") + " of", where, depth, shape)
        if self.validity is not None:  # a sparse point counts only where the validity map says so
            self.sparse_depth = np.where(self.validity > 0, self.sparse_depth, 0).astype(np.float32)
        return self


def _tensor_image(rgb: np.ndarray) -> torch.Tensor:
    # permute first, then convert: the same values as converting a transposed copy, half the time
    return torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0)


def _tensor_depth(depth: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None]


@dataclass
class Prep:
    """What ``scan`` works with: where derived files go, the bad-sample policy and progress."""

    root: Path
    derived: Path  # <prepared>/derived/<params tag>
    skip_bad: bool
    echo: Any = None
    skipped: list[dict] = field(default_factory=list)

    def derived_name(self, rel: str) -> str:
        return f"{PREPARED}derived/{self.derived.name}/{rel}"

    def derived_path(self, rel: str) -> Path:
        return self.derived / rel

    def bad(self, path: Any, reason: str) -> None:
        """A bad entry: an error, or (``on_bad_sample: skip``) left out and recorded."""
        if not self.skip_bad:
            raise DatasetError(f"{path}: {reason}")
        self.skipped.append({"path": str(path), "reason": reason})

    def drop(self, path: Any, reason: str) -> None:
        """An entry the dataset's own rules leave out (too few points), always recorded."""
        self.skipped.append({"path": str(path), "reason": reason})

    def say(self, message: str) -> None:
        if self.echo is not None:
            self.echo(message)


class PublisherAdapter(DatasetAdapter):
    """A real dataset read as its publisher ships it (or, with ``format: uncle``, from the UnCLe
    file lists). Subclasses set ``name``, ``setting``, ``protocol``, ``train_crop``,
    ``file_lists`` (the file-list adapter class) and implement ``scan`` and ``load``."""

    Options: ClassVar[type[PublisherOptions]] = PublisherOptions
    file_lists: ClassVar[type]
    #: where to get it, shown in errors
    source: ClassVar[str] = ""
    #: option names that do not change the manifest (selection and reading only)
    _READ_ONLY: ClassVar[frozenset[str]] = frozenset(
        {"format", "prepared", "on_bad_sample", "max_train", "max_eval", "num_train", "num_eval",
         "subset_seed", *FileListOptions.model_fields})

    def __init__(self, root=None, options=None):
        super().__init__(root, options)
        self.parsed = parse_options(self.Options, self.options, kind="dataset", name=self.name,
                                    field=f"data.datasets.{self.name}.options")
        if self.root is None:
            self.root = os.environ.get(self.root_env()) or None
        self._delegate = None
        self._manifest: dict[str, Any] | None = None
        self._chosen: dict[str, list[int]] = {}
        self.bad_samples: list[str] = []

    # -- configuration -------------------------------------------------------------------

    @classmethod
    def root_env(cls) -> str:
        return f"UNCLE_BENCH_{cls.name.upper()}_ROOT"

    def root_path(self) -> Path:
        if self.root is None:
            raise DatasetError(
                f"dataset {self.name!r} needs a data root: set data.datasets.{self.name}.root, "
                f"the environment variable {self.root_env()} or --root ({self.source})")
        root = Path(self.root).expanduser()
        if not root.is_dir():
            raise DatasetError(f"dataset {self.name!r}: data root {root} is not a folder")
        return root

    def prepared_path(self) -> Path:
        if self.parsed.prepared:
            return Path(self.parsed.prepared).expanduser()
        return self.root_path() / ".uncle-bench" / self.name

    def manifest_params(self) -> dict[str, Any]:
        """The options that shape the manifest (everything but selection and reading)."""
        data = self.parsed.model_dump()
        return {k: v for k, v in sorted(data.items()) if k not in self._READ_ONLY}

    def resolved_format(self) -> str:
        """``publisher`` or ``uncle`` (``auto`` decided once per instance)."""
        if getattr(self, "_format", None) is None:
            self._format = self._detect_format()
        return self._format

    def _detect_format(self) -> str:
        fmt = self.parsed.format
        if fmt != "auto":
            return fmt
        if self.root is None:
            return "publisher"
        probe = self.file_lists(self.root, {k: v for k, v in self.options.items()
                                            if k in FileListOptions.model_fields})
        try:
            probe._find("train_image")
        except (FileNotFoundError, ValueError):
            return "publisher"
        return "uncle"

    def _lists(self):
        if self._delegate is None:
            keep = {k: v for k, v in self.options.items() if k in FileListOptions.model_fields}
            self._delegate = self.file_lists(self.root, keep)
        return self._delegate

    # -- the manifest ---------------------------------------------------------------------

    def scan(self, prep: Prep) -> dict[str, Any]:  # pragma: no cover - abstract
        """Read the download; return ``{"layout", "splits", "files", "tables"}``."""
        raise NotImplementedError

    def load(self, split: Split, sample: dict[str, Any]) -> Frames:  # pragma: no cover
        raise NotImplementedError

    def resolve(self, name: str) -> Path:
        """A manifest path -> a file on this machine."""
        if name.startswith(PREPARED):
            return self.prepared_path() / name[len(PREPARED):]
        return self.root_path() / name

    def build_manifest(self, *, force: bool = False, echo=None) -> dict[str, Any]:
        """Scan the download and write the manifest (what ``uncle-bench prepare`` runs). Reuses an
        existing manifest of the same parameters unless ``force``; derived files already written
        by an interrupted prepare are kept and reused."""
        if self.resolved_format() == "uncle":
            raise DatasetError(f"dataset {self.name!r}: {self.root} holds UnCLe file lists "
                               "(format uncle), which need no prepare; set format: publisher "
                               "to read the publisher's layout instead")
        path = self.prepared_path() / "manifest.json"
        params = self.manifest_params()
        if not force and path.is_file():
            existing = mf.read(path, self.name)
            if existing["params"] == params:
                local = self.local_paths()
                if local and existing.get("local") != local:  # the same data, found elsewhere
                    existing = {**existing, "local": local}
                    mf.write(existing, path)
                self._manifest = existing
                return existing
            if echo:
                echo(f"{path}: prepared with other options {existing['params']}; preparing again")
        root = self.root_path()
        prep = Prep(root=root, derived=self.prepared_path() / "derived" / mf.params_tag(params),
                    skip_bad=self.parsed.on_bad_sample == "skip", echo=echo)
        result = self.scan(prep)
        for split in ("train", "test"):
            if not result["splits"].get(split):
                raise DatasetError(f"dataset {self.name!r}: no {split} samples found under "
                                   f"{root} ({result.get('layout', 'layout')}); expected "
                                   f"{self.expected_layout()}")
        body = mf.build(self.name, result["layout"], params, result["splits"], result["files"],
                        result.get("tables"), prep.skipped, self.local_paths())
        mf.write(body, path)
        self._manifest = body
        return body

    def local_paths(self) -> dict[str, str]:
        """Paths of this machine that ``prepare`` was given besides the root and that the
        manifest keeps outside its checksum (none here; VKITTI's KITTI root)."""
        return {}

    def prepare_dataset(self, *, force: bool = False, echo=None) -> dict[str, Any]:
        if self.resolved_format() == "uncle":
            summary = super().prepare_dataset(force=force, echo=echo)
            return {**summary, "format": "uncle", "note": "UnCLe file lists need no prepare"}
        m = self.build_manifest(force=force, echo=echo)
        self._select()
        return {"format": "publisher", "layout": m["layout"],
                "manifest": str(self.prepared_path() / "manifest.json"), "checksum": m["checksum"],
                "num_train": len(m["splits"]["train"]), "num_eval": len(m["splits"]["test"]),
                "skipped": len(m["skipped"]), "files": len(m["files"]),
                "bytes": sum(m["files"].values())}

    def expected_layout(self) -> str:
        return self.source

    def prepare(self) -> None:
        if self.resolved_format() == "uncle":
            self._lists().prepare()
            return
        if self._manifest is None:
            self.build_manifest(echo=lambda m: print(m, file=sys.stderr))
        self._select()

    def _select(self) -> None:
        if self._chosen:
            return
        opts, m = self.parsed, self._manifest
        assert m is not None
        for split, limit, count in (("train", opts.max_train, opts.num_train),
                                    ("test", opts.max_eval, opts.num_eval)):
            total = len(m["splits"][split])
            total = min(total, limit) if limit else total
            self._chosen[split] = subset_indices(total, count, opts.subset_seed,
                                                 "publisher-subset", self.name, split)

    @property
    def manifest(self) -> dict[str, Any]:
        self.prepare()
        assert self._manifest is not None
        return self._manifest

    # -- samples -------------------------------------------------------------------------

    def num_train(self) -> int:
        if self.resolved_format() == "uncle":
            return self._lists().num_train()
        self.prepare()
        return len(self._chosen["train"])

    def num_eval(self) -> int:
        if self.resolved_format() == "uncle":
            return self._lists().num_eval()
        self.prepare()
        return len(self._chosen["test"])

    def entry(self, split: Split, index: int) -> dict[str, Any]:
        """The manifest entry of sample ``index`` of ``split`` (after the subset)."""
        self.prepare()
        chosen = self._chosen[split]
        if not 0 <= index < len(chosen):
            raise IndexError(f"dataset {self.name!r}: {split} index {index} out of range "
                             f"0..{len(chosen) - 1}")
        return self.manifest["splits"][split][chosen[index]]

    #: ``load`` may skip a training sample's ground truth when this is False (training does not
    #: use it; ``inspect_sample`` and ``verify`` set it)
    want_ground_truth: bool = False

    def frames(self, split: Split, index: int) -> tuple[dict[str, Any], Frames]:
        """Read sample ``index``; under ``on_bad_sample: skip`` a failing one is replaced by the
        next sample that reads (counted in ``bad_samples``, with a warning naming it)."""
        n = len(self._chosen[split]) if self._chosen else None
        tries = 0
        while True:
            sample = self.entry(split, index)
            try:
                return sample, self.load(split, sample).check(f"{self.name} sample {sample['key']}")
            except (DatasetError, OSError, ValueError) as exc:
                if self.parsed.on_bad_sample != "skip":
                    raise
                self.bad_samples.append(f"{sample['key']}: {exc}")
                warnings.warn(f"dataset {self.name!r}: skipped bad sample {sample['key']}: {exc}",
                              RuntimeWarning, stacklevel=2)
                n = n or len(self._chosen[split])
                tries += 1
                if tries >= n:
                    raise DatasetError(f"dataset {self.name!r}: no {split} sample reads") from exc
                index = (index + 1) % n

    def train_sample(self, index: int) -> TrainSample:
        if self.resolved_format() == "uncle":
            return self._lists().train_sample(index)
        sample, f = self.frames("train", index)
        if f.prev is None or f.next is None:
            raise DatasetError(f"{self.name} sample {sample['key']}: a training sample needs "
                               "its previous and next frames")
        return TrainSample(
            image=_tensor_image(f.image), prev=_tensor_image(f.prev), next=_tensor_image(f.next),
            sparse_depth=_tensor_depth(f.sparse_depth), intrinsics=torch.from_numpy(f.intrinsics),
            key=f"train/{sample['key']}", dataset=self.name,
            pose_prev=None if f.pose_prev is None else torch.from_numpy(f.pose_prev),
            pose_next=None if f.pose_next is None else torch.from_numpy(f.pose_next),
        )

    def eval_sample(self, index: int) -> EvalSample:
        if self.resolved_format() == "uncle":
            return self._lists().eval_sample(index)
        sample, f = self.frames("test", index)
        if f.ground_truth is None:
            raise DatasetError(f"{self.name} sample {sample['key']}: no ground truth")
        return EvalSample(
            image=_tensor_image(f.image), sparse_depth=_tensor_depth(f.sparse_depth),
            intrinsics=torch.from_numpy(f.intrinsics),
            ground_truth=_tensor_depth(f.ground_truth), key=f"eval/{sample['key']}",
            dataset=self.name,
        )

    def inspect_sample(self, split: str, index: int) -> dict[str, np.ndarray]:
        if self.resolved_format() == "uncle":
            return self._lists().inspect_sample(split, index)
        if split not in ("train", "test"):
            raise ValueError(f"split must be train or test, got {split!r}")
        self.want_ground_truth = True
        try:
            sample, f = self.frames(split, index)  # type: ignore[arg-type]
        finally:
            self.want_ground_truth = False
        out = {"image": f.image, "sparse_depth": f.sparse_depth.astype(np.float32),
               "validity": (f.sparse_depth > 0).astype(np.uint8),
               "intrinsics": f.intrinsics.astype(np.float32)}
        if split == "train":
            out["image_prev"], out["image_next"] = f.prev, f.next
        if f.ground_truth is not None:
            out["ground_truth"] = f.ground_truth.astype(np.float32)
        out["key"] = np.array(sample["key"])
        return out

    # -- identity and checks -------------------------------------------------------------

    def fingerprint(self) -> dict[str, Any]:
        if self.resolved_format() == "uncle":
            return {**self._lists().fingerprint(), "format": "uncle", "content": self._lists_digest()}
        m = self.manifest
        out: dict[str, Any] = {"name": self.name, "format": "publisher", "manifest": m["checksum"]}
        full = {s: list(range(len(m["splits"][s]))) for s in ("train", "test")}
        if self._chosen != full:
            from ..file_lists import _digest

            out["subset"] = {s: _digest(self._chosen[s]) for s in ("train", "test")}
        return out

    def _lists_digest(self) -> str:
        """SHA-256 over the UnCLe lists in use: every listed path and its file's size (so a
        converted dataset that changed gives another fingerprint)."""
        if getattr(self, "_digest_cache", None) is None:
            import hashlib

            h = hashlib.sha256()
            for role, paths in sorted(self._lists().lists.items()):
                h.update(role.encode())
                for path in paths:
                    try:
                        size = os.stat(path).st_size
                    except FileNotFoundError:
                        size = -1
                    h.update(f"\n{path}\t{size}".encode())
            self._digest_cache = h.hexdigest()
        return self._digest_cache

    def verify(self) -> list[str]:
        """Re-check a prepared dataset: the manifest's checksum, every file's presence and size,
        and the first and last sample of each split read through."""
        if self.resolved_format() == "uncle":
            return super().verify()
        path = self.prepared_path() / "manifest.json"
        if not path.is_file():
            return [f"{path}: no manifest; run `uncle-bench prepare {self.name} --root "
                    f"{self.root}` first"]
        try:
            self._manifest = mf.read(path, self.name)
        except DatasetError as exc:
            return [str(exc)]
        problems = mf.verify_files(self._manifest, self.resolve)
        if self._manifest["params"] != self.manifest_params():
            problems.append(f"{path}: prepared with options {self._manifest['params']}, "
                            f"these are {self.manifest_params()}")
        if not problems:
            self._select()
            self.want_ground_truth = True
            try:
                for split in ("train", "test"):
                    for i in sorted({0, len(self._chosen[split]) - 1}):
                        try:
                            self.load(split, self.entry(split, i)).check(self.name)  # type: ignore[arg-type]
                        except (DatasetError, OSError, ValueError) as exc:
                            problems.append(f"{split} sample {i}: {exc}")
            finally:
                self.want_ground_truth = False
        return problems

    def __getstate__(self):  # DataLoader workers: no open file handles travel
        state = dict(self.__dict__)
        state.pop("_handles", None)
        return state
