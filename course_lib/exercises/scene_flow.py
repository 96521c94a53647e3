"""Notebook 07's exercises: the 3D motion from KITTI's four maps, the SF outlier rate of one
sample, and KITTI's ``d2`` read from a disparity map at ``t + 1``."""

from __future__ import annotations

import numpy as np
import torch

from course_lib.exercises.core import Case, Exercise
from course_lib.geometry import backward_warp, sceneflow_to_3d
from course_lib.metrics import kitti_sceneflow_errors

__all__ = ["EXERCISES"]

NOTEBOOK = "07_scene_flow"


def _size(hidden: bool) -> tuple[int, int]:
    return (14, 19) if hidden else (10, 12)


def _tensor(array: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(array)).float()


def draw_four_maps(rng: np.random.Generator, hidden: bool) -> Case:
    """Flow (px), two positive disparities (px) and a camera; the answer is ``P2 - P1``."""
    size = _size(hidden)
    flow = _tensor(rng.uniform(-6, 6, size=(2, *size)))
    disp1 = _tensor(rng.uniform(5, 40, size=size))
    disp2 = disp1 + _tensor(rng.uniform(-3, 3, size=size))
    fx, fy = (520.0, 515.0) if hidden else (120.0, 118.0)
    cx, cy, baseline = size[1] / 2 - 0.3, size[0] / 2 + 0.2, 0.54 if hidden else 0.3
    camera = {"fx": fx, "fy": fy, "cx": cx, "cy": cy}
    points1, points2 = sceneflow_to_3d(flow, disp1, disp2, camera, baseline)
    return Case((flow, disp1, disp2, fx, fy, cx, cy, baseline), points2 - points1)


def draw_estimate(rng: np.random.Generator, hidden: bool) -> Case:
    """A ground truth with large flows and disparities, and an estimate with outliers in each
    map at other pixels, errors below 5 % of large truths (not outliers: KITTI requires 3 px
    *and* 5 %) and outliers on pixels without ground truth (they do not count)."""
    size = _size(hidden)
    flow = rng.uniform(-100, 100, size=(2, *size))
    disp1 = rng.uniform(10, 120, size=size)
    target = {"flow": flow, "disp1": disp1, "disp2": disp1 + rng.uniform(-5, 5, size=size),
              "valid": rng.random(size) > 0.15, "obj_map": rng.integers(0, 3, size=size)}
    pred = {key: target[key] + rng.normal(0, 0.3, size=target[key].shape)
            for key in ("flow", "disp1", "disp2")}
    which = rng.integers(0, 6, size=size)  # which error each pixel gets
    pred["flow"][0][which == 0] += 8.0
    pred["disp1"][which == 1] += 6.0
    pred["disp2"][which == 2] -= 6.0
    pred["disp1"][which == 3] *= 1.04  # 3 px or more, but under 5 %: no outlier when disp1 > 75
    pred = {key: _tensor(value) for key, value in pred.items()}
    target = {key: torch.from_numpy(value) if value.dtype != np.float64 else _tensor(value)
              for key, value in target.items()}
    return Case((pred, target), kitti_sceneflow_errors(pred, target)["SF"]["all"])


def draw_disparity_at_t2(rng: np.random.Generator, hidden: bool) -> Case:
    """A disparity map of the left image at ``t + 1`` and a flow, part of it leaving the frame."""
    size = _size(hidden)
    disp_t2 = _tensor(rng.uniform(5, 40, size=size))
    flow = _tensor(rng.uniform(-4, 4, size=(2, *size)))
    warped, _ = backward_warp(disp_t2[None], flow)
    return Case((disp_t2, flow), warped[0])


EXERCISES = [
    Exercise("scene_motion", NOTEBOOK, draw_four_maps),
    Exercise("sf_outlier_rate", NOTEBOOK, draw_estimate),
    Exercise("disparity_at_reference", NOTEBOOK, draw_disparity_at_t2),
]
