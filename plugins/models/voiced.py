"""VOICED (Wong et al., RA-L 2020) as in the UnCLe code (spec 2.3).

Depth network (10,041,200 parameters):

* **Scaffolding** of the sparse points: piecewise-linear interpolation over their Delaunay
  triangulation, 0 outside the convex hull (:func:`uncle_bench.api.ops.linear_interpolate`),
  recomputed for every sample of every forward pass (no outlier removal on the input). The depth
  branch input is ``cat([scaffold, validity])`` (2 channels). With fewer than three points or
  collinear points the scaffold is the sparse map itself (the official fallback).
* Two VGG11 encoders (no batch norm, LeakyReLU 0.2): image 3 -> [48, 96, 192, 384, 384], depth
  2 -> [16, 32, 64, 128, 128]; skips are the per-level concatenations (64, 128, 256, 512 channels
  at 1/2 ... 1/16), latent 512 at 1/32.
* VOICED decoder [256, 128, 128, 64]: output 3x3 conv 64 -> 1 with a sigmoid at 1/2 resolution,
  bilinear up-sampling to H x W, then ``d = d_min / (s + d_min / d_max)``.

Pose network: the ``posenet`` encoder with Euler angles and LeakyReLU
(:class:`uncle_bench.api.ops.PoseNet`, 1,587,776 parameters). ``extra_losses`` adds the
pose-consistency term ``w_pose (MSE(g_{t-1,t} g_{t,t-1}, I) + MSE(g_{t+1,t} g_{t,t+1}, I))``
(``w_pose`` 0.1; MSE over the 16 entries and the batch); the forward poses come from the loss's
own pose calls (cache), the backward poses ``g_{t,tau} = PoseNet(I_tau, I_t)`` are computed here,
as the official wrapper does. The term uses the poses the photometric terms used: with
``train.pose = "dataset"`` those are the dataset's ``g_{tau t}``, whose backward poses are their
inverses, so the product is the identity and the term is 0 (the pose network gets no gradient at
all, as with the other terms; before, it was trained on this term alone with its own poses).

Official loss (:attr:`VOICEDModel.official_loss`): the unified conventions (reflection-padded
SSIM, plain means, no clamp of the sparse-depth target) plus the pose-consistency term.

Scaffolding speed. The official code calls ``scipy``'s ``LinearNDInterpolator`` per sample per
forward (on a 2-core CPU ~25-55 ms per 416 x 512 frame with 1,500 points, 0.24-1 s per 320 x 768
frame with 12,000 lidar points). Here :class:`Scaffolder` (a) uses the rasterising
:func:`~uncle_bench.api.ops.linear_interpolate` (~11-16 ms and ~90 ms, identical values), (b) runs the samples of a batch in a thread
pool (Qhull and numpy release the GIL), and (c) keeps an LRU cache keyed by a hash of the sparse
points, so an unchanged input (the same evaluation frame at every stage, an LwF teacher's clean
input, a training sample without sparse-point augmentation) is interpolated once. On CUDA the
image encoder is queued before the CPU interpolation starts, so the two overlap.

Paths (the ``paths`` option, :mod:`.settings`). The **exact** path (evaluation and ``predict``
by default) is the official function bit for bit. The **fast** path (training by default): each
decoder block's 2x up-sampling and first convolution run at the low resolution
(:func:`.kernels.upsample2x_conv3x3`); on the CPU the depth and pose networks run channels-last
(their inputs are converted; :func:`.kernels.channels_last_conv`: oneDNN's channels-last forward
and input gradient, the weight gradient in NCHW where that is cheaper); on other devices the
3x3 convolutions compute their input gradient with :func:`.kernels.stride2_conv3x3` /
:func:`.kernels.conv3x3`. All equal the exact path to float32 rounding
(``tests/test_fast_paths.py``).

Official checkpoint (:attr:`VOICEDModel.official_layout`): the depth file holds ``train_step``,
``optimizer_state_dict``, ``encoder_image_state_dict``, ``encoder_depth_state_dict`` (VGG11,
:mod:`.vgg`) and ``decoder_state_dict`` (:mod:`.decoders`); the pose file the ``posenet``
(:mod:`.posenet`).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import torch
from pydantic import Field
from torch import nn

from uncle_bench.api import Batch
from uncle_bench.api.ops import (
    LossVariant,
    PoseNet,
    ScaffoldCache,
    host_value,
    host_values_replayed,
    linear_interpolate,
)

from .base import PaperModel, inverse_depth_to_depth
from .decoders import VOICED_DECODER_OFFICIAL_RULES, VOICEDDecoder
from .kernels import fast_cpu_layout
from .layers import count_parameters
from .official_import import OfficialLayout, OfficialPart
from .posenet import POSENET_OFFICIAL_PARTS
from .settings import DEPTH_FILTERS, IMAGE_FILTERS, ModelOptions, parse_options, setting_config
from .vgg import VGG_OFFICIAL_RULES, VGGEncoder

__all__ = [
    "VoicedOptions",
    "scaffold_map",
    "Scaffolder",
    "VOICEDNet",
    "VOICEDPoseNet",
    "VOICEDModel",
    "build_voiced",
]

DECODER_FILTERS = (256, 128, 128, 64)


class VoicedOptions(ModelOptions):
    w_pose: float = Field(default=0.1, ge=0, description="weight of the pose-consistency term")
    scaffold_cache_mb: float = Field(
        default=256.0, ge=0, description="LRU cache of scaffolds (MB of float32 maps; 0 = off)"
    )
    scaffold_threads: int | None = Field(
        default=None, ge=1, description="threads for per-sample scaffolding (default: CPUs, <= 8)"
    )


def scaffold_map(points_map: np.ndarray) -> np.ndarray:
    """VOICED's scaffold of one ``(H, W)`` point map (0 = no point): the piecewise-linear Delaunay
    interpolation, 0 outside the hull. With fewer than 3 points, or all points on one line (no
    triangulation), the official ``interpolate_depth`` fails and returns the input map; so do we.
    """
    ys, xs = np.nonzero(points_map)
    if ys.size < 3:
        return points_map.astype(np.float32, copy=True)
    coords = np.stack([ys, xs], axis=1).astype(np.float64)
    coords -= coords.mean(axis=0)
    if np.linalg.matrix_rank(coords) < 2:
        return points_map.astype(np.float32, copy=True)
    return linear_interpolate(points_map, "zero")


class Scaffolder:
    """``(sparse (N,1,H,W), validity (N,1,H,W)) -> scaffold (N,1,H,W)`` on the input's device.

    Points are the pixels with ``validity > 0`` (and depth > 0), values their depths; the map is
    the piecewise-linear Delaunay interpolation, 0 outside the hull. Results are cached in a
    :class:`~uncle_bench.api.ops.ScaffoldCache` (LRU, keyed by the point map) up to
    ``cache_bytes``.
    """

    def __init__(self, cache_bytes: int = 256 << 20, threads: int | None = None):
        self.cache_bytes = int(cache_bytes)
        self.threads = threads or max(1, min(8, os.cpu_count() or 1))
        self.cache = ScaffoldCache(self.cache_bytes)
        self._pool: ThreadPoolExecutor | None = None
        self._pool_pid = 0

    def __getstate__(self):
        return {"cache_bytes": self.cache_bytes, "threads": self.threads}

    def __setstate__(self, state):
        self.__init__(state["cache_bytes"], state["threads"])

    @property
    def hits(self) -> int:
        return self.cache.hits

    @property
    def misses(self) -> int:
        return self.cache.misses

    def clear(self) -> None:
        self.cache.clear()

    def interpolate(self, maps: list[np.ndarray]) -> list[np.ndarray]:
        """Dense float32 maps for a list of ``(H, W)`` point maps (0 = no point)."""
        keys = [ScaffoldCache.key(m, "zero") for m in maps]
        out: list[np.ndarray | None] = [self.cache.get(key) for key in keys]
        todo = [i for i, dense in enumerate(out) if dense is None]
        if len(todo) > 1 and self.threads > 1:
            if self._pool is None or self._pool_pid != os.getpid():  # none, or forked copy
                self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="voiced-scaffold")
                self._pool_pid = os.getpid()
            results = list(self._pool.map(lambda i: scaffold_map(maps[i]), todo))
        else:
            results = [scaffold_map(maps[i]) for i in todo]
        for i, dense in zip(todo, results):
            out[i] = dense
            self.cache.put(keys[i], dense)
        return out  # type: ignore[return-value]

    @staticmethod
    def points(sparse_depth: torch.Tensor, validity: torch.Tensor) -> list[np.ndarray]:
        """The ``(H, W)`` point maps of a batch, on the host (a device sync on CUDA)."""
        z = sparse_depth.detach().to("cpu", torch.float32).numpy()[:, 0]
        v = validity.detach().to("cpu").numpy()[:, 0] > 0
        return list(np.where(v & (z > 0), z, np.float32(0.0)))

    def dense(self, points: list[np.ndarray], like: torch.Tensor) -> torch.Tensor:
        """Scaffolds ``(N, 1, H, W)`` of host point maps, on ``like``'s device and dtype."""
        dense = torch.from_numpy(np.stack(self.interpolate(points))[:, None])
        if like.device.type == "cuda":
            dense = dense.pin_memory()
        return dense.to(device=like.device, dtype=like.dtype, non_blocking=True)

    def __call__(self, sparse_depth: torch.Tensor, validity: torch.Tensor) -> torch.Tensor:
        return self.dense(self.points(sparse_depth, validity), sparse_depth)


