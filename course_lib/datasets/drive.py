"""A drive rendered once and kept in memory: every item's frames, labels and classical flows.

Notebook 06 measures speed on one drive many times over (a dozen regressors, the geometric
estimator with every flow and depth), so the drive is rendered once into a :class:`DriveData`:
:func:`prepare_drive` from a ``DrivingSequence``, :func:`prepare_video` from a real video
(``CommaSpeed``); :func:`render_drive` renders a ``DrivingSequence`` that follows a speed log.
The classical flows come from functions the caller passes (``farneback`` and ``dis`` of
:mod:`course_lib.classical`): a dataset computes no method itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import torch
import torch.nn.functional as F

from course_lib.datasets.base import capped_count
from course_lib.datasets.scenes3d import DrivingSequence
from course_lib.synthetic.scenes import smooth_speed_log

__all__ = ["DriveData", "ESTIMATED_FLOWS", "prepare_drive", "render_drive", "prepare_video"]

ESTIMATED_FLOWS = ("farneback", "dis")
"""The fields of :class:`DriveData` that hold a classical flow (the ``flow_methods``' names)."""


@dataclass
class DriveData:
    """One rendered drive, item-aligned tensors on the CPU.

    ``image1, image2 (N, 3, H, W)``; ``flow, farneback, dis (N, 2, H, W)`` pixels; ``depth
    (N, H, W)`` metres (``inf`` on the sky); ``valid, hood (N, H, W)`` bool; ``speed (N,)`` m/s;
    ``rows = (top, bottom)``: the rows the regressors see (the paper's crop of sky and hood);
    ``camera`` and ``fps`` of the drive. ``extra`` holds later additions (predicted depth, a
    FlowNet's flow) under their names.
    """

    image1: torch.Tensor
    image2: torch.Tensor
    flow: torch.Tensor
    farneback: torch.Tensor
    dis: torch.Tensor
    depth: torch.Tensor
    valid: torch.Tensor
    hood: torch.Tensor
    speed: torch.Tensor
    rows: tuple[int, int]
    camera: object
    fps: float
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.speed)

    def crop(self, values: torch.Tensor) -> torch.Tensor:
        """The regressors' rows of per-pixel ``values (N, ..., H, W)``."""
        return values[..., self.rows[0]: self.rows[1], :]


def _check_flow_methods(flow_methods: dict) -> None:
    if sorted(flow_methods) != sorted(ESTIMATED_FLOWS):
        raise ValueError(f"a DriveData needs the flow methods {ESTIMATED_FLOWS}, got "
                         f"{tuple(flow_methods)}")


def prepare_drive(dataset, rows: tuple[int, int], flow_methods: dict[str, Callable],
                  progress=None) -> DriveData:
    """Render every item of a ``DrivingSequence`` once, with the flow of each ``flow_methods``
    entry (:data:`ESTIMATED_FLOWS` -> ``method(image1, image2) -> (2, H, W)`` pixels).

    ``dataset`` must be built with ``occluder=True`` (items carry ``hood``). ``progress``:
    optional wrapper of the item range (e.g. ``tqdm``).
    """
    _check_flow_methods(flow_methods)
    items = range(len(dataset)) if progress is None else progress(range(len(dataset)))
    labels = ("image1", "image2", "flow", "depth", "valid", "hood", "speed")
    parts = {key: [] for key in labels + ESTIMATED_FLOWS}
    for index in items:
        sample = dataset[index]
        for key in labels:
            parts[key].append(sample[key])
        for key, method in flow_methods.items():
            parts[key].append(method(sample["image1"], sample["image2"]))
    stacked = {key: torch.stack(values) for key, values in parts.items()}
    return DriveData(**stacked, rows=tuple(rows), camera=dataset.camera, fps=dataset.fps)


def render_drive(num_frames: int, size: tuple[int, int], seed: int, knots, scenery: str,
                 rows: tuple[int, int], flow_methods: dict[str, Callable],
                 progress=None) -> tuple[DrivingSequence, DriveData]:
    """A ``DrivingSequence`` (road ``seed``, with the hood, at 20 fps) that follows the speed log
    ``knots`` (:func:`~course_lib.synthetic.scenes.smooth_speed_log`: ``(time s, speed m/s)``
    joined by cosine ramps), and its :class:`DriveData` (:func:`prepare_drive`)."""
    sequence = DrivingSequence(num_frames, size, seed=seed, occluder=True,
                               frame_speeds=smooth_speed_log(knots, num_frames, fps=20.0),
                               scenery=scenery)
    return sequence, prepare_drive(sequence, rows, flow_methods, progress)


def prepare_video(dataset, size: tuple[int, int], rows: tuple[int, int], count: int,
                  flow_methods: dict[str, Callable]) -> DriveData:
    """The first ``count`` items of a real video dataset (``image1, image2, speed``, e.g.
    ``CommaSpeed``; all of them, with a warning, if it holds fewer) resized to ``size``, with
    the flow of each ``flow_methods`` entry (as :func:`prepare_drive`). It has no true flow or
    depth: ``flow`` is zero, ``depth`` is ``inf`` and ``valid`` False, so that only the
    regressors without depth use it."""
    _check_flow_methods(flow_methods)
    parts = {key: [] for key in ("image1", "image2", *ESTIMATED_FLOWS, "speed")}
    for index in range(capped_count(count, len(dataset), f"{type(dataset).__name__} frame pairs")):
        sample = dataset[index]
        pair = [F.interpolate(sample[key][None], size=size, mode="bilinear", antialias=True,
                              align_corners=False)[0] for key in ("image1", "image2")]
        parts["image1"].append(pair[0])
        parts["image2"].append(pair[1])
        for key, method in flow_methods.items():
            parts[key].append(method(*pair))
        parts["speed"].append(sample["speed"])
    stacked = {key: torch.stack(values) for key, values in parts.items()}
    n = len(stacked["speed"])
    return DriveData(**stacked, flow=torch.zeros(n, 2, *size),
                     depth=torch.full((n, *size), torch.inf),
                     valid=torch.zeros(n, *size, dtype=torch.bool),
                     hood=torch.zeros(n, *size, dtype=torch.bool), rows=tuple(rows), camera=None,
                     fps=20.0)
