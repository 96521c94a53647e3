"""Classical (non-learned) optical flow: Lucas-Kanade and Horn-Schunck, and OpenCV's methods.

All four methods share one model of the images, *brightness constancy*: a point keeps its
brightness as it moves, :math:`I_2(x + u, y + v) = I_1(x, y)`. A first-order Taylor expansion
of the left side around ``(x, y)`` turns it into one linear equation per pixel,

.. math:: I_x u + I_y v + I_t = 0, \\qquad I_t = I_2 - I_1,

two unknowns for one equation (the aperture problem). Lucas-Kanade adds equations by assuming
the flow is constant in a small window; Horn-Schunck adds a smoothness penalty over the whole
image. The Taylor expansion only holds for motions of about a pixel, so both run
*coarse to fine*: estimate on a small copy of the images, upsample the flow, warp frame 2 back
onto frame 1 with it, and estimate only the remaining increment on the finer level
(Bergen et al. 1992, "Hierarchical model-based motion estimation", ECCV).

Inputs are the library's image tensors, ``(3, H, W)`` RGB or ``(1, H, W)`` grey, float in
``[0, 1]``; every method returns flow ``(2, H, W)`` float32 in pixels, from frame 1 to frame 2
(``image1[y, x] ~ image2[y + v, x + u]``, the README's conventions), on the device of ``image1``.
Intensity-valued parameters (``alpha``, ``ridge``) are in units of that ``[0, 1]`` scale.

Inside, the building blocks (derivatives, least squares, the Horn-Schunck step) work on
float32 numpy arrays ``(H, W)`` (a flow is ``(2, H, W)``) with OpenCV's filters: these are
per-pixel formulas on small images, where OpenCV is many times faster than a chain of small
PyTorch operations. The grey images come from :mod:`course_lib.classical.images`; warping goes
through :func:`course_lib.geometry.backward_warp`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch

from course_lib.classical.images import to_grey, to_uint8_grey
from course_lib.geometry import backward_warp

__all__ = ["DERIVATIVE_TAPS", "HS_AVERAGE", "DIS_PRESETS", "gaussian_blur", "image_derivatives",
           "structure_tensor", "min_eigenvalue", "lucas_kanade_increment", "horn_schunck_step",
           "median_filter", "default_levels", "coarse_to_fine", "lucas_kanade", "horn_schunck",
           "farneback", "dis"]

# Fourth-order central difference: f'(x) ~ (f(x-2) - 8 f(x-1) + 8 f(x+1) - f(x+2)) / 12.
DERIVATIVE_TAPS = np.array([1, -8, 0, 8, -1], np.float32) / 12
# Horn & Schunck's neighbourhood average (1981, Sec. 8): 1/6 on the 4 edges, 1/12 on the corners.
HS_AVERAGE = np.array([[1, 2, 1], [2, 0, 2], [1, 2, 1]], np.float32) / 12
DIS_PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
               "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
               "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}


# --- images and derivatives --------------------------------------------------------------

def gaussian_blur(plane: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian filter of an ``(H, W)`` array, ``sigma`` in pixels, border replicated."""
    return cv2.GaussianBlur(plane, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)


def image_derivatives(grey1: np.ndarray, grey2: np.ndarray):
    """``(I_x, I_y, I_t)`` of two grey images ``(H, W)``, each ``(H, W)``, per pixel.

    The spatial derivatives are taken of the mean of both frames (which makes the
    linearisation symmetric in time), with a 5-tap central difference; ``I_t = I_2 - I_1``.
    """
    mean = (grey1 + grey2) / 2
    one = np.ones(1, np.float32)
    ix = cv2.sepFilter2D(mean, -1, DERIVATIVE_TAPS, one, borderType=cv2.BORDER_REPLICATE)
    iy = cv2.sepFilter2D(mean, -1, one, DERIVATIVE_TAPS, borderType=cv2.BORDER_REPLICATE)
    return ix, iy, grey2 - grey1


# --- Lucas-Kanade --------------------------------------------------------------------------

