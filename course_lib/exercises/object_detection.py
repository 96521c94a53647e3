"""Notebook 09's exercises: IoU of two sets of boxes, and greedy non-maximum suppression."""

from __future__ import annotations

import numpy as np
import torch

from course_lib.detection import box_iou, nms
from course_lib.exercises.core import Case, Exercise

__all__ = ["EXERCISES"]

NOTEBOOK = "09_object_detection"


def random_boxes(rng: np.random.Generator, count: int, centres=None) -> torch.Tensor:
    """``(count, 4)`` xyxy boxes of 4-30 px sides in a 64 x 64 image (around ``centres``)."""
    if centres is None:
        centres = rng.uniform(8, 56, size=(count, 2))
    sides = rng.uniform(4, 30, size=(count, 2))
    return torch.from_numpy(np.concatenate([centres - sides / 2, centres + sides / 2], axis=1))


def draw_box_sets(rng: np.random.Generator, hidden: bool) -> Case:
    boxes1, boxes2 = random_boxes(rng, 7 if hidden else 5), random_boxes(rng, 11 if hidden else 9)
    boxes2[0] = boxes1[0]  # one identical pair (IoU 1) and one far away (IoU 0)
    boxes2[1] = torch.tensor([100.0, 100.0, 110.0, 120.0], dtype=boxes2.dtype)
    return Case((boxes1, boxes2), box_iou(boxes1, boxes2))


def draw_scored_boxes(rng: np.random.Generator, hidden: bool) -> Case:
    """Clusters of overlapping boxes with scores, some of them tied, and the IoU threshold."""
    clusters = rng.uniform(10, 54, size=(4 if hidden else 3, 2))
    centres = clusters[rng.integers(len(clusters), size=16)] + rng.normal(0, 3, size=(16, 2))
    boxes = random_boxes(rng, 16, centres)
    scores = torch.from_numpy(np.round(rng.uniform(0.1, 1.0, size=16), 1))  # ties
    threshold = 0.3 if hidden else 0.5
    return Case((boxes, scores, threshold), nms(boxes, scores, threshold))


EXERCISES = [
    Exercise("my_box_iou", NOTEBOOK, draw_box_sets),
    Exercise("my_nms", NOTEBOOK, draw_scored_boxes),
]
