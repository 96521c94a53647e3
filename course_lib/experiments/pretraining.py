"""The pretraining tasks of notebook 04's transfer-learning section, and the encoder file.

The depth report's encoders start from ImageNet (ImageNet-5K for its UNet and FPN): a ResNet
trained to classify photos, whose convolutions are then reused for depth. With no download
allowed, the course pretrains the same ResNet-18 on one of two tasks it can generate in any
quantity:

* ``"rooms"``: depth itself, on many more rendered rooms than the depth task has, at half the
  resolution (a quarter of the pixels per room): the same kind of images, cheaper labels;
* ``"shapes"``: classifying notebook 01's shape pictures (a circle, square, triangle or cross
  over a soft cloud): another task on other images, the way ImageNet is another task.

Either encoder is then saved by :func:`save_encoder` as a file in torchvision's key layout
(``resnet18(width=w, weights=path)`` loads it, exactly as it loads torchvision's ImageNet file)
and reused for depth on a few rooms (:func:`course_lib.experiments.depth.train_transfer`).
The pretraining rooms are drawn with their own seeds, so none of them is a room of the depth
task's training, validation or test sets.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from course_lib import config, transforms
from course_lib.checkpoints import save_checkpoint
from course_lib.datasets import DEPTH_SAMPLE_KEYS, IndoorScenes, KeptSamples, ShapesClassification
from course_lib.fingerprint import weights_digest

__all__ = ["SOURCES", "ROOM_SEEDS", "SHAPE_SEEDS", "PretrainSettings", "pretrain_settings",
           "pretraining_sets", "classification_loss", "classification_accuracy",
           "pretrained_folder", "save_encoder"]

SOURCES = ("rooms", "shapes")
ROOM_SEEDS = (2, 3)  # training, validation; the depth task's rooms use seeds 0 and 1
SHAPE_SEEDS = (2, 3)


@dataclass(frozen=True)
class PretrainSettings:
    """One pretraining task's data and training (``source`` one of :data:`SOURCES`)."""

    source: str
    n_train: int
    n_val: int
    size: tuple[int, int]  # (H, W) pixels
    epochs: int
    batch_size: int
    lr: float
    width: int  # ResNet-18 width, the depth task's
    seed: int   # initial weights and batch order, the depth run's seed


def pretrain_settings(source: str, size: tuple[int, int], width: int,
                      seed: int = 0) -> PretrainSettings:
    """The active preset's settings for pretraining on ``source``, for a depth task of images
    ``size = (H, W)`` and a ResNet-18 of ``width``."""
    if source == "rooms":
        return PretrainSettings(
            source, n_train=config.choose(tiny=32, class_=6000, full=40000),
            n_val=config.choose(tiny=8, class_=48, full=654),
            size=(size[0] // 2, size[1] // 2), epochs=config.choose(tiny=1, class_=4, full=10),
            batch_size=16, lr=config.choose(tiny=3e-3, class_=2e-3, full=1e-3), width=width,
            seed=seed)
    if source == "shapes":
        return PretrainSettings(
            source, n_train=config.choose(tiny=32, class_=8000, full=100000),
            n_val=config.choose(tiny=8, class_=256, full=2000), size=tuple(size),
            epochs=config.choose(tiny=1, class_=4, full=10), batch_size=32, lr=1e-3,
            width=width, seed=seed)
    raise ValueError(f"unknown pretraining source {source!r}; expected one of {SOURCES}")


def pretraining_sets(chosen: PretrainSettings):
    """``(train_set, val_set)`` of the task: rooms with the depth task's augmentation (kept,
    and stored in the class preset, like every rendered training set; the full preset's 40,000
    are rendered again every epoch instead), or shape pictures with ImageNet normalisation."""
    if chosen.source == "rooms":
        train, val = (IndoorScenes(count, chosen.size, seed=seed)
                      for count, seed in zip((chosen.n_train, chosen.n_val), ROOM_SEEDS))
        return (KeptSamples(train, DEPTH_SAMPLE_KEYS, transforms.depth_paper_recipe(),
                            seed=chosen.seed, keep=config.keeps_rendered_data()),
                KeptSamples(val, DEPTH_SAMPLE_KEYS, transforms.Normalize(), seed=chosen.seed))
    return tuple(ShapesClassification(count, chosen.size, seed=seed,
                                      transform=transforms.Normalize())
                 for count, seed in zip((chosen.n_train, chosen.n_val), SHAPE_SEEDS))


def classification_loss(model: nn.Module, batch: dict) -> torch.Tensor:
    """Cross-entropy of the ResNet's logits against the shape labels.

    The ResNet keeps ImageNet's 1000 outputs (so that its file has torchvision's layout); the
    four shape classes are outputs 0-3, and the softmax learns to leave the other 996 alone.
    """
    return F.cross_entropy(model(batch["image"]), batch["label"])


def classification_accuracy(model: nn.Module, batch: dict) -> torch.Tensor:
    """Fraction of pictures whose largest logit is their class."""
    return (model(batch["image"]).argmax(1) == batch["label"]).float().mean()


def pretrained_folder() -> Path:
    """Where pretrained encoders live: ``config.data_root() / "pretrained"``."""
    return config.data_root() / "pretrained"


def save_encoder(encoder: nn.Module, source: str) -> Path:
    """Write ``encoder``'s state dict (torchvision's keys) atomically to
    ``pretrained_folder() / "resnet18-w<width>-<source>-<digest>.pth"`` and return the path.

    The digest is :func:`course_lib.fingerprint.weights_digest` of the weights: other weights
    are another file, and saving the same weights again rewrites nothing."""
    width = encoder.feature_channels[0]
    path = pretrained_folder() / f"resnet18-w{width}-{source}-{weights_digest(encoder)}.pth"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        save_checkpoint(path, encoder.state_dict())
    return path
