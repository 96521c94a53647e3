"""The speed regressors of notebook 06 by name, and the input each one reads.

:data:`SPEED_REGRESSORS` names each regressor and what it reads: the NVIDIA net
(:class:`~course_lib.models.speed.NvidiaSpeedNet`) on the speed paper's HSV picture of the flow
(:func:`hsv_flow_picture`), on the raw flow (both drawn by :func:`nvidia_input`) or on frame 1
alone (a probe that sees no motion); a FlowNet encoder
(:class:`~course_lib.models.speed.FlowSpeedNet`) on both frames. :func:`build_speed_regressor`
builds one, :func:`speed_regressor_output` runs it on a batch of the regressors' items
(``course_lib.datasets.SpeedItems``: cropped ``image1``, ``image2``, Farneback ``flow``, and
``inverse_depth`` for a regressor built with depth), :func:`predict_speeds` on a whole set.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import DataLoader

from course_lib.conventions import NVIDIA_INPUT_SIZE
from course_lib.models.registry import build
from course_lib.models.speed import INVERSE_DEPTH_UNIT

__all__ = ["SPEED_REGRESSORS", "NVIDIA_FLOW_SCALE", "hsv_flow_picture", "nvidia_input",
           "build_speed_regressor", "speed_regressor_output", "speed_regressor_loss",
           "predict_speeds"]

SPEED_REGRESSORS = {
    "NVIDIA (HSV picture)": ("NVIDIA", "hsv"), "NVIDIA (raw flow)": ("NVIDIA", "raw"),
    "NVIDIA (one frame)": ("NVIDIA", "frame"), "FlowNetS": ("FlowSpeedNet", "S"),
    "FlowNetC": ("FlowSpeedNet", "C"), "FlowNet2-CSS": ("FlowSpeedNet", "CSS"),
}
"""Name -> (model of :data:`course_lib.models.MODELS`, what it reads): the NVIDIA net on the
``"hsv"`` picture or the ``"raw"`` flow (:func:`nvidia_input`) or on the ``"frame"`` 1, a
FlowSpeedNet with the encoder ``"S"``, ``"C"`` or ``"CSS"`` on both frames."""

NVIDIA_FLOW_SCALE = 4.0  # pixels: :func:`nvidia_input`'s raw flow is the flow / 4 px
_NVIDIA_CHANNELS = {"hsv": 3, "raw": 2, "frame": 3}


def hsv_flow_picture(flow: torch.Tensor) -> torch.Tensor:
    """The SpeedChallenge community's picture of a flow (the speed paper's text does not describe
    its flow input): hue = direction, saturation 1, value = magnitude min-max normalised per
    picture, converted to RGB in ``[0, 1]``.

    ``flow (B, 2, H, W)`` pixels -> ``(B, 3, H, W)``. Because of the per-picture normalisation,
    ``hsv_flow_picture(k * flow) == hsv_flow_picture(flow)`` for every ``k > 0``: the picture has
    lost the flow's scale, the very quantity that measures speed.
    """
    flow = flow[None] if flow.dim() == 3 else flow
    if flow.dim() != 4 or flow.shape[1] != 2:
        raise ValueError(f"hsv_flow_picture expects flow (B, 2, H, W) or (2, H, W) in pixels, "
                         f"got {tuple(flow.shape)}")
    flow = flow.float()
    hue = torch.remainder(torch.atan2(flow[:, 1], flow[:, 0]), 2 * math.pi) / (math.pi / 3)
    magnitude = torch.linalg.vector_norm(flow, dim=1)
    low = magnitude.flatten(1).min(1).values.view(-1, 1, 1)
    high = magnitude.flatten(1).max(1).values.view(-1, 1, 1)
    value = (magnitude - low) / (high - low).clamp_min(1e-12)
    # HSV -> RGB with S = 1: channel n is V (1 - clip(min(k, 4 - k), 0, 1)), k = (n + H') mod 6
    channels = []
    for n in (5, 3, 1):
        k = torch.remainder(n + hue, 6)
        channels.append(value * (1 - torch.clamp(torch.minimum(k, 4 - k), 0, 1)))
    return torch.stack(channels, dim=1)


def nvidia_input(flow: torch.Tensor, picture: str, inverse_depth: torch.Tensor | None = None,
                 size: tuple[int, int] = NVIDIA_INPUT_SIZE) -> torch.Tensor:
    """The NVIDIA net's ``(B, C, H', W')`` input (``size = (H', W')``) from cropped flow
    ``(B, 2, h, w)`` pixels.

    The flow is resized with its vectors scaled, ``u' = u W'/w`` and ``v' = v H'/h``, then drawn
    as the HSV picture (``picture="hsv"``, 3 channels, :func:`hsv_flow_picture`) or kept as the raw
    flow over :data:`NVIDIA_FLOW_SCALE` (``"raw"``, 2 channels). The inverse depth
    ``(B, 1, h, w)`` in 1/m, if given, joins as the channel ``INVERSE_DEPTH_UNIT / Z``.
    """
    scale = torch.tensor([size[1] / flow.shape[-1], size[0] / flow.shape[-2]]).view(1, 2, 1, 1)
    resized = F.interpolate(flow, size=size, mode="bilinear", align_corners=False) * scale
    channels = [hsv_flow_picture(resized) if picture == "hsv" else resized / NVIDIA_FLOW_SCALE]
    if inverse_depth is not None:
        channels.append(INVERSE_DEPTH_UNIT * F.interpolate(inverse_depth, size=size, mode="area"))
    return torch.cat(channels, dim=1)


def build_speed_regressor(name: str, depth: bool = False, initial_speed: float = 0.0,
                          width: float = 0.125, max_displacement: int = 4) -> nn.Module:
    """The regressor ``name`` of :data:`SPEED_REGRESSORS`, with the inverse depth as an extra
    input (``depth``) and its output bias at ``initial_speed`` m/s. ``width`` multiplies the
    FlowNet encoders' channels (0.125 = 1/8; the NVIDIA net gets ``min(1, 4 width)``),
    ``max_displacement`` is FlowNetC's correlation ``D``."""
    model, reads = SPEED_REGRESSORS[name]
    settings = {
        "NVIDIA": lambda: dict(in_channels=_NVIDIA_CHANNELS[reads] + depth,
                               width=min(1.0, 4 * width)),
        "FlowSpeedNet": lambda: dict(encoder=reads, depth=depth, width=width,
                                     max_displacement=max_displacement),
    }
    return build(model, **settings[model](), initial_speed=initial_speed)