def structure_tensor(ix: np.ndarray, iy: np.ndarray, window_sigma: float):
    """The Lucas-Kanade normal matrix at every pixel: ``(S_xx, S_xy, S_yy)``, each ``(H, W)``.

    .. math:: A^T W A = \\sum_{q} w(q) \\begin{pmatrix} I_x^2 & I_x I_y \\\\ I_x I_y & I_y^2
              \\end{pmatrix}, \\qquad w = \\text{Gaussian}(\\sigma_w)

    It is singular (smallest eigenvalue 0) where the window sees no texture, or only an edge
    in one direction: the aperture problem.
    """
    return tuple(gaussian_blur(product, window_sigma) for product in (ix * ix, ix * iy, iy * iy))


def min_eigenvalue(sxx: np.ndarray, sxy: np.ndarray, syy: np.ndarray) -> np.ndarray:
    """Smallest eigenvalue ``(H, W)`` of the symmetric 2x2 matrices ``[[S_xx, S_xy], [S_xy, S_yy]]``.

    .. math:: \\lambda_{\\min} = \\tfrac{1}{2}(S_{xx} + S_{yy})
              - \\sqrt{\\tfrac{1}{4}(S_{xx} - S_{yy})^2 + S_{xy}^2}
    """
    return (sxx + syy) / 2 - np.sqrt(((sxx - syy) / 2) ** 2 + sxy ** 2)


def lucas_kanade_increment(ix, iy, it, window_sigma: float = 3.0, ridge: float = 1e-5) -> np.ndarray:
    """Solve the windowed least squares of Lucas & Kanade (1981) at every pixel: ``(2, H, W)``.

    .. math:: \\begin{pmatrix} S_{xx} + \\epsilon & S_{xy} \\\\ S_{xy} & S_{yy} + \\epsilon
              \\end{pmatrix} \\begin{pmatrix} u \\\\ v \\end{pmatrix}
              = -\\begin{pmatrix} S_{xt} \\\\ S_{yt} \\end{pmatrix}

    solved in closed form (Cramer's rule). The ridge ``epsilon`` (Tikhonov regularisation,
    intensity^2 units) keeps the matrix invertible: where the window has no texture the answer
    shrinks to zero instead of blowing up.
    """
    sxx, sxy, syy = structure_tensor(ix, iy, window_sigma)
    sxt, syt = gaussian_blur(ix * it, window_sigma), gaussian_blur(iy * it, window_sigma)
    sxx, syy = sxx + ridge, syy + ridge
    det = sxx * syy - sxy * sxy
    return np.stack([(-syy * sxt + sxy * syt) / det, (sxy * sxt - sxx * syt) / det])


# --- Horn-Schunck -------------------------------------------------------------------------

def horn_schunck_step(flow, flow0, ix, iy, it, alpha: float) -> np.ndarray:
    """One Jacobi iteration of Horn & Schunck (1981, Sec. 12), linearised around ``flow0``.

    Minimising :math:`\\int (I_x \\delta u + I_y \\delta v + I_t)^2
    + \\alpha^2 (|\\nabla u|^2 + |\\nabla v|^2)` with :math:`\\delta w = w - w_0`, and
    :math:`\\bar w` the neighbourhood average of ``flow`` (``HS_AVERAGE``), gives

    .. math:: w^{k+1} = \\bar w^k - \\nabla I \\,
              \\frac{I_x (\\bar u^k - u_0) + I_y (\\bar v^k - v_0) + I_t}
                    {\\alpha^2 + I_x^2 + I_y^2}

    (with ``flow0 = 0`` this is the paper's iteration). Shapes: ``flow, flow0 (2, H, W)``,
    ``ix, iy, it (H, W)``, float32 numpy; ``alpha`` in intensity units.
    """
    u_bar, v_bar = (cv2.filter2D(c, -1, HS_AVERAGE, borderType=cv2.BORDER_REPLICATE) for c in flow)
    residual = ix * (u_bar - flow0[0]) + iy * (v_bar - flow0[1]) + it
    scale = residual / (alpha ** 2 + ix * ix + iy * iy)
    return np.stack([u_bar - ix * scale, v_bar - iy * scale])


# --- coarse to fine --------------------------------------------------------------------------

def median_filter(flow: np.ndarray, size: int = 5) -> np.ndarray:
    """Median of each flow channel ``(2, H, W)`` over ``size x size`` windows (3 or 5).

    Filtering the flow after each warp removes outliers; Sun, Roth & Black (2010, "Secrets of
    optical flow estimation", CVPR, Sec. 3) found it the single most useful step.
    """
    if size not in (3, 5):
        raise ValueError(f"median_size must be 3 or 5 (OpenCV's float median), or 1 for none; got {size}")
    return np.stack([cv2.medianBlur(np.ascontiguousarray(c), size) for c in flow])


