"""Figures to explore with a slider (:func:`course_lib.viz.explore`): depth, how it is learned
and measured, and how its errors grow.

* :func:`explore_smooth_l1` (notebook 04): the smooth-L1 loss's ``beta`` against L1 and L2;
* :func:`explore_block_matching` (notebook 05): block matching's window and disparity range;
* :func:`explore_disparity_error` (notebooks 05, 07): a disparity error as a depth error,
  ``Z = f b / d``.

Each returns a matplotlib figure drawn at its keyword arguments' values. Depths are metres,
disparities pixels (left image the reference), as everywhere in the course.
"""

from __future__ import annotations

import functools

import matplotlib.pyplot as plt
import numpy as np
import torch

from course_lib.classical import block_matching
from course_lib.geometry import depth_to_disparity, disparity_to_depth
from course_lib.losses import masked_l1, masked_l2, masked_smooth_l1
from course_lib.metrics import bad_pixel_rate, density, epe
from course_lib.viz.images import to_numpy_image

__all__ = ["explore_smooth_l1", "explore_block_matching", "explore_disparity_error"]


def _each_residual(loss, residuals: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """``loss`` of each residual alone (a one-pixel image, target 0) and its derivative."""
    residuals = residuals.double().clone().requires_grad_()
    zero, valid = torch.zeros(1, 1, 1, dtype=torch.float64), torch.ones(1, 1, 1, dtype=torch.bool)
    values = torch.stack([loss(residual.view(1, 1, 1), zero, valid) for residual in residuals])
    slopes, = torch.autograd.grad(values.sum(), residuals)
    return values.detach().numpy(), slopes.numpy()


def explore_smooth_l1(residuals, *, beta: float = 1.0):
    """L1, L2 and smooth-L1 as functions of the residual ``e = pred - true`` (metres), and their
    means on a sample of residuals:

    .. math:: \\rho_{L1}(e) = |e|, \\quad \\rho_{L2}(e) = e^2, \\quad
              \\rho_\\beta(e) = \\begin{cases} e^2/(2\\beta) & |e| < \\beta \\\\
              |e| - \\beta/2 & \\text{else,} \\end{cases} \\qquad
              \\rho_\\beta'(e) = \\mathrm{clip}(e / \\beta, -1, 1).

    Left: the three losses; middle: their derivatives (autograd), the pull of one pixel on the
    prediction; right: each residual's share of each mean loss, so that one sees how much of
    the loss the largest residual is. The curves are the library's losses
    (:func:`~course_lib.losses.masked_smooth_l1` and its neighbours) on one residual at a time.

    Args:
        residuals: the sample, a 1-D tensor (or anything ``torch.as_tensor`` takes), metres.
        beta: smooth-L1's threshold, metres.
    """
    sample = torch.as_tensor(residuals, dtype=torch.float64).flatten()
    losses = {"L1": masked_l1, "L2": masked_l2,
              f"smooth-L1, beta = {beta:g}": functools.partial(masked_smooth_l1, beta=beta)}
    reach = max(1.2 * float(sample.abs().max()), 1.0)  # the same axes for every beta
    grid = torch.linspace(-reach, reach, 241, dtype=torch.float64)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), layout="constrained")
    means, shares = {}, {}
    for name, loss in losses.items():
        values, slopes = _each_residual(loss, grid)
        axes[0].plot(grid.numpy(), values, label=name)
        axes[1].plot(grid.numpy(), slopes, label=name)
        per_residual, _ = _each_residual(loss, sample)
        means[name], shares[name] = per_residual.mean(), per_residual / per_residual.sum()
    axes[0].set(xlabel="residual e (m)", ylabel="loss of one pixel", ylim=(0, 1.5 * reach),
                title="the losses")
    axes[1].set(xlabel="residual e (m)", ylabel="d loss / d e", ylim=(-4, 4),
                title="their gradients: the pull of one pixel")
    for axis in axes[:2]:
        axis.plot(sample.numpy(), np.zeros(len(sample)), "k|", markersize=12, label="the sample")
        axis.axvspan(-beta, beta, color="tab:green", alpha=0.08)
        axis.legend(fontsize=7)
    width = 0.8 / len(losses)
    for k, (name, share) in enumerate(shares.items()):
        axes[2].bar(np.arange(len(sample)) + (k - 1) * width, 100 * share, width, label=name)
    axes[2].set_xticks(range(len(sample)), [f"{e:+.2g}" for e in sample.tolist()])
    axes[2].set(xlabel="residual of the sample (m)", ylabel="share of the mean loss (%)",
                title="who makes the loss")
    axes[2].legend(fontsize=7)
    largest = int(sample.abs().argmax())
    smooth = list(losses)[-1]
    fig.suptitle(f"beta = {beta:g} m (green: |e| < beta, the quadratic part). Mean loss: "
                 + ", ".join(f"{name.split(',')[0]} {mean:.3f}" for name, mean in means.items())
                 + f"; the residual {sample[largest]:+.2g} m is "
                 f"{100 * shares[smooth][largest]:.0f} % of the smooth-L1 loss", fontsize=10)
    return fig


