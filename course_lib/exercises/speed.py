"""Notebook 06's exercises: the forward motion from one pixel's radial flow, and the time from
each validation item to the nearest training item."""

from __future__ import annotations

import numpy as np

from course_lib.exercises.core import Case, Exercise
from course_lib.speed import nearest_distance

__all__ = ["EXERCISES"]

NOTEBOOK = "06_speed_estimation"


def draw_radial_flow(rng: np.random.Generator, hidden: bool) -> Case:
    """Pixels ``r`` px from the focus of expansion, depths ``Z`` and a forward motion ``T``;
    the radial flow is ``w = r T / (Z - T)``, so the answer is ``T = Z w / (r + w)``."""
    if hidden:
        r, depth = rng.uniform(5, 80, size=9), rng.uniform(4, 40, size=9)
        motion = rng.uniform(0.2, 1.5, size=9)
        flow_r = r * motion / (depth - motion)
    else:
        r, flow_r, depth = np.array([20.0, 35.0, 50.0]), np.array([2.0, 1.0, 6.0]), \
            np.array([8.0, 20.0, 5.0])
    return Case((r, flow_r, depth), depth * flow_r / (r + flow_r))


def draw_split(rng: np.random.Generator, hidden: bool) -> Case:
    """Sorted training and validation items of one drive (blocks of frames) and its frame rate."""
    count = int(rng.integers(150, 400)) if hidden else 200
    fps = 15.0 if hidden else 20.0
    blocks = rng.permutation(count // 10)
    train_blocks = np.sort(blocks[: int(0.7 * len(blocks))])
    is_train = np.isin(np.arange(count) // 10, train_blocks)
    train_idx, val_idx = np.flatnonzero(is_train), np.flatnonzero(~is_train)
    return Case((train_idx, val_idx, fps), nearest_distance(train_idx, val_idx) / fps)


EXERCISES = [
    Exercise("forward motion T", NOTEBOOK, draw_radial_flow),
    Exercise("seconds to training", NOTEBOOK, draw_split),
]
