"""PWCNet: optical flow with a feature Pyramid, Warping and a Cost volume (Sun et al. 2018).

Source: Sun, Yang, Liu and Kautz 2018, "PWC-Net: CNNs for Optical Flow Using Pyramid, Warping,
and Cost Volume" (CVPR), Sec. 3 and Fig. 3. The three ideas are those of classical
coarse-to-fine flow (notebook 02), put inside one network:

1. **Pyramid**: one feature CNN, shared by both frames, gives features :math:`c^l_1, c^l_2` at
   1/2, 1/4, ..., :math:`1/2^L` of the input (two 3x3 convolutions per level, the first with
   stride 2, LeakyReLU(0.1)).
2. **Warping**: at level ``l`` the flow of the coarser level, upsampled (and doubled),
   :math:`\\uparrow w^{l+1}`, warps frame 2's features towards frame 1,
   :math:`c^l_w(x) = c^l_2(x + \\uparrow w^{l+1}(x))` (bilinear,
   :func:`course_lib.geometry.backward_warp`), so that what is left to find is small.
3. **Cost volume**: a *local* correlation of :math:`c^l_1` with the warped :math:`c^l_w` over
   displacements :math:`|d_x|, |d_y| \\le r` (:func:`course_lib.models.correlation.correlation`,
   ``(2r + 1)^2`` channels), the matching cost of the residual motion. We correlate unit
   feature vectors, so every cost is a cosine similarity in ``[-1, 1]``,

   .. math:: V^l(x, d) = \\frac{c^l_1(x) \\cdot c^l_w(x + d)}{\\lVert c^l_1(x) \\rVert\\,
             \\lVert c^l_w(x + d) \\rVert},

   the learned counterpart of NCC (notebook 05): with raw features the costs scale with the
   features' magnitude, and this small net trained on a CPU never left the "no motion" answer.

At each level an **estimator** (3x3 convolutions) reads ``[cost volume, c^l_1, upsampled flow,
upsampled features of the coarser estimator]`` and predicts the *residual* flow,
:math:`w^l = \\uparrow w^{l+1} + \\Delta w^l`; at the coarsest level the upsampled flow is 0.
At the finest level a **context network** (dilated 3x3 convolutions, dilations 1, 2, 4, 8, 1)
refines the flow from the estimator's features. The finest level here is 1/4 of the input, as
in the paper, and the estimate is upsampled bilinearly.

Units (FlowNet's convention, :mod:`course_lib.models.flownet`): every level predicts the flow
in pixels *of the input image* divided by ``div_flow = 20``. To warp the features of a level
with scale :math:`s` (``1/s`` of the input), that prediction becomes :math:`20\\, w / s` of the
level's pixels.

Calling the model (like a FlowNet): in training mode ``model(image1, image2)`` returns the
predictions of every level, finest (1/4) first, each ``(B, 2, H/s, W/s)`` in pixels / 20 (the
input size must be a multiple of ``2^L``); in eval mode it returns the flow ``(B, 2, H, W)`` in
pixels for any size.
"""

from __future__ import annotations

import torch
from torch import nn

from course_lib.geometry import backward_warp
from course_lib.models.blocks import conv, he_initialise
from course_lib.models.correlation import correlation
from course_lib.models.flownet import TwoFrameFlowNet, normalize_pair

__all__ = ["PYRAMID_CHANNELS", "CONTEXT_DILATIONS", "cosine_volume", "PWCNet"]

PYRAMID_CHANNELS = (16, 32, 48, 64)  # features at 1/2, 1/4, 1/8, 1/16 (the paper: 16 ... 196)
CONTEXT_DILATIONS = (1, 2, 4, 8, 1)


def cosine_volume(features1: torch.Tensor, features2: torch.Tensor, radius: int) -> torch.Tensor:
    """Local cost volume of cosine similarities, ``(B, C, H, W) x 2 -> (B, (2r + 1)^2, H, W)``
    (channel order of :func:`course_lib.models.correlation.correlation`, stride 1)."""
    unit1, unit2 = (nn.functional.normalize(f, dim=1) for f in (features1, features2))
    return correlation(unit1, unit2, radius, 1) * features1.shape[1]  # correlation divides by C


