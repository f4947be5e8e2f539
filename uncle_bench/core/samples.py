"""Samples, batches and the evaluation protocol: the data that flows between the interfaces.

Conventions shared by every interface (the harness relies on them):

* Images are float32 tensors in **[0, 1]**, shape ``(3, H, W)`` per sample, ``(N, 3, H, W)``
  batched. (The official code feeds [0, 255] and divides inside each model; a model that
  imports official weights therefore skips that division.)
* Depth maps (sparse, ground truth, predictions) are float32 in **metres**, shape ``(1, H, W)``
  per sample; ``0`` means "no measurement".
* The validity map is ``(sparse_depth > 0)`` as float32, shape ``(1, H, W)``.
* The *image* validity map (optional, ``None`` = all ones) is float32 ``(1, H, W)``: 1 where a
  pixel comes from the image, 0 where an augmentation (crop-and-pad, resize-and-pad) padded it.
  It weights the colour and SSIM terms of the loss (the official ``validity_map_image0``).
* Intrinsics ``K`` are float32 ``(3, 3)`` per sample, ``(N, 3, 3)`` batched, in pixels of the
  tensor they travel with (a crop shifts the principal point; a resize scales the row).
* A relative pose ``g_{tau t}`` is a float32 ``(N, 4, 4)`` rigid transform that maps points in the
  camera frame of ``I_t`` into the camera frame of ``I_tau``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Literal, Sequence

import torch

#: a dataset's and a model's setting; models choose their prediction range and sizes from it
Setting = Literal["indoor", "outdoor"]

__all__ = [
    "Setting",
    "EvalProtocol",
    "TrainSample",
    "EvalSample",
    "Batch",
    "collate",
    "batch_tensors",
    "slice_batch",
    "crop_batch",
]

# --------------------------------------------------------------------------------------------
# Samples and batches
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EvalProtocol:
    """How a dataset is scored.

    ``min_depth``/``max_depth`` (metres): ground-truth pixels are kept when
    ``min_depth < gt < max_depth`` (strict, as the official ``validate``).
    ``crop``: ``(height, width)`` of a bottom-centre crop applied to prediction and ground truth
    before masking, or ``None``. When the image is smaller than the crop along an axis, the whole
    axis is kept (the official code wraps a negative index there; we do not).
    """

    min_depth: float
    max_depth: float
    crop: tuple[int, int] | None = None


@dataclass
class TrainSample:
    """One training triplet. ``image`` is I_t; ``prev``/``next`` are I_{t-1}/I_{t+1}.

    ``key`` identifies the sample inside its dataset (a stable string: a replay buffer stores keys,
    not pixels). ``dataset`` is the registered dataset name. ``pose_prev``/``pose_next`` are the
    relative poses g_{t-1,t}, g_{t+1,t} ``(4, 4)`` when the dataset knows them (odometry, or the
    synthetic twins' exact camera path), else ``None``; they are used only with
    ``train.pose = "dataset"`` (the paper: "g is given or estimated by a pose network").
    ``image_validity`` ``(1, H, W)`` marks the pixels of ``image`` that are not padding (``None`` =
    all are); see :class:`Batch`.
    """

    image: torch.Tensor  # (3, H, W) in [0, 1]
    prev: torch.Tensor  # (3, H, W)
    next: torch.Tensor  # (3, H, W)
    sparse_depth: torch.Tensor  # (1, H, W) metres, 0 = none
    intrinsics: torch.Tensor  # (3, 3)
    key: str = ""
    dataset: str = ""
    pose_prev: torch.Tensor | None = None  # (4, 4)
    pose_next: torch.Tensor | None = None  # (4, 4)
    image_validity: torch.Tensor | None = None  # (1, H, W), 1 = image, 0 = padding

    @property
    def validity(self) -> torch.Tensor:
        return (self.sparse_depth > 0).to(self.sparse_depth.dtype)


@dataclass
class EvalSample:
    """One evaluation frame with ground truth (``(1, H, W)`` metres, 0 = invalid)."""

    image: torch.Tensor
    sparse_depth: torch.Tensor
    intrinsics: torch.Tensor
    ground_truth: torch.Tensor
    key: str = ""
    dataset: str = ""

    @property
    def validity(self) -> torch.Tensor:
        return (self.sparse_depth > 0).to(self.sparse_depth.dtype)


@dataclass
class Batch:
    """A batch of training triplets from **one** dataset (so one image size).

    A training step works on a list of ``Batch`` (a strategy such as Replay adds batches from
    other datasets, which may have other sizes); their losses are summed.

    ``image_validity`` ``(N, 1, H, W)``: 1 where ``image`` has content, 0 where an augmentation
    padded it; the loss weights its colour and SSIM terms with it. ``None`` means all ones (no
    padding), and :func:`collate` leaves it ``None`` unless a sample carries one.
    """

    image: torch.Tensor  # (N, 3, H, W)
    prev: torch.Tensor  # (N, 3, H, W)
    next: torch.Tensor  # (N, 3, H, W)
    sparse_depth: torch.Tensor  # (N, 1, H, W)
    validity: torch.Tensor  # (N, 1, H, W)
    intrinsics: torch.Tensor  # (N, 3, 3)
    keys: list[str] = field(default_factory=list)
    dataset: str = ""
    pose_prev: torch.Tensor | None = None  # (N, 4, 4), when every sample has one
    pose_next: torch.Tensor | None = None  # (N, 4, 4)
    image_validity: torch.Tensor | None = None  # (N, 1, H, W); None = all ones

    def to(self, device: torch.device | str) -> "Batch":
        names = ("image", "prev", "next", "sparse_depth", "validity", "intrinsics", "pose_prev",
                 "pose_next", "image_validity")
        move = {
            name: getattr(self, name).to(device, non_blocking=True)
            for name in names
            if getattr(self, name) is not None
        }
        return replace(self, **move)

    def __len__(self) -> int:
        return int(self.image.shape[0])


def collate(samples: Sequence[TrainSample]) -> Batch:
    """Stack training samples of one dataset (same size) into a :class:`Batch`."""
    if not samples:
        raise ValueError("collate() needs at least one sample")
    sparse = torch.stack([s.sparse_depth for s in samples])
    has_pose = all(s.pose_prev is not None and s.pose_next is not None for s in samples)
    image_validity = None
    if any(getattr(s, "image_validity", None) is not None for s in samples):
        image_validity = torch.stack([
            s.image_validity if getattr(s, "image_validity", None) is not None
            else torch.ones_like(s.sparse_depth)
            for s in samples
        ])
    return Batch(
        image=torch.stack([s.image for s in samples]),
        prev=torch.stack([s.prev for s in samples]),
        next=torch.stack([s.next for s in samples]),
        sparse_depth=sparse,
        validity=(sparse > 0).to(sparse.dtype),
        intrinsics=torch.stack([s.intrinsics for s in samples]),
        keys=[s.key for s in samples],
        dataset=samples[0].dataset,
        pose_prev=torch.stack([s.pose_prev for s in samples]) if has_pose else None,
        pose_next=torch.stack([s.pose_next for s in samples]) if has_pose else None,
        image_validity=image_validity,
    )




_FRAMES = ("image", "prev", "next", "sparse_depth", "validity", "image_validity")  # cropped


def batch_tensors(batch: Batch) -> dict[str, torch.Tensor]:
    """Every per-sample tensor field of ``batch`` that is set (frames, intrinsics, given poses)."""
    out = {}
    for f in fields(batch):
        value = getattr(batch, f.name)
        if isinstance(value, torch.Tensor):
            out[f.name] = value
    return out


def slice_batch(batch: Batch, start: int, stop: int) -> Batch:
    """Samples ``start:stop`` of ``batch`` (every tensor field, e.g. given poses, too)."""
    parts = {name: t[start:stop] for name, t in batch_tensors(batch).items()}
    return replace(batch, keys=list(batch.keys[start:stop]), **parts)


def crop_batch(batch: Batch, crop: tuple[int, int], xs: Sequence[int], y0: int) -> Batch:
    """Crop every sample ``i`` of ``batch`` to ``crop=(h, w)`` at ``(xs[i], y0)`` and shift the
    principal points (the per-sample form of the training stream's crop)."""
    h, w = crop

    def cut(t: torch.Tensor) -> torch.Tensor:
        return torch.stack([t[i, :, y0 : y0 + h, x : x + w] for i, x in enumerate(xs)])

    K = batch.intrinsics.clone()
    K[:, 0, 2] -= torch.tensor(list(xs), dtype=K.dtype, device=K.device)
    K[:, 1, 2] -= y0
    parts = {name: cut(getattr(batch, name)) for name in _FRAMES if getattr(batch, name) is not None}
    return replace(batch, intrinsics=K, **parts)  # relative poses do not change with a crop
