"""KITTI 2015's scene-flow metrics: D1, D2, Fl and SF outlier rates on background, foreground, all.

A scene-flow estimate is four maps on the pixels of the left image at ``t`` (Menze & Geiger,
"Object Scene Flow for Autonomous Vehicles", CVPR 2015, Sec. 5): the flow ``(u, v)``, the
disparity ``d1`` at ``t`` and the disparity ``d2`` at ``t + 1`` of the same point. Each map is
scored with KITTI's outlier rule (:func:`course_lib.metrics.flow.outlier_rate`): a pixel is an
outlier when its error exceeds 3 px *and* 5 % of the true value,

.. math:: \\mathrm{D1}:\\; |\\hat d_1 - d_1| > 3 \\wedge |\\hat d_1 - d_1| > 0.05\\,|d_1|,
          \\qquad \\mathrm{Fl}:\\; \\lVert \\hat w - w \\rVert > 3 \\wedge
          \\lVert \\hat w - w \\rVert > 0.05 \\lVert w \\rVert

(D2 likewise with ``d2``), counted where that map's ground truth is valid. **SF** counts a pixel
as an outlier when it is an outlier in *any* of the three maps, over the pixels where *all
three* ground truths are valid. The devkit (``devkit/cpp/evaluate_scene_flow.cpp``) says it
in one line, ``bool sf_err = d_err_0 || d_err_1 || f_err;``, and counts it only
``if (D_gt_0.isValid(u,v) && D_gt_1.isValid(u,v) && F_gt.isValid(u,v))``.

Regions: KITTI's ``obj_map`` is 0 on the background and the object's index on the moving cars
(``// load object map (0:background, >0:foreground)``); we report ``bg``, ``fg`` and ``all``.

Pooling: the devkit adds up outliers and valid pixels over all 200 images and divides at the
end (``errors_scene_flow_occ[i]/max(errors_scene_flow_occ[i+1],1.0f)``), so an image weighs by
its number of valid pixels. :func:`kitti_sceneflow_counts` returns those sums for a batch;
add the counts of several batches and turn them into rates with :func:`kitti_rates`.

Methods with holes: a method may leave pixels without an estimate (SGBM's rejected matches,
warping out of the frame). It says so with the masks ``valid_flow, valid_disp1, valid_disp2``
in its ``pred`` dict. The devkit fills the holes by *background interpolation*
(:func:`interpolate_background`) before it scores every ground-truth pixel; it also reports the
rates over the estimated pixels only, and the *density* (estimated / valid ground-truth pixels).
"""

from __future__ import annotations

import torch

from course_lib.metrics.flow import outlier_rate

__all__ = ["MAPS", "REGIONS", "COLUMNS", "interpolate_background", "fill_holes",
           "kitti_sceneflow_counts",
           "kitti_rates", "kitti_sceneflow_errors"]

MAPS = ("D1", "D2", "Fl", "SF")
REGIONS = ("bg", "fg", "all")
COLUMNS = ("outliers", "pixels", "outliers_estimated", "pixels_estimated")
_MAP_KEYS = {"D1": "disp1", "D2": "disp2", "Fl": "flow"}


# ----------------------------------------------------------------------------- holes

def interpolate_background(values: torch.Tensor, known: torch.Tensor) -> torch.Tensor:
    """Fill the holes of an estimate as KITTI's devkit does (``interpolateBackground``).

    Row by row, a hole between two estimated pixels takes the *smaller* of their values
    (the farther, background surface for a disparity; for a flow the smaller ``u`` and the
    smaller ``v``, each on its own, as the devkit does); a hole at the start or end of a row
    takes the nearest estimate in the row. Rows without any estimate then copy the first
    estimated row above them (at the top) or the last one below them (at the bottom). Rows
    without an estimate between two estimated rows stay holes (0 here), as in the devkit.

    Args:
        values: ``(B, C, H, W)`` (``C = 1`` for a disparity, 2 for a flow).
        known: bool ``(B, H, W)``, True where the method has an estimate.

    Returns:
        ``(B, C, H, W)`` with the holes filled; known pixels unchanged.
    """
    batch, channels, height, width = values.shape
    if known.shape != (batch, height, width) or known.dtype != torch.bool:
        raise ValueError(f"interpolate_background expects known: bool (B, H, W) = "
                         f"{(batch, height, width)}, got {known.dtype} {tuple(known.shape)}")
    filled = _fill_along(values, known, dim=-1, interior=True)
    rows_known = known.any(dim=-1, keepdim=True).expand(batch, height, width)
    filled = _fill_along(filled, rows_known, dim=-2, interior=False)
    return filled


