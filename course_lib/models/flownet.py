"""FlowNetS, FlowNetC and FlowNet2-CSS: convolutional networks that map two frames to optical flow.

Sources: Dosovitskiy et al. 2015, "FlowNet: Learning Optical Flow with Convolutional
Networks" (ICCV), Sec. 3 and Fig. 2-3 (FlowNetS, FlowNetC, the refinement); Ilg et al. 2017,
"FlowNet 2.0: Evolution of Optical Flow Estimation with Deep Networks" (CVPR), Sec. 4 and
Fig. 2 (stacking with warping). Layer sizes follow the papers; ``width`` multiplies every
channel count so that a narrow net (``width=0.25``) trains on a laptop CPU.

Encoder (all convolutions followed by LeakyReLU(0.1); ``/2`` = stride 2)::

    conv1 7x7 64 /2 - conv2 5x5 128 /2 - conv3 5x5 256 /2 - conv3_1 3x3 256
    - conv4 3x3 512 /2 - conv4_1 3x3 512 - conv5 3x3 512 /2 - conv5_1 3x3 512
    - conv6 3x3 1024 /2 - conv6_1 3x3 1024

The layers come from :mod:`course_lib.models.blocks`, shared with DispNet and the speed
regressors. FlowNetS stacks both RGB frames into 6 input channels. FlowNetC runs conv1..conv3 on each
frame with shared weights, correlates the two conv3 maps (:mod:`course_lib.models.correlation`,
``D = 20, s = 2`` on the 1/8 resolution: 441 channels), and concatenates the correlation with a
1x1 "redirect" convolution (32 channels) of frame 1's conv3 before conv3_1.

Refinement (Fig. 3 of FlowNet): from conv6_1 down to conv2, each level predicts a flow
(3x3 conv to 2 channels), up-convolves the features (4x4 transposed conv, stride 2) and the
flow, and concatenates both with the encoder's features of the same size (skip connection).
Predictions come at 5 scales; the list is finest first:

=====  ================  ======================
index  name              resolution (of input)
=====  ================  ======================
0      flow2             1/4
1      flow3             1/8
2      flow4             1/16
3      flow5             1/32
4      flow6             1/64
=====  ================  ======================

The ``div_flow = 20`` convention (FlowNet's released models): the networks predict the flow
in pixels *of the input image* divided by 20 at every scale, so targets are divided by 20 for
the loss (:func:`course_lib.losses.flow.multiscale_epe`) and the estimate is
``20 * upsample_x4(flow2)``.

Calling a model: in training mode ``model(image1, image2)`` returns the multi-scale list (the
input size must be a multiple of 64); in eval mode it returns the full-resolution flow
``(B, 2, H, W)`` in pixels for any size (the frames are padded to a multiple of 64 inside
and the flow cropped back). ``model.multiscale(image1, image2)`` always returns the list.
Input images are ``(B, 3, H, W)`` in [0, 1]; each model normalises them itself
(:func:`normalize_pair`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from course_lib.conventions import DIV_FLOW
from course_lib.geometry import backward_warp
from course_lib.models.blocks import (conv, he_initialise, lower_encoder, run_upper_encoder,
                                      scaled_channels, upconv, upper_encoder)
from course_lib.models.correlation import correlation

__all__ = ["MULTIPLE", "FLOWNET_SCALES", "normalize_pair", "upsample_prediction", "TwoViewNet",
           "TwoFrameFlowNet", "FlowNetS", "FlowNetC", "stacked_input", "FlowNet2CSS"]

MULTIPLE = 64  # six stride-2 layers: input sizes must be multiples of 2^6
FLOWNET_SCALES = (4, 8, 16, 32, 64)  # downsampling factor of each prediction, finest first


# ----------------------------------------------------------------- inputs, outputs, refinement

def normalize_pair(image1: torch.Tensor, image2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Subtract the pair's per-channel mean (FlowNet 2.0's input normalisation).

    .. math:: \\tilde I_t = I_t - \\mu, \\qquad
              \\mu_c = \\operatorname{mean}_{t \\in \\{1, 2\\},\\, x} I_t(x)_c

    computed per sample, so a brighter or darker scene gives the same network input
    statistics. Images ``(B, 3, H, W)`` in [0, 1]; returns the two centred images.
    """
    mean = (image1.mean(dim=(2, 3), keepdim=True) + image2.mean(dim=(2, 3), keepdim=True)) / 2
    return image1 - mean, image2 - mean


