"""Speed regressors: the NVIDIA end-to-end net on a flow picture, and FlowNet encoders on frames.

Every model returns the speed ``(B,)`` in m/s. The last layer's bias starts at
``initial_speed`` (e.g. the training mean) and its weights are small, so an untrained model
predicts about the mean-prediction baseline and training only has to learn the deviations.

* :class:`NvidiaSpeedNet`: Bojarski et al. 2016, "End to End Learning for Self-Driving Cars",
  Fig. 4: five convolutions (24, 36, 48 at 5x5 stride 2; 64, 64 at 3x3) and fully connected
  layers of 100, 50, 10 and 1 units, on a 66 x 220 input. The speed paper feeds it the HSV
  picture of Farneback flow; here it also reads the raw two-channel flow, divided by one fixed
  scale so that the magnitude survives (both: :mod:`course_lib.models.speed_regressors`).
* :class:`FlowSpeedNet`: the FlowNet encoders of notebook 03 (:mod:`course_lib.models.flownet`)
  on the two frames, with a regression head on the coarsest features (conv6_1); optionally
  with the inverse depth ``1 / Z`` of frame 1 as an extra input channel.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from course_lib.models.blocks import (conv, lower_encoder, run_upper_encoder, scaled_channels,
                                      upper_encoder)
from course_lib.models.correlation import correlation
from course_lib.models.flownet import (MULTIPLE, FlowNetC, FlowNetS, normalize_pair, stacked_input,
                                       upsample_prediction)

__all__ = ["INVERSE_DEPTH_UNIT", "ENCODERS", "NvidiaSpeedNet", "FlowSpeedNet"]

INVERSE_DEPTH_UNIT = 4.0  # metres: the depth channel is 4 m / Z (1 at 4 m, 0 on the sky)
ENCODERS = ("S", "C", "CSS")


def _regression_head(in_features: int, hidden: list[int], initial_speed: float) -> nn.Sequential:
    layers, size = [], in_features
    for units in hidden:
        layers += [nn.Linear(size, units), nn.ELU()]
        size = units
    last = nn.Linear(size, 1)
    with torch.no_grad():
        last.weight.mul_(0.1)  # small: the untrained output stays near initial_speed
    nn.init.constant_(last.bias, initial_speed)
    return nn.Sequential(*layers, last)


class NvidiaSpeedNet(nn.Module):
    """The NVIDIA driving net (Bojarski et al. 2016, Fig. 4) regressing speed from a picture.

    Input ``(B, in_channels, H, W)`` (``66 x 220`` in the paper), ELU activations as in the
    speed paper's Keras code; output ``(B,)`` m/s.

    Args:
        in_channels: 3 for the HSV flow picture, 2 for raw flow (+1 with inverse depth).
        input_size: ``(H, W)``, fixes the first fully connected layer.
        width: multiplies the convolution channels (1.0 = 24, 36, 48, 64, 64).
        input_scale: the input is divided by it (e.g. a typical flow in pixels).
    """

    def __init__(self, in_channels: int = 3, input_size=(66, 220), width: float = 1.0,
                 input_scale: float = 1.0, initial_speed: float = 0.0):
        super().__init__()
        c = [scaled_channels(n, width) for n in (24, 36, 48, 64, 64)]
        self.input_size, self.input_scale = tuple(input_size), input_scale
        self.features = nn.Sequential(
            nn.Conv2d(in_channels, c[0], 5, 2), nn.ELU(), nn.Conv2d(c[0], c[1], 5, 2), nn.ELU(),
            nn.Conv2d(c[1], c[2], 5, 2), nn.ELU(), nn.Conv2d(c[2], c[3], 3), nn.ELU(),
            nn.Conv2d(c[3], c[4], 3), nn.ELU(), nn.Flatten())
        with torch.no_grad():
            flat = self.features(torch.zeros(1, in_channels, *self.input_size)).shape[1]
        self.head = _regression_head(flat, [100, 50, 10], initial_speed)

    def forward(self, picture: torch.Tensor) -> torch.Tensor:
        if picture.dim() != 4 or tuple(picture.shape[-2:]) != self.input_size:
            raise ValueError(f"NvidiaSpeedNet expects (B, C, {self.input_size[0]}, "
                             f"{self.input_size[1]}), got {tuple(picture.shape)}")
        return self.head(self.features(picture / self.input_scale))[:, 0]


class FlowSpeedNet(nn.Module):
    """FlowNet encoders on two frames -> speed ``(B,)`` m/s.

    * ``"S"``: both frames stacked (6 channels, +1 with depth) through FlowNetS's encoder.
    * ``"C"``: FlowNetC's siamese conv1-conv3 on each frame, the correlation of the conv3
      maps and the redirect, then conv3_1 to conv6_1; the inverse depth (resized to 1/8)
      joins the correlation as an extra channel.
    * ``"CSS"``: FlowNet2-CSS's idea: a FlowNetC predicts flow, a FlowNetS refines it
      (residual), and a third FlowNetS encoder reads the 12-channel stacked input (frames,
      warped frame 2, flow, brightness error; +1 with depth). :meth:`load_flow_stage` copies
      a flow-trained FlowNetC into the first stage and freezes it.

    The head averages conv6_1 to a ``1 x 2`` grid (left and right half) and applies fully
    connected layers of 64 units. ``forward(image1, image2, inverse_depth=None)``:
    images ``(B, 3, H, W)`` in [0, 1], ``inverse_depth (B, 1, H, W)`` in 1/m (0 on the sky).
    """

    def __init__(self, encoder: str = "S", depth: bool = False, width: float = 0.25,
                 max_displacement: int = 4, initial_speed: float = 0.0):
        super().__init__()
        if encoder not in ENCODERS:
            raise ValueError(f"FlowSpeedNet encoder must be one of {ENCODERS}, got {encoder!r}")
        self.encoder, self.depth, self.width = encoder, depth, width
        extra = 1 if depth else 0
        if encoder == "C":
            self.lower = lower_encoder(3, width)
            redirect = scaled_channels(32, width)
            self.redirect = conv(scaled_channels(256, width), redirect, kernel=1)
            self.max_displacement = max_displacement
            displacements = (2 * max_displacement + 1) ** 2
            self.upper = upper_encoder(redirect + displacements + extra, width)
        else:
            if encoder == "CSS":
                self.flownetc = FlowNetC(width, max_displacement, stride=1)
                self.flownets = FlowNetS(width, in_channels=12)
            self.lower = lower_encoder((12 if encoder == "CSS" else 6) + extra, width)
            self.upper = upper_encoder(scaled_channels(256, width), width)
        self.head = _regression_head(2 * scaled_channels(1024, width), [64], initial_speed)

    def load_flow_stage(self, flow_net: FlowNetC) -> None:
        """Use a trained FlowNetC as the CSS stack's first stage, frozen."""
        if self.encoder != "CSS":
            raise ValueError(f"only the CSS encoder has a flow stage, this one is {self.encoder!r}")
        self.flownetc.load_state_dict(flow_net.state_dict())
        self.flownetc.requires_grad_(False)

    def _stacked_flow_input(self, image1: torch.Tensor, image2: torch.Tensor) -> torch.Tensor:
        """FlowNetC's flow, refined by the FlowNetS (residual), as the 12-channel input.

        The flow nets need sizes that are multiples of 64: the frames are padded (replicating
        the border) for them and the flow is cropped back.
        """
        height, width = image1.shape[-2:]
        pad = (0, -width % MULTIPLE, 0, -height % MULTIPLE)
        padded1, padded2 = (F.pad(image, pad, mode="replicate") for image in (image1, image2))
        flow = upsample_prediction(self.flownetc.predict(padded1, padded2)[0])
        refined = self.flownets.predict(stacked_input(padded1, padded2, flow))
        flow = flow + upsample_prediction(refined[0])
        return stacked_input(image1, image2, flow[..., :height, :width])

    def forward(self, image1: torch.Tensor, image2: torch.Tensor,
                inverse_depth: torch.Tensor | None = None) -> torch.Tensor:
        if image1.dim() != 4 or image1.shape[1] != 3 or image1.shape != image2.shape:
            raise ValueError(f"FlowSpeedNet expects two (B, 3, H, W) batches, got "
                             f"{tuple(image1.shape)} and {tuple(image2.shape)}")
        if self.depth and inverse_depth is None:
            raise ValueError("this FlowSpeedNet was built with depth=True and needs inverse_depth")
        image1, image2 = normalize_pair(image1, image2)
        depth = None if not self.depth else inverse_depth * INVERSE_DEPTH_UNIT
        if self.encoder == "C":
            conv2a = self.lower["conv2"](self.lower["conv1"](image1))
            conv3a = self.lower["conv3"](conv2a)
            conv3b = self.lower["conv3"](self.lower["conv2"](self.lower["conv1"](image2)))
            volume = F.leaky_relu(correlation(conv3a, conv3b, self.max_displacement, 1), 0.1)
            parts = [self.redirect(conv3a), volume]
            if depth is not None:
                parts.append(F.interpolate(depth, size=conv3a.shape[-2:], mode="area"))
            features = run_upper_encoder(self.upper, torch.cat(parts, dim=1), conv2a)
        else:
            inputs = (self._stacked_flow_input(image1, image2) if self.encoder == "CSS"
                      else torch.cat([image1, image2], dim=1))
            if depth is not None:
                inputs = torch.cat([inputs, depth], dim=1)
            conv2 = self.lower["conv2"](self.lower["conv1"](inputs))
            features = run_upper_encoder(self.upper, self.lower["conv3"](conv2), conv2)
        pooled = F.adaptive_avg_pool2d(features[-1], (1, 2)).flatten(1)
        return self.head(pooled)[:, 0]
