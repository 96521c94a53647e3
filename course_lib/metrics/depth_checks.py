"""Numbers on a depth model's dataset bias and on three evaluation pitfalls (notebook 04).

* :func:`flip_test`: "the top of the image is far", measured on upside-down test images;
* :func:`integer_target_metrics`: the scores a perfect network gets when its targets are cast
  to integers (``depth.long()``) at evaluation;
* :func:`epoch_loss`: the mean loss of an epoch, divided by the samples or (wrongly) by the
  batches.

A model is run through :func:`course_lib.metrics.evaluation.predict_depth`; a loss is given as
``loss_fn(model, batch)``, as to :func:`course_lib.train.fit`. This module imports no model.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import nn
from torch.utils.data import DataLoader

from course_lib.metrics.depth import depth_metrics
from course_lib.metrics.evaluation import predict_depth

__all__ = ["vertically_flipped", "flip_test", "integer_target_metrics", "epoch_loss"]


def vertically_flipped(sample: dict) -> dict:
    """The depth sample upside down: image, depth and mask flipped along the rows,
    :math:`y' = H - 1 - y`."""
    return {"image": sample["image"].flip(-2), "depth": sample["depth"].flip(-2),
            "valid": sample["valid"].flip(-2)}


def flip_test(model: nn.Module, dataset) -> dict:
    """Metrics on upright and on upside-down images, and mean depth per row of the latter.

    A model that learned "the top of the image is far" keeps predicting far at the top of a
    flipped image. Returns ``{"upright": metrics, "flipped": metrics, "rows": {...}}`` where the
    rows entry holds ``(H,)`` mean true and predicted depth of the flipped images over their
    valid pixels, :math:`\\bar d_y = \\sum_{n, x} v_{nyx} d_{nyx} / \\sum_{n, x} v_{nyx}`.
    """
    upright = predict_depth(model, dataset)
    flipped = predict_depth(model, [vertically_flipped(dataset[i]) for i in range(len(dataset))])
    pred, depth, valid = flipped
    counts = valid.sum(dim=(0, 2)).clamp_min(1)
    rows = {"true": (depth * valid).sum(dim=(0, 2)) / counts,
            "predicted": (pred * valid).sum(dim=(0, 2)) / counts}
    return {"upright": depth_metrics(*upright), "flipped": depth_metrics(*flipped), "rows": rows}


def integer_target_metrics(dataset, min_depth: float) -> dict[str, float]:
    """The metrics of integer-cast targets ``max(floor(d), min_depth)`` scored against the true
    depth ``d``.

    Casting float depth to an integer type (``depth.long()``, ``astype(int)``) truncates it to
    whole metres; a network trained on such targets can at best reproduce them, so these are
    the best scores it can reach. Depths below 1 m become 0 and are clamped to ``min_depth``,
    the smallest depth a model can output (:data:`course_lib.models.MIN_DEPTH`).
    """
    batches = list(DataLoader(dataset, batch_size=64))
    depth = torch.cat([batch["depth"] for batch in batches])
    valid = torch.cat([batch["valid"] for batch in batches])
    cast = depth.long().to(depth.dtype).clamp_min(min_depth)
    return depth_metrics(cast, depth, valid)


@torch.no_grad()
def epoch_loss(model: nn.Module, dataset, loss_fn: Callable, batch_size: int = 4,
               divide_by: str = "samples") -> float:
    """The mean loss of an epoch as a training script reports it.

    Scripts often sum ``loss.item() * batch_size`` over the batches ``b``. Dividing that sum by
    the number of samples gives the mean loss, :math:`\\sum_b L_b |b| / N`; dividing it by the
    number of *batches* (``divide_by="batches"``) inflates the report by the batch size (4x at
    batch size 4). ``loss_fn(model, batch)`` is the batch's mean loss.
    """
    if divide_by not in ("samples", "batches"):
        raise ValueError(f"divide_by must be 'samples' or 'batches', got {divide_by!r}")
    model.eval()
    total, batches = 0.0, 0
    device = next(model.parameters()).device
    for batch in DataLoader(dataset, batch_size=batch_size):
        batch = {key: value.to(device) for key, value in batch.items()}
        total += float(loss_fn(model, batch)) * batch["image"].shape[0]
        batches += 1
    return total / (len(dataset) if divide_by == "samples" else batches)
