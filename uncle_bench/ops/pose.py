"""The ``posenet`` pose network of VOICED and FusionNet (spec 2.6), written from its description.

Input ``cat([I_t, I_tau])`` (6 channels in [0, 1]); seven stride-2 convolutions (kernels
7, 5, 3, 3, 3, 3, 3; filters 16, 32, 64, 128, 256, 256, 256; padding ``k // 2``, no bias, each
followed by BatchNorm and the activation); a 1 x 1 convolution 256 -> 6 without bias, BN or
activation; the spatial mean; times 0.01. The six numbers are ``[r(3), t(3)]``; ``r`` is an
axis-angle vector (``rotation='axis'``, ``M = T·R``) or Euler angles (``rotation='euler'``,
``R = Rx·Ry·Rz``, clamped to ±pi). 1,587,776 parameters (the official count); conv weights
are Xavier-normal initialised.

BatchNorm in train mode needs more than one value per channel: at batch size 1 on small images
(a 1 x 1 latent) it raises "Expected more than 1 value per channel". The harness trains with a
batch of at least 2.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

from uncle_bench.ops.geometry import pose_from_vector

__all__ = ["PoseNet", "POSENET_KERNELS", "POSENET_FILTERS"]

POSENET_KERNELS = (7, 5, 3, 3, 3, 3, 3)
POSENET_FILTERS = (16, 32, 64, 128, 256, 256, 256)


class PoseNet(nn.Module):
    """Relative pose ``g_{tau t}`` ``(N, 4, 4)`` from ``image_t`` and ``image_tau``.

    Args:
        rotation: ``'axis'`` (axis-angle; KBNet/FusionNet) or ``'euler'`` (VOICED).
        activation: ``'relu'`` or ``'leaky_relu'`` (negative slope 0.2).
    """

    def __init__(
        self,
        rotation: Literal["axis", "euler"] = "axis",
        activation: Literal["relu", "leaky_relu"] = "relu",
    ):
        super().__init__()
        if rotation not in ("axis", "euler"):
            raise ValueError(f"rotation must be 'axis' or 'euler', got {rotation!r}")
        if activation not in ("relu", "leaky_relu"):
            raise ValueError(f"activation must be 'relu' or 'leaky_relu', got {activation!r}")
        self.rotation = rotation
        self.activation = activation
        layers: list[nn.Module] = []
        in_channels = 6
        for kernel, filters in zip(POSENET_KERNELS, POSENET_FILTERS, strict=True):
            layers += [
                nn.Conv2d(in_channels, filters, kernel, stride=2, padding=kernel // 2, bias=False),
                nn.BatchNorm2d(filters),
                nn.ReLU(inplace=True) if activation == "relu" else nn.LeakyReLU(0.2, inplace=True),
            ]
            in_channels = filters
        self.encoder = nn.Sequential(*layers)
        self.decoder = nn.Conv2d(in_channels, 6, kernel_size=1, bias=False)
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.xavier_normal_(module.weight)

    def forward_vector(self, image_t: torch.Tensor, image_tau: torch.Tensor) -> torch.Tensor:
        """The raw 6-vector ``[r(3), t(3)]`` ``(N, 6)`` (already scaled by 0.01)."""
        latent = self.encoder(torch.cat([image_t, image_tau], dim=1))
        return 0.01 * self.decoder(latent).mean(dim=(2, 3))

    def forward(self, image_t: torch.Tensor, image_tau: torch.Tensor) -> torch.Tensor:
        """``g_{tau t}`` ``(N, 4, 4)`` mapping camera-t points into camera tau.

        Args:
            image_t: ``(N, 3, H, W)`` in [0, 1].
            image_tau: ``(N, 3, H, W)`` in [0, 1].
        """
        return pose_from_vector(self.forward_vector(image_t, image_tau), self.rotation)
