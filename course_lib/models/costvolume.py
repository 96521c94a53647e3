"""CostVolumeStereo: block matching's structure built into a network (GC-Net, PSMNet, StereoNet).

Sources: Kendall et al. 2017, "End-to-End Learning of Geometry and Context for Deep Stereo
Regression" (GC-Net, ICCV: a cost volume over disparities regularised by 3D convolutions, read
out by a differentiable soft argmin); Guo et al. 2019, "Group-wise Correlation Stereo Network"
(GwcNet, CVPR: the group-wise correlation volume); Khamis et al. 2018, "StereoNet" (ECCV: a
coarse volume at low resolution, then an edge-aware refinement guided by the left image with
dilated residual convolutions). The sizes here are ours, small enough to train on a laptop CPU.

The four stages, for a rectified pair ``left, right (B, 3, H, W)``:

1. **Features** (one network, shared by both views): 3x3 convolutions with batch norm and
   LeakyReLU(0.1) to ``C`` channels at 1/4 resolution, :math:`f_L, f_R`.
2. **Cost volume** (no weights): for each candidate disparity :math:`k = 0 \\dots K - 1` of the
   1/4-resolution grid (``K = max_disparity / 4 + 1``) and each of ``G`` channel groups,

   .. math:: V(g, k, y, x) = \\frac{G}{C} \\sum_{c \\in \\text{group } g}
             f_L(c, y, x)\\, f_R(c, y, x - k)

   (zero where :math:`x - k` leaves the image): block matching's cost volume with learned
   features and a dot product per group instead of one grey-value distance.
3. **3D regularisation**: 3D convolutions over ``(k, y, x)`` turn ``V`` into one matching score
   :math:`s(k, y, x)` per candidate; each output sees its neighbours in space *and* disparity,
   the smoothness that SGM imposes with penalties, learned instead.
4. **Soft argmin** (GC-Net, Sec. 3.4): instead of the winner :math:`\\arg\\max_k s(k)`, the
   expectation under the softmax over candidates,

   .. math:: \\hat d_{1/4} = \\sum_k k\\, \\sigma_k(s), \\qquad
             \\sigma_k(s) = \\frac{e^{s_k}}{\\sum_j e^{s_j}},

   which is differentiable in every score and sub-pixel (a value between two candidates).
   Upsampled bilinearly to full resolution and multiplied by 4, it is the *coarse* disparity.
5. **Refinement** (StereoNet, Sec. 3.2): a small network at 1/2 resolution sees the coarse
   disparity and the left image (both brought to 1/2) and adds a residual,
   :math:`\\hat d = \\max(0, \\hat d_c + r(\\hat d_c, I_L))`, sharpening the disparity at the
   image's edges (where the coarse volume blurs two surfaces into one) with dilated 3x3
   convolutions (dilations 1, 2, 4, 8, 1, 1); the result is upsampled bilinearly to full
   resolution. (StereoNet refines at full resolution; on a CPU that layer alone would cost
   four times as much as the whole refinement here.)

Calling the model (like DispNet, :mod:`course_lib.models.dispnet`): in training mode
``model(left, right)`` returns ``[refined, coarse]``, both ``(B, 1, H, W)`` disparities in
pixels at full resolution, finest (the refined one) first; H and W must be multiples of 4. In
eval mode it returns the refined disparity ``(B, 1, H, W)`` in pixels for any size (the views
are padded to a multiple of 4 inside). Disparities above ``max_disparity`` cannot be found:
the volume has no candidate for them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from course_lib.models.flownet import TwoViewNet, normalize_pair

__all__ = ["DOWNSAMPLING", "REFINEMENT_DILATIONS", "groupwise_cost_volume", "soft_argmin",
           "CostVolumeStereo"]

DOWNSAMPLING = 4  # the cost volume lives at 1/4 of the input resolution
REFINEMENT_DILATIONS = (1, 2, 4, 8, 1, 1)  # StereoNet's refinement, one 3x3 layer each


def groupwise_cost_volume(left: torch.Tensor, right: torch.Tensor, levels: int,
                          groups: int) -> torch.Tensor:
    """Group-wise correlation of two feature maps over disparities ``0 ... levels - 1``.

    Args:
        left, right: ``(B, C, H, W)`` features of the left and right view, ``C`` divisible by
            ``groups``.
        levels: ``K``, the number of candidate disparities (in feature pixels).
        groups: ``G``, the number of channel groups.

    Returns:
        ``(B, G, K, H, W)`` with ``V[:, g, k, y, x] = mean over the channels c of group g of
        left[:, c, y, x] * right[:, c, y, x - k]``, and 0 where ``x - k < 0``.
    """
    if left.dim() != 4 or left.shape != right.shape:
        raise ValueError(f"groupwise_cost_volume expects two feature maps of the same shape "
                         f"(B, C, H, W), got {tuple(left.shape)} and {tuple(right.shape)}")
    batch, channels, height, width = left.shape
    if groups < 1 or channels % groups:
        raise ValueError(f"groupwise_cost_volume needs C = {channels} divisible by groups = {groups}")
    if not 1 <= levels <= width:
        raise ValueError(f"groupwise_cost_volume needs 1 <= levels <= W = {width}, got {levels}")
    left_groups = left.reshape(batch, groups, channels // groups, height, width)
    right_groups = right.reshape(batch, groups, channels // groups, height, width)
    volume = left.new_zeros(batch, groups, levels, height, width)
    for k in range(levels):
        products = left_groups[..., k:] * right_groups[..., :width - k]
        volume[:, :, k, :, k:] = products.mean(dim=2)
    return volume


def soft_argmin(scores: torch.Tensor) -> torch.Tensor:
    """GC-Net's soft argmin over candidates ``k = 0 ... K - 1`` (dimension 1).

    ``scores (B, K, H, W)`` (higher = better match) -> ``(B, 1, H, W)`` the expected candidate
    :math:`\\sum_k k \\, \\mathrm{softmax}_k(s)`, differentiable and sub-pixel.
    """
    if scores.dim() != 4:
        raise ValueError(f"soft_argmin expects scores (B, K, H, W), got {tuple(scores.shape)}")
    candidates = torch.arange(scores.shape[1], dtype=scores.dtype, device=scores.device)
    probabilities = scores.softmax(dim=1)
    return (probabilities * candidates.view(1, -1, 1, 1)).sum(dim=1, keepdim=True)


def _to_full(disparity: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear upsampling of a disparity map (already in input pixels) to ``size``."""
    return F.interpolate(disparity, size=size, mode="bilinear", align_corners=False)


