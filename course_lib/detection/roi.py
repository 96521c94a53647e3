"""RoI pooling and RoI Align: a fixed-size feature grid for every box, whatever its size.

Fast R-CNN (Girshick, ICCV 2015, Sec. 2.1) runs the backbone once per image and cuts every
proposal out of the shared feature map. Boxes are in image pixels; ``spatial_scale`` maps them
onto a feature map of stride ``s`` (``spatial_scale = 1 / s``). Both operations split the box
into ``output_size = (PH, PW)`` bins:

* ``roi_pool`` (Fast R-CNN) rounds the box to whole feature cells and takes the maximum of each
  bin: the rounding shifts the box by up to half a cell (``s / 2`` pixels).
* ``roi_align`` (He et al., "Mask R-CNN", ICCV 2017, Sec. 3) does not round: it averages
  ``sampling_ratio x sampling_ratio`` bilinear samples at regular points inside every bin
  (``sampling_ratio = -1``: ``ceil(box size / output size)`` samples per bin, per box).
  With ``aligned=True`` the box is shifted by half a pixel, so that a feature cell's value sits
  at its centre (cell ``j`` covers ``[j, j + 1]`` and its sample point is ``j + 0.5``).

Semantics are those of ``torchvision.ops.roi_pool`` / ``roi_align`` (their CPU kernels), so a
student can switch. ``rois`` is either a tensor ``(K, 5)`` of rows ``[batch_index, x1, y1, x2, y2]``
or a list of ``(L_b, 4)`` tensors, one per image of the batch.

Bilinear sampling at ``(x, y)`` weighs the four neighbouring cells by ``(1 - |x - j|)(1 - |y - i|)``,
and that weight is a product of a weight on rows and a weight on columns. So for one box,
every average of samples is ``W_y F W_x^T``: two small matrix products, ``W_y (PH, H)`` and
``W_x (PW, W)`` holding the summed sample weights. That is how :func:`roi_align` computes it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["rois_to_tensor", "roi_align", "roi_pool", "crop_and_resize"]

_FILE = "course_lib/detection/roi.py"


def rois_to_tensor(rois, batch_size: int | None = None) -> torch.Tensor:
    """``rois`` as a ``(K, 5)`` tensor ``[batch_index, x1, y1, x2, y2]`` (a list of ``(L, 4)`` too)."""
    if isinstance(rois, (list, tuple)):
        if any(b.dim() != 2 or b.shape[-1] != 4 for b in rois):
            raise ValueError(f"a list of rois must hold (L, 4) tensors, got shapes "
                             f"{[tuple(b.shape) for b in rois]} ({_FILE})")
        parts = [torch.cat([torch.full((len(b), 1), float(i), dtype=b.dtype, device=b.device), b],
                           dim=1) for i, b in enumerate(rois) if b.numel() > 0]
        return torch.cat(parts) if parts else torch.zeros(0, 5)
    if not isinstance(rois, torch.Tensor) or rois.dim() != 2 or rois.shape[1] != 5:
        shape = tuple(rois.shape) if isinstance(rois, torch.Tensor) else type(rois).__name__
        raise ValueError(f"rois must be a (K, 5) tensor [batch_index, x1, y1, x2, y2] or a list "
                         f"of (L, 4) tensors, got {shape} ({_FILE})")
    return rois


def _check(features: torch.Tensor, output_size) -> tuple[int, int]:
    if not isinstance(features, torch.Tensor) or features.dim() != 4:
        shape = tuple(features.shape) if isinstance(features, torch.Tensor) else type(features)
        raise ValueError(f"features must be a (B, C, H, W) tensor, got {shape} ({_FILE})")
    if isinstance(output_size, int):
        return output_size, output_size
    return tuple(output_size)


def _pooling_inputs(features: torch.Tensor, rois, output_size):
    """``(rois (K, 5), output (K, C, PH, PW) of zeros, (PH, PW))``, the checked inputs of a
    pooling."""
    out_h, out_w = _check(features, output_size)
    rois = rois_to_tensor(rois).to(features.dtype)
    output = features.new_zeros(len(rois), features.shape[1], out_h, out_w)
    return rois, output, (out_h, out_w)


def _linear_weights(coords: torch.Tensor, valid: torch.Tensor, length: int) -> torch.Tensor:
    """Summed 1D bilinear weights ``(K, P, length)`` of samples ``coords (K, P, G)``.

    As torchvision's ``bilinear_interpolate``: a sample outside ``[-1, length]`` counts zero;
    coordinates below 0 are clamped to 0; at or beyond the last cell the sample takes it.
    """
    inside = valid & (coords >= -1.0) & (coords <= length)
    y = coords.clamp(min=0)
    low = y.floor().long()
    at_end = low >= length - 1
    low = torch.where(at_end, torch.full_like(low, length - 1), low)
    high = torch.where(at_end, low, low + 1)
    y = torch.where(at_end, low.to(y.dtype), y)
    frac = y - low.to(y.dtype)
    weight_low, weight_high = (1 - frac) * inside, frac * inside
    weights = torch.zeros(*coords.shape[:2], length, dtype=coords.dtype, device=coords.device)
    weights.scatter_add_(2, low.clamp(max=length - 1), weight_low)
    weights.scatter_add_(2, high.clamp(max=length - 1), weight_high)
    return weights


def _sample_points(start: torch.Tensor, size: torch.Tensor, bins: int, grid: torch.Tensor):
    """Sample points ``(K, bins, G)``, ``start + (p + (g + 0.5) / grid) * bin``, and their validity."""
    most = max(int(grid.max()), 1) if grid.numel() else 1
    bin_size = (size / bins)[:, None, None]
    p = torch.arange(bins, dtype=start.dtype, device=start.device)[None, :, None]
    g = torch.arange(most, dtype=start.dtype, device=start.device)[None, None, :]
    safe_grid = grid.clamp(min=1).to(start.dtype)[:, None, None]
    coords = start[:, None, None] + p * bin_size + (g + 0.5) * bin_size / safe_grid
    valid = g < grid[:, None, None]
    return coords, valid.expand_as(coords)


def roi_align(features: torch.Tensor, rois, output_size, spatial_scale: float = 1.0,
              sampling_ratio: int = -1, aligned: bool = False) -> torch.Tensor:
    """RoI Align: ``(K, C, PH, PW)`` averages of bilinear samples of ``features (B, C, H, W)``.

    Box ``[x1, y1, x2, y2]`` becomes ``[x1 s - o, y1 s - o, x2 s - o, y2 s - o]`` on the feature
    map, with ``s = spatial_scale`` and ``o = 0.5`` if ``aligned`` else ``0`` (then a box is at
    least one cell wide). Bin ``(p, q)`` averages the samples at
    ``y = y1' + (p + (i + 0.5) / n_y) h / PH`` and ``x = x1' + (q + (j + 0.5) / n_x) w / PW``.
    """
    rois, output, (out_h, out_w) = _pooling_inputs(features, rois, output_size)
    if len(rois) == 0:
        return output
    height, width = features.shape[-2:]
    offset = 0.5 if aligned else 0.0
    x1, y1, x2, y2 = (rois[:, i] * spatial_scale - offset for i in range(1, 5))
    roi_w, roi_h = x2 - x1, y2 - y1
    if not aligned:
        roi_w, roi_h = roi_w.clamp(min=1.0), roi_h.clamp(min=1.0)
    if sampling_ratio > 0:
        grid_h = grid_w = torch.full((len(rois),), sampling_ratio, device=rois.device)
    else:
        grid_h, grid_w = torch.ceil(roi_h / out_h).long(), torch.ceil(roi_w / out_w).long()
    ys, valid_y = _sample_points(y1, roi_h, out_h, grid_h)
    xs, valid_x = _sample_points(x1, roi_w, out_w, grid_w)
    rows = _linear_weights(ys, valid_y, height)  # (K, PH, H)
    cols = _linear_weights(xs, valid_x, width)   # (K, PW, W)
    count = (grid_h * grid_w).clamp(min=1).to(features.dtype)[:, None, None, None]
    batch_index = rois[:, 0].long()
    for b in torch.unique(batch_index).tolist():
        pick = batch_index == b
        sampled = torch.einsum("kph,chw,kqw->kcpq", rows[pick], features[b], cols[pick])
        output[pick] = sampled / count[pick]
    return output


def _round_half_away(values: torch.Tensor) -> torch.Tensor:
    """C's ``round``: halves go away from zero (``torch.round`` rounds them to even)."""
    return torch.sign(values) * torch.floor(values.abs() + 0.5)


