"""SceneFlowNet: scene flow (u, v, d1, d2) from two stereo pairs with FlowNet-style networks.

The pipeline of the scene-flow thesis (GaTech, 2018), which builds scene flow from the
networks of Mayer et al. 2016 ("A Large Dataset to Train Convolutional Networks for Disparity,
Optical Flow, and Scene Flow Estimation", CVPR, Sec. 4): an optical-flow network on the two
left frames and a disparity network on each stereo pair,

.. math:: w = \\mathrm{Flow}(L_1, L_2), \\qquad d_1 = \\mathrm{Disp}(L_1, R_1), \\qquad
          d_2(x) = \\mathrm{Disp}(L_2, R_2)\\big(x + w(x)\\big)

the last one bringing the disparity at ``t + 1`` back to the reference pixels at ``t`` by
backward warping with the flow: KITTI's convention for ``d2`` (the disparity at ``t + 1`` *of
the point* that was at ``x``). The optional *bootstrapped refinement* is a small network that
looks at the four maps and at how well they explain the images (the warping errors) and
corrects all four at once (:class:`SceneFlowRefinement`).

The flow network is a FlowNet (:mod:`course_lib.models.flownet`, notebook 03), the disparity
network a DispNet (:mod:`course_lib.models.dispnet`, notebook 05); any modules with their
``estimate`` methods plug in. Training is stage-wise (:mod:`course_lib.experiments.sceneflow`):
the flow network on ``(left1, left2, flow)``, the disparity network on stereo pairs, then the
refinement with both frozen.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from course_lib.conventions import DIV_FLOW
from course_lib.geometry import backward_warp
from course_lib.models.blocks import conv, he_initialise

__all__ = ["SceneFlowNet", "SceneFlowRefinement", "apply_correction", "disparity_as_flow",
           "refinement_inputs", "warping_errors", "base_maps"]


def disparity_as_flow(disparity: torch.Tensor) -> torch.Tensor:
    """The flow ``(-d, 0)`` from a left image to its rectified right image, ``(B, 2, H, W)``
    from a disparity ``(B, H, W)`` or ``(B, 1, H, W)`` (``left[y, x] = right[y, x - d]``)."""
    if disparity.dim() == 3:
        disparity = disparity[:, None]
    return torch.cat([-disparity, torch.zeros_like(disparity)], dim=1)


def warping_errors(left1: torch.Tensor, right1: torch.Tensor, left2: torch.Tensor,
                   right2: torch.Tensor, flow: torch.Tensor, disp1: torch.Tensor,
                   disp2: torch.Tensor) -> torch.Tensor:
    """How well the four maps explain the images: three brightness errors ``(B, 3, H, W)``.

    .. math:: e_w = \\lVert L_1(x) - L_2(x + w) \\rVert, \\quad
              e_{d_1} = \\lVert L_1(x) - R_1(x - d_1) \\rVert, \\quad
              e_{d_2} = \\lVert L_1(x) - R_2(x + w - d_2) \\rVert

    (colour distances; ``x - d`` moves left along the row). Where a warp leaves the frame the
    error is set to 1, "unexplained".
    """
    targets = ((left2, flow), (right1, disparity_as_flow(disp1)),
               (right2, flow + disparity_as_flow(disp2)))
    errors = []
    for image, displacement in targets:
        warped, in_frame = backward_warp(image, displacement)
        error = torch.linalg.vector_norm(left1 - warped, dim=1)
        errors.append(torch.where(in_frame, error, torch.ones_like(error)))
    return torch.stack(errors, dim=1)


class SceneFlowRefinement(nn.Module):
    """The bootstrapped refinement: a small encoder-decoder that corrects ``(u, v, d1, d2)``.

    Input (10 channels at full resolution): the four maps divided by ``DIV_FLOW = 20``, the
    three warping errors (:func:`warping_errors`) and the reference image ``left1``. Output:
    a correction of each map, added to it (``Delta * 20`` pixels). The last layer starts at
    zero, so an untrained refinement returns its input unchanged. Three scales (1, 1/2, 1/4),
    LeakyReLU(0.1) as in FlowNet, skip connections as in a U-Net.

    Args:
        channels: feature channels at full resolution (doubled at each coarser scale).
    """

    def __init__(self, channels: int = 8):
        super().__init__()
        c1, c2, c3 = channels, 2 * channels, 4 * channels
        self.encode1 = conv(10, c1)
        self.encode2 = nn.Sequential(conv(c1, c2, stride=2), conv(c2, c2))
        self.encode3 = nn.Sequential(conv(c2, c3, stride=2), conv(c3, c3), conv(c3, c3))
        self.decode2 = conv(c3 + c2, c2)
        self.decode1 = conv(c2 + c1, c1)
        self.predict = nn.Conv2d(c1, 4, 3, 1, 1)
        he_initialise(self, zeroed=[self.predict])

    def forward(self, left1, right1, left2, right2, maps: dict) -> dict:
        """``maps``: ``flow (B, 2, H, W)``, ``disp1, disp2 (B, 1, H, W)`` -> the refined maps."""
        delta = self.correction(refinement_inputs(left1, right1, left2, right2, maps))
        return apply_correction(maps, delta)

    def correction(self, inputs: torch.Tensor) -> torch.Tensor:
        """``(B, 10, H, W)`` from :func:`refinement_inputs` -> ``(B, 4, H, W)`` pixels."""
        x1 = self.encode1(inputs)
        x2 = self.encode2(x1)
        x3 = self.encode3(x2)
        up = F.interpolate(x3, size=x2.shape[-2:], mode="bilinear", align_corners=False)
        y2 = self.decode2(torch.cat([up, x2], dim=1))
        up = F.interpolate(y2, size=x1.shape[-2:], mode="bilinear", align_corners=False)
        return DIV_FLOW * self.predict(self.decode1(torch.cat([up, x1], dim=1)))

    def refine(self, inputs: torch.Tensor, maps: dict) -> dict:
        """The refined maps from inputs computed beforehand (:func:`refinement_inputs`, as the
        refinement's training set keeps them): ``maps`` + :meth:`correction` of the inputs."""
        return apply_correction(maps, self.correction(inputs))


def refinement_inputs(left1, right1, left2, right2, maps: dict) -> torch.Tensor:
    """The refinement's 10 input channels ``(B, 10, H, W)``: ``u, v, d1, d2`` / 20, the three
    warping errors and ``left1``."""
    flow, disp1, disp2 = maps["flow"], maps["disp1"], maps["disp2"]
    errors = warping_errors(left1, right1, left2, right2, flow, disp1, disp2)
    return torch.cat([flow / DIV_FLOW, disp1 / DIV_FLOW, disp2 / DIV_FLOW, errors, left1], dim=1)


def apply_correction(maps: dict, delta: torch.Tensor) -> dict:
    """``maps + delta`` (channels ``u, v, d1, d2``); disparities stay non-negative."""
    return {"flow": maps["flow"] + delta[:, :2],
            "disp1": (maps["disp1"] + delta[:, 2:3]).clamp(min=0),
            "disp2": (maps["disp2"] + delta[:, 3:]).clamp(min=0)}


class SceneFlowNet(nn.Module):
    """Scene flow from two stereo pairs: a flow network, a disparity network, an optional
    refinement (see the module docstring).

    ``model(left1, right1, left2, right2)`` (images ``(B, 3, H, W)`` in [0, 1], any size)
    returns ``{"flow": (B, 2, H, W), "disp1": (B, 1, H, W), "disp2": (B, 1, H, W)}`` in pixels,
    KITTI's convention (``disp2`` at the reference pixels at ``t``). The flow and disparity
    networks always run as estimators (eval mode: they are trained in their own stages);
    ``model.base(...)`` returns their maps before the refinement, with ``valid_disp2 (B, H, W)``
    False where the flow leaves the frame (no disparity at ``t + 1`` there: a hole, which
    KITTI's evaluation fills by background interpolation). The refined maps are dense.

    Args:
        flow_net: ``flow_net.estimate(image1, image2) -> (B, 2, H, W)`` (a FlowNet).
        disparity_net: ``disparity_net.estimate(left, right) -> (B, 1, H, W)``.
        refinement: a :class:`SceneFlowRefinement`, or None for the plain pipeline.
    """

    def __init__(self, flow_net: nn.Module, disparity_net: nn.Module,
                 refinement: SceneFlowRefinement | None = None):
        super().__init__()
        self.flow_net, self.disparity_net, self.refinement = flow_net, disparity_net, refinement

    def base(self, left1, right1, left2, right2) -> dict:
        """The thesis' pipeline without refinement: flow, disp1, and disp2 warped by the flow."""
        for image in (right1, left2, right2):
            if image.shape != left1.shape or left1.dim() != 4 or left1.shape[1] != 3:
                raise ValueError(f"SceneFlowNet expects four image batches (B, 3, H, W) of one "
                                 f"shape, got {tuple(left1.shape)} and {tuple(image.shape)}")
        flow = self.flow_net.estimate(left1, left2)
        disp1 = self.disparity_net.estimate(left1, right1)
        disp_at_t2 = self.disparity_net.estimate(left2, right2)
        disp2, in_frame = backward_warp(disp_at_t2, flow)  # d2(x) = D_{t+1}(x + w(x))
        return {"flow": flow, "disp1": disp1, "disp2": disp2, "valid_disp2": in_frame}

    def forward(self, left1, right1, left2, right2) -> dict:
        maps = self.base(left1, right1, left2, right2)
        if self.refinement is None:
            return maps
        return self.refinement(left1, right1, left2, right2, maps)


@torch.no_grad()
def base_maps(model: SceneFlowNet, sample: dict) -> dict:
    """What the refinement learns from, for one sample (images ``(3, H, W)``): the frozen
    pipeline's maps ``model.base(...)``, ``flow (2, H, W)``, ``disp1, disp2 (1, H, W)``, and
    its inputs ``inputs (10, H, W)`` (:func:`refinement_inputs`)."""
    images = [sample[key][None] for key in ("left1", "right1", "left2", "right2")]
    maps = model.base(*images)
    inputs = refinement_inputs(*images, maps)
    return {"inputs": inputs[0], "flow": maps["flow"][0], "disp1": maps["disp1"][0],
            "disp2": maps["disp2"][0]}