def explore_block_matching(left, right, disparity, valid, *, block_size: int = 9,
                           max_disparity: int = 24, cost: str = "census"):
    """:func:`~course_lib.classical.block_matching` with its window and range as controls.

    It searches ``d = 0 ... max_disparity`` px for the window cost ``C(d)`` of
    ``block_size x block_size`` pixels and keeps :math:`\\hat d = \\arg\\min_d C(d)` where the
    left-right check agrees. A small window is noisy, a large one blurs the depth edges; a
    point nearer than the range allows (``d > max_disparity``) cannot be found. Panels: the
    left view, the true disparity, the estimate and its error (white: no estimate, or no
    ground truth). The title gives the EPE over the method's own estimates, its density and
    the bad-2 rate with the holes counted as bad (:mod:`course_lib.metrics.stereo`).

    Args:
        left, right: ``(3, H, W)`` images in [0, 1]; disparity: true ``(H, W)`` px; valid: bool
            ``(H, W)``. cost: ``"sad"``, ``"ncc"`` or ``"census"``.
    """
    estimate, has = block_matching(left, right, max_disparity, block_size=block_size, cost=cost)
    scored = has & valid
    error_px = epe(estimate, disparity, scored, kind="disparity").item() if scored.any() else np.nan
    share = density(has, valid).item()
    bad = bad_pixel_rate(estimate, disparity, valid, 2.0, has).item()
    beyond = (disparity[valid] > max_disparity).float().mean().item()
    top = float(disparity[valid].max())
    fig, axes = plt.subplots(1, 4, figsize=(15, 2.9), layout="constrained")
    axes[0].imshow(to_numpy_image(left))
    axes[0].set_title("left view", fontsize=9)
    maps = ((axes[1], torch.where(valid, disparity, np.nan), "true disparity"),
            (axes[2], torch.where(has, estimate, np.nan), f"estimate, d <= {max_disparity} px"))
    for axis, picture, title in maps:
        shown = axis.imshow(picture.numpy(), cmap="magma", vmin=0, vmax=top)
        axis.set_title(title, fontsize=9)
    fig.colorbar(shown, ax=axes[1:3], label="disparity (px)", shrink=0.9)
    wrong = axes[3].imshow(torch.where(scored, (estimate - disparity).abs(), np.nan).numpy(),
                           cmap="inferno", vmin=0, vmax=5)
    fig.colorbar(wrong, ax=axes[3], label="|error| (px)", extend="max")
    axes[3].set_title("error of the estimate", fontsize=9)
    for axis in axes:
        axis.set_axis_off()
    fig.suptitle(f"{cost} block matching, {block_size} x {block_size} window, d = 0 ... "
                 f"{max_disparity} px: EPE {error_px:.2f} px over its estimates, density "
                 f"{share:.0%}, bad-2 with holes {bad:.0%}; {beyond:.0%} of the valid pixels "
                 f"have d > {max_disparity} px", fontsize=10)
    return fig