def fill_holes(disparity: torch.Tensor, has_estimate: torch.Tensor) -> torch.Tensor:
    """A sparse disparity made dense by the classic *background* fill, ``(H, W) -> (H, W)``.

    Every pixel without an estimate takes the nearest estimates to its left and right on its
    row, :math:`\\hat d(x) = \\min(d(x_\\mathrm{left}), d(x_\\mathrm{right}))` (the smaller,
    farther one; the nearest one at the start or end of a row): the holes of the left-right
    check are occlusions, and an occluded pixel belongs to the background surface beside the
    occluder. Rows with no estimate at all then take the same rule along their column, from
    the nearest filled rows above and below. A map with no estimate anywhere becomes 0.

    The difference from :func:`interpolate_background` (KITTI's devkit) is in those empty
    rows only: the devkit copies the nearest estimated row into the empty rows at the top and
    bottom but leaves an empty row *between* two estimated rows a hole (0); here it takes the
    smaller of the rows above and below, so that every pixel of the dense map is an estimate.
    """
    if disparity.shape != has_estimate.shape or disparity.dim() != 2:
        raise ValueError("fill_holes expects disparity and has_estimate of the same shape (H, W), "
                         f"got {tuple(disparity.shape)} and {tuple(has_estimate.shape)}")
    filled = _fill_along(disparity[None, None], has_estimate[None], dim=-1, interior=True)
    rows_known = has_estimate.any(dim=-1, keepdim=True).expand_as(has_estimate)[None]
    return _fill_along(filled, rows_known, dim=-2, interior=True)[0, 0]


def _fill_along(values: torch.Tensor, known: torch.Tensor, dim: int,
                interior: bool) -> torch.Tensor:
    """Fill holes along ``dim`` (-1: rows, -2: columns) from the nearest known neighbours.

    Holes with a known neighbour on one side only copy it; holes between two known pixels take
    their minimum if ``interior``, else stay (value 0).
    """
    size = values.shape[dim]
    shape = [1] * values.dim()
    shape[dim] = size
    index = torch.arange(size, device=values.device).reshape(shape[1:])  # over (H, W)
    before = torch.where(known, index, -1).cummax(dim=dim).values
    after = torch.where(known, index, size).flip(dim).cummin(dim=dim).values.flip(dim)
    has_before, has_after = before >= 0, after < size

    def gather(positions):
        positions = positions.clamp(0, size - 1)[:, None].expand_as(values)
        return values.gather(dim, positions)

    from_before, from_after = gather(before), gather(after)
    between = torch.minimum(from_before, from_after) if interior else torch.zeros_like(values)
    filled = torch.where((has_before & has_after)[:, None], between,
                         torch.where(has_before[:, None], from_before, from_after))
    hole = (~known & (has_before | has_after))[:, None]
    return torch.where(hole, filled, torch.where(known[:, None], values, 0.0))


# ----------------------------------------------------------------------------- inputs

def _as_maps(name: str, sample: dict, batched: bool) -> dict[str, torch.Tensor]:
    """``flow (B, 2, H, W)``, ``disp1, disp2 (B, 1, H, W)`` from a pred or target dict."""
    missing = [key for key in ("flow", "disp1", "disp2") if key not in sample]
    if missing:
        raise KeyError(f"kitti_sceneflow_errors expects {name} with keys flow, disp1, disp2; "
                       f"{name} has {sorted(sample)}")
    flow = sample["flow"] if batched else sample["flow"][None]
    if flow.dim() != 4 or flow.shape[1] != 2:
        raise ValueError(f"{name}['flow'] must be (2, H, W) or (B, 2, H, W), "
                         f"got {tuple(sample['flow'].shape)}")
    maps = {"flow": flow.float()}
    for key in ("disp1", "disp2"):
        disparity = sample[key] if batched else sample[key][None]
        if disparity.dim() == 3:
            disparity = disparity[:, None]
        if disparity.shape != (flow.shape[0], 1, *flow.shape[-2:]):
            raise ValueError(f"{name}[{key!r}] must be (B, H, W) or (B, 1, H, W) matching the "
                             f"flow {tuple(flow.shape)}, got {tuple(sample[key].shape)}")
        maps[key] = disparity.float()
    return maps


