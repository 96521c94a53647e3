"""Mean average precision (mAP), the PASCAL VOC way.

For one class, sort all its detections over the whole test set by decreasing score. Each
detection is compared with the ground-truth box of its class in its image that it overlaps
most: it is a *true positive* when that IoU is at least ``iou_threshold`` and the box is not
matched yet, else a *false positive* (so a second detection of a found object counts against
the detector). This is the rule of the VOC devkit's ``VOCevaldet.m``:
``if ovmax>=VOCopts.minoverlap`` then ``if ~gt(i).det(jmax)`` true positive, else false
positive; the devkit's IoU adds 1 to widths and heights, ours does not (torchvision's boxes).
After the ``k`` best detections,

.. math:: \\mathrm{precision}_k = \\frac{TP_k}{k}, \\qquad \\mathrm{recall}_k = \\frac{TP_k}{G},

with ``G`` the number of ground-truth objects of the class. Average precision (AP) is the area
under the precision-recall curve after making precision monotone, ``p(r) = max_{r' >= r} p(r')``:

* ``"all_points"`` (VOC 2010 and later): the exact area, summed where recall changes;
* ``"11_point"`` (VOC 2007): ``(1/11) sum_{t in {0, 0.1, ..., 1}} max_{r >= t} p(r)``;
* ``"101_point"`` (COCO): the same mean at the 101 recalls ``0, 0.01, ..., 1``.

mAP is the mean of AP over the classes that have ground truth. Source: Everingham et al.,
"The PASCAL Visual Object Classes (VOC) Challenge", IJCV 2010, Sec. 4.2.

COCO's headline number, AP@[.5:.95] (:func:`coco_average_precision`), is the mean of the
101-point mAP at the ten IoU thresholds ``0.50, 0.55, ..., 0.95``, with COCO's matching rule: a
detection takes the best-overlapping object *not yet taken* (VOC's takes the best-overlapping
object, and counts a false positive when it is taken). Lin et al., "Microsoft COCO: Common
Objects in Context", ECCV 2014, and the ``cocoeval.py`` of its API (which also ignores "crowd"
boxes and keeps at most 100 detections per image; our data has no crowds, our detectors keep 100).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from course_lib.detection.boxes import box_iou

__all__ = ["METHODS", "MATCHING", "COCO_THRESHOLDS", "DETECTOR_COLUMNS", "DetectorResult",
           "average_precision", "precision_recall", "mean_average_precision",
           "coco_average_precision", "evaluate_detector"]

METHODS = ("all_points", "11_point", "101_point")
MATCHING = ("voc", "coco")
COCO_THRESHOLDS = tuple(np.round(np.arange(0.5, 0.96, 0.05), 2))
_FILE = "course_lib/detection/evaluation.py"


def average_precision(recall: np.ndarray, precision: np.ndarray,
                      method: str = "all_points") -> float:
    """AP from a precision-recall curve (``recall`` ascending, both ``(n,)``)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r} ({_FILE})")
    recall, precision = np.asarray(recall, np.float64), np.asarray(precision, np.float64)
    if method in ("11_point", "101_point"):
        points = 11 if method == "11_point" else 101
        return float(np.mean([precision[recall >= t].max() if np.any(recall >= t) else 0.0
                              for t in np.linspace(0, 1, points)]))
    r = np.concatenate([[0.0], recall, [1.0]])
    p = np.concatenate([[0.0], precision, [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]  # monotone: best precision at this recall or more
    steps = np.where(r[1:] != r[:-1])[0]
    return float(np.sum((r[steps + 1] - r[steps]) * p[steps + 1]))


def precision_recall(detections, targets, label: int, iou_threshold: float = 0.5,
                     matching: str = "voc"):
    """Precision and recall ``(n,)`` after each of the ``n`` detections of class ``label``, and ``G``.

    ``detections[i]``: dict with ``boxes (D, 4)``, ``scores (D,)``, ``labels (D,)`` of image ``i``;
    ``targets[i]``: dict with ``boxes (N, 4)`` and ``labels (N,)``. ``matching``: ``"voc"``
    (the best-overlapping object, a false positive if it is taken) or ``"coco"`` (the
    best-overlapping object not yet taken).
    """
    if matching not in MATCHING:
        raise ValueError(f"matching must be one of {MATCHING}, got {matching!r} ({_FILE})")
    scores, images, boxes = [], [], []
    num_objects = 0
    for i, (det, tgt) in enumerate(zip(detections, targets)):
        pick = det["labels"] == label
        scores.append(det["scores"][pick].double())
        boxes.append(det["boxes"][pick].double())
        images.append(torch.full((int(pick.sum()),), i, dtype=torch.int64))
        num_objects += int((tgt["labels"] == label).sum())
    scores, images, boxes = torch.cat(scores), torch.cat(images), torch.cat(boxes)
    order = torch.sort(scores, descending=True, stable=True).indices
    gt_boxes = [t["boxes"][t["labels"] == label].double() for t in targets]
    taken = [torch.zeros(len(g), dtype=torch.bool) for g in gt_boxes]
    hits = np.zeros(len(order), np.float64)
    for rank, d in enumerate(order.tolist()):
        image = int(images[d])
        if len(gt_boxes[image]) == 0:
            continue
        overlaps = box_iou(boxes[d:d + 1], gt_boxes[image])[0]
        if matching == "coco":
            overlaps = overlaps.masked_fill(taken[image], -1.0)
        best = int(overlaps.argmax())
        if overlaps[best] >= iou_threshold and not taken[image][best]:
            taken[image][best] = True
            hits[rank] = 1.0
    true_positives = np.cumsum(hits)
    precision = true_positives / np.arange(1, len(hits) + 1)
    recall = true_positives / max(num_objects, 1)
    return precision, recall, num_objects


def mean_average_precision(detections, targets, iou_threshold: float = 0.5,
                           method: str = "all_points", num_classes: int | None = None,
                           matching: str = "voc") -> dict:
    """mAP over classes ``1..K`` of detections and targets (lists of dicts, one per image).

    Returns ``{"map": float, "ap": {label: AP}, "curves": {label: (recall, precision)},
    "num_objects": {label: G}}``; a class without ground truth gets AP ``nan`` and is left out
    of the mean.
    """
    if len(detections) != len(targets):
        raise ValueError(f"{len(detections)} detection dicts for {len(targets)} targets; "
                         f"expected one of each per image ({_FILE})")
    for name, items, keys in (("detections", detections, ("boxes", "scores", "labels")),
                              ("targets", targets, ("boxes", "labels"))):
        for item in items:
            missing = [k for k in keys if k not in item]
            if missing:
                raise ValueError(f"each of the {name} must be a dict with {keys}; one lacks "
                                 f"{missing} ({_FILE})")
    if num_classes is None:
        labels = [t["labels"] for t in targets] + [d["labels"] for d in detections]
        present = torch.cat([l.reshape(-1) for l in labels]) if labels else torch.zeros(0)
        num_classes = int(present.max()) if present.numel() else 0
    ap, curves, counts = {}, {}, {}
    for label in range(1, num_classes + 1):
        precision, recall, count = precision_recall(detections, targets, label, iou_threshold,
                                                    matching)
        counts[label], curves[label] = count, (recall, precision)
        ap[label] = average_precision(recall, precision, method) if count else float("nan")
    valid = [v for v in ap.values() if not np.isnan(v)]
    return {"map": float(np.mean(valid)) if valid else float("nan"), "ap": ap,
            "curves": curves, "num_objects": counts}


def coco_average_precision(detections, targets, num_classes: int | None = None) -> float:
    """COCO's AP@[.5:.95]: the 101-point mAP with COCO's matching, averaged over the IoU
    thresholds ``COCO_THRESHOLDS = (0.50, 0.55, ..., 0.95)``."""
    return float(np.mean([mean_average_precision(detections, targets, threshold, "101_point",
                                                 num_classes, matching="coco")["map"]
                          for threshold in COCO_THRESHOLDS]))


@dataclass
class DetectorResult:
    """Held-out results of one detector: detections per image, mAP (VOC all-point and 11-point
    at IoU 0.5) and COCO's AP@[.5:.95]."""

    name: str
    detections: list[dict]
    targets: list[dict]
    ms_per_image: float
    map50: float
    map50_11pt: float
    ap: dict
    coco_ap: float


DETECTOR_COLUMNS = [("name", "model", ""), ("ms_per_image", "ms / image", ".1f"),
                    ("map50", "mAP@0.5", ".3f"), ("map50_11pt", "mAP@0.5 (11-pt)", ".3f"),
                    ("coco_ap", "AP@[.5:.95]", ".3f")]
"""The columns of ``vars(result)`` of :class:`DetectorResult` for
:func:`course_lib.tables.format_table`."""


@torch.no_grad()
def evaluate_detector(name: str, model: torch.nn.Module, test_set,
                      iou_threshold: float = 0.5) -> DetectorResult:
    """Detect on every image of ``test_set`` one at a time (batch 1) and score the detections.

    ``ms_per_image`` is the mean wall-clock time of ``model(image)`` alone (no data loading).
    """
    model.eval()
    device = next(model.parameters()).device
    detections, targets, seconds = [], [], 0.0
    for index in range(len(test_set)):
        sample = test_set[index]
        image = sample["image"][None].to(device)
        started = time.perf_counter()
        output = model(image)[0]
        seconds += time.perf_counter() - started
        detections.append({key: value.cpu() for key, value in output.items()})
        targets.append({key: sample[key] for key in ("boxes", "labels", "visible") if key in sample})
    num_classes = len(test_set.classes)
    scores = mean_average_precision(detections, targets, iou_threshold, num_classes=num_classes)
    eleven = mean_average_precision(detections, targets, iou_threshold, method="11_point",
                                    num_classes=num_classes)
    return DetectorResult(name, detections, targets, 1000 * seconds / len(test_set),
                          scores["map"], eleven["map"], scores["ap"],
                          coco_average_precision(detections, targets, num_classes))
