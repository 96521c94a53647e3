"""The object-detection experiments of notebook 09, each one function call.

* :func:`detection_settings` holds the preset's sizes and epochs, shared by the notebook,
  ``benchmarks/detection.py`` and the command line (``python -m course_lib.experiments 09``),
  so all three find the same cached runs;
* :func:`detection_sets` renders the training, validation and test images;
* :func:`build_detector` makes R-CNN, Fast R-CNN or Faster R-CNN (seeded);
* :func:`train_detector` trains one model of :mod:`course_lib.models.detection` through
  :func:`course_lib.train.fit` (cached in the class preset), :func:`train_named` one of the
  three with the notebook's settings, and :func:`train_all` all three in the notebook's order;
* :func:`evaluate_detector` runs it on a held-out set, one image at a time, and returns the
  detections, the mAP (:func:`course_lib.detection.mean_average_precision`) and the time per image;
* :func:`anchor_coverage` measures which objects a set of anchors can match at all;
* :func:`object_outcomes` says for every held-out object whether it was found, with its size,
  visibility and overlap with its neighbours (the failure cases).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import DataLoader

from course_lib import config
from course_lib.datasets.detection_shapes import DetectionShapes, detection_collate
from course_lib.detection.anchors import grid_anchors
from course_lib.detection.boxes import box_iou
from course_lib.detection.evaluation import coco_average_precision, mean_average_precision
from course_lib.models.detection import RCNN, FastRCNN, FasterRCNN, default_windows
from course_lib.train import History, fit, per_process_batch, steps_per_epoch, training_loader

__all__ = ["DETECTORS", "RUNS", "DetectionSettings", "detection_settings", "detection_sets",
           "build_detector", "targets_of", "detection_loss", "train_detector", "train_named",
           "train_all", "DetectorResult", "evaluate_detector", "anchor_coverage",
           "object_outcomes"]

DETECTORS = {"R-CNN": "rcnn", "Fast R-CNN": "fast", "Faster R-CNN": "faster"}
"""The three detectors in the notebook's order -> their key in ``DetectionSettings.epochs``."""

RUNS = tuple(f"det09-{key}" for key in DETECTORS.values())
"""Checkpoint names of the notebook's runs, in training order."""
VOC2007 = (5011, 4952)
"""PASCAL VOC 2007's trainval and test images, on which the R-CNN family was first compared:
the full preset's set sizes."""


@dataclass(frozen=True)
class DetectionSettings:
    """Notebook 09's sizes: square images of ``image_size`` pixels, set sizes, epochs per model."""

    image_size: int
    n_train: int
    n_val: int
    n_test: int
    epochs: dict  # {"rcnn": ..., "fast": ..., "faster": ...}
    rcnn_crop: int  # R-CNN warps every window to rcnn_crop x rcnn_crop pixels
    ratios: tuple = (0.5, 1.0, 2.0)  # anchor heights / widths
    batch_size: int = 4  # global batch (all processes together)
    seeds: tuple[int, int, int] = (0, 1, 2)  # training, validation, test images

    @property
    def anchor_sizes(self) -> tuple[int, ...]:
        """Anchor sides of 3/32, 3/16 and 3/8 of the image (12, 24, 48 px at 128)."""
        return tuple(round(self.image_size * f) for f in (3 / 32, 3 / 16, 3 / 8))


def detection_settings() -> DetectionSettings:
    """The settings of the active preset (``COURSE_PRESET``)."""
    return DetectionSettings(
        image_size=config.choose(tiny=64, class_=128, full=256),
        n_train=config.choose(tiny=16, class_=1200, full=VOC2007[0]),
        n_val=config.choose(tiny=4, class_=48, full=200),
        n_test=config.choose(tiny=4, class_=120, full=VOC2007[1]),
        epochs=config.choose(tiny=dict(rcnn=1, fast=1, faster=1),
                             class_=dict(rcnn=3, fast=3, faster=6),
                             full=dict(rcnn=10, fast=10, faster=20)),
        rcnn_crop=config.choose(tiny=16, class_=32, full=64))


def detection_sets(settings: DetectionSettings) -> tuple[DetectionShapes, ...]:
    """The training, validation and test sets of DetectionShapes (square, ``image_size``)."""
    size = (settings.image_size, settings.image_size)
    return tuple(DetectionShapes(count, size, seed=seed) for count, seed in
                 zip((settings.n_train, settings.n_val, settings.n_test), settings.seeds))