def _masks(name: str, sample: dict, batched: bool, like: torch.Tensor,
           default_all: bool) -> dict[str, torch.Tensor]:
    """``valid_flow, valid_disp1, valid_disp2`` as bool ``(B, H, W)``; each falls back on
    ``valid``, and (for a prediction) on "estimated everywhere"."""
    masks = {}
    for key in ("flow", "disp1", "disp2"):
        mask = sample.get(f"valid_{key}", sample.get("valid"))
        if mask is None:
            if not default_all:
                raise KeyError(f"{name} needs validity masks: valid_flow, valid_disp1, "
                               f"valid_disp2 (or one valid for all); it has {sorted(sample)}")
            mask = torch.ones(like.shape[0], *like.shape[-2:], dtype=torch.bool,
                              device=like.device)
        mask = mask if batched else mask[None]
        if mask.dim() == 4 and mask.shape[1] == 1:
            mask = mask[:, 0]
        if mask.dtype != torch.bool or mask.shape != (like.shape[0], *like.shape[-2:]):
            raise ValueError(f"{name}'s mask for {key} must be bool (B, H, W) = "
                             f"{(like.shape[0], *like.shape[-2:])}, got {mask.dtype} "
                             f"{tuple(mask.shape)}")
        masks[key] = mask
    return masks


def _outlier_map(pred: torch.Tensor, target: torch.Tensor, kind: str) -> torch.Tensor:
    """KITTI's outlier test per pixel, bool ``(B, H, W)``, through ``outlier_rate`` (one rule
    for the whole course): every pixel is passed as its own 1 x 1 image, so its per-image rate
    is 1 for an outlier and 0 otherwise."""
    batch, channels, height, width = pred.shape

    def as_pixels(x):
        pixels = x.permute(0, 2, 3, 1).reshape(batch * height * width, channels, 1, 1)
        return pixels[:, 0] if kind == "disparity" else pixels

    rate = outlier_rate(as_pixels(pred), as_pixels(target), kind=kind, reduction="per_image")
    return rate.reshape(batch, height, width) > 0.5


# ----------------------------------------------------------------------------- the metric