class VOICEDNet(nn.Module):
    """The VOICED depth network: ``(image, cat(scaffold, validity)) -> depth``."""

    def __init__(self, min_depth: float, max_depth: float, paths):
        super().__init__()
        self.min_depth = float(min_depth)
        self.max_depth = float(max_depth)
        self.paths = paths  # a settings.Paths: the kernels of each phase
        self.encoder_image = VGGEncoder(11, 3, IMAGE_FILTERS)
        self.encoder_depth = VGGEncoder(11, 2, DEPTH_FILTERS)
        fused = [i + d for i, d in zip(IMAGE_FILTERS, DEPTH_FILTERS)]
        self.decoder = VOICEDDecoder(fused[-1], fused[:-1][::-1], DECODER_FILTERS, 1)

    @property
    def fast(self) -> bool:
        """Whether a forward pass in the current mode takes the fast path (``paths``)."""
        return self.paths.fast(self.training)

    def encode_image(self, image: torch.Tensor):
        """The image encoder's latent and skips."""
        fast = self.fast
        return self.encoder_image(fast_cpu_layout(image, fast), fast=fast)

    def forward(self, image: torch.Tensor, input_depth: torch.Tensor) -> torch.Tensor:
        return self.decode(image.shape[-2:], *self.encode_image(image), input_depth)

    def decode(self, size, latent_image, skips_image, input_depth: torch.Tensor) -> torch.Tensor:
        """The rest of :meth:`forward` after the image encoder (so a caller can compute the
        scaffold on the CPU while the image encoder runs on an accelerator)."""
        fast = self.fast
        latent_depth, skips_depth = self.encoder_depth(
            fast_cpu_layout(input_depth, fast), fast=fast)
        latent = torch.cat([latent_image, latent_depth], dim=1)
        skips = [torch.cat(pair, dim=1) for pair in zip(skips_image, skips_depth)]
        s = self.decoder(latent, skips, size, fast=fast).contiguous()
        return inverse_depth_to_depth(s, self.min_depth, self.max_depth)


