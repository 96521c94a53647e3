"""What a detector can and cannot find: anchor coverage, and the outcome of every object.

:func:`anchor_coverage` measures which objects a set of anchors can match at all (an object no
anchor overlaps well only gets a "low-quality" match in the RPN); :func:`object_outcomes` says
for every held-out object whether it was found, with its size, visibility and overlap with its
neighbours: the failure cases of notebook 09.
"""

from __future__ import annotations

import numpy as np
import torch

from course_lib.detection.anchors import grid_anchors
from course_lib.detection.boxes import box_iou

__all__ = ["anchor_coverage", "object_outcomes"]


def anchor_coverage(dataset, feature_size: tuple[int, int], stride: int, sizes, aspect_ratios,
                    threshold: float = 0.5, num_images: int | None = None) -> dict:
    """Per class: the fraction of objects whose best anchor has IoU >= ``threshold``.

    An object no anchor overlaps well only gets a "low-quality" match in the RPN, so its
    proposals must come from a large regression. Returns ``{class_name: fraction}`` and the
    best IoU of every object (``"best_iou"``, with its ``"labels"``).
    """
    anchors = grid_anchors(feature_size, stride, sizes, aspect_ratios)
    best, labels = [], []
    for index in range(len(dataset) if num_images is None else num_images):
        sample = dataset[index]
        if len(sample["boxes"]):
            best.append(box_iou(sample["boxes"], anchors).max(dim=1).values)
            labels.append(sample["labels"])
    best, labels = torch.cat(best).numpy(), torch.cat(labels).numpy()
    coverage = {name: float(np.mean(best[labels == k + 1] >= threshold))
                for k, name in enumerate(dataset.classes) if np.any(labels == k + 1)}
    return {**coverage, "best_iou": best, "labels": labels}


def object_outcomes(detections: list[dict], targets: list[dict], score_threshold: float = 0.5,
                    iou_threshold: float = 0.5) -> dict:
    """Per ground-truth object (all images, in order): found or not, and what might explain it.

    An object is *found* when some detection of its class scores at least ``score_threshold``
    and overlaps it with IoU >= ``iou_threshold``. Returns arrays ``found``, ``image`` (its
    index), ``labels``, ``size`` (square root of the box area, pixels), ``visible`` (unoccluded
    fraction, 1 if the targets lack it) and ``neighbour_iou`` (largest IoU with another object
    of the same image).
    """
    names = ("found", "image", "labels", "size", "visible", "neighbour_iou")
    columns = {name: [] for name in names}
    for index, (detection, target) in enumerate(zip(detections, targets)):
        boxes, labels = target["boxes"], target["labels"]
        if len(boxes) == 0:
            continue
        keep = detection["scores"] >= score_threshold
        overlaps = box_iou(boxes, detection["boxes"][keep])
        same_class = labels[:, None] == detection["labels"][keep][None, :]
        columns["found"].append(((overlaps >= iou_threshold) & same_class).any(dim=1).numpy())
        columns["image"].append(np.full(len(boxes), index))
        columns["labels"].append(labels.numpy())
        columns["size"].append(torch.sqrt((boxes[:, 2] - boxes[:, 0])
                                          * (boxes[:, 3] - boxes[:, 1])).numpy())
        columns["visible"].append(target.get("visible", torch.ones(len(boxes))).numpy())
        neighbours = box_iou(boxes, boxes).fill_diagonal_(0)
        columns["neighbour_iou"].append(neighbours.max(dim=1).values.numpy())
    return {name: np.concatenate(values) for name, values in columns.items()}