def _bin_masks(start: torch.Tensor, end: torch.Tensor, bins: int, length: int) -> torch.Tensor:
    """``(K, bins, length)`` bool: cell ``j`` in bin ``p`` of a box spanning cells ``start..end``."""
    size = (end - start + 1).clamp(min=1).to(torch.float64)
    bin_size = (size / bins)[:, None]
    p = torch.arange(bins, dtype=torch.float64, device=start.device)[None, :]
    low = (torch.floor(p * bin_size).long() + start[:, None]).clamp(0, length)
    high = (torch.ceil((p + 1) * bin_size).long() + start[:, None]).clamp(0, length)
    j = torch.arange(length, device=start.device)[None, None, :]
    return (j >= low[..., None]) & (j < high[..., None])


def roi_pool(features: torch.Tensor, rois, output_size, spatial_scale: float = 1.0) -> torch.Tensor:
    """RoI max pooling (Fast R-CNN): ``(K, C, PH, PW)`` maxima of ``features (B, C, H, W)``.

    The box is rounded to cells ``round(x1 s) .. round(x2 s)`` (inclusive, at least one), split
    into bins ``[floor(p h / PH), ceil((p + 1) h / PH))``; an empty bin gives 0.
    """
    rois, output, (out_h, out_w) = _pooling_inputs(features, rois, output_size)
    if len(rois) == 0:
        return output
    height, width = features.shape[-2:]
    x1, y1, x2, y2 = (_round_half_away(rois[:, i] * spatial_scale).long() for i in range(1, 5))
    rows = _bin_masks(y1, y2, out_h, height)  # (K, PH, H)
    cols = _bin_masks(x1, x2, out_w, width)   # (K, PW, W)
    batch_index = rois[:, 0].long()
    low = torch.finfo(features.dtype).min
    for b in torch.unique(batch_index).tolist():
        pick = batch_index == b
        fmap = features[b][None, :, :, None, :]                       # (1, C, H, 1, W)
        by_col = fmap.masked_fill(~cols[pick][:, None, None], low).amax(-1)  # (k, C, H, PW)
        by_row = by_col[:, :, None].masked_fill(~rows[pick][:, None, :, :, None], low)
        pooled = by_row.amax(3)                                       # (k, C, PH, PW)
        empty = ~(rows[pick].any(-1)[:, :, None] & cols[pick].any(-1)[:, None, :])
        output[pick] = pooled.masked_fill(empty[:, None], 0.0)
    return output


