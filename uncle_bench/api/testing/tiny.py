"""Tiny procedural datasets and a tiny depth model for plugin tests (fast, deterministic, CPU)."""

from __future__ import annotations

import math
from typing import Any, ClassVar, Mapping

import torch
from pydantic import Field
from torch import nn

from uncle_bench.core.interfaces import (
    DatasetAdapter,
    DepthModel,
)
from uncle_bench.core.options import Options
from uncle_bench.core.samples import EvalProtocol, EvalSample, TrainSample
from uncle_bench.core.seeding import seeded_generator

# --------------------------------------------------------------------------------------------
# Tiny datasets
# --------------------------------------------------------------------------------------------


class TinyOptions(Options):
    """Options of the tiny datasets."""

    num_train: int = Field(8, ge=1, description="training triplets")
    num_eval: int = Field(2, ge=1, description="evaluation frames")
    height: int = Field(24, ge=16, description="frame height in pixels (>= the 16 x 24 crop)")
    width: int = Field(32, ge=24, description="frame width in pixels (>= the 16 x 24 crop)")


class TinyDataset(DatasetAdapter):
    """A procedural scene: a textured plane seen by a camera moving sideways.

    The plane is at ``distance`` metres on the optical axis, tilted by ``tilt`` radians about the
    camera's x axis, with a sinusoidal texture of ``frequency`` cycles per metre (along the plane's
    x and y) tinted by ``colour``. Sample ``index`` draws its texture phase and a +-10 % distance
    jitter from a generator seeded by ``(name, split, index)``: the same index gives the same
    tensors. ``prev``/``next`` are rendered with the camera moved by ``-baseline``/``+baseline``
    along x, so the given poses ``pose_prev``/``pose_next`` are exact (``train.pose=dataset``).
    Sparse depth keeps a seeded ``density`` share of the true depth; the evaluation ground truth is
    the dense true depth. Options: :class:`TinyOptions` (parsed in ``typed_options``). A subclass
    sets ``name`` and its scene (:class:`TinyA`, :class:`TinyB`, :class:`TinyC`).
    """

    setting = "indoor"
    protocol = EvalProtocol(0.2, 10.0)
    train_crop = (16, 24)
    Options = TinyOptions
    distance: ClassVar[float] = 2.0
    tilt: ClassVar[float] = 0.0
    frequency: ClassVar[tuple[float, float]] = (2.0, 1.5)
    colour: ClassVar[tuple[float, float, float]] = (0.9, 0.6, 0.3)
    baseline: ClassVar[float] = 0.1
    density: ClassVar[float] = 0.05

    def __init__(self, root: str | None = None, options: Mapping[str, Any] | None = None):
        super().__init__(root, options)
        self.typed_options = TinyOptions(**self.options)

    def num_train(self) -> int:
        return self.typed_options.num_train

    def num_eval(self) -> int:
        return self.typed_options.num_eval

    def intrinsics(self) -> torch.Tensor:
        """``K`` ``(3, 3)``: focal length ``0.9375 * width`` pixels, centred principal point."""
        h, w = self.typed_options.height, self.typed_options.width
        f = 0.9375 * w
        return torch.tensor([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])

    def _render(self, camera_x: float, distance: float, phase: list[float]):
        """``(image (3, H, W), depth (1, H, W))`` seen from a camera at ``(camera_x, 0, 0)``."""
        h, w = self.typed_options.height, self.typed_options.width
        K = self.intrinsics().double()
        ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64),
                                torch.arange(w, dtype=torch.float64), indexing="ij")
        rx, ry = (xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1]
        sin_t, cos_t = math.sin(self.tilt), math.cos(self.tilt)
        # plane n.X = distance cos(tilt), n = (0, sin, cos); the camera moves along x, in the plane
        depth = distance * cos_t / (sin_t * ry + cos_t).clamp(min=0.1)
        along_x, along_y = camera_x + depth * rx, depth * (ry * cos_t - sin_t)
        a = 2 * math.pi * self.frequency[0] * along_x + phase[0]
        b = 2 * math.pi * self.frequency[1] * along_y + phase[1]
        pattern = 0.25 * torch.sin(a) + 0.15 * torch.sin(b) + 0.1 * torch.sin(a) * torch.sin(b)
        colour = torch.tensor(self.colour, dtype=torch.float64)[:, None, None]
        image = (0.5 + colour * pattern).clamp(0.0, 1.0)
        return image.float(), depth.float()[None]

    def _frames(self, split: str, index: int) -> dict[str, torch.Tensor]:
        """``image``, ``prev``, ``next``, ``depth`` (true) and ``sparse`` of sample ``index``."""
        g = seeded_generator(0, self.name, split, index)
        phase = (torch.rand(2, generator=g, dtype=torch.float64) * 2 * math.pi).tolist()
        jitter = float(torch.rand(1, generator=g, dtype=torch.float64))
        distance = self.distance * (0.9 + 0.2 * jitter)
        image, depth = self._render(0.0, distance, phase)
        mask = torch.rand(depth.shape, generator=g) < self.density
        return {
            "image": image, "depth": depth, "sparse": depth * mask,
            "prev": self._render(-self.baseline, distance, phase)[0],
            "next": self._render(self.baseline, distance, phase)[0],
        }

    def train_sample(self, index: int) -> TrainSample:
        f = self._frames("train", index)
        pose_prev, pose_next = torch.eye(4), torch.eye(4)
        pose_prev[0, 3], pose_next[0, 3] = self.baseline, -self.baseline  # X_tau = X_t - c_tau
        return TrainSample(f["image"], f["prev"], f["next"], f["sparse"], self.intrinsics(),
                           f"train/{index}", self.name, pose_prev=pose_prev, pose_next=pose_next)

    def eval_sample(self, index: int) -> EvalSample:
        f = self._frames("eval", index)
        return EvalSample(f["image"], f["sparse"], self.intrinsics(), f["depth"], f"eval/{index}",
                          self.name)


