"""KBNet's pose network: a ResNet-18 style encoder and a small convolutional decoder (spec 2.6).

Input ``cat([I_t, I_tau])`` (6 channels, [0, 1]).

* Encoder (batch norm everywhere, ReLU): 7x7 stride-2 stem 6 -> 16, 3x3 stride-2 max pool, then
  four stages of two residual blocks with filters 32, 64, 128, 256 (the first stage stride 1, the
  others stride 2 in their first block). A residual block is ``act(conv2(conv1(x)) + s(x))`` where
  both 3x3 convs have BN and the activation, and the shortcut ``s`` is a 1x1 convolution (no BN,
  no activation) used only when the spatial size or channel count changes, else identity. The
  1x1 convolution exists in every block (it is counted, as in the official code, even where the
  identity is used).
* Decoder: two 3x3 stride-2 convs 256 -> 256 with BN and ReLU, a 1x1 conv 256 -> 6 (no BN, no
  activation), the spatial mean, times 0.01 -> ``[r(3), t(3)]``.
* ``r`` is axis-angle: ``M = T(t) · R(r)`` (:func:`uncle_bench.api.ops.pose_from_axis_angle`).

4,063,104 parameters. Convolutions have no bias and are Xavier-normal initialised.

Official names (the official ResNet-18 pose encoder and decoder, saved as the pose file's
``encoder_state_dict`` and ``decoder_state_dict``; :data:`RESNET_POSE_OFFICIAL_PARTS`): encoder
``stem.*`` -> ``conv1.*``, ``stages.{s-2}.{b}.conv1/conv2.*`` -> ``blocks{s}.{b}.conv1/conv2.*``,
``stages.{s-2}.{b}.shortcut.*`` -> ``blocks{s}.{b}.projection.*``; decoder ``head.{i}.*`` ->
``conv.{i}.*``.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from uncle_bench.api.ops import pose_from_vector

from .layers import ConvBlock, make_activation
from .official_import import OfficialPart, Rule

__all__ = [
    "ResidualBlock",
    "ResNetPoseNet",
    "RESNET_POSE_FILTERS",
    "RESNET_POSE_ENCODER_OFFICIAL_RULES",
    "RESNET_POSE_DECODER_OFFICIAL_RULES",
    "RESNET_POSE_OFFICIAL_PARTS",
]

RESNET_POSE_FILTERS = (16, 32, 64, 128, 256)
BLOCKS_PER_STAGE = 2


class ResidualBlock(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, stride: int, activation: str):
        super().__init__()
        self.conv1 = ConvBlock(in_channels, out_channels, 3, stride, activation, batch_norm=True)
        self.conv2 = ConvBlock(out_channels, out_channels, 3, 1, activation, batch_norm=True)
        self.shortcut = ConvBlock(in_channels, out_channels, 1, stride, None, batch_norm=False)
        self.act = make_activation(activation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv2(self.conv1(x))
        identity = x if x.shape[1:] == y.shape[1:] else self.shortcut(x)
        return self.act(y + identity)


class ResNetPoseNet(nn.Module):
    """Relative pose ``g_{tau t}`` ``(N, 4, 4)`` from ``image_t`` and ``image_tau``."""

    def __init__(
        self,
        rotation: Literal["axis", "euler"] = "axis",
        activation: Literal["relu", "leaky_relu"] = "relu",
    ):
        super().__init__()
        if rotation not in ("axis", "euler"):
            raise ValueError(f"rotation must be 'axis' or 'euler', got {rotation!r}")
        self.rotation = rotation
        f = RESNET_POSE_FILTERS
        self.stem = ConvBlock(6, f[0], 7, 2, activation, batch_norm=True)
        stages = []
        for i in range(1, len(f)):
            blocks = [ResidualBlock(f[i - 1], f[i], 1 if i == 1 else 2, activation)]
            blocks += [
                ResidualBlock(f[i], f[i], 1, activation) for _ in range(BLOCKS_PER_STAGE - 1)
            ]
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.ModuleList(stages)
        self.head = nn.Sequential(
            ConvBlock(f[-1], 256, 3, 2, activation, batch_norm=True),
            ConvBlock(256, 256, 3, 2, activation, batch_norm=True),
            ConvBlock(256, 6, 1, 1, None, batch_norm=False),
        )

    def forward_vector(self, image_t: torch.Tensor, image_tau: torch.Tensor) -> torch.Tensor:
        """The raw 6-vector ``[r(3), t(3)]`` ``(N, 6)`` (already scaled by 0.01)."""
        x = self.stem(torch.cat([image_t, image_tau], dim=1))
        x = F.max_pool2d(x, 3, stride=2, padding=1)
        for stage in self.stages:
            x = stage(x)
        return 0.01 * self.head(x).mean(dim=(2, 3))

    def forward(self, image_t: torch.Tensor, image_tau: torch.Tensor) -> torch.Tensor:
        return pose_from_vector(self.forward_vector(image_t, image_tau), self.rotation)


#: our :class:`ResNetPoseNet` tensor names (all but ``head``) -> the official pose encoder's
RESNET_POSE_ENCODER_OFFICIAL_RULES = (
    Rule(r"^stem\.(.*)$", r"conv1.\1"),
    Rule(
        r"^stages\.(\d)\.(\d+)\.shortcut\.(.*)$",
        lambda m: f"blocks{int(m[1]) + 2}.{m[2]}.projection.{m[3]}",
    ),
    Rule(
        r"^stages\.(\d)\.(\d+)\.(conv[12])\.(.*)$",
        lambda m: f"blocks{int(m[1]) + 2}.{m[2]}.{m[3]}.{m[4]}",
    ),
)
#: our :class:`ResNetPoseNet`'s ``head`` tensor names -> the official pose decoder's
RESNET_POSE_DECODER_OFFICIAL_RULES = (Rule(r"^head\.(\d)\.(.*)$", r"conv.\1.\2"),)


def _in_decoder(name: str) -> bool:
    return name.startswith("head.")


def _in_encoder(name: str) -> bool:
    return not _in_decoder(name)


#: the official pose file's dicts, relative to a :class:`ResNetPoseNet` (``.under("pose_net")``
#: in a model): our one network is the official encoder (all but ``head``) and decoder
RESNET_POSE_OFFICIAL_PARTS = (
    OfficialPart("encoder_state_dict", "", RESNET_POSE_ENCODER_OFFICIAL_RULES, _in_encoder),
    OfficialPart("decoder_state_dict", "", RESNET_POSE_DECODER_OFFICIAL_RULES, _in_decoder),
)