class VOICEDPoseNet(PoseNet):
    """VOICED's pose network (Euler angles, LeakyReLU): :class:`~uncle_bench.api.ops.PoseNet`
    whose input is channels-last on the fast path on the CPU (``paths``), so its convolutions
    take oneDNN's channels-last kernels (equal to the NCHW ones to float32 rounding); the same
    parameters and state dict."""

    def __init__(self, paths):
        super().__init__(rotation="euler", activation="leaky_relu")
        self.paths = paths

    def forward_vector(self, image_t: torch.Tensor, image_tau: torch.Tensor) -> torch.Tensor:
        fast = self.paths.fast(self.training)  # the concatenation keeps the inputs' layout
        return super().forward_vector(
            fast_cpu_layout(image_t, fast), fast_cpu_layout(image_tau, fast))


class VOICEDModel(PaperModel):
    name = "voiced"
    supports_vmap = False  # the scaffold is computed with scipy (a host value, replayed under vmap)
    official_parameters = {"depth": 10_041_200, "pose": 1_587_776}
    official_layout = OfficialLayout(
        depth=(
            OfficialPart("encoder_image_state_dict", "depth_net.encoder_image", VGG_OFFICIAL_RULES),
            OfficialPart("encoder_depth_state_dict", "depth_net.encoder_depth", VGG_OFFICIAL_RULES),
            OfficialPart("decoder_state_dict", "depth_net.decoder", VOICED_DECODER_OFFICIAL_RULES),
        ),
        pose=tuple(part.under("pose_net") for part in POSENET_OFFICIAL_PARTS),
        optimizer_key="optimizer_state_dict",
    )
    official_loss = LossVariant(model_terms=("pose_consistency",))

    def __init__(self, setting: str, options: VoicedOptions | None = None):
        options = options or VoicedOptions()
        config = setting_config(setting)
        min_depth, max_depth = options.depth_range(config)
        super().__init__(setting, min_depth, max_depth)
        self.options = options
        self.depth_net = VOICEDNet(min_depth, max_depth, options.paths)
        self.pose_net = VOICEDPoseNet(options.paths)
        self.scaffolder = Scaffolder(
            int(options.scaffold_cache_mb * (1 << 20)), options.scaffold_threads
        )

    def scaffold(self, sparse_depth: torch.Tensor, validity: torch.Tensor) -> torch.Tensor:
        return self.scaffolder(sparse_depth, validity)

    def forward_depth(self, image, sparse_depth, validity, intrinsics):
        # Host copy of the points first (a sync), then queue the image encoder (asynchronous on
        # CUDA) and interpolate on the CPU meanwhile: the scaffold overlaps the encoder.
        # Under the Fisher pass's vmap the scaffold is a recorded host value (uncle_bench.ops.host).
        points = None if host_values_replayed() else self.scaffolder.points(sparse_depth, validity)
        latent_image, skips_image = self.depth_net.encode_image(image)
        scaffold = host_value(lambda: self.scaffolder.dense(points, sparse_depth), like=sparse_depth)
        input_depth = torch.cat([scaffold, validity.to(scaffold.dtype)], dim=1)
        return self.depth_net.decode(image.shape[-2:], latent_image, skips_image, input_depth)

    def extra_losses(self, batch: Batch, depth: torch.Tensor) -> dict[str, torch.Tensor]:
        if self.options.w_pose <= 0:
            self.clear_cache()
            return {}
        if batch.pose_prev is not None and batch.pose_next is not None:
            # the loss warped with the dataset's poses: g_{tau t} and g_{t tau} = g_{tau t}^-1 are
            # both given, their product is the identity (module docstring)
            self.clear_cache()
            return {"pose_consistency": depth.new_zeros(())}
        eye = torch.eye(4, device=depth.device, dtype=depth.dtype)
        total = depth.new_zeros(())
        for source in (batch.prev, batch.next):
            forward = self.cached_pose(batch.image, source)  # g_{tau t}
            backward = self.pose_net(source, batch.image)  # g_{t tau}
            product = torch.matmul(forward, backward)
            total = total + ((product - eye) ** 2).mean()
        self.clear_cache()
        return {"pose_consistency": self.options.w_pose * total}

    def parameter_breakdown(self) -> dict[str, int]:
        net = self.depth_net
        return {
            "image_encoder": count_parameters(net.encoder_image),
            "depth_encoder": count_parameters(net.encoder_depth),
            "decoder": count_parameters(net.decoder),
            "pose_net": count_parameters(self.pose_net),
        }

    def config(self) -> dict[str, Any]:
        return {
            "encoder": "vggnet11",
            "image_filters": list(IMAGE_FILTERS),
            "depth_filters": list(DEPTH_FILTERS),
            "decoder_filters": list(DECODER_FILTERS),
            "output": "sigmoid at 1/2 resolution, bilinear up-sampling, inverse depth",
            "depth_input": "scaffold (Delaunay piecewise-linear, 0 outside hull) + validity",
            "pose": {"encoder": "posenet", "rotation": "euler", "activation": "leaky_relu"},
            "paths": self.options.paths.model_dump(),
            "w_pose": self.options.w_pose,
            "scaffold_cache_mb": self.options.scaffold_cache_mb,
        }


def build_voiced(setting: str, **options: Any) -> VOICEDModel:
    """Factory ``voiced``: ``build_voiced(setting, **options)`` (options: :class:`VoicedOptions`)."""
    return VOICEDModel(setting, parse_options("voiced", VoicedOptions, options))


build_voiced.Options = VoicedOptions
