"""Boxes on images, detections next to ground truth, precision-recall curves, and non-maximum
suppression to explore with a slider."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import torch

from course_lib.detection import batched_nms
from course_lib.viz.images import to_numpy_image

__all__ = ["CLASS_COLOURS", "draw_boxes", "show_detections", "plot_precision_recall", "explore_nms"]

CLASS_COLOURS = ("tab:orange", "tab:cyan", "tab:pink", "tab:olive", "tab:purple", "tab:red")


def draw_boxes(ax, boxes, labels=None, scores=None, class_names=None, colour=None,
               linestyle="-", linewidth: float = 1.5, fontsize: float = 7):
    """Draw xyxy pixel boxes ``(N, 4)`` on ``ax`` (a box's edges are pixel edges, so shift by 0.5).

    Each box gets its class colour (or ``colour``) and, if given, a "name score" caption.
    """
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
    for index, (x1, y1, x2, y2) in enumerate(boxes):
        label = None if labels is None else int(labels[index])
        edge = colour or CLASS_COLOURS[((label or 1) - 1) % len(CLASS_COLOURS)]
        ax.add_patch(plt.Rectangle((x1 - 0.5, y1 - 0.5), x2 - x1, y2 - y1, fill=False,
                                   edgecolor=edge, linestyle=linestyle, linewidth=linewidth))
        caption = []
        if label is not None and class_names is not None:
            caption.append(class_names[label - 1])
        if scores is not None:
            caption.append(f"{float(scores[index]):.2f}")
        if caption:
            ax.text(x1 - 0.5, y1 - 1.5, " ".join(caption), color=edge, fontsize=fontsize,
                    va="bottom", clip_on=True)


def show_detections(images, detections, targets, class_names, score_threshold: float = 0.5,
                    titles=None, columns: int = 4, size: float = 2.6):
    """Images with ground truth (white, dashed) and detections scoring above the threshold."""
    rows = int(np.ceil(len(images) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(size * columns, size * rows + 0.4),
                             squeeze=False)
    for index, axis in enumerate(axes.flat):
        axis.axis("off")
        if index >= len(images):
            continue
        axis.imshow(to_numpy_image(images[index]))
        draw_boxes(axis, targets[index]["boxes"], colour="white", linestyle="--", linewidth=1.0)
        keep = detections[index]["scores"] >= score_threshold
        draw_boxes(axis, detections[index]["boxes"][keep], detections[index]["labels"][keep],
                   detections[index]["scores"][keep], class_names)
        if titles is not None:
            axis.set_title(titles[index], fontsize=9)
    fig.tight_layout()
    return fig


def plot_precision_recall(curves: dict, ap: dict, class_names, ax=None, title: str = ""):
    """A precision-recall curve per class, ``curves[label] = (recall, precision)``; AP in the legend."""
    if ax is None:
        _, ax = plt.subplots(figsize=(4.5, 3.6))
    for label, (recall, precision) in curves.items():
        if len(recall):
            envelope = np.maximum.accumulate(np.asarray(precision)[::-1])[::-1]
            ax.step(recall, envelope, where="post", color=CLASS_COLOURS[label - 1],
                    label=f"{class_names[label - 1]} (AP {ap[label]:.2f})")
    ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1.02), ylim=(0, 1.05), title=title)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="lower left")
    return ax


def explore_nms(image, boxes, scores, labels=None, *, iou_threshold: float = 0.5,
                score_threshold: float = 0.3):
    """Greedy non-maximum suppression at ``iou_threshold`` on scored boxes, before and after.

    Of the boxes scoring at least ``score_threshold``, NMS keeps the best one, removes every
    box of its class whose IoU with it is *greater* than the threshold, and repeats
    (:func:`course_lib.detection.batched_nms`). A threshold of 1 removes nothing; a low one
    can also remove a second object that overlaps the first. Right: the number of boxes kept
    at every threshold, the chosen one marked. Boxes are drawn in their class's colour.

    Args:
        image: ``(3, H, W)`` in [0, 1]; boxes: ``(N, 4)`` xyxy pixels; scores: ``(N,)``;
            labels: ``(N,)`` classes ``1..K`` (None: one class).
    """
    labels = torch.ones(len(boxes), dtype=torch.int64) if labels is None else labels
    confident = torch.where(scores >= score_threshold)[0]
    boxes, scores, labels = boxes[confident], scores[confident], labels[confident]
    kept = batched_nms(boxes, scores, labels, iou_threshold)
    thresholds = np.linspace(0, 1, 21)
    counts = [len(batched_nms(boxes, scores, labels, float(t))) for t in thresholds]
    fig, axes = plt.subplots(1, 3, figsize=(12, 4), layout="constrained",
                             gridspec_kw={"width_ratios": [1, 1, 1.1]})
    for axis, pick, title in ((axes[0], torch.arange(len(boxes)), "before NMS"),
                              (axes[1], kept, f"after NMS at IoU > {iou_threshold:.2f}")):
        axis.imshow(to_numpy_image(image))
        draw_boxes(axis, boxes[pick], labels[pick], linewidth=0.8)
        axis.set_title(f"{title}: {len(pick)} boxes", fontsize=9)
        axis.axis("off")
    axes[2].step(thresholds, counts, where="post", color="k")
    axes[2].plot(iou_threshold, len(kept), "o", color="tab:red")
    axes[2].set(xlabel="IoU threshold", ylabel="boxes kept", ylim=(0, None),
                title="boxes kept at each threshold")
    fig.suptitle(f"{len(boxes)} boxes with score >= {score_threshold:.2f}; NMS keeps {len(kept)}",
                 fontsize=10)
    return fig