def speed_regressor_output(model: nn.Module, name: str, batch: dict) -> torch.Tensor:
    """``(B,)`` m/s of the regressor ``name`` (:data:`SPEED_REGRESSORS`) on a batch of items."""
    reads = SPEED_REGRESSORS[name][1]
    depth = batch.get("inverse_depth")
    if reads == "frame":
        return model(F.interpolate(batch["image1"], size=NVIDIA_INPUT_SIZE, mode="bilinear",
                                   antialias=True, align_corners=False))
    if reads in ("hsv", "raw"):
        return model(nvidia_input(batch["flow"], reads, depth))
    return model(batch["image1"], batch["image2"], depth)


def speed_regressor_loss(model: nn.Module, batch: dict, name: str) -> torch.Tensor:
    """The regressors' training loss, the mean squared speed error in (m/s)^2,
    ``mean((v_hat - v)^2)``; for ``fit`` as ``functools.partial(speed_regressor_loss,
    name=name)``."""
    return F.mse_loss(speed_regressor_output(model, name, batch), batch["speed"])


@torch.no_grad()
def predict_speeds(model: nn.Module, name: str, items, batch_size: int = 64) -> torch.Tensor:
    """``(len(items),)`` m/s of a trained regressor ``name`` on every item, in eval mode."""
    model.eval()
    return torch.cat([speed_regressor_output(model, name, batch)
                      for batch in DataLoader(items, batch_size=batch_size)])
