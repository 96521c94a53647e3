"""A figure to explore with sliders (:func:`course_lib.viz.explore`, notebook 01): where a
convolution's kernel lands for a kernel size ``k``, stride ``s``, padding ``p`` and dilation
``d``, and how large its output is,

.. math:: n_{out} = \\left\\lfloor \\frac{n + 2p - d\\,(k - 1) - 1}{s} \\right\\rfloor + 1

(:func:`course_lib.models.conv_output_size`; the diagrams of Dumoulin & Visin 2016, "A guide
to convolution arithmetic for deep learning").
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import torch
import torch.nn.functional as F
from matplotlib.patches import Rectangle

from course_lib.models import conv_output_size

__all__ = ["explore_conv_geometry"]

FIRST, SECOND = "tab:blue", "tab:orange"  # the first two output units of the top row


def _draw_cells(axis, first: int, stop: int, fill, edge: str = "0.6") -> None:
    """Unit squares for the cells ``first ... stop - 1`` in both directions."""
    for row in range(first, stop):
        for col in range(first, stop):
            axis.add_patch(Rectangle((col - 0.5, row - 0.5), 1, 1, facecolor=fill(row, col),
                                     edgecolor=edge, linewidth=0.6))


def explore_conv_geometry(image, *, kernel_size: int = 3, stride: int = 1, padding: int = 0,
                          dilation: int = 1, grid_size: int = 9):
    """The kernel's taps on a small input, the output's size, and ``image`` through the layer.

    Left: a ``grid_size x grid_size`` input, its padding (grey, zeros) and the ``k x k`` taps
    of the first two output units of the top row (blue, orange): the second is ``s`` pixels to
    the right, the taps are ``d`` pixels apart and span ``d (k - 1) + 1``. Middle: the output
    grid. Right: ``image`` filtered with a ``k x k`` mean kernel and the same stride, padding
    and dilation (``torch.nn.functional.conv2d``), drawn at its own pixel size over the
    input's extent, so that a stride of 2 leaves a quarter of the area.

    Args:
        image: grey ``(H, W)`` array in [0, 1]. kernel_size, stride, padding, dilation: the
            layer's ``k, s, p, d`` (pixels). grid_size: ``n`` of the diagram.
    """
    k, s, p, d, n = kernel_size, stride, padding, dilation, grid_size
    n_out = conv_output_size(n, k, s, p, d)
    span = d * (k - 1) + 1
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4), layout="constrained",
                             gridspec_kw={"width_ratios": [1, 1, 1.2]})
    _draw_cells(axes[0], -p, n + p, lambda r, c: "white" if 0 <= r < n and 0 <= c < n else "0.85")
    taps = np.arange(k) * d - p
    for unit, colour, offset in ((0, FIRST, -0.15), (1, SECOND, 0.15)):
        if unit == 0 or unit < n_out:  # the first unit's taps show why there is no output
            cols, rows = np.meshgrid(taps + unit * s, taps)
            axes[0].plot(cols.ravel() + offset, rows.ravel() + offset, "o", color=colour,
                         markersize=5, label=f"taps of output unit (0, {unit})")
    limits = (-p - 0.5 - 0.2, max(n + p, span - p) - 0.5 + 0.2)
    axes[0].set(xlim=limits, ylim=limits[::-1], aspect="equal", xticks=[], yticks=[],
                title=f"input {n} x {n}, padding {p} (grey: zeros)\nkernel span d(k-1)+1 = {span}")
    axes[0].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=2,
                   frameon=False)
    if n_out >= 1:
        colours = {(0, 0): FIRST, (0, 1): SECOND}
        _draw_cells(axes[1], 0, n_out, lambda r, c: colours.get((r, c), "white"))
    axes[1].set(xlim=(-0.7, max(n_out, 1) - 0.3), ylim=(max(n_out, 1) - 0.3, -0.7),
                aspect="equal", xticks=[], yticks=[],
                title=f"output {max(n_out, 0)} x {max(n_out, 0)}" if n_out >= 1 else
                "no output: the span is wider\nthan the padded input")
    photo = torch.as_tensor(np.asarray(image, dtype=np.float32))
    height, width = photo.shape
    if conv_output_size(min(height, width), k, s, p, d) >= 1:
        mean_kernel = torch.full((1, 1, k, k), 1.0 / k ** 2)
        out = F.conv2d(photo[None, None], mean_kernel, stride=s, padding=p, dilation=d)
        out = out[0, 0].numpy()
        axes[2].imshow(out, cmap="gray", vmin=0, vmax=1,
                       extent=(-0.5, out.shape[1] - 0.5, out.shape[0] - 0.5, -0.5))
        axes[2].set_title(f"image through a {k} x {k} mean filter, drawn at its pixel size:\n"
                          f"({height}, {width}) -> {tuple(out.shape)}", fontsize=9)
    axes[2].add_patch(Rectangle((-0.5, -0.5), width, height, fill=False, linestyle="--",
                                edgecolor="0.5"))
    axes[2].set(xlim=(-0.5, width - 0.5), ylim=(height - 0.5, -0.5), xlabel="x (input px)",
                ylabel="y (input px)")
    fig.suptitle(f"k = {k}, s = {s}, p = {p}, d = {d}: n_out = floor((n + 2p - d(k-1) - 1) / s) + 1"
                 f" = floor(({n} + {2 * p} - {d * (k - 1)} - 1) / {s}) + 1 = {n_out}"
                 + ("" if n_out >= 1 else ": no output"), fontsize=10)
    return fig