def build_detector(name: str, settings: DetectionSettings,
                   num_classes: int = len(DetectionShapes.classes)) -> torch.nn.Module:
    """``"R-CNN"``, ``"Fast R-CNN"`` or ``"Faster R-CNN"``, initialised right after
    ``config.seed_everything(0)`` (initial weights key the cache, so they must not depend on
    what ran before). R-CNN and Fast R-CNN score ``default_windows``; Faster R-CNN its anchors."""
    config.seed_everything(0)
    if name == "R-CNN":
        return RCNN(num_classes, default_windows(settings.image_size), crop=settings.rcnn_crop)
    if name == "Fast R-CNN":
        return FastRCNN(num_classes, default_windows(settings.image_size))
    if name == "Faster R-CNN":
        return FasterRCNN(num_classes, anchor_sizes=settings.anchor_sizes,
                          aspect_ratios=settings.ratios)
    raise ValueError(f"unknown detector {name!r}; expected one of {list(DETECTORS)}")


def targets_of(batch: dict) -> list[dict]:
    """The list of per-image target dicts ``{"boxes", "labels"}`` of a collated batch."""
    return [{"boxes": boxes, "labels": labels}
            for boxes, labels in zip(batch["boxes"], batch["labels"])]


def detection_loss(model: torch.nn.Module, batch: dict) -> torch.Tensor:
    """The sum of the model's losses (RPN and head terms) on a collated batch, for ``fit``."""
    return sum(model(batch["image"], targets_of(batch)).values())


def train_detector(name: str, model: torch.nn.Module, train_set, val_set, epochs: int,
                   lr: float = 2e-3, batch_size: int = 4, seed: int = 0, processes: int = 1,
                   **fit_options) -> History:
    """Train ``model`` with AdamW and a one-cycle learning rate; returns ``fit``'s History.

    ``name`` is the checkpoint name; the dataset sizes and options key the cache.
    ``batch_size`` is the global batch: under torchrun each of the ``processes`` processes
    loads ``batch_size / processes`` images per step, and the one-cycle schedule spans the
    ``epochs * ceil(len(train_set) / batch_size)`` steps that every process takes.
    """
    generator = torch.Generator().manual_seed(seed)
    train_loader = training_loader(train_set, per_process_batch(batch_size, processes),
                                   collate_fn=detection_collate, generator=generator)
    val_loader = DataLoader(val_set, batch_size=batch_size, collate_fn=detection_collate)
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    total_steps = epochs * steps_per_epoch(len(train_set), batch_size)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=lr, pct_start=0.15,
                                                    total_steps=total_steps)
    run_config = {"train": (len(train_set), train_set.size, train_set.seed),
                  "val": (len(val_set), val_set.seed), "lr": lr}
    return fit(model, train_loader, val_loader, detection_loss, optimizer, epochs,
               scheduler=scheduler, clip_grad_norm=10.0, checkpoint=name,
               run_config=run_config, **fit_options)


def train_named(name: str, settings: DetectionSettings, train_set, val_set, processes: int = 1,
                **fit_options) -> tuple[torch.nn.Module, History]:
    """Build (:func:`build_detector`) and train (:func:`train_detector`) one of the notebook's
    detectors with its settings, as checkpoint ``det09-<key>``; ``(model, history)``.

    ``processes``: the number of torchrun processes (the cache key records the global batch,
    ``settings.batch_size``, so the run is the notebook's).
    """
    model = build_detector(name, settings, len(train_set.classes))
    key = DETECTORS[name]
    history = train_detector(f"det09-{key}", model, train_set, val_set, settings.epochs[key],
                             batch_size=settings.batch_size, processes=processes, **fit_options)
    return model, history


def train_all(settings: DetectionSettings | None = None, processes: int = 1,
              **fit_options) -> dict[str, torch.nn.Module]:
    """Train (or reload) the notebook's three detectors in its order; the models by name."""
    settings = settings or detection_settings()
    train_set, val_set, _ = detection_sets(settings)
    return {name: train_named(name, settings, train_set, val_set, processes, **fit_options)[0]
            for name in DETECTORS}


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

    def row(self) -> str:
        return (f"| {self.name} | {self.ms_per_image:.1f} | {self.map50:.3f} | "
                f"{self.map50_11pt:.3f} | {self.coco_ap:.3f} |")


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