class TinyA(TinyDataset):
    """A fronto-parallel plane at 2 m, coarse warm texture."""

    name = "tiny-a"


class TinyB(TinyDataset):
    """A plane at 3 m tilted by 0.25 rad, finer green texture."""

    name = "tiny-b"
    distance, tilt, frequency, colour = 3.0, 0.25, (4.0, 3.0), (0.3, 0.8, 0.6)


class TinyC(TinyDataset):
    """A plane at 1.2 m tilted by -0.2 rad, striped blue texture."""

    name = "tiny-c"
    distance, tilt, frequency, colour = 1.2, -0.2, (1.0, 5.0), (0.5, 0.4, 0.9)


#: the tiny dataset classes, in the order of the sequence ``tiny-3``
TINY_DATASETS: tuple[type[TinyDataset], ...] = (TinyA, TinyB, TinyC)
#: the sequence ``tiny-3`` of :func:`contract_registry`
TINY_SEQUENCE: tuple[str, ...] = tuple(cls.name for cls in TINY_DATASETS)

# --------------------------------------------------------------------------------------------
# Tiny model
# --------------------------------------------------------------------------------------------


class TinyModelOptions(Options):
    """Options of :class:`TinyModel`."""

    width: int = Field(4, ge=1, description="feature channels of the encoder and the head")


class _TinyDepthNet(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.image_encoder = nn.Sequential(nn.Conv2d(3, width, 3, padding=1), nn.Tanh())
        self.head = nn.Sequential(nn.Conv2d(width + 2, width, 3, padding=1), nn.Tanh(),
                                  nn.Conv2d(width, 1, 3, padding=1))

    def forward(self, image, sparse, validity):
        return self.head(torch.cat([self.image_encoder(image), sparse, validity], dim=1))


class TinyModel(DepthModel):
    """``d = lo + (hi - lo) sigmoid(head(encoder(I), z / hi, v))`` and a translation-only pose.

    :param setting: ``"indoor"`` (depth in (0.5, 8) m) or ``"outdoor"`` ((1, 80) m).
    :param width: feature channels (:class:`TinyModelOptions`).

    Pure torch, no batch norm (a batch of one is fine, ``torch.func.vmap`` traces it); the image
    encoder is ``depth_net.image_encoder`` (where CMP-like strategies look for one).
    """

    name = "tiny"
    Options = TinyModelOptions

    def __init__(self, setting: str = "indoor", width: int = 4):
        if setting not in ("indoor", "outdoor"):
            raise ValueError(f"setting must be 'indoor' or 'outdoor', got {setting!r}")
        low, high = (0.5, 8.0) if setting == "indoor" else (1.0, 80.0)
        super().__init__(setting, low, high)
        self.depth_net = _TinyDepthNet(width)
        self.pose_net = nn.Linear(6, 3)

    def forward_depth(self, image, sparse_depth, validity, intrinsics):
        x = self.depth_net(image, sparse_depth / self.max_depth, validity)
        return self.min_depth + (self.max_depth - self.min_depth) * torch.sigmoid(x)

    def forward_pose(self, image_t, image_tau):
        features = torch.cat([image_t.mean((2, 3)), image_tau.mean((2, 3))], dim=1)
        t = 0.05 * self.pose_net(features)
        eye = torch.eye(4, dtype=t.dtype, device=t.device).expand(t.shape[0], 4, 4)
        return eye + nn.functional.pad(t.unsqueeze(-1), (3, 0, 0, 1))