def upsample_prediction(flow2: torch.Tensor, div_flow: float = DIV_FLOW) -> torch.Tensor:
    """The finest prediction (1/4 resolution, pixels / ``div_flow``) -> full-resolution pixels."""
    return div_flow * F.interpolate(flow2, scale_factor=4, mode="bilinear", align_corners=False)


class Refinement(nn.Module):
    """FlowNet's expanding part: flow predictions at 1/64 ... 1/4 with skip connections.

    At level ``l`` (from 6 down to 3): ``flow_l = predict(x_l)`` and
    ``x_{l-1} = [skip_{l-1}, upconv(x_l), up(flow_l)]``; finally ``flow2 = predict(x_2)``.

    Args:
        skip_channels: channels of ``[conv2, conv3_1, conv4_1, conv5_1, conv6_1]``.
        width: channel multiplier of the up-convolutions (512, 256, 128, 64 at ``width=1``).
    """

    def __init__(self, skip_channels: list[int], width: float = 1.0):
        super().__init__()
        up_channels = [scaled_channels(c, width) for c in (64, 128, 256, 512)]  # into levels 2..5
        in_channels = [skip_channels[4]]  # x_6 = conv6_1
        for level in (5, 4, 3, 2):  # x_level = [skip, upconv(x_{level+1}), up(flow_{level+1})]
            in_channels.insert(0, skip_channels[level - 2] + up_channels[level - 2] + 2)
        self.predict = nn.ModuleList(nn.Conv2d(c, 2, 3, 1, 1) for c in in_channels)
        self.upconv = nn.ModuleList(upconv(in_channels[i + 1], up_channels[i]) for i in range(4))
        self.upflow = nn.ModuleList(nn.ConvTranspose2d(2, 2, 4, 2, 1, bias=False)
                                    for _ in range(4))

    def forward(self, skips: list[torch.Tensor]) -> list[torch.Tensor]:
        """``skips`` finest first (as from the encoder); returns ``[flow2, ..., flow6]``."""
        x = skips[4]
        flows = [self.predict[4](x)]
        for i in (3, 2, 1, 0):  # levels 5, 4, 3, 2
            x = torch.cat([skips[i], self.upconv[i](x), self.upflow[i](flows[0])], dim=1)
            flows.insert(0, self.predict[i](x))
        return flows


# ----------------------------------------------------------------------------- the networks

