"""Notebook 05's exercises: the SAD cost volume, the motorcycle's depth from its disparity,
and the bad-2 rate with the holes counted as bad."""

from __future__ import annotations

import numpy as np
import torch

from course_lib.classical import stereo_cost_volume
from course_lib.datasets import MiddleburyMotorcycle
from course_lib.exercises.core import Case, Exercise
from course_lib.geometry import disparity_to_depth
from course_lib.metrics import bad_pixel_rate

__all__ = ["EXERCISES"]

NOTEBOOK = "05_stereo_dispnet"


def infinity_as_minus_one(values) -> np.ndarray:
    """``inf`` (no cost, no depth) as ``-1``, so that a relative error can compare the maps."""
    array = values.detach().numpy() if isinstance(values, torch.Tensor) else np.asarray(values)
    array = array.astype(np.float64)
    return np.where(np.isinf(array), -1.0, array)


def draw_grey_pair(rng: np.random.Generator, hidden: bool) -> Case:
    """A random grey left image and its right view, shifted by 3 px, with noise."""
    height, width = (int(rng.integers(14, 30)), int(rng.integers(20, 40))) if hidden else (20, 30)
    max_disparity, block_size = (int(rng.integers(3, 9)), 3) if hidden else (6, 5)
    left = rng.random((height, width)).astype(np.float32)
    right = np.roll(left, -3, axis=1) + 0.05 * rng.normal(size=left.shape).astype(np.float32)
    arguments = (left, right.astype(np.float32), max_disparity, block_size)
    return Case(arguments, stereo_cost_volume(left, arguments[1], max_disparity,
                                              block_size=block_size))


def draw_disparity(rng: np.random.Generator, hidden: bool) -> Case:
    """A disparity map like the motorcycle's (20-70 px, holes) and its calibration; the hidden
    case takes another camera."""
    size = (12, 18) if hidden else (10, 16)
    disparity = torch.from_numpy(rng.uniform(20.0, 70.0, size=size))
    valid = torch.from_numpy(rng.random(size) > 0.2)
    calibration = ((700.0, 0.12, 12.5) if hidden else
                   (MiddleburyMotorcycle.FOCAL_PX, MiddleburyMotorcycle.BASELINE_M,
                    MiddleburyMotorcycle.DOFFS_PX))
    focal, baseline, doffs = calibration
    depth = disparity_to_depth(disparity + doffs, focal, baseline)
    expected = torch.where(valid, depth, torch.full_like(depth, float("inf")))
    return Case((disparity, valid, *calibration), expected)


def draw_errors_with_holes(rng: np.random.Generator, hidden: bool) -> Case:
    """Disparity errors (px), a few of them exactly at the threshold, the ground truth's mask and
    the method's estimates (the rest are holes)."""
    size = (16, 24) if hidden else (12, 20)
    error = torch.from_numpy(np.abs(rng.normal(0.0, 2.5, size=size)))
    error[rng.random(size) < 0.1] = 2.0  # exactly the threshold: not bad (> 2 px is bad)
    valid = torch.from_numpy(rng.random(size) > 0.2)
    has_estimate = torch.from_numpy(rng.random(size) > 0.3)
    expected = bad_pixel_rate(error, torch.zeros_like(error), valid, 2.0, pred_valid=has_estimate)
    return Case((error, valid, has_estimate), expected)


EXERCISES = [
    Exercise("SAD cost volume", NOTEBOOK, draw_grey_pair, comparable=infinity_as_minus_one),
    Exercise("motorcycle depth", NOTEBOOK, draw_disparity, comparable=infinity_as_minus_one),
    Exercise("bad-2 with holes", NOTEBOOK, draw_errors_with_holes),
]
