"""The training run of notebook 01: LeNet on ShapesClassification.

One definition shared by the notebook and the command line (``python -m course_lib.experiments
01``), so that the run the command line trains is the cache entry the notebook reloads:

* :func:`settings`: the sizes of the active preset (:class:`CNNSettings`);
* :func:`shape_sets`: the training, validation and test pictures, generated once;
* :func:`cross_entropy` and :func:`batch_accuracy`: the loss and the metric given to ``fit``;
* :func:`build_lenet` and :func:`train_lenet`: the model (seeded) and Adam through
  :func:`course_lib.train.fit` with early stopping;
* :func:`train_all`: the notebook's one run.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from course_lib import config
from course_lib.datasets.shapes import ShapesClassification
from course_lib.models.registry import build
from course_lib.train import EarlyStopping, History, fit

__all__ = ["CNNSettings", "RUNS", "batch_accuracy", "build_lenet", "cross_entropy", "settings",
           "shape_sets", "train_all", "train_lenet"]

RUNS = ("lenet_shapes",)
"""Checkpoint names of the notebook's runs, in training order."""


@dataclass(frozen=True)
class CNNSettings:
    """Sizes and training settings of notebook 01 (pictures, epochs, batch, learning rate)."""

    n_train: int
    n_test: int                    # the validation and the test set each
    epochs: int
    batch_size: int = 16           # the global batch (fit shares it out under torchrun)
    val_batch_size: int = 256
    lr: float = 2e-3
    patience: int = 3              # early stopping, in epochs without a better val loss
    seeds: tuple[int, int, int] = (1, 2, 3)  # training, validation, test


def settings() -> CNNSettings:
    """The settings of the active preset (``COURSE_PRESET``)."""
    return CNNSettings(n_train=config.choose(tiny=600, class_=4000, full=60000),  # MNIST's sizes
                       n_test=config.choose(tiny=300, class_=1000, full=10000),
                       epochs=config.choose(tiny=6, class_=8, full=20))


def shape_sets(settings: CNNSettings) -> tuple[list, list, list]:
    """The training, validation and test pictures as lists (generated once, kept in memory)."""
    train_seed, val_seed, test_seed = settings.seeds
    return (list(ShapesClassification(settings.n_train, seed=train_seed)),
            list(ShapesClassification(settings.n_test, seed=val_seed)),
            list(ShapesClassification(settings.n_test, seed=test_seed)))


def cross_entropy(model, batch) -> torch.Tensor:
    """``L = -log softmax(z)_y``, averaged over the batch (z: the logits, y: the true class)."""
    return F.cross_entropy(model(batch["image"]), batch["label"])


def batch_accuracy(model, batch) -> torch.Tensor:
    """The fraction of the batch whose highest logit is the true class."""
    return (model(batch["image"]).argmax(dim=1) == batch["label"]).float().mean()


def build_lenet() -> torch.nn.Module:
    """LeNet for the four shape classes, initialised right after ``config.seed_everything(0)``
    (its initial weights key the cache, so they must not depend on what ran before)."""
    config.seed_everything(0)
    return build("LeNet", num_classes=len(ShapesClassification.classes))


def train_lenet(model: torch.nn.Module, train_set, val_set, settings: CNNSettings,
                **fit_options) -> History:
    """Adam at ``settings.lr``, early stopping, :func:`fit` as ``"lenet_shapes"``."""
    return fit(model, DataLoader(train_set, batch_size=settings.batch_size, shuffle=True),
               DataLoader(val_set, batch_size=settings.val_batch_size), cross_entropy,
               torch.optim.Adam(model.parameters(), lr=settings.lr), epochs=settings.epochs,
               metrics={"accuracy": batch_accuracy},
               early_stopping=EarlyStopping(patience=settings.patience),
               checkpoint=RUNS[0], **fit_options)


def train_all(chosen: CNNSettings | None = None, **fit_options) -> dict[str, torch.nn.Module]:
    """Train (or reload) the notebook's LeNet (``chosen``: the settings, by default the active
    preset's); ``{"LeNet": model}``."""
    chosen = chosen or settings()
    train_set, val_set, _ = shape_sets(chosen)
    model = build_lenet()
    train_lenet(model, train_set, val_set, chosen, **fit_options)
    return {"LeNet": model}
