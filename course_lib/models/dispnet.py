"""DispNetS and DispNetC: convolutional networks that map a rectified stereo pair to disparity.

Source: Mayer et al. 2016, "A Large Dataset to Train Convolutional Networks for Disparity,
Optical Flow, and Scene Flow Estimation" (CVPR), Sec. 4 and Table 1. DispNet is FlowNet
(:mod:`course_lib.models.flownet`) made for stereo: one output channel instead of two, a
decoder that goes one level further (to 1/2 resolution) with an extra 3x3 convolution
("iconv") after each concatenation, and, in DispNetC, a *1D* correlation, because a rectified
pair only has horizontal displacements. ``width`` multiplies every channel count so that a
narrow net (``width=0.25``) trains on a laptop CPU. Every convolution is followed by
LeakyReLU(0.1); ``/2`` = stride 2.

Encoder (Table 1)::

    conv1 7x7 64 /2 - conv2 5x5 128 /2 - conv3a 5x5 256 /2 - conv3b 3x3 256
    - conv4a 3x3 512 /2 - conv4b 3x3 512 - conv5a 3x3 512 /2 - conv5b 3x3 512
    - conv6a 3x3 1024 /2 - conv6b 3x3 1024

(FlowNet's conv3, conv3_1, ..., conv6_1 under DispNet's names; the layers are FlowNet's,
built by :mod:`course_lib.models.blocks`.) DispNetS stacks both RGB views into 6 input
channels. DispNetC runs conv1 and conv2 on each view with shared weights, correlates the two
conv2 maps at 1/4 resolution with :func:`course_lib.models.correlation.correlation_1d`
(``D = 40``, stride 1: ``2D + 1 = 81`` channels, one per horizontal displacement), and
concatenates the correlation with a 1x1 "redirect" convolution (64 channels) of the left conv2
before conv3a.

Decoder (Table 1): from conv6b up to 1/2 resolution; at level ``l`` (5 down to 1)
``iconv_l = conv3x3([upconv_l(x_{l+1}), up(pr_{l+1}), skip_l])`` and ``pr_l = conv3x3(iconv_l)``
(``upconv`` a 4x4 transposed convolution, stride 2; ``up`` the same on the 1-channel
prediction). Predictions come at 6 scales, finest first:

=====  ====  =====================  =============================
index  name  resolution (of input)  skip features
=====  ====  =====================  =============================
0      pr1   1/2                    conv1
1      pr2   1/4                    conv2 (left view's in DispNetC)
2      pr3   1/8                    conv3b
3      pr4   1/16                   conv4b
4      pr5   1/32                   conv5b
5      pr6   1/64                   (conv6b)
=====  ====  =====================  =============================

Units: like FlowNet's ``div_flow``, every scale predicts the disparity in pixels *of the input
image* divided by ``DIV_DISPARITY = 20`` (values near 1 are easier to learn than values near
40), so targets are divided by 20 for the loss (:mod:`course_lib.losses.disparity`) and the
estimate is ``20 * upsample_x2(pr1)``, clamped at 0 (a disparity is positive).

Calling a model: in training mode ``model(left, right)`` returns the list of the 6 scales
(the input size must be a multiple of 64); in eval mode it returns the full-resolution
disparity ``(B, 1, H, W)`` in pixels for any size (the views are padded to a multiple of 64
inside and the disparity cropped back). ``model.multiscale(left, right)`` always returns the
list. Inputs are ``(B, 3, H, W)`` in [0, 1], the left view is the reference; each model
normalises them itself (:func:`course_lib.models.flownet.normalize_pair`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from course_lib.conventions import DIV_DISPARITY
from course_lib.models.blocks import (conv, he_initialise, lower_encoder, run_upper_encoder,
                                      scaled_channels, upconv, upper_encoder)
from course_lib.models.correlation import correlation_1d
from course_lib.models.flownet import TwoViewNet, normalize_pair

__all__ = ["DISPNET_SCALES", "ENCODER_CHANNELS", "DECODER_CHANNELS", "upsample_disparity",
           "DispNetDecoder", "DispNetBase", "DispNetS", "DispNetC"]

DISPNET_SCALES = (2, 4, 8, 16, 32, 64)  # downsampling factor of each prediction, finest first
ENCODER_CHANNELS = (64, 128, 256, 512, 512, 1024)  # conv1, conv2, conv3b ... conv6b at width 1
DECODER_CHANNELS = (32, 64, 128, 256, 512)  # upconv1 ... upconv5 (and iconv1 ... iconv5)


def upsample_disparity(pr1: torch.Tensor, div_disparity: float = DIV_DISPARITY) -> torch.Tensor:
    """The finest prediction (1/2 resolution, pixels / ``div_disparity``) -> full-resolution pixels.

    .. math:: \\hat d = \\max\\big(0,\\; 20 \\cdot \\mathrm{upsample}_{\\times 2}(\\mathrm{pr1})\\big)
    """
    upsampled = F.interpolate(pr1, scale_factor=2, mode="bilinear", align_corners=False)
    return (div_disparity * upsampled).clamp(min=0)


class DispNetDecoder(nn.Module):
    """DispNet's expanding part: disparity predictions at 1/64 ... 1/2 with skip connections.

    Args:
        skip_channels: channels of ``[conv1, conv2, conv3b, conv4b, conv5b, conv6b]``.
        width: channel multiplier of the up-convolutions and iconvs (32 ... 512 at ``width=1``).
    """

    def __init__(self, skip_channels: list[int], width: float = 1.0):
        super().__init__()
        up = [scaled_channels(c, width) for c in DECODER_CHANNELS]  # into levels 1..5
        self.upconv = nn.ModuleList(
            upconv(skip_channels[5] if level == 4 else up[level + 1], up[level])
            for level in range(5))
        self.upflow = nn.ModuleList(nn.ConvTranspose2d(1, 1, 4, 2, 1, bias=False)
                                    for _ in range(5))
        self.iconv = nn.ModuleList(conv(up[level] + 1 + skip_channels[level], up[level])
                                   for level in range(5))
        self.predict = nn.ModuleList(nn.Conv2d(c, 1, 3, 1, 1) for c in up + [skip_channels[5]])

    def forward(self, skips: list[torch.Tensor]) -> list[torch.Tensor]:
        """``skips`` finest first (``[conv1, ..., conv6b]``); returns ``[pr1, ..., pr6]``."""
        x = skips[5]
        predictions = [self.predict[5](x)]
        for level in (4, 3, 2, 1, 0):  # pr5, pr4, ..., pr1
            x = torch.cat([self.upconv[level](x), self.upflow[level](predictions[0]),
                           skips[level]], dim=1)
            x = self.iconv[level](x)
            predictions.insert(0, self.predict[level](x))
        return predictions


class DispNetBase(TwoViewNet):
    """What both DispNets share (:class:`~course_lib.models.flownet.TwoViewNet`): in training
    ``[pr1, ..., pr6]`` in pixels / 20 (``div_disparity``), finest first; in eval ``(B, 1, H, W)``
    positive disparity in pixels at the input resolution."""

    network = "DispNet"
    div_disparity = DIV_DISPARITY

    def upsample(self, finest: torch.Tensor) -> torch.Tensor:
        return upsample_disparity(finest, self.div_disparity)


class DispNetS(DispNetBase):
    """DispNet "simple": both views stacked as one 6-channel input (Mayer et al. 2016, Table 1);
    ``width`` multiplies the paper's channels (1.0 = its layer sizes)."""

    def __init__(self, width: float = 1.0):
        super().__init__()
        self.width = width
        self.lower = lower_encoder(6, width)  # conv1, conv2, conv3a
        self.upper = upper_encoder(scaled_channels(256, width), width)  # conv3b ... conv6b
        self.decoder = DispNetDecoder([scaled_channels(c, width) for c in ENCODER_CHANNELS], width)
        he_initialise(self, zeroed=self.decoder.predict)

    def multiscale(self, left, right):
        inputs = torch.cat(normalize_pair(left, right), dim=1)
        conv1 = self.lower["conv1"](inputs)
        conv2 = self.lower["conv2"](conv1)
        skips = run_upper_encoder(self.upper, self.lower["conv3"](conv2), conv2)
        return self.decoder([conv1] + skips)


