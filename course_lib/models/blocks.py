"""The building blocks that FlowNet (:mod:`course_lib.models.flownet`) introduced and that
DispNet, the speed regressors, PWC-Net and the scene-flow refinement reuse.

Sources: Dosovitskiy et al. 2015, "FlowNet: Learning Optical Flow with Convolutional
Networks" (ICCV), Fig. 2 (the encoder); Mayer et al. 2016 (DispNet, CVPR), Table 1 (the same
encoder under other names). Every convolution is followed by LeakyReLU(0.1); ``/2`` = stride 2.
The encoder comes in two parts, so that FlowNetC and DispNetC can put a correlation between them::

    lower encoder:  conv1 7x7 64 /2 - conv2 5x5 128 /2 - conv3 5x5 256 /2
    upper encoder:  conv3_1 3x3 256 - conv4 3x3 512 /2 - conv4_1 3x3 512
                    - conv5 3x3 512 /2 - conv5_1 3x3 512 - conv6 3x3 1024 /2 - conv6_1 3x3 1024

``width`` multiplies every channel count (:func:`scaled_channels`), so that a narrow net
(``width=0.25``) trains on a laptop CPU.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

__all__ = ["scaled_channels", "conv", "upconv", "lower_encoder", "upper_encoder",
           "run_upper_encoder", "he_initialise"]


def scaled_channels(count: int, width: float) -> int:
    """A layer's channel count at channel multiplier ``width``: ``max(1, round(count * width))``."""
    return max(1, round(count * width))


def conv(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    """Convolution with "same" padding, then LeakyReLU(0.1) as in FlowNet.

    .. math:: y = \\max(x', 0.1\\, x'), \\qquad x' = w * x + b, \\quad
              \\text{padding } (k - 1) / 2
    """
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, kernel, stride, (kernel - 1) // 2),
                         nn.LeakyReLU(0.1, inplace=True))


def upconv(in_channels: int, out_channels: int) -> nn.Sequential:
    """4x4 transposed convolution, stride 2 (doubles H and W), then LeakyReLU(0.1)."""
    return nn.Sequential(nn.ConvTranspose2d(in_channels, out_channels, 4, 2, 1),
                         nn.LeakyReLU(0.1, inplace=True))


def lower_encoder(in_channels: int, width: float) -> nn.ModuleDict:
    """conv1, conv2, conv3: 1/2, 1/4 and 1/8 of the input resolution."""
    c1, c2, c3 = (scaled_channels(c, width) for c in (64, 128, 256))
    return nn.ModuleDict({"conv1": conv(in_channels, c1, 7, 2), "conv2": conv(c1, c2, 5, 2),
                          "conv3": conv(c2, c3, 5, 2)})


def upper_encoder(in_channels: int, width: float) -> nn.ModuleDict:
    """conv3_1 to conv6_1: 1/8 down to 1/64 of the input resolution."""
    c3, c4, c6 = (scaled_channels(c, width) for c in (256, 512, 1024))
    return nn.ModuleDict({
        "conv3_1": conv(in_channels, c3),
        "conv4": nn.Sequential(conv(c3, c4, 3, 2), conv(c4, c4)),     # conv4, conv4_1
        "conv5": nn.Sequential(conv(c4, c4, 3, 2), conv(c4, c4)),     # conv5, conv5_1
        "conv6": nn.Sequential(conv(c4, c6, 3, 2), conv(c6, c6)),     # conv6, conv6_1
    })


def run_upper_encoder(layers: nn.ModuleDict, x: torch.Tensor, conv2: torch.Tensor) -> list:
    """The skip features ``[conv2, conv3_1, conv4_1, conv5_1, conv6_1]``, finest first.

    Args:
        layers: an :func:`upper_encoder`.
        x: its input at 1/8 resolution (conv3's output, or the correlation and redirect).
        conv2: the lower encoder's conv2 features, passed through as the finest skip.
    """
    features = [conv2, layers["conv3_1"](x)]
    for name in ("conv4", "conv5", "conv6"):
        features.append(layers[name](features[-1]))
    return features


def he_initialise(module: nn.Module, zeroed: Iterable[nn.Module] = ()) -> None:
    """He initialisation for the LeakyReLU(0.1) layers, zero biases, then zero ``zeroed`` layers.

    Every (transposed) convolution of ``module``, in the order of ``module.modules()``, gets
    (He et al. 2015, "Delving Deep into Rectifiers", ICCV, eq. 10 with slope ``a = 0.1``)

    .. math:: w \\sim \\mathcal{N}\\Big(0, \\frac{2}{(1 + a^2)\\, n_{\\mathrm{in}}}\\Big),
              \\qquad b = 0

    (``n_in`` the weight's fan-in, as in ``nn.init.kaiming_normal_``), which keeps the
    activations O(1) through 20-odd layers. The layers in ``zeroed`` (the predictors) then get
    zero weights and biases, so that an untrained net outputs zero (flow, disparity or
    correction) instead of random values of tens of pixels: a calm start.
    """
    for layer in module.modules():
        if isinstance(layer, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.kaiming_normal_(layer.weight, a=0.1, nonlinearity="leaky_relu")
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)
    for layer in zeroed:
        nn.init.zeros_(layer.weight)
        nn.init.zeros_(layer.bias)
