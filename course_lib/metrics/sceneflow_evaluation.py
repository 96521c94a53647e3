"""Score a scene-flow method over a set of samples: KITTI 2015's table, and the hard cases.

A *scene-flow method* is any function ``(left1, right1, left2, right2) -> maps`` of one sample
(images ``(3, H, W)``): ``maps`` has ``flow (2, H, W)``, ``disp1`` and ``disp2`` in pixels and,
where the method leaves holes, the masks ``valid_flow, valid_disp1, valid_disp2`` of its
estimates (:mod:`course_lib.metrics.sceneflow`). The classical pipeline
(:func:`course_lib.classical.classical_sceneflow`) is one as it is; a SceneFlowNet becomes one
through :func:`sceneflow_network_method`. This module imports no method.

:func:`evaluate_sceneflow` pools KITTI's counts over the samples, as the devkit pools them over
its 200 images; :func:`evaluate_cases` does the same on the hard pixels of
:func:`failure_masks`. The rows print by :func:`course_lib.tables.format_table` with
:data:`KITTI_SCENEFLOW_COLUMNS` (:func:`kitti_sceneflow_table`).
"""

from __future__ import annotations

import time

import torch
import torch.nn.functional as F

from course_lib.geometry import pixel_grid
from course_lib.metrics.sceneflow import MAPS, REGIONS, kitti_rates, kitti_sceneflow_counts
from course_lib.tables import format_table

__all__ = ["sceneflow_network_method", "evaluate_sceneflow", "KITTI_SCENEFLOW_COLUMNS",
           "kitti_sceneflow_table", "failure_masks", "evaluate_cases"]


def sceneflow_network_method(model: torch.nn.Module, refine: bool):
    """A SceneFlowNet as a scene-flow method of one sample, without gradients: its refined
    maps ``model(...)`` (``refine=True``) or the frozen pipeline's ``model.base(...)``."""

    @torch.no_grad()
    def estimate(left1, right1, left2, right2) -> dict:
        images = [image[None] for image in (left1, right1, left2, right2)]
        maps = model(*images) if refine else model.base(*images)
        return {key: value[0] for key, value in maps.items()}

    return estimate


def evaluate_sceneflow(method, samples) -> dict:
    """Run ``method(left1, right1, left2, right2) -> maps`` on every sample; KITTI's rates pooled
    over all samples (:func:`course_lib.metrics.sceneflow.kitti_rates` of the summed
    :func:`~course_lib.metrics.sceneflow.kitti_sceneflow_counts`), plus ``seconds`` per
    sample."""
    counts, seconds = torch.zeros(len(MAPS), len(REGIONS), 4, dtype=torch.float64), 0.0
    for sample in samples:
        start = time.perf_counter()
        pred = method(sample["left1"], sample["right1"], sample["left2"], sample["right2"])
        seconds += time.perf_counter() - start
        counts += kitti_sceneflow_counts(pred, sample)
    return {**kitti_rates(counts), "seconds": seconds / max(len(samples), 1)}


def _rate_column(name: str, region: str):
    return (lambda row: 100 * row[name][region], f"{name}-{region}", ".2f")


KITTI_SCENEFLOW_COLUMNS = ([("method", "method", "")]
                           + [_rate_column(name, region) for name in MAPS for region in REGIONS]
                           + [("seconds", "s/sample", ".3f")])
"""The columns of :func:`evaluate_sceneflow`'s rows (with ``method``) for
:func:`course_lib.tables.format_table`: D1, D2, Fl and SF on bg / fg / all, in %."""


def kitti_sceneflow_table(results: dict[str, dict], title: str) -> str:
    """``{method: evaluate_sceneflow(...)}`` as KITTI's table, one method per row."""
    rows = [{"method": name, **row} for name, row in results.items()]
    return format_table(rows, KITTI_SCENEFLOW_COLUMNS, title=title)


def failure_masks(sample: dict, texture_fraction: float = 0.2) -> dict[str, torch.Tensor]:
    """Pixels of the hard cases of one SceneFlowScenes sample, bool ``(H, W)`` each.

    The synthetic labels are exact everywhere (also where a point is hidden), so these pixels
    can be scored although KITTI would have no ground truth there:

    * ``visible``: every map valid (KITTI's SF pixels, its "noc" evaluation);
    * ``all pixels``: every pixel (KITTI's "occ" evaluation, which also scores the pixels that
      are occluded at ``t + 1``; here it also holds those leaving the frame);
    * ``occluded at t+1``: the flow lands inside the frame, but the point is hidden there;
    * ``leaving the frame``: the flow takes the point out of the image;
    * ``textureless``: the ``texture_fraction`` of visible pixels with the weakest image
      gradient, the mean of :math:`g_x^2 + g_y^2` of ``left1``'s grey level over a 5 x 5 window.
    """
    flow = sample["flow"]
    height, width = flow.shape[-2:]
    target = pixel_grid(height, width) + flow
    in_frame = ((target[0] >= 0) & (target[0] <= width - 1) & (target[1] >= 0)
                & (target[1] <= height - 1))
    grey = sample["left1"].mean(0)
    gx = F.pad(grey[:, 1:] - grey[:, :-1], (0, 1))
    gy = F.pad(grey[1:] - grey[:-1], (0, 0, 0, 1))
    energy = F.avg_pool2d((gx ** 2 + gy ** 2)[None, None], 5, 1, 2, count_include_pad=False)[0, 0]
    visible = sample["valid"]
    threshold = torch.quantile(energy[visible], texture_fraction) if visible.any() else 0.0
    return {"visible": visible, "all pixels": torch.ones_like(visible),
            "occluded at t+1": in_frame & ~sample["valid_flow"],
            "leaving the frame": ~in_frame, "textureless": visible & (energy <= threshold)}


def evaluate_cases(method, samples) -> dict[str, float]:
    """SF outlier rate (all pixels of the case, pooled) of ``method`` on each failure case of
    :func:`failure_masks`: every map scored on the case's pixels."""
    counts = {}
    for sample in samples:
        pred = method(sample["left1"], sample["right1"], sample["left2"], sample["right2"])
        for case, mask in failure_masks(sample).items():
            target = {**sample, "valid_flow": mask, "valid_disp1": mask, "valid_disp2": mask}
            counts[case] = counts.get(case, 0) + kitti_sceneflow_counts(pred, target)
    return {case: kitti_rates(total)["SF"]["all"] for case, total in counts.items()}