def explore_disparity_error(fx: float, baseline: float, *, depth: float = 10.0,
                            disparity_error: float = 0.5, max_depth: float = 40.0):
    """How a disparity error ``delta`` becomes a depth error, through ``Z = f b / d``:

    .. math:: Z_{\\pm} = \\frac{f b}{d \\mp \\delta}, \\qquad
              \\delta Z \\approx \\frac{Z^2}{f b}\\, \\delta .

    Left: the hyperbola ``Z(d)`` with the band ``d +- delta`` around the point at ``depth``
    and the depths it allows. Right: the far and near errors against the depth, exact and
    linearised. A depth *change* between two frames (the ``Z`` part of scene flow's motion) takes
    the errors of two disparities: up to the far error of one plus the near error of the other.
    ``d <= delta`` reaches infinity.

    Args:
        fx: focal length (px); baseline: metres; depth, max_depth: metres; disparity_error:
            ``delta`` in pixels.
    """
    focal_baseline = fx * baseline
    d = float(depth_to_disparity(depth, fx, baseline))
    near = float(disparity_to_depth(d + disparity_error, fx, baseline))
    far = float(disparity_to_depth(d - disparity_error, fx, baseline)) if d > disparity_error \
        else np.inf
    depths = np.linspace(0.5, max_depth, 300)
    disparities = depth_to_disparity(depths, fx, baseline)
    with np.errstate(divide="ignore"):
        far_side = np.where(disparities > disparity_error,
                            disparity_to_depth(np.maximum(disparities - disparity_error, 1e-9), fx,
                                               baseline) - depths, np.inf)
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.8), layout="constrained")
    axes[0].plot(disparities, depths, "k")
    axes[0].axvspan(d - disparity_error, d + disparity_error, color="tab:blue", alpha=0.2,
                    label=f"d +- {disparity_error:g} px")
    axes[0].axhspan(near, min(far, max_depth), color="tab:orange", alpha=0.2,
                    label="the depths it allows")
    axes[0].plot(d, depth, "o", color="tab:red")
    axes[0].set(xlabel="disparity d (px)", ylabel="depth Z (m)", ylim=(0, max_depth),
                xlim=(0, float(depth_to_disparity(1.0, fx, baseline))),
                title=f"Z = f b / d, f b = {focal_baseline:.1f} px m")
    axes[0].legend(fontsize=8)
    near_side = depths - disparity_to_depth(disparities + disparity_error, fx, baseline)
    axes[1].plot(depths, far_side, label="exact, far side: f b / (d - delta) - Z")
    axes[1].plot(depths, near_side, label="exact, near side: Z - f b / (d + delta)")
    axes[1].plot(depths, depths ** 2 / focal_baseline * disparity_error, "k--",
                 label="linearised: Z^2 delta / (f b)")
    axes[1].plot(depths, far_side + near_side, ":", color="0.4",
                 label="a depth change (two disparities): far + near")
    axes[1].axvline(depth, color="tab:red", lw=0.8)
    axes[1].set(xlabel="depth Z (m)", ylabel="depth error (m)", xlim=(0, max_depth),
                ylim=(0, max_depth / 2),
                title="error against distance: it grows like Z^2")
    axes[1].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"Z = {depth:.1f} m is d = {d:.2f} px; an error of +-{disparity_error:g} px puts "
                 f"it between {near:.2f} and {far:.2f} m "
                 f"(-{depth - near:.2f} / +{far - depth:.2f} m); a depth change between two frames "
                 f"there can be off by {far - near:.2f} m", fontsize=10)
    return fig
