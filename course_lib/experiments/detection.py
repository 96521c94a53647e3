"""The object-detection experiments of notebook 09, each one function call.

* :func:`settings` holds the preset's sizes and epochs, shared by the notebook,
  ``benchmarks/detection.py`` and the command line (``python -m course_lib.experiments 09``),
  so all three find the same cached runs;
* :func:`detection_sets` renders the training, validation and test images;
* :func:`build_detector` makes R-CNN, Fast R-CNN or Faster R-CNN (seeded) with
  :func:`course_lib.models.build`;
* :func:`train_detector` trains one model of :mod:`course_lib.models.detection` through
  :func:`course_lib.train.fit` (cached in the class preset), :func:`train_named` one of the
  three with the notebook's settings, and :func:`train_all` all three in the notebook's order.

The evaluation (``evaluate_detector``, ``anchor_coverage``, ``object_outcomes``) lives with the
box operations in :mod:`course_lib.detection`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.utils.data import DataLoader

from course_lib import config
from course_lib.datasets.detection_shapes import DetectionShapes, detection_collate
from course_lib.models.detection import default_windows
from course_lib.models.registry import build
from course_lib.train import History, fit, steps_per_epoch, training_loader

__all__ = ["DETECTORS", "RUNS", "DetectionSettings", "settings", "detection_sets",
           "detector_settings", "build_detector", "targets_of", "detection_loss",
           "train_detector", "train_named", "train_all"]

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
    batch_size: int = 4  # the global batch (fit shares it out under torchrun)
    seeds: tuple[int, int, int] = (0, 1, 2)  # training, validation, test images

    @property
    def anchor_sizes(self) -> tuple[int, ...]:
        """Anchor sides of 3/32, 3/16 and 3/8 of the image (12, 24, 48 px at 128)."""
        return tuple(round(self.image_size * f) for f in (3 / 32, 3 / 16, 3 / 8))


def settings() -> DetectionSettings:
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


def detector_settings(name: str, settings: DetectionSettings) -> dict:
    """The constructor settings of detector ``name`` (besides its number of classes)."""
    if name == "Faster R-CNN":
        return dict(anchor_sizes=settings.anchor_sizes, aspect_ratios=settings.ratios)
    windows = default_windows(settings.image_size)
    return dict(windows=windows, crop=settings.rcnn_crop) if name == "R-CNN" else dict(windows=windows)


def build_detector(name: str, settings: DetectionSettings,
                   num_classes: int = len(DetectionShapes.classes)) -> torch.nn.Module:
    """``"R-CNN"``, ``"Fast R-CNN"`` or ``"Faster R-CNN"``, initialised right after
    ``config.seed_everything(0)`` (initial weights key the cache, so they must not depend on
    what ran before). R-CNN and Fast R-CNN score ``default_windows``; Faster R-CNN its anchors."""
    config.seed_everything(0)
    return build(name, num_classes=num_classes, **detector_settings(name, settings))


def targets_of(batch: dict) -> list[dict]:
    """The list of per-image target dicts ``{"boxes", "labels"}`` of a collated batch."""
    return [{"boxes": boxes, "labels": labels}
            for boxes, labels in zip(batch["boxes"], batch["labels"])]


def detection_loss(model: torch.nn.Module, batch: dict) -> torch.Tensor:
    """The sum of the model's losses (RPN and head terms) on a collated batch, for ``fit``."""
    return sum(model(batch["image"], targets_of(batch)).values())


def train_detector(name: str, model: torch.nn.Module, train_set, val_set, epochs: int,
                   lr: float = 2e-3, batch_size: int = 4, seed: int = 0,
                   **fit_options) -> History:
    """Train ``model`` with AdamW and a one-cycle learning rate; returns ``fit``'s History.

    ``name`` is the checkpoint name; the dataset sizes and options key the cache.
    ``batch_size`` is the global batch (under torchrun ``fit`` shares it out), and the
    one-cycle schedule spans its ``epochs * ceil(len(train_set) / batch_size)`` steps.
    """
    generator = torch.Generator().manual_seed(seed)
    train_loader = training_loader(train_set, batch_size, collate_fn=detection_collate,
                                   generator=generator)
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


def train_named(name: str, settings: DetectionSettings, train_set, val_set,
                **fit_options) -> tuple[torch.nn.Module, History]:
    """Build (:func:`build_detector`) and train (:func:`train_detector`) one of the notebook's
    detectors with its settings, as checkpoint ``det09-<key>``; ``(model, history)``."""
    model = build_detector(name, settings, len(train_set.classes))
    key = DETECTORS[name]
    history = train_detector(f"det09-{key}", model, train_set, val_set, settings.epochs[key],
                             batch_size=settings.batch_size, **fit_options)
    return model, history


def train_all(chosen: DetectionSettings | None = None,
              **fit_options) -> dict[str, torch.nn.Module]:
    """Train (or reload) the notebook's three detectors in its order (``chosen``: the settings,
    by default the active preset's); the models by name."""
    chosen = chosen or settings()
    train_set, val_set, _ = detection_sets(chosen)
    return {name: train_named(name, chosen, train_set, val_set, **fit_options)[0]
            for name in DETECTORS}