class _Estimator(nn.Module):
    """One level's flow estimator: ``[volume, c1, up flow, up features] -> (features, Δw)``."""

    def __init__(self, in_channels: int, channels: tuple[int, ...]):
        super().__init__()
        layers, previous = [], in_channels
        for count in channels:
            layers.append(conv(previous, count))
            previous = count
        self.layers = nn.Sequential(*layers)
        self.predict = nn.Conv2d(previous, 2, 3, 1, 1)
        self.out_channels = previous

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.layers(x)
        return features, self.predict(features)


class PWCNet(TwoFrameFlowNet):
    """A small PWC-Net (the module docstring has the stages).

    Args:
        levels: pyramid levels ``L`` (the coarsest is ``1/2^L``; predictions from ``1/2^L``
            up to 1/4, so ``L - 1`` of them).
        radius: ``r`` of every local cost volume, in pixels of its level.
        estimator_channels: channels of each estimator's convolutions.
        context_channels: channels of the context network.
    """

    def __init__(self, levels: int = 4, radius: int = 4,
                 estimator_channels: tuple[int, ...] = (64, 48, 32),
                 context_channels: int = 48):
        super().__init__()
        if not 2 <= levels <= len(PYRAMID_CHANNELS):
            raise ValueError(f"levels must lie in 2 ... {len(PYRAMID_CHANNELS)}, got {levels}")
        self.levels, self.radius = levels, radius
        self.multiple = 2 ** levels
        pyramid, previous = [], 3
        for count in PYRAMID_CHANNELS[:levels]:
            pyramid.append(nn.Sequential(conv(previous, count, 3, 2), conv(count, count)))
            previous = count
        self.pyramid = nn.ModuleList(pyramid)
        volume = (2 * radius + 1) ** 2
        estimators = []
        for level in range(levels - 1, 0, -1):  # coarsest first; pyramid index 1 = 1/4
            upsampled = 0 if level == levels - 1 else 2 + estimator_channels[-1]
            estimators.append(_Estimator(volume + PYRAMID_CHANNELS[level] + upsampled,
                                         estimator_channels))
        self.estimators = nn.ModuleList(estimators)
        self.upsample_features = nn.ModuleList(
            nn.ConvTranspose2d(estimator_channels[-1], estimator_channels[-1], 4, 2, 1)
            for _ in range(levels - 2))
        context, previous = [], estimator_channels[-1] + 2
        for dilation in CONTEXT_DILATIONS:
            context.append(nn.Sequential(
                nn.Conv2d(previous, context_channels, 3, 1, dilation, dilation),
                nn.LeakyReLU(0.1, inplace=True)))
            previous = context_channels
        self.context = nn.Sequential(*context, nn.Conv2d(previous, 2, 3, 1, 1))
        he_initialise(self, zeroed=[e.predict for e in self.estimators] + [self.context[-1]])

    def pyramid_features(self, image: torch.Tensor) -> list[torch.Tensor]:
        """Features at 1/2, 1/4, ..., 1/2^L (finest first)."""
        features = []
        for level in self.pyramid:
            image = level(image)
            features.append(image)
        return features

    def multiscale(self, image1: torch.Tensor, image2: torch.Tensor) -> list[torch.Tensor]:
        """The flow of every level from 1/4 to 1/2^L, finest first, in pixels / 20."""
        image1, image2 = normalize_pair(image1, image2)
        pyramid1, pyramid2 = self.pyramid_features(image1), self.pyramid_features(image2)
        predictions, flow, features = [], None, None
        for step, level in enumerate(range(self.levels - 1, 0, -1)):
            c1, c2 = pyramid1[level], pyramid2[level]
            scale = 2 ** (level + 1)  # this level is 1/scale of the input
            if flow is None:
                warped, inputs = c2, []
            else:
                # in input pixels / 20 the values do not change with the level's resolution
                flow = nn.functional.interpolate(flow, scale_factor=2, mode="bilinear",
                                                 align_corners=False)
                warped, _ = backward_warp(c2, self.div_flow * flow / scale)
                inputs = [flow, self.upsample_features[step - 1](features)]
            volume = cosine_volume(c1, warped, self.radius)
            features, residual = self.estimators[step](torch.cat([volume, c1, *inputs], dim=1))
            flow = residual if flow is None else flow + residual
            predictions.insert(0, flow)
        refined = flow + self.context(torch.cat([features, flow], dim=1))
        predictions[0] = refined
        return predictions
