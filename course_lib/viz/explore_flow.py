"""Figures to explore with a slider (:func:`course_lib.viz.explore`): where flow comes from.

* :func:`explore_aperture` (notebook 02): Lucas-Kanade's window on a flat region, an edge and
  a corner, its structure tensor's eigenvalues and the flow it solves for;
* :func:`explore_correlation_range` (notebook 03): the correlation layer's search window
  against the true motion;
* :func:`explore_forward_flow` (notebook 06): the flow of a camera driving forward, which
  depends on the speed only through ``T / Z``.

Each returns a matplotlib figure drawn at its keyword arguments' values. Flows follow the
course's conventions: ``(2, H, W)`` pixels, ``u`` right and ``v`` down, frame 1 to frame 2.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import torch

from course_lib.classical import (gaussian_blur, image_derivatives, lucas_kanade_increment,
                                  structure_tensor)
from course_lib.geometry import backward_warp, rigid_flow
from course_lib.models import correlation
from course_lib.speed import geometric_speed
from course_lib.viz.flow import flow_to_color, plot_color_wheel, plot_flow
from course_lib.viz.images import one_sample

__all__ = ["explore_aperture", "explore_correlation_range", "explore_forward_flow"]

POINT_COLOURS = ("tab:orange", "tab:cyan", "tab:pink", "tab:olive")


def explore_aperture(image, points: dict, *, window_sigma: float = 2.0,
                     motion: tuple[float, float] = (0.5, 0.5), presmooth: float = 1.0):
    """Lucas-Kanade in one window at each of ``points``: the aperture problem, as a figure.

    Frame 2 is ``image`` moved by ``motion = (u, v)`` pixels (bilinear); both frames are
    smoothed by ``presmooth`` px, as :func:`~course_lib.classical.lucas_kanade` does. At each
    point the Gaussian window of ``window_sigma`` px gives the structure tensor and the flow,

    .. math:: \\sum_q w(q) \\begin{pmatrix} I_x^2 & I_x I_y \\\\ I_x I_y & I_y^2 \\end{pmatrix}
              \\begin{pmatrix} u \\\\ v \\end{pmatrix}
              = -\\sum_q w(q) \\begin{pmatrix} I_x I_t \\\\ I_y I_t \\end{pmatrix}

    (one level, one step: :func:`~course_lib.classical.lucas_kanade_increment`). Each point's
    panel shows the gradients ``(I_x, I_y)`` of the pixels within ``2 sigma`` (more opaque =
    more weight) and the tensor's eigenvalues (intensity^2 per px^2, images in [0, 1]): a dot
    on a flat region (both eigenvalues 0), a line on an edge (one eigenvalue 0: only the flow
    across the edge is found), two directions at a corner.

    Args:
        image: grey ``(H, W)`` array in [0, 1]. points: ``{name: (row, col)}`` pixels, one
            to four of them.
    """
    if not 1 <= len(points) <= len(POINT_COLOURS):
        raise ValueError(f"explore_aperture draws 1 to {len(POINT_COLOURS)} points, got "
                         f"{len(points)} (course_lib/viz/explore_flow.py)")
    grey1 = np.asarray(image, dtype=np.float32)
    shift = -torch.tensor(motion, dtype=torch.float32)[:, None, None].expand(2, *grey1.shape)
    grey2 = backward_warp(torch.from_numpy(grey1)[None], shift)[0][0].numpy()
    if presmooth > 0:
        grey1, grey2 = gaussian_blur(grey1, presmooth), gaussian_blur(grey2, presmooth)
    ix, iy, it = image_derivatives(grey1, grey2)
    flow = lucas_kanade_increment(ix, iy, it, window_sigma)
    tensor = np.stack(structure_tensor(ix, iy, window_sigma))  # (3, H, W): S_xx, S_xy, S_yy
    radius = 2 * window_sigma
    rows, cols = np.indices(grey1.shape)
    limit = 1.1 * float(np.hypot(ix, iy).max()) or 1.0
    fig, axes = plt.subplots(1, 1 + len(points), figsize=(3.6 * (1 + len(points)), 3.6),
                             layout="constrained")
    axes[0].imshow(grey1, cmap="gray", vmin=0, vmax=1)
    arrow = dict(angles="xy", scale_units="xy", scale=0.1, width=0.012)
    for (name, (row, col)), colour, axis in zip(points.items(), POINT_COLOURS, axes[1:]):
        sxx, sxy, syy = tensor[:, row, col]
        largest, smallest = np.linalg.eigvalsh([[sxx, sxy], [sxy, syy]])[::-1]
        u, v = flow[:, row, col]
        axes[0].add_patch(plt.Circle((col, row), radius, fill=False, color=colour, lw=1.5))
        axes[0].quiver(col, row, u, v, color=colour, **arrow)
        distance2 = (rows - row) ** 2 + (cols - col) ** 2
        inside = distance2 <= radius ** 2
        weight = np.exp(-distance2[inside] / (2 * window_sigma ** 2))
        axis.scatter(ix[inside], iy[inside], s=8, c=colour, alpha=np.clip(weight, 0.05, 1))
        axis.set(xlim=(-limit, limit), ylim=(-limit, limit), aspect="equal",
                 xlabel="$I_x$ (per px)", ylabel="$I_y$ (per px)")
        axis.axhline(0, color="0.8", lw=0.5)
        axis.axvline(0, color="0.8", lw=0.5)
        axis.set_title(f"{name}: flow ({u:.2f}, {v:.2f}) px\n"
                       f"eigenvalues {largest:.3g}, {smallest:.3g}", fontsize=9)
    axes[0].quiver(3, 3, *motion, color="white", **arrow)
    axes[0].set_title(f"true motion ({motion[0]:g}, {motion[1]:g}) px (white); arrows x10\n"
                      f"windows of radius 2 sigma = {radius:.1f} px", fontsize=9)
    axes[0].set_axis_off()
    fig.suptitle(f"Lucas-Kanade, window sigma {window_sigma:.1f} px", fontsize=10)
    return fig


def explore_correlation_range(features1, features2, flow, valid, pixel: tuple[int, int], *,
                              max_displacement: int = 4):
    """The correlation layer's search window ``|d_x|, |d_y| <= D`` against the true motion.

    .. math:: c(\\mathbf{x}, \\mathbf{d}) = \\frac{1}{C} \\sum_c f_1(\\mathbf{x})_c\\,
              f_2(\\mathbf{x} + \\mathbf{d})_c, \\qquad \\hat w(\\mathbf{x}) =
              \\arg\\max_{\\mathbf{d}} c(\\mathbf{x}, \\mathbf{d})

    (:func:`~course_lib.models.correlation`, stride 1). Left: the cost volume of ``pixel``,
    with its true motion (red); a motion outside the window has no peak to find. Middle: the
    winner at every pixel; right: the truth, grey where it lies outside the window (its
    rounded ``u`` or ``v`` exceeds ``D``). The title counts the valid pixels whose winner is
    within 1.5 px of the truth, and those whose truth is inside the window.

    Args:
        features1, features2: ``(C, H, W)`` (or a batch of one) of frames 1 and 2.
        flow: true flow ``(2, H, W)`` pixels; valid: bool ``(H, W)``.
        pixel: ``(x, y)`` whose cost volume is drawn. max_displacement: ``D`` in pixels.
    """
    features1, features2 = (one_sample(f, 3, "features")[None] for f in (features1, features2))
    flow, valid, (x, y), d = flow.cpu(), valid.cpu(), pixel, max_displacement
    volume = correlation(features1, features2, max_displacement=d, stride=1)[0].cpu()
    best = volume.argmax(dim=0)
    winner = torch.stack([best % (2 * d + 1) - d, best // (2 * d + 1) - d]).float()
    in_window = (flow.round().abs() <= d).all(dim=0)
    found = ((winner - flow).norm(dim=0) <= 1.5)[valid].float().mean().item()
    inside = in_window[valid].float().mean().item()
    u, v = flow[:, y, x].tolist()
    half = max(d, int(np.ceil(max(abs(u), abs(v)))) + 1) + 0.5
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), layout="constrained")
    shown = axes[0].imshow(volume[:, y, x].view(2 * d + 1, 2 * d + 1).numpy(),
                           extent=(-d - 0.5, d + 0.5, d + 0.5, -d - 0.5))
    fig.colorbar(shown, ax=axes[0], fraction=0.046, label="correlation c")
    axes[0].plot(u, v, "r+", markersize=14, markeredgewidth=2, label=f"true ({u:.1f}, {v:.1f})")
    axes[0].add_patch(plt.Rectangle((-d - 0.5, -d - 0.5), 2 * d + 1, 2 * d + 1, fill=False,
                                    linestyle="--", edgecolor="black", label="search window"))
    axes[0].set(xlim=(-half, half), ylim=(half, -half), xlabel="$d_x$ (px)", ylabel="$d_y$ (px)")
    axes[0].legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2,
                   frameon=False)
    peak = winner[:, y, x].int().tolist()
    axes[0].set_title(f"cost volume at ({x}, {y}): peak ({peak[0]}, {peak[1]})", fontsize=9)
    max_flow = float(flow.norm(dim=0)[valid].max()) or 1.0
    truth = flow_to_color(flow, max_flow)
    truth[(~in_window).numpy()] = 160
    for axis, picture, title in ((axes[1], flow_to_color(winner, max_flow), "argmax of c"),
                                 (axes[2], truth, "truth (grey: outside the window)")):
        axis.imshow(picture)
        axis.plot(x, y, "k+", markersize=10)
        axis.set_title(title, fontsize=9)
        axis.set_axis_off()
    fig.suptitle(f"max displacement D = {d} px: the winner is within 1.5 px of the truth at "
                 f"{found:.0%} of the valid pixels; the truth lies in the window at {inside:.0%}",
                 fontsize=10)
    return fig


def explore_forward_flow(depth, valid, camera, fps: float, *, speed: float = 12.0,
                         depth_scale: float = 1.0, max_flow: float = 8.0):
    """The flow of a camera that drives forward at ``speed`` through a world ``depth_scale``
    times as deep: every pixel moves away from the principal point ``c`` by

    .. math:: |w_r| = \\frac{r\\,T}{s Z - T}, \\qquad r = \\lVert p - c \\rVert, \\quad
              T = \\text{speed} / \\text{fps},

    rendered by :func:`~course_lib.geometry.rigid_flow` (``R = I``, ``t = (0, 0, -T)``). Only
    ``T / (s Z)`` counts: doubling the speed and the depths gives the same flow. The title reads
    the speed back with :func:`~course_lib.speed.geometric_speed` from that flow, once with the
    frame's depth ``Z`` and once with the scaled one ``s Z``.

    Args:
        depth: ``(H, W)`` metres; valid: bool ``(H, W)``, the static pixels of finite depth
            (no hood, no sky; their flow is drawn as 0, as for a point at infinity).
        camera: a :class:`~course_lib.geometry.PinholeCamera`. fps: frames per second.
        speed: m/s. depth_scale: ``s``. max_flow: pixels of full colour in the colour code.
    """
    depth = torch.where(valid, depth, torch.ones_like(depth)).double()
    step = torch.tensor([0.0, 0.0, -speed / fps], dtype=torch.float64)
    flow = rigid_flow(depth_scale * depth, camera.matrix(), torch.eye(3, dtype=torch.float64), step)
    flow = torch.where(valid, flow, torch.zeros_like(flow)).float()
    read = {name: float(geometric_speed(flow[None], scale * depth[None].float(), camera, fps,
                                        valid[None], rotation=False, max_depth=1e9))
            for name, scale in (("frame", 1.0), ("scaled", depth_scale))}
    height, width = depth.shape
    ys, xs = np.mgrid[0:height, 0:width]
    dx, dy = xs - camera.cx, ys - camera.cy
    radius = np.hypot(dx, dy)
    radial = (flow[0].numpy() * dx + flow[1].numpy() * dy) / np.maximum(radius, 1e-9)
    mask = valid.numpy()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4), layout="constrained",
                             gridspec_kw={"width_ratios": [1.6, 0.6, 1.2]})
    plot_flow(flow, axes[0], max_flow, "flow (white: no motion: sky and hood)")
    plot_color_wheel(axes[1], max_flow=max_flow, size=101)
    shown = axes[2].scatter(radius[mask], radial[mask], c=depth_scale * depth.numpy()[mask], s=2,
                            cmap="magma_r", norm="log")
    fig.colorbar(shown, ax=axes[2], label="depth s Z (m)")
    top = max(max_flow, 1.05 * float(radial[mask].max(initial=0.0)))
    axes[2].set(xlabel="r: distance from the principal point (px)", ylabel="radial flow |w_r| (px)",
                ylim=(0, top), title="radial flow: larger far out and near")
    fig.suptitle(f"{speed:.1f} m/s through a world {depth_scale:g} x as deep: the flow of "
                 f"{speed / depth_scale:.1f} m/s through this frame's world\n"
                 f"speed read from this flow: {read['frame']:.1f} m/s with the frame's depth, "
                 f"{read['scaled']:.1f} m/s with the scaled depth", fontsize=10)
    return fig