def crop_and_resize(images: torch.Tensor, rois, size: int) -> torch.Tensor:
    """Warp every box of ``images (B, C, H, W)`` to ``(K, C, size, size)``, bilinearly (R-CNN's crop).

    Output pixel ``(i, j)`` samples the image at ``x = x1 + (j + 0.5) (x2 - x1) / size``,
    ``y = y1 + (i + 0.5) (y2 - y1) / size`` (pixel centres at ``+0.5``), zero outside the image;
    this is ``F.grid_sample`` with ``align_corners=False``. Unlike :func:`roi_align` it takes one
    sample per output pixel, so its cost does not grow with the size of the image.
    """
    rois = rois_to_tensor(rois).to(images.dtype)
    _, channels, height, width = images.shape
    output = images.new_zeros(len(rois), channels, size, size)
    steps = (torch.arange(size, dtype=images.dtype, device=images.device) + 0.5) / size
    xs = rois[:, 1:2] + steps[None] * (rois[:, 3:4] - rois[:, 1:2])  # (K, size) pixels
    ys = rois[:, 2:3] + steps[None] * (rois[:, 4:5] - rois[:, 2:3])
    grid = torch.stack([(2 * xs / width - 1)[:, None, :].expand(-1, size, -1),
                        (2 * ys / height - 1)[:, :, None].expand(-1, -1, size)], dim=-1)
    batch_index = rois[:, 0].long()
    for b in torch.unique(batch_index).tolist():
        pick = batch_index == b
        image = images[b:b + 1].expand(int(pick.sum()), -1, -1, -1)
        output[pick] = F.grid_sample(image, grid[pick], mode="bilinear", padding_mode="zeros",
                                     align_corners=False)
    return output