def default_levels(height: int, width: int, coarsest: int) -> int:
    """Pyramid levels so that the coarsest image keeps at least ``coarsest`` pixels a side."""
    return 1 + max(0, int(math.floor(math.log2(min(height, width) / coarsest))))


def _pyramid(grey: np.ndarray, levels: int) -> list[np.ndarray]:
    """``[(H, W), (H/2, W/2), ...]``: each level the previous one blurred and halved."""
    images = [grey]
    for _ in range(levels - 1):
        height, width = images[-1].shape
        images.append(cv2.resize(gaussian_blur(images[-1], 1.0), ((width + 1) // 2, (height + 1) // 2),
                                 interpolation=cv2.INTER_LINEAR))
    return images


def _resize_flow(flow: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of ``flow (2, h, w)`` to ``size = (H, W)``, scaling ``u, v`` by the zoom."""
    if flow.shape[1:] == size:
        return flow
    zoom = (size[1] / flow.shape[2], size[0] / flow.shape[1])
    return np.stack([cv2.resize(c, size[::-1], interpolation=cv2.INTER_LINEAR) * z
                     for c, z in zip(flow, zoom)])


def _warp(grey: np.ndarray, flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``grey`` sampled at ``x + flow`` by backward_warp, and where that point is in the frame."""
    warped, in_frame = backward_warp(torch.from_numpy(grey)[None], torch.from_numpy(flow))
    return warped[0].numpy(), in_frame.numpy()


def coarse_to_fine(grey1, grey2, refine, levels: int, warps: int) -> np.ndarray:
    """Run ``refine`` on an image pyramid, warping frame 2 towards frame 1 by the current flow.

    At each level, ``warps`` times: warp frame 2 by the current flow,
    ``warped2[y, x] = I_2(x + u, y + v)``, take :func:`image_derivatives` of
    ``(I_1, warped2)``, and let ``refine(ix, iy, it, flow) -> flow`` improve ``flow (2, h, w)``.
    Where the flow points out of frame 2 there is no data: the derivatives are set to zero
    there, so that only the neighbours (window or smoothness) decide. Coarsest level first;
    returns the finest flow, float32 ``(2, H, W)``.
    """
    pyramid1, pyramid2 = _pyramid(grey1, levels), _pyramid(grey2, levels)
    flow = np.zeros((2, *pyramid1[-1].shape), np.float32)
    for level1, level2 in zip(reversed(pyramid1), reversed(pyramid2)):
        flow = _resize_flow(flow, level1.shape)
        for _ in range(warps):
            warped, in_frame = _warp(level2, flow)
            derivatives = image_derivatives(level1, np.where(in_frame, warped, level1))
            ix, iy, it = (np.where(in_frame, d, 0).astype(np.float32) for d in derivatives)
            flow = refine(ix, iy, it, flow)
    return flow.astype(np.float32)


def _grey_pair(image1, image2, presmooth: float) -> tuple[np.ndarray, np.ndarray]:
    """Both frames as grey float32 ``(H, W)`` arrays, Gaussian-smoothed by ``presmooth`` px.

    The light smoothing removes the highest frequencies, where the first-order Taylor
    expansion of brightness constancy is least true (and where sampling aliases).
    """
    grey1, grey2 = to_grey(image1), to_grey(image2)
    if grey1.shape != grey2.shape:
        raise ValueError(f"image1 {tuple(image1.shape)} and image2 {tuple(image2.shape)} "
                         "differ in size")
    if min(grey1.shape) < 8:
        raise ValueError(f"images must be at least 8x8 pixels, got {tuple(grey1.shape)}")
    if presmooth > 0:
        grey1, grey2 = gaussian_blur(grey1, presmooth), gaussian_blur(grey2, presmooth)
    return grey1, grey2


def _as_flow_tensor(flow: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    """A float32 ``(2, H, W)`` numpy flow as a tensor on the device of ``like``."""
    return torch.from_numpy(np.ascontiguousarray(flow, dtype=np.float32)).to(like.device)


def lucas_kanade(image1, image2, *, window_sigma: float = 3.0, ridge: float = 1e-5,
                 levels: int | None = None, warps: int = 5, median_size: int = 5,
                 presmooth: float = 1.0) -> torch.Tensor:
    """Dense pyramidal Lucas-Kanade flow ``(2, H, W)`` in pixels.

    At each level and warp: the increment from :func:`lucas_kanade_increment` (Gaussian window
    ``window_sigma`` px), added to the flow, then a ``median_size`` median filter (1 = none).
    ``levels=None`` stops the pyramid at 16 px a side (:func:`default_levels`): on smaller
    images a window no longer sees enough texture. Each level doubles the largest motion that
    can be recovered (a few pixels at the coarsest level). ``presmooth``: Gaussian sigma (px)
    applied to both frames first.
    """
    grey1, grey2 = _grey_pair(image1, image2, presmooth)
    levels = levels or default_levels(*grey1.shape, coarsest=16)

    def refine(ix, iy, it, flow):
        flow = flow + lucas_kanade_increment(ix, iy, it, window_sigma, ridge)
        return median_filter(flow, median_size) if median_size > 1 else flow

    return _as_flow_tensor(coarse_to_fine(grey1, grey2, refine, levels, warps), image1)


def horn_schunck(image1, image2, *, alpha: float = 0.03, iterations: int = 50,
                 levels: int | None = None, warps: int = 3, median_size: int = 5,
                 presmooth: float = 1.0) -> torch.Tensor:
    """Pyramidal Horn-Schunck flow ``(2, H, W)`` in pixels.

    At each level and warp, ``iterations`` Jacobi steps of :func:`horn_schunck_step` around the
    current flow, then a ``median_size`` median filter (1 = none). ``alpha`` (intensity units)
    weighs smoothness against brightness constancy: larger gives smoother fields.
    ``levels=None`` stops the pyramid at 8 px a side (:func:`default_levels`): smoothness fills
    in where a tiny image has lost its texture, and the extra level halves the motion left to
    the linearisation. ``presmooth``: Gaussian sigma (px) applied to both frames first.
    """
    grey1, grey2 = _grey_pair(image1, image2, presmooth)
    levels = levels or default_levels(*grey1.shape, coarsest=8)

    def refine(ix, iy, it, flow0):
        flow = flow0
        for _ in range(iterations):
            flow = horn_schunck_step(flow, flow0, ix, iy, it, alpha)
        return median_filter(flow, median_size) if median_size > 1 else flow

    return _as_flow_tensor(coarse_to_fine(grey1, grey2, refine, levels, warps), image1)


# --- OpenCV -------------------------------------------------------------------------------

def farneback(image1, image2, *, pyr_scale: float = 0.5, levels: int = 5, winsize: int = 15,
              iterations: int = 3, poly_n: int = 5, poly_sigma: float = 1.2) -> torch.Tensor:
    """OpenCV's Farneback flow ``(2, H, W)`` (Farnebaeck 2003, "Two-frame motion estimation
    based on polynomial expansion", SCIA): a quadratic polynomial fitted to each neighbourhood
    of both frames, the displacement read from how the polynomial moved, coarse to fine.

    The keyword arguments are ``cv2.calcOpticalFlowFarneback``'s (its docs explain each).
    """
    _grey_pair(image1, image2, presmooth=0)
    flow = cv2.calcOpticalFlowFarneback(to_uint8_grey(image1), to_uint8_grey(image2), None,
                                        pyr_scale, levels, winsize, iterations, poly_n,
                                        poly_sigma, 0)
    return _as_flow_tensor(flow.transpose(2, 0, 1), image1)


def dis(image1, image2, *, preset: str = "medium") -> torch.Tensor:
    """OpenCV's Dense Inverse Search flow ``(2, H, W)`` (Kroeger et al. 2016, "Fast optical
    flow using dense inverse search", ECCV): inverse-compositional patch search, coarse to
    fine, then densified and refined by a variational step. ``preset``: ``"ultrafast"``,
    ``"fast"`` or ``"medium"``.
    """
    if preset not in DIS_PRESETS:
        raise ValueError(f"preset must be one of {', '.join(DIS_PRESETS)}, got {preset!r}")
    _grey_pair(image1, image2, presmooth=0)
    solver = cv2.DISOpticalFlow_create(DIS_PRESETS[preset])
    flow = solver.calc(to_uint8_grey(image1), to_uint8_grey(image2), None)
    return _as_flow_tensor(flow.transpose(2, 0, 1), image1)