def kitti_sceneflow_counts(pred: dict, target: dict, obj_map: torch.Tensor | None = None
                           ) -> torch.Tensor:
    """Outliers and valid pixels of one batch, summed as KITTI's devkit sums them.

    Args:
        pred: ``flow (B, 2, H, W)``, ``disp1``, ``disp2`` (``(B, H, W)`` or ``(B, 1, H, W)``),
            pixels; optionally ``valid_flow, valid_disp1, valid_disp2`` (bool ``(B, H, W)``),
            True where the method has an estimate (holes are filled by
            :func:`interpolate_background`). Single samples (no ``B``) work too.
        target: the same maps and the ground truth's masks ``valid_flow, valid_disp1,
            valid_disp2``, or one ``valid`` for all three.
        obj_map: ``(B, H, W)`` integers, 0 on the background, ``> 0`` on objects; defaults to
            ``target["obj_map"]``, and without either every pixel is background.

    Returns:
        float64 ``(4, 3, 4)``: ``[map, region, column]`` for ``MAPS = (D1, D2, Fl, SF)``,
        ``REGIONS = (bg, fg, all)`` and ``COLUMNS = (outliers, pixels, outliers_estimated,
        pixels_estimated)``. Counts of several batches add up.
    """
    if "flow" not in pred or not isinstance(pred["flow"], torch.Tensor):
        raise KeyError(f"kitti_sceneflow_errors expects pred with keys flow, disp1, disp2; "
                       f"pred has {sorted(pred)}")
    batched = pred["flow"].dim() == 4
    estimate, truth = _as_maps("pred", pred, batched), _as_maps("target", target, batched)
    if estimate["flow"].shape != truth["flow"].shape:
        raise ValueError(f"pred flow {tuple(estimate['flow'].shape)} and target flow "
                         f"{tuple(truth['flow'].shape)} differ in shape")
    estimated = _masks("pred", pred, batched, truth["flow"], default_all=True)
    valid = _masks("target", target, batched, truth["flow"], default_all=False)
    obj_map = target.get("obj_map") if obj_map is None else obj_map
    if obj_map is None:
        foreground = torch.zeros_like(valid["flow"])
    else:
        obj_map = obj_map if batched else obj_map[None]
        if obj_map.shape != valid["flow"].shape:
            raise ValueError(f"obj_map must be (B, H, W) = {tuple(valid['flow'].shape)}, "
                             f"got {tuple(obj_map.shape)}")
        foreground = obj_map > 0
    regions = (~foreground, foreground, torch.ones_like(foreground))

    outliers, rows = {}, {}
    for name, key in _MAP_KEYS.items():
        values = estimate[key]
        if not estimated[key].all():
            values = interpolate_background(values, estimated[key])
        kind = "flow" if key == "flow" else "disparity"
        outliers[name] = _outlier_map(values, truth[key], kind)
        rows[name] = (valid[key], estimated[key])
    outliers["SF"] = outliers["D1"] | outliers["D2"] | outliers["Fl"]
    # the devkit's SF density follows disp1's estimate: ``if (D_orig_0.isValid(u,v))``
    rows["SF"] = (valid["flow"] & valid["disp1"] & valid["disp2"], estimated["disp1"])

    counts = torch.zeros(len(MAPS), len(REGIONS), len(COLUMNS), dtype=torch.float64)
    for m, name in enumerate(MAPS):
        gt_valid, has_estimate = rows[name]
        for r, region in enumerate(regions):
            counted = gt_valid & region
            counts[m, r] = torch.stack([
                (outliers[name] & counted).sum(), counted.sum(),
                (outliers[name] & counted & has_estimate).sum(), (counted & has_estimate).sum(),
            ]).double().cpu()
    return counts


def kitti_rates(counts: torch.Tensor, interpolate: bool = True) -> dict:
    """Outlier rates from (summed) :func:`kitti_sceneflow_counts`.

    Args:
        counts: ``(4, 3, 4)`` counts.
        interpolate: True (the devkit's headline numbers): every valid ground-truth pixel
            counts, holes scored after background interpolation. False: only pixels with an
            estimate count (the devkit's ``_result`` numbers).

    Returns:
        ``{"D1": {"bg", "fg", "all"}, "D2": ..., "Fl": ..., "SF": ..., "density": {"D1", "D2",
        "Fl", "SF"}}``, fractions in ``[0, 1]``; ``nan`` for a region without any valid pixel
        (the devkit prints 0 there). Density: estimated / valid ground-truth pixels (all).
    """
    if counts.shape != (len(MAPS), len(REGIONS), len(COLUMNS)):
        raise ValueError(f"counts must be (4, 3, 4) as from kitti_sceneflow_counts, "
                         f"got {tuple(counts.shape)}")
    numerator, denominator = (0, 1) if interpolate else (2, 3)
    rates = {}
    for m, name in enumerate(MAPS):
        rates[name] = {region: _ratio(counts[m, r, numerator], counts[m, r, denominator])
                       for r, region in enumerate(REGIONS)}
    rates["density"] = {name: _ratio(counts[m, 2, 3], counts[m, 2, 1])
                        for m, name in enumerate(MAPS)}
    return rates


def _ratio(numerator: torch.Tensor, denominator: torch.Tensor) -> float:
    return float(numerator / denominator) if denominator > 0 else float("nan")


def kitti_sceneflow_errors(pred: dict, target: dict, obj_map: torch.Tensor | None = None, *,
                           interpolate: bool = True) -> dict:
    """KITTI 2015's D1, D2, Fl and SF outlier rates (background / foreground / all), pooled
    over the batch as the devkit pools over the dataset; see :func:`kitti_sceneflow_counts` for
    the inputs and :func:`kitti_rates` for the result and ``interpolate``.

    For a whole dataset, add up :func:`kitti_sceneflow_counts` over its batches and call
    :func:`kitti_rates` once (a mean of per-batch rates is *not* KITTI's number).
    """
    return kitti_rates(kitti_sceneflow_counts(pred, target, obj_map), interpolate)