class TwoViewNet(nn.Module):
    """What FlowNets and DispNets share: a training forward at several scales and an eval forward
    at full resolution for inputs of any size.

    Subclasses implement ``multiscale(view1, view2)`` (a list of predictions, finest first, for
    sizes that are multiples of 64) and ``upsample(finest)`` (the finest prediction brought to
    the input resolution, in pixels). In eval mode the views are padded on the right and bottom
    (replicating the border) up to the next multiple of ``multiple`` (64 for the six stride-2
    levels of FlowNet and DispNet), and the result is cropped back.
    """

    network = "two-view network"  # the name that error messages use
    multiple = MULTIPLE  # training sizes must be multiples of it; eval pads up to it

    def multiscale(self, view1: torch.Tensor, view2: torch.Tensor) -> list[torch.Tensor]:
        raise NotImplementedError

    def upsample(self, finest: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _check_views(self, view1: torch.Tensor, view2: torch.Tensor) -> None:
        if view1.dim() != 4 or view1.shape[1] != 3 or view1.shape != view2.shape:
            raise ValueError(f"a {self.network} expects two image batches (B, 3, H, W) of the same "
                             f"shape, got {tuple(view1.shape)} and {tuple(view2.shape)}")

    def forward(self, view1: torch.Tensor, view2: torch.Tensor):
        """Training: the list of :meth:`multiscale`. Eval: :meth:`estimate` (pixels)."""
        self._check_views(view1, view2)
        if not self.training:
            return self.estimate(view1, view2)
        height, width = view1.shape[-2:]
        if height % self.multiple or width % self.multiple:
            raise ValueError(f"training needs H and W that are multiples of {self.multiple}, got "
                             f"{height}x{width}; crop the training samples (eval pads itself)")
        return self.multiscale(view1, view2)

    def estimate(self, view1: torch.Tensor, view2: torch.Tensor) -> torch.Tensor:
        """The full-resolution prediction ``(B, C, H, W)`` in pixels for views of any size."""
        self._check_views(view1, view2)
        height, width = view1.shape[-2:]
        pad = (0, -width % self.multiple, 0, -height % self.multiple)
        view1, view2 = (F.pad(view, pad, mode="replicate") for view in (view1, view2))
        return self.upsample(self.multiscale(view1, view2)[0])[..., :height, :width]


class TwoFrameFlowNet(TwoViewNet):
    """What every FlowNet shares (:class:`TwoViewNet`): in training ``[flow2, ..., flow6]`` in
    pixels / 20 (``div_flow``), finest first; in eval ``(B, 2, H, W)`` flow in pixels at the
    input resolution."""

    network = "FlowNet"
    div_flow = DIV_FLOW

    def upsample(self, finest: torch.Tensor) -> torch.Tensor:
        return upsample_prediction(finest, self.div_flow)


class FlowNetS(TwoFrameFlowNet):
    """FlowNetSimple: both frames stacked as one input (FlowNet, Sec. 3, Fig. 2 top).

    Args:
        width: channel multiplier (1.0 = the paper's 38 M parameters).
        in_channels: 6 for two RGB frames; 12 inside FlowNet2-CSS (see :func:`stacked_input`).
    """

    def __init__(self, width: float = 1.0, in_channels: int = 6):
        super().__init__()
        self.width, self.in_channels = width, in_channels
        self.lower = lower_encoder(in_channels, width)
        self.upper = upper_encoder(scaled_channels(256, width), width)
        skips = [scaled_channels(c, width) for c in (128, 256, 512, 512, 1024)]
        self.refinement = Refinement(skips, width)
        he_initialise(self, zeroed=self.refinement.predict)

    def predict(self, inputs: torch.Tensor) -> list[torch.Tensor]:
        """``inputs (B, in_channels, H, W)``, already normalised -> ``[flow2, ..., flow6]``."""
        conv2 = self.lower["conv2"](self.lower["conv1"](inputs))
        skips = run_upper_encoder(self.upper, self.lower["conv3"](conv2), conv2)
        return self.refinement(skips)

    def multiscale(self, image1, image2):
        return self.predict(torch.cat(normalize_pair(image1, image2), dim=1))


class FlowNetC(TwoFrameFlowNet):
    """FlowNetCorr: a siamese encoder and a correlation layer (FlowNet, Sec. 3, Fig. 2 bottom).

    Args:
        width: channel multiplier for every convolution (the correlation has no weights).
        max_displacement, stride: of the correlation, in pixels of the 1/8-resolution features
            (paper: 20 and 2, i.e. up to 160 input pixels, 441 channels).
    """

    def __init__(self, width: float = 1.0, max_displacement: int = 20, stride: int = 2):
        super().__init__()
        self.width, self.max_displacement, self.stride = width, max_displacement, stride
        self.lower = lower_encoder(3, width)  # applied to each frame, shared weights
        redirect = scaled_channels(32, width)
        self.redirect = conv(scaled_channels(256, width), redirect, kernel=1)
        displacements = (2 * max_displacement // stride + 1) ** 2
        self.correlation_activation = nn.LeakyReLU(0.1)
        self.upper = upper_encoder(redirect + displacements, width)
        skips = [scaled_channels(c, width) for c in (128, 256, 512, 512, 1024)]
        self.refinement = Refinement(skips, width)
        he_initialise(self, zeroed=self.refinement.predict)

    def features(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One frame's ``(conv2, conv3)`` features at 1/4 and 1/8 resolution."""
        conv2 = self.lower["conv2"](self.lower["conv1"](image))
        return conv2, self.lower["conv3"](conv2)

    def predict(self, image1: torch.Tensor, image2: torch.Tensor) -> list[torch.Tensor]:
        """Normalised frames ``(B, 3, H, W)`` -> ``[flow2, ..., flow6]``."""
        conv2a, conv3a = self.features(image1)
        _, conv3b = self.features(image2)
        volume = correlation(conv3a, conv3b, self.max_displacement, self.stride)
        x = torch.cat([self.redirect(conv3a), self.correlation_activation(volume)], dim=1)
        return self.refinement(run_upper_encoder(self.upper, x, conv2a))

    def multiscale(self, image1, image2):
        return self.predict(*normalize_pair(image1, image2))


def stacked_input(image1: torch.Tensor, image2: torch.Tensor, flow: torch.Tensor,
                  div_flow: float = DIV_FLOW) -> torch.Tensor:
    """The 12-channel input of a stacked network (FlowNet 2.0, Sec. 4.1, Fig. 2).

    .. math:: [\\,I_1,\\; I_2,\\; \\tilde I_2,\\; w / 20,\\; \\lVert I_1 - \\tilde I_2 \\rVert_2\\,],
              \\qquad \\tilde I_2(x) = I_2(x + w(x))

    Args:
        image1, image2: ``(B, 3, H, W)`` (normalised).
        flow: ``(B, 2, H, W)``, the current estimate in pixels.

    Returns:
        ``(B, 12, H, W)``: the frames, frame 2 warped by the flow, the flow / ``div_flow`` and
        the brightness error (per-pixel colour distance between frame 1 and the warped frame 2).
    """
    warped, _ = backward_warp(image2, flow)
    error = torch.linalg.vector_norm(image1 - warped, dim=1, keepdim=True)
    return torch.cat([image1, image2, warped, flow / div_flow, error], dim=1)


class FlowNet2CSS(TwoFrameFlowNet):
    """FlowNet2-CSS: FlowNetC, then two FlowNetS that refine its flow (FlowNet 2.0, Sec. 4.1).

    Each S net sees :func:`stacked_input` built from the previous flow. With
    ``residual=True`` (our default) the S net's output is *added* to the incoming prediction
    at every scale, so a freshly initialised S net starts from the previous net's answer;
    this makes the short CPU training of the course reliable. The released FlowNet 2.0
    models predict the full flow (``residual=False``).

    Stage-wise training (FlowNet 2.0, Sec. 4.1: "we fix the first network"): call
    :meth:`train_stage` with 1, 2 or 3; it activates that many nets, freezes all but the
    last, and returns the parameters to optimise.

    Args:
        width: channel multiplier of all three nets.
        max_displacement, stride: FlowNetC's correlation (see :class:`FlowNetC`).
        residual: whether the S nets predict a correction of the incoming flow.
    """

    def __init__(self, width: float = 1.0, max_displacement: int = 20, stride: int = 2,
                 residual: bool = True):
        super().__init__()
        self.flownetc = FlowNetC(width, max_displacement, stride)
        self.flownets1 = FlowNetS(width, in_channels=12)
        self.flownets2 = FlowNetS(width, in_channels=12)
        self.residual = residual
        self.stages = 3

    @property
    def nets(self) -> list[TwoFrameFlowNet]:
        return [self.flownetc, self.flownets1, self.flownets2]

    def extra_repr(self) -> str:
        return f"stages={self.stages}, residual={self.residual}"

    def train_stage(self, stage: int) -> list[nn.Parameter]:
        """Use the first ``stage`` nets (1: C, 2: CS, 3: CSS); freeze all but the last one.

        Returns the parameters of the last active net (give them to the optimizer).
        """
        if stage not in (1, 2, 3):
            raise ValueError(f"stage must be 1 (C), 2 (CS) or 3 (CSS), got {stage}")
        self.stages = stage
        for index, net in enumerate(self.nets):
            net.requires_grad_(index == stage - 1)
        return list(self.nets[stage - 1].parameters())

    def multiscale(self, image1, image2):
        image1, image2 = normalize_pair(image1, image2)
        predictions = self.flownetc.predict(image1, image2)
        for net in self.nets[1:self.stages]:
            flow = upsample_prediction(predictions[0], self.div_flow)
            refined = net.predict(stacked_input(image1, image2, flow, self.div_flow))
            if self.residual:
                refined = [old + new for old, new in zip(predictions, refined)]
            predictions = refined
        return predictions
