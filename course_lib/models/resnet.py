"""ResNet-18/34/50 encoders whose ``state_dict`` matches torchvision's, key for key.

Source: He et al., "Deep Residual Learning for Image Recognition", CVPR 2016, Table 1.
As in torchvision, the Bottleneck block puts its stride on the 3x3 convolution (``conv2``)
rather than on the first 1x1 ("ResNet v1.5").

A residual block computes

.. math:: y = \\mathrm{ReLU}\\big(F(x) + S(x)\\big),

where ``F`` is two 3x3 convolutions (BasicBlock) or 1x1 -> 3x3 -> 1x1 (Bottleneck, expansion 4)
and the shortcut ``S`` is the identity, or a strided 1x1 convolution + BN (``downsample``)
when the resolution or the channel count changes.

Because the parameter names and shapes are torchvision's, a student who has torchvision's
ImageNet weights as a local file can load them with ``weights=path`` (strict load, nothing is
downloaded). :meth:`ResNet.feature_maps` returns the maps at strides 2, 4, 8, 16 and 32 for
the depth decoders.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

__all__ = ["BasicBlock", "Bottleneck", "ResNet", "load_weights", "resnet18", "resnet34", "resnet50"]


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with BN; ``expansion = 1`` (ResNet-18/34)."""

    expansion = 1

    def __init__(self, in_channels: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, planes, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = _shortcut(in_channels, planes * self.expansion, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + shortcut)


class Bottleneck(nn.Module):
    """1x1 (reduce) -> 3x3 (stride) -> 1x1 (expand by 4), each with BN (ResNet-50)."""

    expansion = 4

    def __init__(self, in_channels: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * self.expansion, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _shortcut(in_channels, planes * self.expansion, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + shortcut)


def _shortcut(in_channels: int, out_channels: int, stride: int) -> nn.Sequential | None:
    """The projection shortcut (1x1 conv + BN) where the identity does not fit, else None."""
    if stride == 1 and in_channels == out_channels:
        return None
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False),
                         nn.BatchNorm2d(out_channels))


class ResNet(nn.Module):
    """A ResNet: 7x7/2 stem, 3x3/2 max-pool, four stages of residual blocks, average pool, fc.

    Args:
        block: :class:`BasicBlock` or :class:`Bottleneck`.
        layers: blocks per stage, e.g. ``(2, 2, 2, 2)`` for ResNet-18.
        width: channels of the stem and of the first stage (64 in the paper); stage ``i``
            has ``width * 2**i`` planes. A smaller width gives a CPU-sized network with the
            same key names (but other shapes, so ImageNet weights only fit ``width=64``).
        num_classes: outputs of the classifier ``fc`` (1000 for ImageNet). It is kept so that
            ImageNet state dicts load strictly; the depth decoders never use it.

    Input ``(B, 3, H, W)`` normalised RGB; ``forward`` returns logits ``(B, num_classes)``.
    """

    def __init__(self, block, layers, width: int = 64, num_classes: int = 1000):
        super().__init__()
        self.conv1 = nn.Conv2d(3, width, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        channels = width
        stages = []
        for index, count in enumerate(layers):
            planes, stride = width * 2 ** index, 1 if index == 0 else 2
            blocks = []
            for _ in range(count):
                blocks.append(block(channels, planes, stride))
                channels, stride = planes * block.expansion, 1
            stages.append(nn.Sequential(*blocks))
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(channels, num_classes)
        #: channels of the maps returned by :meth:`feature_maps`, strides 2, 4, 8, 16, 32
        self.feature_channels = [width] + [width * 2 ** i * block.expansion for i in range(4)]
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")

    def feature_maps(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The maps at strides 2, 4, 8, 16, 32 (stem after ReLU, then ``layer1`` .. ``layer4``).

        Shapes ``(B, feature_channels[i], ceil(H / 2**(i+1)), ceil(W / 2**(i+1)))``, finest first.
        """
        stem = self.relu(self.bn1(self.conv1(x)))
        maps = [stem]
        out = self.maxpool(stem)
        for stage in (self.layer1, self.layer2, self.layer3, self.layer4):
            out = stage(out)
            maps.append(out)
        return maps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(torch.flatten(self.avgpool(self.feature_maps(x)[-1]), 1))


def load_weights(model: nn.Module, path: str | Path) -> nn.Module:
    """Load a local state-dict file (e.g. torchvision's ImageNet weights) strictly into ``model``.

    Raises a ``ValueError`` naming the file when it is missing, damaged, not a state dict of
    tensors (``weights_only`` refuses a pickle that could run code), or its keys or shapes differ.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no weights file at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as problem:  # torch raises several types for damaged or unsafe files
        raise ValueError(f"{path} is not a readable file of weights, a state dict of tensors "
                         f"({type(problem).__name__}: {problem})") from None
    try:
        model.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError) as problem:  # TypeError: a file holding no dict
        raise ValueError(f"{path} does not fit {type(model).__name__}: {problem}") from None
    return model


def _build(block, layers, width: int, weights: str | Path | None) -> ResNet:
    model = ResNet(block, layers, width=width)
    return model if weights is None else load_weights(model, weights)


def resnet18(width: int = 64, weights: str | Path | None = None) -> ResNet:
    """ResNet-18 (BasicBlock, 2-2-2-2); 11,689,512 parameters at ``width=64``.

    ``weights``: an optional local ``.pth`` file with torchvision's keys, loaded strictly.
    """
    return _build(BasicBlock, (2, 2, 2, 2), width, weights)


def resnet34(width: int = 64, weights: str | Path | None = None) -> ResNet:
    """ResNet-34 (BasicBlock, 3-4-6-3); 21,797,672 parameters at ``width=64``."""
    return _build(BasicBlock, (3, 4, 6, 3), width, weights)


def resnet50(width: int = 64, weights: str | Path | None = None) -> ResNet:
    """ResNet-50 (Bottleneck, 3-4-6-3, stride on conv2); 25,557,032 parameters at ``width=64``."""
    return _build(Bottleneck, (3, 4, 6, 3), width, weights)
