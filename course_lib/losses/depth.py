"""Losses for supervised depth regression, all restricted to the valid pixels.

Shapes: ``pred`` ``(B, 1, H, W)`` or ``(B, H, W)`` and ``target`` ``(B, H, W)`` in metres,
``valid`` bool ``(B, H, W)``. The pixel losses are the mean over all valid pixels of the
batch (each valid pixel weighs the same; a batch without a valid pixel gives ``nan``, which
:func:`course_lib.train.fit` reports as a diverged step):

.. math:: L = \\frac{1}{|V|} \\sum_{i \\in V} \\rho(\\hat d_i - d_i)

with ``rho(e) = |e|`` (L1), ``e^2`` (L2) or the smooth-L1 (Huber) function

.. math:: \\rho_\\beta(e) = \\begin{cases} e^2 / (2\\beta) & |e| < \\beta \\\\
          |e| - \\beta / 2 & \\text{otherwise.} \\end{cases}

The depth paper we reproduce states ``beta = 2`` for its smooth-L1 loss. Its two training
scripts differ: ``part_A/train.py`` (UNet, FPN) runs ``nn.SmoothL1Loss()`` (PyTorch's default
``beta = 1``), ``part_B/train.py`` (ResNet baseline, multi-scale) runs ``nn.SmoothL1Loss(beta=2)``;
both are offered (:data:`CODE_BETA`, :data:`PAPER_BETA`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from course_lib.conventions import depth_batch
from course_lib.losses.ssim import WINDOW_SIZE, ssim_map

__all__ = ["PAPER_BETA", "CODE_BETA", "masked_mean", "masked_l1", "masked_l2",
           "masked_smooth_l1", "smooth_l1_per_image", "PIXEL_LOSSES", "scale_invariant_log_loss",
           "log_depth_l1", "dense_depth_loss"]

PAPER_BETA = 2.0  # what the paper's text states
CODE_BETA = 1.0  # what the UNet/FPN script ran (torch.nn.SmoothL1Loss's default)


def masked_mean(values: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """:math:`\\frac{1}{|V|}\\sum_{i \\in V} x_i` over the True pixels of ``valid`` (``nan`` if
    there are none). Values outside ``valid`` may be ``inf`` or ``nan``: they are never read."""
    return torch.where(valid, values, values.new_zeros(())).sum() / valid.sum()


def masked_l1(pred, target, valid) -> torch.Tensor:
    """Mean absolute error over the valid pixels (metres)."""
    pred, target, valid = depth_batch(pred, target, valid)
    return masked_mean((pred - target).abs(), valid)


def masked_l2(pred, target, valid) -> torch.Tensor:
    """Mean squared error over the valid pixels (square metres)."""
    pred, target, valid = depth_batch(pred, target, valid)
    return masked_mean((pred - target) ** 2, valid)


def masked_smooth_l1(pred, target, valid, beta: float = CODE_BETA) -> torch.Tensor:
    """Smooth-L1 (Huber) loss with threshold ``beta`` (metres) over the valid pixels."""
    if beta <= 0:
        raise ValueError(f"smooth-L1 beta must be positive, got {beta}")
    pred, target, valid = depth_batch(pred, target, valid)
    error = F.smooth_l1_loss(pred, torch.where(valid, target, pred), reduction="none", beta=beta)
    return masked_mean(error, valid)


PIXEL_LOSSES = {"L1": masked_l1, "L2": masked_l2, "smooth-L1": masked_smooth_l1}


def smooth_l1_per_image(pred: torch.Tensor, depth: torch.Tensor, valid: torch.Tensor,
                        beta: float = CODE_BETA) -> float:
    """The test smooth-L1 loss, per image over its valid pixels, then averaged over the images:

    .. math:: \\frac{1}{N}\\sum_{n=1}^{N} \\frac{1}{|V_n|}\\sum_{i \\in V_n}
              \\rho_\\beta(\\hat d_i - d_i),

    as :func:`course_lib.metrics.evaluation.evaluate_depth` averages its metrics (images without
    a valid pixel are skipped). ``pred, depth``: ``(N, H, W)`` metres, ``valid``: bool
    ``(N, H, W)``; ``beta`` in metres, default :data:`CODE_BETA`.
    """
    losses = [masked_smooth_l1(p[None], d[None], v[None], beta=beta)
              for p, d, v in zip(pred.double(), depth.double(), valid) if v.any()]
    return float(torch.stack(losses).mean())


def scale_invariant_log_loss(pred, target, valid, lam: float = 0.5) -> torch.Tensor:
    """Eigen et al.'s scale-invariant log loss (NIPS 2014, eq. 4), averaged over the images.

    .. math:: L = \\frac{1}{n}\\sum_i g_i^2 - \\frac{\\lambda}{n^2}\\Big(\\sum_i g_i\\Big)^2,
              \\qquad g_i = \\log \\hat d_i - \\log d_i,

    over the ``n`` valid pixels of each image. ``lam = 1`` makes it blind to a global scale
    of the prediction; the paper trains with ``lam = 0.5``. Images without a valid pixel are
    skipped.
    """
    pred, target, valid = depth_batch(pred, target, valid)
    ones = torch.ones_like(target)
    log_ratio = torch.where(valid, torch.log(torch.where(valid, pred, ones).clamp_min(1e-6))
                            - torch.log(torch.where(valid, target, ones)), 0 * ones)
    count = valid.sum(dim=(1, 2)).to(pred.dtype)
    has_pixels = count > 0
    count = count.clamp_min(1)
    per_image = (log_ratio ** 2).sum(dim=(1, 2)) / count - lam * (
        log_ratio.sum(dim=(1, 2)) / count) ** 2
    return masked_mean(per_image, has_pixels)


def log_depth_l1(log_depth: torch.Tensor, depth: torch.Tensor, near: float,
                 far: float) -> torch.Tensor:
    """L1 in log depth, for a net whose output ``y`` is ``ln Z`` at every pixel:

    .. math:: L = \\frac{1}{N}\\sum_i \\big|\\,y_i - \\ln \\mathrm{clamp}(Z_i, z_n, z_f)\\big|

    with the depth clamped to ``[near, far]`` metres (so the sky's ``inf`` becomes ``far``).
    A log error is a relative error, ``|y - ln Z| ~ |Z_hat - Z| / Z``: for a scene that spans
    1-200 m (a drive) the far pixels count as much as the near ones."""
    return (log_depth - torch.log(depth.clamp(near, far))).abs().mean()


def _gradient_l1(pred_n, target_n, valid) -> torch.Tensor:
    """Mean ``|d_x(pred) - d_x(target)| + |d_y(pred) - d_y(target)|`` over valid pixel pairs."""
    terms = []
    for dim in (1, 2):
        length = pred_n.shape[dim] - 1
        difference = (pred_n.diff(dim=dim) - target_n.diff(dim=dim)).abs()
        pair_valid = valid.narrow(dim, 0, length) & valid.narrow(dim, 1, length)
        total = torch.where(pair_valid, difference, difference.new_zeros(())).sum()
        terms.append(total / pair_valid.sum().clamp_min(1))  # 0 without a valid pair
    return terms[0] + terms[1]


def dense_depth_loss(pred, target, valid, max_depth: float = 10.0,
                     min_depth: float = 0.1) -> torch.Tensor:
    """The DenseDepth loss (Alhashim & Wonka 2018, sec. 3.2) on valid pixels.

    Depth is first normalised to ``y = max_depth / d`` (the paper's reciprocal target), then

    .. math:: L = 0.1\\,L_{depth} + L_{grad} + \\mathrm{clip}\\Big(\\frac{1 - \\mathrm{SSIM}}{2},
              0, 1\\Big),

    with ``L_depth`` the mean ``|y - y_hat|``, ``L_grad`` the L1 distance of the horizontal and
    vertical image gradients, and SSIM (11x11 Gaussian window) with data range
    ``max_depth / min_depth`` averaged over the windows that contain only valid pixels (the
    clip applies to that mean, as in the paper's code).
    ``max_depth, min_depth``: metres (10 m and 0.1 m for NYUv2, as in the paper).
    """
    pred, target, valid = depth_batch(pred, target, valid)
    pred_n = max_depth / pred.clamp_min(min_depth)
    target_n = max_depth / torch.where(valid, target, torch.full_like(target, max_depth))
    depth_term = masked_mean((pred_n - target_n).abs(), valid)
    gradient_term = _gradient_l1(pred_n, target_n, valid)
    similarity = ssim_map(pred_n[:, None], target_n[:, None], data_range=max_depth / min_depth)
    all_valid = -F.max_pool2d(-valid[:, None].to(pred.dtype), WINDOW_SIZE, stride=1) > 0.5
    windows = all_valid.sum()  # no all-valid window: SSIM counts as perfect (1)
    mean_ssim = torch.where(windows > 0, torch.where(all_valid, similarity, 0).sum()
                            / windows.clamp_min(1), 1.0)
    ssim_term = ((1 - mean_ssim) / 2).clamp(0, 1)
    return 0.1 * depth_term + gradient_term + ssim_term