def _conv2d(in_channels: int, out_channels: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    """3x3 convolution (no bias), batch norm, LeakyReLU(0.1)."""
    return nn.Sequential(nn.Conv2d(in_channels, out_channels, 3, stride, dilation, dilation, bias=False),
                         nn.BatchNorm2d(out_channels), nn.LeakyReLU(0.1, inplace=True))


def _conv3d(in_channels: int, out_channels: int) -> nn.Sequential:
    """3x3x3 convolution over (disparity, y, x), batch norm, LeakyReLU(0.1)."""
    return nn.Sequential(nn.Conv3d(in_channels, out_channels, 3, 1, 1, bias=False),
                         nn.BatchNorm3d(out_channels), nn.LeakyReLU(0.1, inplace=True))


class CostVolumeStereo(TwoViewNet):
    """A small cost-volume stereo network (the module docstring has the stages).

    Args:
        max_disparity: the largest disparity in input pixels it can find (a multiple of 4).
        features: ``C``, channels of the shared 1/4-resolution features.
        groups: ``G``, channel groups of the correlation volume.
        volume_channels: channels of the 3D convolutions.
        refine_channels: channels of the full-resolution refinement.
    """

    network = "CostVolumeStereo"
    multiple = DOWNSAMPLING

    def __init__(self, max_disparity: int = 32, features: int = 32, groups: int = 8,
                 volume_channels: int = 16, refine_channels: int = 16):
        super().__init__()
        if max_disparity < DOWNSAMPLING or max_disparity % DOWNSAMPLING:
            raise ValueError(f"max_disparity must be a positive multiple of {DOWNSAMPLING} px, "
                             f"got {max_disparity}")
        self.max_disparity, self.groups = max_disparity, groups
        self.levels = max_disparity // DOWNSAMPLING + 1
        half = features // 2
        self.features = nn.Sequential(_conv2d(3, half, stride=2), _conv2d(half, half),
                                      _conv2d(half, features, stride=2), _conv2d(features, features),
                                      nn.Conv2d(features, features, 3, 1, 1))
        self.regularise = nn.Sequential(_conv3d(groups, volume_channels),
                                        _conv3d(volume_channels, volume_channels),
                                        _conv3d(volume_channels, volume_channels),
                                        _conv3d(volume_channels, volume_channels),
                                        nn.Conv3d(volume_channels, 1, 3, 1, 1))
        self.refine = nn.Sequential(_conv2d(4, refine_channels),
                                    *(_conv2d(refine_channels, refine_channels, dilation=d)
                                      for d in REFINEMENT_DILATIONS),
                                    nn.Conv2d(refine_channels, 1, 3, 1, 1))
        nn.init.zeros_(self.refine[-1].weight)  # an untrained refinement changes nothing
        nn.init.zeros_(self.refine[-1].bias)

    def scores(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """Matching scores ``(B, K, H/4, W/4)`` of normalised views, candidate ``k`` = disparity
        ``4 k`` input pixels (stages 1-3)."""
        volume = groupwise_cost_volume(self.features(left), self.features(right),
                                       self.levels, self.groups)
        # The channels-last layout makes PyTorch's CPU 3D convolutions about 3x faster.
        return self.regularise(volume.to(memory_format=torch.channels_last_3d))[:, 0]

    def multiscale(self, left: torch.Tensor, right: torch.Tensor) -> list[torch.Tensor]:
        """``[refined, coarse]``, both ``(B, 1, H, W)`` disparities in input pixels."""
        size = left.shape[-2:]
        left, right = normalize_pair(left, right)
        coarse = DOWNSAMPLING * soft_argmin(self.scores(left, right))  # (B, 1, H/4, W/4)
        half = F.interpolate(coarse, scale_factor=2, mode="bilinear", align_corners=False)
        guide = torch.cat([half / self.max_disparity, F.avg_pool2d(left, 2)], dim=1)
        refined = half + self.refine(guide)
        return [_to_full(refined, size).clamp(min=0), _to_full(half, size)]

    def upsample(self, finest: torch.Tensor) -> torch.Tensor:
        return finest  # already full resolution, in pixels
