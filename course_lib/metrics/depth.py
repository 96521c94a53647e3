"""The standard depth-evaluation metrics (Eigen et al. 2014; the definitions monodepth2 uses).

Over the valid pixels ``i`` with predicted depth ``p_i`` and true depth ``g_i`` (metres):

.. math::
    \\mathrm{AbsRel} = \\tfrac{1}{n}\\sum \\frac{|g_i - p_i|}{g_i},\\quad
    \\mathrm{SqRel} = \\tfrac{1}{n}\\sum \\frac{(g_i - p_i)^2}{g_i},\\quad
    \\mathrm{RMSE} = \\sqrt{\\tfrac{1}{n}\\sum (g_i - p_i)^2},

.. math::
    \\mathrm{RMSE}_{\\log} = \\sqrt{\\tfrac{1}{n}\\sum (\\ln g_i - \\ln p_i)^2},\\quad
    \\log_{10} = \\tfrac{1}{n}\\sum |\\log_{10} g_i - \\log_{10} p_i|,\\quad
    \\delta_k = \\tfrac{1}{n}\\#\\Big\\{\\max\\big(\\tfrac{g_i}{p_i}, \\tfrac{p_i}{g_i}\\big) < 1.25^k\\Big\\}.

``average="image"`` computes each metric per image and averages over the images
(monodepth2's protocol, every image weighs the same); ``average="pixel"`` pools all valid
pixels of the batch. Lower is better except for the ``delta`` accuracies. Computed in float64.
"""

from __future__ import annotations

import torch

from course_lib.conventions import depth_batch

__all__ = ["METRIC_NAMES", "LOWER_IS_BETTER", "EIGEN_CROP", "eigen_crop_mask", "median_scale",
           "depth_metrics"]

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "delta1", "delta2", "delta3")
LOWER_IS_BETTER = {name: not name.startswith("delta") for name in METRIC_NAMES}

# Eigen et al.'s evaluation crop of the 480 x 640 NYUv2 images: rows 45..470, columns 41..600.
EIGEN_CROP = (slice(45, 471), slice(41, 601))


def eigen_crop_mask(height: int = 480, width: int = 640) -> torch.Tensor:
    """Bool ``(480, 640)`` mask that is True inside Eigen's NYUv2 crop (only defined at 480x640)."""
    if (height, width) != (480, 640):
        raise ValueError(f"the Eigen crop is defined for 480x640 NYUv2 images, got {height}x{width}")
    mask = torch.zeros(height, width, dtype=torch.bool)
    mask[EIGEN_CROP] = True
    return mask


def _sums(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> dict:
    """Per-image sums over valid pixels ``(B,)`` of each metric's summand, and the counts."""
    ones = torch.ones_like(target)
    g, p = torch.where(valid, target, ones), torch.where(valid, pred, ones)
    ratio = torch.maximum(g / p, p / g)

    def total(values):
        return torch.where(valid, values, 0 * ones).sum(dim=(1, 2))

    return {
        "count": valid.sum(dim=(1, 2)).to(target.dtype),
        "abs_rel": total((g - p).abs() / g), "sq_rel": total((g - p) ** 2 / g),
        "rmse": total((g - p) ** 2), "rmse_log": total((g.log() - p.log()) ** 2),
        "log10": total((g.log10() - p.log10()).abs()),
        **{f"delta{k}": total((ratio < 1.25 ** k).to(g.dtype)) for k in (1, 2, 3)},
    }


def median_scale(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Scale each predicted map by ``median(g) / median(p)`` over its valid pixels (``(B, H, W)``).

    Used to evaluate models that know depth only up to scale (monodepth2, Zhou et al. 2017).
    """
    scales = [target[b][valid[b]].median() / pred[b][valid[b]].median() if valid[b].any()
              else pred.new_tensor(1.0) for b in range(pred.shape[0])]
    return pred * torch.stack(scales).view(-1, 1, 1)


def depth_metrics(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, *,
                  median_scaling: bool = False, eigen_crop: bool = False,
                  average: str = "image") -> dict[str, float]:
    """The eight standard metrics of predicted against true depth.

    Args:
        pred: ``(B, 1, H, W)`` or ``(B, H, W)`` predicted depth, metres, positive.
        target: ``(B, H, W)`` true depth, metres.
        valid: bool ``(B, H, W)``; only these pixels count.
        median_scaling: rescale each prediction by the ratio of medians first.
        eigen_crop: also restrict to Eigen's crop (480 x 640 NYUv2 images only).
        average: ``"image"`` (mean of per-image metrics) or ``"pixel"`` (all pixels pooled).

    Returns:
        ``{name: value}`` for the names in :data:`METRIC_NAMES` (deltas as fractions in [0, 1]).
    """
    if average not in ("image", "pixel"):
        raise ValueError(f"average must be 'image' or 'pixel', got {average!r}")
    pred, target, valid = depth_batch(pred, target, valid)
    pred, target = pred.detach().double(), target.detach().double()
    if eigen_crop:
        valid = valid & eigen_crop_mask(*valid.shape[-2:]).to(valid.device)
    if (pred[valid] <= 0).any():
        raise ValueError("predicted depth must be positive on the valid pixels")
    if median_scaling:
        pred = median_scale(pred, target, valid)
    sums = _sums(pred, target, valid)
    count = sums.pop("count")
    if average == "pixel":
        means = {name: value.sum() / count.sum() for name, value in sums.items()}
    else:
        keep = count > 0
        means = {name: value[keep] / count[keep] for name, value in sums.items()}
    results = {}
    for name, mean in means.items():
        mean = mean.sqrt() if name in ("rmse", "rmse_log") else mean
        results[name] = float(mean.mean())
    return results
