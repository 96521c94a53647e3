"""Classical (non-learned) stereo: block matching and semi-global matching, and OpenCV's methods.

For a rectified pair the left view is the reference and a point moves along its row,
``left[y, x] ~ right[y, x - d]`` with disparity ``d >= 0`` in pixels (the conventions of
``StereoScenes``, README "Conventions"). Block matching compares a window around each left pixel
with the windows at ``x - d`` in the right view for every candidate ``d``
(:func:`stereo_cost_volume`: SAD, NCC or census costs) and keeps the cheapest
(:func:`winner_takes_all`); semi-global matching adds, along scan lines, a penalty for a
disparity that jumps between neighbours (:func:`semi_global_matching`, Hirschmueller 2008).
:func:`sgbm` and :func:`stereo_bm` are OpenCV's implementations.

Inputs are image tensors ``(3, H, W)`` or ``(1, H, W)`` in [0, 1]; every method returns
``(disparity, valid)``: float32 ``(H, W)`` pixels and bool ``(H, W)``, True where the method
gives an estimate. Inside, the cost volumes are numpy arrays ``(D + 1, H, W)``.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np
import torch

from course_lib.classical.images import to_grey, to_uint8_grey

__all__ = ["STEREO_COSTS", "shifted_right", "box_sum", "window_inside", "census_transform",
           "stereo_cost_volume", "right_cost_volume", "winner_takes_all", "left_right_consistent",
           "block_matching", "SGM_DIRECTIONS", "scanline_costs", "sgm_aggregate",
           "semi_global_matching", "opencv_num_disparities", "sgbm", "stereo_bm",
           "classical_stereo_methods"]

STEREO_COSTS = ("sad", "ncc", "census")
CENSUS_RADIUS = 2  # census compares each pixel with its 5x5 neighbourhood: 24 bits


def _stereo_greys(left, right, max_disparity: int) -> tuple[np.ndarray, np.ndarray]:
    """Both views as grey float32 ``(H, W)``, after checking the pair and the disparity range."""
    grey_left, grey_right = to_grey(left), to_grey(right)
    if grey_left.shape != grey_right.shape:
        raise ValueError(f"left {tuple(left.shape)} and right {tuple(right.shape)} differ in size")
    if not (isinstance(max_disparity, int) and 1 <= max_disparity < grey_left.shape[1]):
        raise ValueError(f"max_disparity must be an integer in [1, W - 1] = [1, "
                         f"{grey_left.shape[1] - 1}] pixels, got {max_disparity!r}")
    return grey_left, grey_right


def shifted_right(right: np.ndarray, max_disparity: int) -> np.ndarray:
    """``(D + 1, ..., H, W)``: slice ``d`` holds ``right[..., y, x - d]`` (0 where ``x < d``).

    Works on ``(H, W)`` images and on ``(C, H, W)`` stacks alike (the last axis is x).
    """
    stack = np.zeros((max_disparity + 1, *right.shape), right.dtype)
    for d in range(max_disparity + 1):  # one slice per disparity, never a loop over pixels
        stack[d, ..., d:] = right[..., :right.shape[-1] - d]
    return stack


BOX_FILTER_CHANNELS = 128  # OpenCV's boxFilter takes at most this many channels per call


def box_sum(volume: np.ndarray, block_size: int) -> np.ndarray:
    """Sum over the ``block_size x block_size`` window around every pixel of each slice of
    ``volume (K, H, W)`` (OpenCV box filters over the slices as channels, at most
    :data:`BOX_FILTER_CHANNELS` at a time, so that any disparity range works; zeros outside)."""
    parts = []
    for start in range(0, len(volume), BOX_FILTER_CHANNELS):
        chunk = volume[start:start + BOX_FILTER_CHANNELS]
        channels_last = np.ascontiguousarray(chunk.transpose(1, 2, 0), dtype=np.float32)
        summed = cv2.boxFilter(channels_last, -1, (block_size, block_size), normalize=False,
                               borderType=cv2.BORDER_CONSTANT)
        parts.append(summed.reshape(channels_last.shape).transpose(2, 0, 1))
    return np.concatenate(parts) if parts else np.zeros_like(volume, dtype=np.float32)


def window_inside(shape: tuple[int, int], max_disparity: int, block_size: int) -> np.ndarray:
    """``(D + 1, H, W)`` bool: the window around ``(x, y)`` lies inside the left image and the
    window around its match ``(x - d, y)`` inside the right image."""
    height, width = shape
    r = block_size // 2
    rows, columns = np.arange(height)[:, None], np.arange(width)[None, :]
    d = np.arange(max_disparity + 1)[:, None, None]
    return (rows >= r) & (rows < height - r) & (columns < width - r) & (columns - d >= r)


def census_transform(grey: np.ndarray, radius: int = CENSUS_RADIUS) -> np.ndarray:
    """Census signature ``uint32 (H, W)`` (Zabih & Woodfill 1994, "Non-parametric local
    transforms for computing visual correspondence", ECCV): bit ``k`` is 1 where the ``k``-th
    neighbour of the ``(2r + 1)^2`` window is darker than the centre. It depends only on the
    *order* of the grey values, so a gain or an offset between the views leaves it unchanged.
    Neighbours outside the image repeat the border.
    """
    padded = np.pad(grey, radius, mode="edge")
    height, width = grey.shape
    signature = np.zeros(grey.shape, np.uint32)
    offsets = [(dy, dx) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)
               if (dy, dx) != (0, 0)]
    for bit, (dy, dx) in enumerate(offsets):
        neighbour = padded[radius + dy:radius + dy + height, radius + dx:radius + dx + width]
        signature |= (neighbour < grey).astype(np.uint32) << np.uint32(bit)
    return signature


def stereo_cost_volume(grey_left: np.ndarray, grey_right: np.ndarray, max_disparity: int, *,
                       block_size: int = 9, cost: str = "sad") -> np.ndarray:
    """Matching cost ``C(d, y, x)`` of every left pixel at every disparity: ``(D + 1, H, W)``.

    With ``W`` the ``b x b`` window around ``(x, y)`` and ``R_d(x, y) = R(x - d, y)``:

    .. math:: C_{\\mathrm{SAD}}(d) = \\sum_{q \\in W} |L(q) - R_d(q)|, \\qquad
              C_{\\mathrm{census}}(d) = \\sum_{q \\in W} \\mathrm{hamming}(c_L(q), c_{R_d}(q)),

    .. math:: C_{\\mathrm{NCC}}(d) = 1 - \\frac{\\sum_W (L - \\bar L)(R_d - \\bar R_d)}
              {\\sqrt{\\sum_W (L - \\bar L)^2 \\sum_W (R_d - \\bar R_d)^2}}

    SAD compares grey values (a brightness change between the views adds cost), NCC is
    invariant to a gain and an offset within the window, census to any monotonic change.
    Where a window leaves its image (:func:`window_inside`) the cost is ``inf``.
    Inputs: grey float32 ``(H, W)``; ``block_size`` odd, in pixels.
    """
    if cost not in STEREO_COSTS:
        raise ValueError(f"cost must be one of {STEREO_COSTS}, got {cost!r}")
    if not (isinstance(block_size, int) and block_size >= 1 and block_size % 2 == 1):
        raise ValueError(f"block_size must be an odd positive integer (pixels), got {block_size!r}")
    if cost == "sad":
        volume = box_sum(np.abs(grey_left[None] - shifted_right(grey_right, max_disparity)),
                         block_size)
    elif cost == "census":
        right_d = shifted_right(census_transform(grey_right), max_disparity)
        volume = box_sum(np.bitwise_count(census_transform(grey_left)[None] ^ right_d), block_size)
    else:
        right_d, n = shifted_right(grey_right, max_disparity), block_size ** 2
        sum_l, sum_r = box_sum(grey_left[None], block_size), box_sum(right_d, block_size)
        cross = box_sum(grey_left[None] * right_d, block_size) - sum_l * sum_r / n
        var_l = box_sum(grey_left[None] ** 2, block_size) - sum_l ** 2 / n
        var_r = box_sum(right_d ** 2, block_size) - sum_r ** 2 / n
        volume = 1 - cross / np.sqrt(np.maximum(var_l * var_r, 1e-12))
    inside = window_inside(grey_left.shape, max_disparity, block_size)
    return np.where(inside, volume, np.inf).astype(np.float32)


def right_cost_volume(volume: np.ndarray) -> np.ndarray:
    """The same costs indexed by the *right* pixel: ``C_R(d, y, x_r) = C(d, y, x_r + d)``.

    A left pixel ``x`` and its match ``x - d`` share one cost, so the right view's volume is a
    re-indexing of the left one (no new matching); ``inf`` where ``x_r + d`` leaves the image.
    """
    count, _, width = volume.shape
    columns = np.arange(width)[None, :] + np.arange(count)[:, None]  # (D + 1, W): x_r + d
    inside = columns < width
    gathered = volume[np.arange(count)[:, None], :, np.minimum(columns, width - 1)]  # (D+1, W, H)
    return np.where(inside[..., None], gathered, np.inf).transpose(0, 2, 1)


def winner_takes_all(volume: np.ndarray, subpixel: bool = True) -> np.ndarray:
    """``argmin_d C(d)`` at every pixel, ``(H, W)`` float32, refined by a parabola fit.

    Through the costs at ``d - 1, d, d + 1`` the parabola's minimum lies at

    .. math:: d^* = d + \\frac{C(d - 1) - C(d + 1)}{2\\,(C(d - 1) - 2 C(d) + C(d + 1))}

    applied where both neighbours are finite and the parabola opens upwards.
    """
    best = np.argmin(volume, axis=0)
    disparity = best.astype(np.float32)
    if not subpixel:
        return disparity
    count = volume.shape[0]
    rows, columns = np.indices(best.shape)
    below, above = np.maximum(best - 1, 0), np.minimum(best + 1, count - 1)
    c_minus, c_0, c_plus = (volume[index, rows, columns] for index in (below, best, above))
    with np.errstate(invalid="ignore"):
        curvature = c_minus - 2 * c_0 + c_plus
        fit = (best > 0) & (best < count - 1) & np.isfinite(c_minus + c_plus) & (curvature > 0)
        offset = np.where(fit, (c_minus - c_plus) / (2 * np.where(fit, curvature, 1)), 0)
    return (disparity + np.clip(offset, -0.5, 0.5)).astype(np.float32)


def left_right_consistent(disparity_left: np.ndarray, disparity_right: np.ndarray,
                          tolerance: float = 1.0) -> np.ndarray:
    """Left-right check ``(H, W)`` bool: the right view's disparity at the match agrees.

    .. math:: |d_L(x, y) - d_R(x - \\mathrm{round}(d_L(x, y)), y)| \\le \\tau

    A pixel that is occluded in the right view has no true match; its winner is some other
    point, whose own best match leads elsewhere, so the check removes it.
    """
    height, width = disparity_left.shape
    rows, columns = np.indices((height, width))
    match = columns - np.round(disparity_left).astype(int)
    inside = match >= 0
    back = disparity_right[rows, np.clip(match, 0, width - 1)]
    return inside & (np.abs(disparity_left - back) <= tolerance)


def block_matching(left, right, max_disparity: int, *, block_size: int = 9, cost: str = "sad",
                   lr_check: bool = True, subpixel: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Local stereo: the disparity that minimises the window cost, at every left pixel.

    The whole cost volume ``(D + 1, H, W)`` of :func:`stereo_cost_volume` is computed at once,
    then winner takes all with a parabola sub-pixel fit (:func:`winner_takes_all`), then the
    left-right check (:func:`left_right_consistent`, 1 px) if ``lr_check``. Invalid where the
    window leaves the image, where no disparity had a finite cost, and where the check fails.

    Args:
        left, right: image tensors ``(3, H, W)`` or ``(1, H, W)`` in [0, 1].
        max_disparity: ``D``, the largest disparity searched, pixels (0 ... D).
        block_size: odd window side, pixels. cost: ``"sad"``, ``"ncc"`` or ``"census"``.

    Returns:
        ``disparity (H, W)`` float32 pixels and ``valid (H, W)`` bool, on the CPU.
    """
    grey_left, grey_right = _stereo_greys(left, right, max_disparity)
    volume = stereo_cost_volume(grey_left, grey_right, max_disparity, block_size=block_size,
                                cost=cost)
    disparity = winner_takes_all(volume, subpixel)
    valid = np.isfinite(volume.min(axis=0))
    if lr_check:
        disparity_right = winner_takes_all(right_cost_volume(volume), subpixel)
        valid &= left_right_consistent(disparity, disparity_right)
    return torch.from_numpy(disparity), torch.from_numpy(valid)


SGM_DIRECTIONS = ((0, 1), (0, -1), (1, 0), (-1, 0))  # (dy, dx): along rows both ways, columns both ways


def scanline_costs(volume: np.ndarray, p1: float, p2: float, direction: tuple[int, int]) -> np.ndarray:
    """SGM's dynamic program along one direction ``r = (dy, dx)`` (Hirschmueller 2008, eq. 13):

    .. math:: L_r(p, d) = C(p, d) + \\min\\big(L_r(p - r, d),\\ L_r(p - r, d \\pm 1) + P_1,\\
              \\min_k L_r(p - r, k) + P_2\\big) - \\min_k L_r(p - r, k)

    ``L_r(p, d)`` is the cheapest energy of a disparity path that comes along ``r`` and ends at
    ``p`` with ``d`` (less a constant per pixel, the subtracted minimum, which keeps it bounded).
    ``volume (D + 1, H, W)``; ``inf`` costs (a window outside the image) count as the largest
    finite cost. Returns ``(D + 1, H, W)`` float64.
    """
    if p2 < p1:
        raise ValueError(f"SGM needs P2 >= P1, got P1={p1}, P2={p2}")
    dy, dx = direction
    if abs(dy) + abs(dx) != 1:
        raise ValueError(f"direction must be one of {SGM_DIRECTIONS}, got {direction}")
    finite = np.isfinite(volume)
    cost = np.where(finite, volume, volume[finite].max() if finite.any() else 0.0).astype(np.float64)
    # walk along the axis of the direction; flip so that the walk always goes forward
    axis = 2 if dx else 1
    if dx < 0 or dy < 0:
        cost = np.flip(cost, axis=axis)
    cost = np.moveaxis(cost, axis, 0)            # (steps, D + 1, lines)
    paths = np.empty_like(cost)
    paths[0] = cost[0]
    for step in range(1, len(cost)):
        previous = paths[step - 1]
        best = previous.min(axis=0, keepdims=True)
        shifted_up = np.concatenate([previous[1:], np.full_like(previous[:1], np.inf)])
        shifted_down = np.concatenate([np.full_like(previous[:1], np.inf), previous[:-1]])
        paths[step] = cost[step] + np.minimum.reduce(
            [previous, shifted_up + p1, shifted_down + p1, np.broadcast_to(best + p2, previous.shape)]) - best
    paths = np.moveaxis(paths, 0, axis)
    return np.flip(paths, axis=axis) if (dx < 0 or dy < 0) else paths


def sgm_aggregate(volume: np.ndarray, p1: float, p2: float,
                  directions=SGM_DIRECTIONS) -> np.ndarray:
    """SGM's aggregated cost ``S(p, d) = sum_r L_r(p, d)`` (:func:`scanline_costs`) over
    ``directions``; winner takes all on it gives the semi-global disparity."""
    return sum(scanline_costs(volume, p1, p2, direction) for direction in directions)


def semi_global_matching(left, right, max_disparity: int, *, p1: float = 8.0, p2: float = 32.0,
                         block_size: int = 3, lr_check: bool = True,
                         subpixel: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Semi-global matching written out (not OpenCV's): the census cost volume of
    :func:`stereo_cost_volume` (``block_size`` window, Hamming distances), aggregated along the
    four directions of :data:`SGM_DIRECTIONS` (:func:`sgm_aggregate`, penalties ``p1`` and
    ``p2`` in census bits), then winner takes all and the left-right check, as
    :func:`block_matching`. Returns ``disparity (H, W)`` float32 and ``valid (H, W)`` bool."""
    grey_left, grey_right = _stereo_greys(left, right, max_disparity)
    volume = stereo_cost_volume(grey_left, grey_right, max_disparity, block_size=block_size,
                                cost="census")
    aggregated = sgm_aggregate(volume, p1, p2).astype(np.float32)
    disparity = winner_takes_all(aggregated, subpixel)
    valid = np.isfinite(volume.min(axis=0))
    if lr_check:
        right_volume = right_cost_volume(volume)
        disparity_right = winner_takes_all(sgm_aggregate(right_volume, p1, p2).astype(np.float32),
                                           subpixel)
        valid &= left_right_consistent(disparity, disparity_right)
    return torch.from_numpy(disparity), torch.from_numpy(valid)


def _uint8_bgr(image: torch.Tensor) -> np.ndarray:
    """An image tensor ``(3, H, W)`` in [0, 1] as OpenCV's ``uint8 (H, W, 3)`` BGR."""
    rgb = image.detach().cpu().float().clamp(0, 1).mul(255).round().to(torch.uint8)
    return np.ascontiguousarray(rgb.permute(1, 2, 0).numpy()[..., ::-1])


def _opencv_disparity(fixed_point: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """OpenCV's int16 disparity (16 x pixels; ``(minDisparity - 1) * 16`` where invalid)."""
    valid = fixed_point >= 0
    disparity = np.where(valid, fixed_point.astype(np.float32) / 16, 0).astype(np.float32)
    return torch.from_numpy(disparity), torch.from_numpy(valid)


def opencv_num_disparities(max_disparity: int) -> int:
    """OpenCV's ``numDisparities``: ``max_disparity`` rounded up to a multiple of 16."""
    return -(-max_disparity // 16) * 16


def sgbm(left, right, max_disparity: int, *, block_size: int = 5) -> tuple[torch.Tensor, torch.Tensor]:
    """OpenCV's semi-global block matching (Hirschmueller 2008, "Stereo Processing by
    Semiglobal Matching and Mutual Information", TPAMI) on the colour views.

    SGM minimises, along 8 (OpenCV's default mode: 5) scan-line directions, a matching cost plus
    a penalty ``P1`` for a disparity change of 1 px between neighbours and ``P2`` for larger
    jumps, :math:`E(D) = \\sum_p C(p, D_p) + \\sum_{q \\in N_p} P_1 [|D_p - D_q| = 1]
    + P_2 [|D_p - D_q| > 1]`. OpenCV's defaults are ``P1 = P2 = 0`` (no smoothness); we set
    ``P1 = 8 * 3 * block_size^2`` and ``P2 = 32 * 3 * block_size^2`` (the values its docs
    suggest for 3 channels); ``minDisparity = 0``, ``numDisparities`` =
    :func:`opencv_num_disparities`, every other parameter at OpenCV's default.

    Args:
        left, right: ``(3, H, W)`` image tensors in [0, 1] (passed to OpenCV as uint8).
        max_disparity: the largest disparity searched, pixels.
        block_size: odd window side, pixels.

    Returns:
        ``disparity (H, W)`` float32 pixels (OpenCV's fixed point / 16) and ``valid (H, W)``.
    """
    _stereo_greys(left, right, max_disparity)
    if left.shape[0] != 3:
        raise ValueError(f"sgbm expects colour views (3, H, W), got {tuple(left.shape)}")
    matcher = cv2.StereoSGBM_create(minDisparity=0,
                                    numDisparities=opencv_num_disparities(max_disparity),
                                    blockSize=block_size, P1=8 * 3 * block_size ** 2,
                                    P2=32 * 3 * block_size ** 2)
    return _opencv_disparity(matcher.compute(_uint8_bgr(left), _uint8_bgr(right)))


def stereo_bm(left, right, max_disparity: int, *, block_size: int = 15) -> tuple[torch.Tensor, torch.Tensor]:
    """OpenCV's ``StereoBM`` (Konolige 1997): SAD block matching on the grey uint8 views
    (OpenCV's own RGB -> grey conversion) after a
    prefilter (normalised response), with its texture, uniqueness and speckle filters at
    OpenCV's defaults. ``block_size`` odd, 5 ... 255. Returns ``(disparity, valid)`` like
    :func:`sgbm`.
    """
    _stereo_greys(left, right, max_disparity)
    matcher = cv2.StereoBM_create(numDisparities=opencv_num_disparities(max_disparity),
                                  blockSize=block_size)
    greys = (cv2.cvtColor(_uint8_bgr(view), cv2.COLOR_BGR2GRAY) if view.shape[0] == 3
             else to_uint8_grey(view) for view in (left, right))
    return _opencv_disparity(matcher.compute(*greys))


def classical_stereo_methods(max_disparity: int) -> dict:
    """Notebook 05's classical rows, each a method ``(left, right) -> (disparity, valid)``
    searching ``0 ... max_disparity`` px: :func:`block_matching` with the SAD, NCC and census
    costs (its defaults: 9 x 9 windows, left-right check) and OpenCV's :func:`sgbm`."""
    return {"BM SAD": functools.partial(block_matching, max_disparity=max_disparity),
            "BM NCC": functools.partial(block_matching, max_disparity=max_disparity, cost="ncc"),
            "BM census": functools.partial(block_matching, max_disparity=max_disparity,
                                           cost="census"),
            "SGBM": functools.partial(sgbm, max_disparity=max_disparity)}
