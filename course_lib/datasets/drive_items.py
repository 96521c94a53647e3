"""The items notebook 06's nets train on, read from a :class:`~course_lib.datasets.DriveData`.

* :class:`SpeedItems`: the speed regressors' inputs, cropped to the drive's rows, with the
  :func:`inverse_depth` of frame 1 as an extra input;
* :class:`DrivePairs`: full frames for the depth and flow nets, mirrored at random and paired
  at several frame steps, the flow of two steps being the :func:`chained_flow`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from torch.utils.data import Dataset

from course_lib.datasets.drive import DriveData
from course_lib.geometry import backward_warp

__all__ = ["inverse_depth", "SpeedItems", "chained_flow", "DrivePairs"]


def inverse_depth(depth: torch.Tensor) -> torch.Tensor:
    """``1 / Z`` in 1/m, 0 on the sky (``Z = inf``); ``(N, H, W) -> (N, 1, H, W)``."""
    return torch.where(torch.isfinite(depth), 1.0 / depth, torch.zeros_like(depth))[:, None]


class SpeedItems(Dataset):
    """Items ``indices`` of a :class:`DriveData` as dicts of the regressors' inputs (cropped):
    ``image1, image2, flow`` (Farneback), ``speed`` and, with ``depth_key``, ``inverse_depth``
    from ``data.depth`` (``"true"``) or ``data.extra["predicted_depth"]`` (``"predicted"``)."""

    def __init__(self, data: DriveData, indices, depth_key: str | None = None):
        self.data, self.indices, self.depth_key = data, np.asarray(indices), depth_key
        if depth_key is not None:
            depth = data.depth if depth_key == "true" else data.extra["predicted_depth"]
            self.inverse_depth = data.crop(inverse_depth(depth))

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, position: int) -> dict:
        i, data = int(self.indices[position]), self.data
        item = {"image1": data.crop(data.image1[i]), "image2": data.crop(data.image2[i]),
                "flow": data.crop(data.farneback[i]), "speed": data.speed[i]}
        if self.depth_key is not None:
            item["inverse_depth"] = self.inverse_depth[i]
        return item


def chained_flow(flow_01: torch.Tensor, flow_12: torch.Tensor, valid_01: torch.Tensor,
                 valid_12: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The flow from frame 0 to frame 2 of two consecutive flows ``(2, H, W)`` px:

    .. math:: w_{02}(x) = w_{01}(x) + w_{12}(x + w_{01}(x)),

    ``w_12`` sampled bilinearly where ``w_01`` lands. Valid where ``valid_01``, the landing
    point is inside frame 1 and ``valid_12`` holds there (all four neighbours' weight).
    """
    landed, inside = backward_warp(flow_12, flow_01)
    still_valid, _ = backward_warp(valid_12[None].float(), flow_01)
    return flow_01 + landed, valid_01 & inside & (still_valid[0] > 0.999)


class DrivePairs(Dataset):
    """Full frames of a :class:`DriveData` for the depth and flow nets.

    With ``mirror`` (e.g. :func:`course_lib.transforms.hflip`: ``u -> -u``), each item is
    mirrored with probability 1/2. With ``steps`` (``"image1", "image2", "flow", "valid"``
    items of consecutive ``indices``), frame ``k`` is paired with frame ``k + s``, ``s`` drawn
    from ``steps``: ``s = 0`` gives the frame twice and zero flow (a stop), ``s = 2`` the next
    pair's second frame and the :func:`chained_flow` (the same road at twice the speed). Every
    place of the drive is then seen at several speeds, so that its look does not tell its flow
    and the net must match the two frames. Draws come from torch's global generator.
    """

    def __init__(self, data: DriveData, indices, keys, mirror: Callable | None = None,
                 steps=(1,)):
        if not steps or not set(steps) <= {0, 1, 2}:
            raise ValueError(f"DrivePairs expects frame steps among 0, 1 and 2, got {steps}")
        self.data, self.indices, self.keys, self.mirror = data, np.asarray(indices), keys, mirror
        self.steps = tuple(steps)

    def __len__(self) -> int:
        return len(self.indices)

    def _item(self, position: int) -> dict:
        i = int(self.indices[position])
        return {key: getattr(self.data, key)[i] for key in self.keys}

    def _stepped(self, position: int, step: int) -> dict:
        i, data = int(self.indices[position]), self.data
        if step == 0:
            return {"image1": data.image1[i], "image2": data.image1[i],
                    "flow": torch.zeros_like(data.flow[i]),
                    "valid": torch.ones_like(data.valid[i])}
        flow, valid = chained_flow(data.flow[i], data.flow[i + 1], data.valid[i],
                                   data.valid[i + 1])
        return {"image1": data.image1[i], "image2": data.image2[i + 1], "flow": flow,
                "valid": valid}

    def _has_next(self, position: int) -> bool:
        """Whether the next item of ``indices`` is the next pair of the drive."""
        return (position + 1 < len(self)
                and self.indices[position + 1] == self.indices[position] + 1)

    def __getitem__(self, position: int) -> dict:
        step = (self.steps[0] if len(self.steps) == 1
                else self.steps[int(torch.randint(len(self.steps), ()))])
        if step == 2 and not self._has_next(position):
            step = 1  # the last pair has no next one to chain
        item = self._item(position) if step == 1 else self._stepped(position, step)
        return self.mirror(item) if self.mirror is not None and torch.rand(()) < 0.5 else item

    def describe(self) -> dict:
        """What keys the checkpoint cache (``course_lib.fingerprint``): the items, the mirroring,
        the steps and three items as stored, not as drawn (a random draw would change the key)."""
        probes = sorted({0, len(self) // 2, len(self) - 1})
        return {"keys": list(self.keys), "indices": self.indices, "mirror": self.mirror,
                "steps": self.steps, "probes": [self._item(position) for position in probes]}
