"""A ResNet-50 (He et al. 2016) whose ``state_dict`` keys are torchvision's ``resnet50`` keys.

torchvision is not a dependency of uncle-bench; this definition lets CMP use ImageNet weights that
the user has locally (``torch.save(torchvision.models.resnet50(weights="IMAGENET1K_V1")
.state_dict(), "resnet50.pth")`` on a machine that has torchvision). :meth:`ResNet50.features`
is the 2048-d global-average-pooled output before ``fc``, what the official CMP code uses
(``children()[:-1]``).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, width: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNet50(nn.Module):
    """ResNet-50 v1.5 (stride in the 3x3 convolution, as torchvision)."""

    def __init__(self, num_classes: int = 1000):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        cin = 64
        layers = []
        for width, blocks, stride in ((64, 3, 1), (128, 4, 2), (256, 6, 2), (512, 3, 2)):
            downsample = None
            if stride != 1 or cin != width * 4:
                downsample = nn.Sequential(
                    nn.Conv2d(cin, width * 4, 1, stride=stride, bias=False), nn.BatchNorm2d(width * 4)
                )
            block = [Bottleneck(cin, width, stride, downsample)]
            cin = width * 4
            block += [Bottleneck(cin, width) for _ in range(blocks - 1)]
            layers.append(nn.Sequential(*block))
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(2048, num_classes)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """``(N, 2048)`` pooled features of ``x`` ``(N, 3, H, W)``."""
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return torch.flatten(self.avgpool(x), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.features(x))


def load_resnet50(path: str | Path) -> ResNet50:
    """A :class:`ResNet50` with the weights of the state-dict file ``path`` (eval mode)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"ResNet-50 weights {path} not found. CMP's encoder='resnet50' needs ImageNet weights "
            "saved locally as a torchvision-style state dict (see uncle_bench_plugins.strategies.resnet); "
            "use encoder='model' to embed with the depth model's own image encoder instead"
        )
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    net = ResNet50()
    try:
        net.load_state_dict(state)
    except RuntimeError as exc:
        raise ValueError(f"{path}: not a torchvision resnet50 state dict: {exc}") from exc
    return net.eval()