class DispNetC(DispNetBase):
    """DispNet with a 1D correlation layer (Mayer et al. 2016, Sec. 4, Table 1 "DispNetCorr1D").

    Args:
        width: channel multiplier for every convolution (the correlation has no weights).
        max_displacement: ``D`` of the correlation, in pixels of the 1/4-resolution features
            (paper: 40, i.e. up to 160 input pixels, ``2D + 1 = 81`` channels). Displacements
            run from ``-D`` to ``D``; a positive disparity ``d`` is the displacement ``-d / 4``.
    """

    def __init__(self, width: float = 1.0, max_displacement: int = 40):
        super().__init__()
        self.width, self.max_displacement = width, max_displacement
        c1, c2, c3 = (scaled_channels(c, width) for c in (64, 128, 256))
        self.conv1, self.conv2 = conv(3, c1, 7, 2), conv(c1, c2, 5, 2)  # shared by both views
        redirect = scaled_channels(64, width)
        self.redirect = conv(c2, redirect, kernel=1)
        self.correlation_activation = nn.LeakyReLU(0.1)
        self.conv3 = conv(redirect + 2 * max_displacement + 1, c3, 5, 2)  # conv3a
        self.upper = upper_encoder(c3, width)  # conv3b ... conv6b
        self.decoder = DispNetDecoder([scaled_channels(c, width) for c in ENCODER_CHANNELS], width)
        he_initialise(self, zeroed=self.decoder.predict)

    def cost_volume(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(conv1, conv2, volume)`` of normalised views: the left view's conv1 and conv2
        features at 1/2 and 1/4 resolution, and the 1D correlation ``(B, 2D + 1, H/4, W/4)``
        of the two conv2 maps (channel ``j`` = displacement ``j - D``)."""
        conv1a = self.conv1(left)
        conv2a, conv2b = self.conv2(conv1a), self.conv2(self.conv1(right))
        return conv1a, conv2a, correlation_1d(conv2a, conv2b, self.max_displacement, 1)

    def multiscale(self, left, right):
        conv1a, conv2a, volume = self.cost_volume(*normalize_pair(left, right))
        x = torch.cat([self.redirect(conv2a), self.correlation_activation(volume)], dim=1)
        skips = run_upper_encoder(self.upper, self.conv3(x), conv2a)
        return self.decoder([conv1a] + skips)
