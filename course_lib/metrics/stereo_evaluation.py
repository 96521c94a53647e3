"""Score a stereo method over a set of pairs: notebook 05's table and KITTI 2015's D1.

A *stereo method* is any function ``(left (3, H, W), right (3, H, W)) -> (disparity (H, W),
has_estimate (H, W))``: the classical matchers of :mod:`course_lib.classical` as they are, a
trained network through :func:`dense_method`, either of them at a lower resolution through
:func:`course_lib.metrics.evaluation.at_lower_resolution`. This module imports no method.

Two ways to score a method that leaves holes:

* :func:`evaluate_stereo` (Scharstein & Szeliski 2002; :mod:`course_lib.metrics.stereo`):
  the errors over the method's own estimates, its density, the bad-pixel rate with holes
  counted as bad, and the *dense* errors after :func:`~course_lib.metrics.sceneflow.fill_holes`
  has filled every hole from the background;
* :func:`evaluate_kitti_stereo`: KITTI 2015's devkit, which fills the holes by its own
  :func:`~course_lib.metrics.sceneflow.interpolate_background` and then counts D1 over every
  pixel with ground truth.

Both pool the pixels of all pairs. The rows print as text tables by
:func:`course_lib.tables.format_table` with :data:`STEREO_COLUMNS` and
:data:`KITTI_STEREO_COLUMNS` (:func:`stereo_table`).
"""

from __future__ import annotations

import time
from typing import Protocol

import torch

from course_lib.metrics.flow import epe
from course_lib.metrics.sceneflow import fill_holes, interpolate_background
from course_lib.metrics.stereo import bad_pixel_rate, density
from course_lib.tables import format_table

__all__ = ["StereoMethod", "dense_method", "evaluate_stereo", "STEREO_COLUMNS", "stereo_table",
           "evaluate_kitti_stereo", "KITTI_STEREO_COLUMNS"]


class StereoMethod(Protocol):
    """What the evaluations call: ``method(left, right) -> (disparity, has_estimate)``."""

    def __call__(self, left: torch.Tensor, right: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]: ...


def dense_method(model: torch.nn.Module) -> StereoMethod:
    """A trained stereo net as a stereo method ``(left, right) -> (disparity (H, W), valid
    (H, W))``: the net in eval mode on a batch of one, without gradients; dense (every pixel
    has an estimate)."""
    model.eval()

    def estimate(left, right):
        with torch.no_grad():
            disparity = model(left[None], right[None])[0, 0]
        return disparity, torch.ones_like(disparity, dtype=torch.bool)

    return estimate


def evaluate_stereo(method: StereoMethod, samples, threshold: float = 2.0) -> dict[str, float]:
    """Run ``method`` on every sample and score it (pooled over all valid pixels of all pairs).

    With ``E`` the pixels the method estimates and ``V`` the valid ground truth: ``epe`` and
    ``bad`` (fraction with :math:`|\\hat d - d| >` ``threshold`` px) over ``E & V``,
    ``density`` :math:`|E \\cap V| / |V|`, ``bad_holes`` (bad over ``V``, a hole counting as
    bad), ``epe_dense`` and ``bad_dense`` (over ``V`` after
    :func:`~course_lib.metrics.sceneflow.fill_holes` has filled the holes from the background:
    the same numbers as ``epe`` and ``bad`` for a dense method) and ``seconds`` per pair.
    """
    start = time.perf_counter()
    outputs = [method(sample["left"], sample["right"]) for sample in samples]
    seconds = (time.perf_counter() - start) / len(outputs)
    target = torch.stack([sample["disparity"] for sample in samples])
    valid = torch.stack([sample["valid"] for sample in samples])
    pred = torch.stack([disparity.cpu() for disparity, _ in outputs])
    pred_valid = torch.stack([estimated.cpu() for _, estimated in outputs])
    filled = torch.stack([fill_holes(disparity, estimated) for disparity, estimated
                          in zip(pred, pred_valid)])
    return {"epe": epe(pred, target, valid & pred_valid, kind="disparity").item(),
            "bad": bad_pixel_rate(pred, target, valid & pred_valid, threshold).item(),
            "density": density(pred_valid, valid).item(),
            "bad_holes": bad_pixel_rate(pred, target, valid, threshold, pred_valid).item(),
            "epe_dense": epe(filled, target, valid, kind="disparity").item(),
            "bad_dense": bad_pixel_rate(filled, target, valid, threshold).item(),
            "seconds": seconds}


STEREO_COLUMNS = [("method", "method", ""), ("epe", "EPE", ".2f"), ("bad", "bad-2", ".3f"),
                  ("density", "density", ".3f"), ("bad_holes", "bad-2 holes", ".3f"),
                  ("epe_dense", "EPE dense", ".2f"), ("bad_dense", "bad-2 dense", ".3f"),
                  ("seconds", "s/pair", ".3f")]
"""The columns of :func:`evaluate_stereo`'s rows (with ``method``) for
:func:`course_lib.tables.format_table`."""


def stereo_table(results: dict[str, dict[str, float]], title: str,
                 columns=STEREO_COLUMNS) -> str:
    """``{method: evaluate_stereo(...)}`` as a text table, one method per row
    (``columns=KITTI_STEREO_COLUMNS`` for ``{method: evaluate_kitti_stereo(...)}``)."""
    rows = [{"method": name, **row} for name, row in results.items()]
    return format_table(rows, columns, title=title)


def evaluate_kitti_stereo(method: StereoMethod, samples) -> dict[str, float]:
    """KITTI 2015's D1 of ``method`` by its devkit's rule, pooled over every pixel with ground
    truth of all ``samples`` (which may differ in size).

    The holes of a sparse method are first filled as the devkit does
    (:func:`~course_lib.metrics.sceneflow.interpolate_background`); then a pixel is an outlier
    when :math:`|\\hat d - d| > 3` px and :math:`> 0.05\\, d`. Returns ``d1`` (a fraction),
    ``epe`` (px, after filling), ``density`` (the share of the ground-truth pixels the method
    estimated itself) and ``seconds`` per pair.
    """
    outliers = errors = estimated = pixels = seconds = 0.0
    for sample in samples:
        start = time.perf_counter()
        disparity, has_estimate = method(sample["left"], sample["right"])
        seconds += time.perf_counter() - start
        filled = interpolate_background(disparity.cpu().float()[None, None],
                                        has_estimate.cpu()[None])[0, 0]
        truth, valid = sample["disparity"], sample["valid"]
        error = (filled - truth).abs()
        outliers += float(((error > 3.0) & (error > 0.05 * truth) & valid).sum())
        errors += float((error * valid).sum())
        estimated += float((has_estimate.cpu() & valid).sum())
        pixels += float(valid.sum())
    if pixels == 0:
        raise ValueError("no sample has a pixel with ground truth")
    return {"d1": outliers / pixels, "epe": errors / pixels, "density": estimated / pixels,
            "seconds": seconds / len(samples)}


KITTI_STEREO_COLUMNS = [("method", "method", ""), (lambda row: 100 * row["d1"], "D1-all %", ".2f"),
                        ("epe", "EPE", ".2f"), ("density", "density", ".3f"),
                        ("seconds", "s/pair", ".3f")]
"""The columns of :func:`evaluate_kitti_stereo`'s rows (with ``method``) for
:func:`course_lib.tables.format_table` (and :func:`stereo_table`)."""
