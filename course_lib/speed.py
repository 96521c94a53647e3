"""Speed from a dashcam: leak-free splits, the geometric (flow + depth) speed estimator and the
speed paper's depth scaling of the flow, errors and a per-stage timer (the learned regressors
and the flow picture they read: :mod:`course_lib.models.speed_regressors`).

The physics (a pinhole camera with focal length ``f`` and principal point ``c``, moving forward
by ``T`` metres between two frames, looking at a static point at depth ``Z``): the point's
image ``x_1 = f X / Z`` moves to ``x_2 = f X / (Z - T)``, i.e. radially away from the focus of
expansion (FOE, here ``c``) by

.. math:: |w_r| = x_2 - x_1 = \\frac{r\\,T}{Z - T}
          \\quad\\Longrightarrow\\quad T = \\frac{Z\\,|w_r|}{r + |w_r|},

with ``r`` the distance of the pixel to the FOE. The flow fixes only ``T / Z``: a near, slow
drive and a far, fast one give the same picture; depth turns it into metres, and the speed is
``T * fps``. When the car turns, a rotation adds a flow that does not depend on depth; it is
estimated first (the translational flow must be radial) and removed (:func:`derotate`).

Source of the task: "real-time" vehicle speed from a dashcam (Northeastern University, 2020),
on the comma.ai speed challenge; its validation split is random (:func:`random_split`).
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np
import torch

from course_lib.conventions import MPH_IN_MS
from course_lib.geometry import PinholeCamera

__all__ = ["MPH_PER_MS", "FLOW_QUANTILE", "block_split", "contiguous_runs", "random_split",
           "nearest_distance", "derotate", "focus_of_expansion", "estimate_foe", "estimate_yaw", "geometric_speed",
           "median_smooth", "fit_scale",
           "disparity_scaled_flow", "geometric_rows", "disparity_scaled_rows",
           "speed_errors", "SPEED_ERROR_COLUMNS", "time_stages"]

MPH_PER_MS = 1.0 / MPH_IN_MS  # 1 m/s = 2.23694 mph (conventions.MPH_IN_MS: one mph in m/s, exact)
FLOW_QUANTILE = 0.25
""":func:`geometric_speed`'s default: each item's quarter of pixels with the least radial flow
does not vote (chosen among 0, 1/4, 1/2 and 3/4 on notebook 06's training block, FlowNetC flow)."""


# ----------------------------------------------------------------------------- splits

def block_split(num_items: int, val_fraction: float = 0.2, num_blocks: int = 5, gap: int = 20,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Validation = ``num_blocks`` contiguous blocks; no training item within ``gap`` of one.

    The sequence is cut into ``num_blocks`` equal strata; each holds one block of
    ``round(val_fraction * num_items) / num_blocks`` items at a random place that leaves
    ``gap`` items to the stratum's inner borders. Items closer than ``gap + 1`` to a validation
    item and not in it are dropped, so ``min |i_train - i_val| > gap``.

    Returns:
        ``(train_idx, val_idx)``: sorted int64 arrays of item indices.
    """
    num_val = round(val_fraction * num_items)
    if not (0 < val_fraction < 1 and num_blocks >= 1 and gap >= 0 and num_val >= num_blocks):
        raise ValueError(f"block_split expects 0 < val_fraction < 1, num_blocks >= 1, gap >= 0 "
                         f"and at least one validation item per block, got num_items="
                         f"{num_items}, val_fraction={val_fraction}, num_blocks={num_blocks}, "
                         f"gap={gap}")
    rng = np.random.default_rng(seed)
    bounds = np.linspace(0, num_items, num_blocks + 1).round().astype(int)
    lengths = np.full(num_blocks, num_val // num_blocks)
    lengths[: num_val % num_blocks] += 1
    val = []
    for block, length in enumerate(lengths):
        low = bounds[block] + (gap if block > 0 else 0)
        high = bounds[block + 1] - (gap if block < num_blocks - 1 else 0) - length
        if high < low:
            raise ValueError(f"block_split cannot fit a block of {length} items with gaps of "
                             f"{gap} into a stratum of {bounds[block + 1] - bounds[block]} items "
                             f"(num_items={num_items}, num_blocks={num_blocks}); use fewer "
                             f"blocks or a smaller gap")
        start = int(rng.integers(low, high + 1))
        val.extend(range(start, start + length))
    val = np.array(val, dtype=np.int64)
    near = np.zeros(num_items, dtype=bool)
    for start, stop in contiguous_runs(val):
        near[max(0, start - gap): min(num_items, stop + gap)] = True
    train = np.flatnonzero(~near).astype(np.int64)
    return train, val


def contiguous_runs(indices: np.ndarray) -> list[tuple[int, int]]:
    """The contiguous runs ``[start, stop)`` of sorted indices (e.g. the validation blocks)."""
    breaks = np.flatnonzero(np.diff(indices) != 1) + 1
    return [(int(run[0]), int(run[-1]) + 1) for run in np.split(indices, breaks) if len(run)]


def random_split(num_items: int, val_fraction: float = 0.2,
                 seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The paper's split: a random ``val_fraction`` of the items, the rest for training.

    Neighbouring frames of a 20 fps video are nearly the same picture with nearly the same
    speed, so most validation items have a training item a frame away (:func:`nearest_distance`).
    """
    if not 0 < val_fraction < 1:
        raise ValueError(f"random_split expects 0 < val_fraction < 1, got {val_fraction}")
    order = np.random.default_rng(seed).permutation(num_items)
    num_val = round(val_fraction * num_items)
    return np.sort(order[num_val:]).astype(np.int64), np.sort(order[:num_val]).astype(np.int64)


def nearest_distance(train_idx: np.ndarray, val_idx: np.ndarray) -> np.ndarray:
    """``(len(val_idx),)`` distance, in items, from each validation item to the nearest training
    item (divide by the frame rate for seconds)."""
    train = np.sort(np.asarray(train_idx))
    val = np.asarray(val_idx)
    position = np.clip(np.searchsorted(train, val), 1, len(train) - 1)
    return np.minimum(np.abs(val - train[position - 1]), np.abs(val - train[position]))


# ----------------------------------------------------------------------------- geometry

def _camera_values(camera) -> tuple[float, float, float, float]:
    if isinstance(camera, PinholeCamera):
        return camera.fx, camera.fy, camera.cx, camera.cy
    if isinstance(camera, dict) and all(key in camera for key in ("fx", "fy", "cx", "cy")):
        return tuple(float(torch.as_tensor(camera[key]).reshape(-1)[0])
                     for key in ("fx", "fy", "cx", "cy"))
    raise TypeError(f"expected a PinholeCamera or a dict with fx, fy, cx, cy, got {camera!r}")


def _check_flow(flow: torch.Tensor, name: str) -> torch.Tensor:
    if flow.dim() == 3:
        flow = flow[None]
    if flow.dim() != 4 or flow.shape[1] != 2:
        raise ValueError(f"{name} expects flow (B, 2, H, W) or (2, H, W) in pixels, got "
                         f"{tuple(flow.shape)}")
    return flow.double()


def _grid(flow: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    height, width = flow.shape[-2:]
    y, x = torch.meshgrid(torch.arange(height, dtype=torch.float64),
                          torch.arange(width, dtype=torch.float64), indexing="ij")
    return x, y


def derotate(flow: torch.Tensor, yaw: torch.Tensor, camera) -> torch.Tensor:
    """Remove the flow of a turn by ``yaw`` radians (positive = to the left) between the frames.

    The second camera is the first turned about its vertical axis, ``R = R_y(-yaw)``, and moved;
    mapping each end point through the rotation's homography ``K R K^{-1}`` undoes the turn:
    ``p_2' = \\pi(K R K^{-1} [p + w; 1])``. Returns the translational flow ``p_2' - p``,
    ``(B, 2, H, W)`` float64. ``yaw``: ``(B,)`` radians per frame (``yaw_rate / fps``).
    """
    flow = _check_flow(flow, "derotate")
    fx, fy, cx, cy = _camera_values(camera)
    beta = -torch.as_tensor(yaw, dtype=torch.float64).reshape(-1, 1, 1)
    x, y = _grid(flow)
    # normalised coordinates of the end points, rotated about the camera's y axis
    a, b = (x + flow[:, 0] - cx) / fx, (y + flow[:, 1] - cy) / fy
    cos, sin = torch.cos(beta), torch.sin(beta)
    depth = -sin * a + cos
    x2 = fx * (cos * a + sin) / depth + cx
    y2 = fy * b / depth + cy
    return torch.stack([x2 - x, y2 - y], dim=1)


def focus_of_expansion(yaw: torch.Tensor, camera) -> tuple[torch.Tensor, float]:
    """Where the translational flow comes from: ``(c_x + f_x tan(-yaw / 2), c_y)``.

    Between two frames a turning car moves along the chord of its path, half-way between its
    two headings, so the translation points ``yaw / 2`` to the side of the first optical axis.
    Returns ``(x_foe (B,), y_foe)``.
    """
    fx, _, cx, cy = _camera_values(camera)
    return cx + fx * torch.tan(-torch.as_tensor(yaw, dtype=torch.float64).reshape(-1) / 2), cy


def estimate_foe(flow: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """The focus of expansion ``(B, 2)`` pixels ``(x, y)``: where the flow lines meet, in least
    squares.

    A translating camera's static world flows along lines through the FOE ``e``: at pixel ``p``
    the flow ``w`` is parallel to ``p - e``, so ``w_y (p_x - e_x) - w_x (p_y - e_y) = 0``, one
    linear equation in ``e`` per pixel. Minimising the sum of their squares (each line's distance
    to ``e`` weighted by ``|w|^2``, so that the pixels that move most, whose direction is surest,
    count most) is a 2 x 2 linear system. Rotation must be removed first (:func:`derotate`).
    """
    flow = _check_flow(flow, "estimate_foe").double()
    x, y = _grid(flow)
    u, v = flow[:, 0], flow[:, 1]
    use = torch.ones_like(u, dtype=torch.bool) if valid is None else valid.reshape(u.shape).bool()
    a, b, c = v * use, -u * use, (v * x - u * y) * use      # a e_x + b e_y = c
    system = torch.stack([torch.stack([(a * a).sum((1, 2)), (a * b).sum((1, 2))], -1),
                          torch.stack([(a * b).sum((1, 2)), (b * b).sum((1, 2))], -1)], -2)
    right = torch.stack([(a * c).sum((1, 2)), (b * c).sum((1, 2))], -1)
    return torch.linalg.solve(system, right[..., None])[..., 0]


def median_smooth(speeds: torch.Tensor, window: int) -> torch.Tensor:
    """A running median over ``window`` consecutive frames (odd), ``(N,)`` -> ``(N,)``, centred;
    near the ends it shrinks symmetrically (the first and last frames are kept as they are). A car's speed changes slowly (at most a few m/s per second),
    so a median over a fraction of a second removes single-frame outliers without lagging."""
    if window < 1 or window % 2 == 0:
        raise ValueError(f"median_smooth expects an odd window >= 1, got {window}")
    speeds = torch.as_tensor(speeds)
    half = window // 2
    reach = [min(half, k, len(speeds) - 1 - k) for k in range(len(speeds))]
    return torch.stack([speeds[k - r:k + r + 1].median() for k, r in enumerate(reach)])


def _radial_parts(flow_t: torch.Tensor, yaw: torch.Tensor, camera, foe=None):
    """Radius ``r`` to the FOE (``foe (B, 2)``, or the one of :func:`focus_of_expansion`),
    radial and tangential flow components, each ``(B, H, W)``."""
    x, y = _grid(flow_t)
    if foe is None:
        x_foe, y_foe = focus_of_expansion(yaw, camera)
    else:
        foe = torch.as_tensor(foe, dtype=torch.float64).reshape(-1, 2)
        x_foe, y_foe = foe[:, 0], foe[:, 1].view(-1, 1, 1)
    dx = x - x_foe.view(-1, 1, 1)
    dy = (y - y_foe).expand_as(dx)
    radius = torch.sqrt(dx ** 2 + dy ** 2).clamp_min(1e-9)
    radial = (flow_t[:, 0] * dx + flow_t[:, 1] * dy) / radius
    tangential = (flow_t[:, 1] * dx - flow_t[:, 0] * dy) / radius
    return radius, radial, tangential


def estimate_yaw(flow: torch.Tensor, camera, valid: torch.Tensor | None = None,
                 iterations: int = 4, trim: float = 3.0) -> torch.Tensor:
    """The turn between the frames, ``(B,)`` radians (positive = left), from the flow alone.

    Once the rotation is removed, a static world's flow is radial from the FOE, whatever the
    depth, so the yaw is the angle that makes the derotated flow's tangential component
    vanish: Gauss-Newton on ``sum_p t_p(yaw)^2`` (derivative by a finite difference). Pixels
    whose residual exceeds ``trim`` times the median are dropped (moving cars, flow errors).
    """
    flow = _check_flow(flow, "estimate_yaw")
    use = torch.ones_like(flow[:, 0], dtype=torch.bool) if valid is None else valid.reshape(
        flow[:, 0].shape).bool()
    yaw = torch.zeros(flow.shape[0], dtype=torch.float64)
    step = 1e-4
    for _ in range(iterations):
        residual = _radial_parts(derotate(flow, yaw, camera), yaw, camera)[2]
        shifted = _radial_parts(derotate(flow, yaw + step, camera), yaw + step, camera)[2]
        slope = (shifted - residual) / step
        size = residual.abs().masked_fill(~use, float("nan"))
        keep = use & (residual.abs() <= trim * size.flatten(1).nanmedian(1).values.view(-1, 1, 1)
                      + 1e-9)
        numerator = (residual * slope * keep).flatten(1).sum(1)
        denominator = (slope ** 2 * keep).flatten(1).sum(1).clamp_min(1e-12)
        yaw = yaw - numerator / denominator
    return yaw


def geometric_speed(flow: torch.Tensor, depth, camera, fps: float,
                    valid: torch.Tensor | None = None, *, rotation: bool = True,
                    min_radius: float | None = None, max_depth: float = 60.0,
                    flow_quantile: float = FLOW_QUANTILE, foe=None) -> torch.Tensor:
    """Speed ``(B,)`` m/s from flow and depth by the physics of a forward-moving camera.

    Per pixel ``T = Z |w_r| / (r + |w_r|)`` (module docstring), with ``r`` and ``w_r`` measured
    from the focus of expansion; the speed is the median of ``T`` over the well-conditioned
    pixels (``r >= min_radius``, default an eighth of the image width; finite ``Z`` up to
    ``max_depth`` metres; inside ``valid``) divided by the cosine of the motion's angle to the
    optical axis (half the yaw; with ``foe``, the angle of the ray through it), times ``fps``. Callers pass ``valid & ~hood``: the hood moves with the camera and has no flow.

    A flow error ``dw`` changes a pixel's ``T`` by ``Z r dw / (r + w_r)^2``: relative to ``T``,
    by ``dw / w_r`` (times ``r / (r + w_r) <= 1``). An estimated flow with errors of a similar
    size everywhere is therefore least trustworthy where it is smallest (far pixels, slow
    driving): ``flow_quantile = q`` drops, in each item, the fraction ``q`` of the
    well-conditioned pixels with the smallest radial flow. The threshold is relative to the
    item's own flow, so that a stop still keeps pixels and the static world, not the few
    fast-moving oncoming cars, keeps the majority. With the true flow every static pixel is
    exact, so the choice does not change the result.

    Args:
        flow: ``(B, 2, H, W)`` pixels, frame 1 to frame 2.
        depth: ``(B, H, W)`` metres of frame 1 (``inf`` on the sky), or one number for all
            pixels (the "flow without depth" baseline: ``depth=1`` gives speed per metre).
        camera: a ``PinholeCamera`` or a dict of ``fx, fy, cx, cy`` (pixels).
        fps: frames per second.
        rotation: estimate the turn first (:func:`estimate_yaw`) and remove it (:func:`derotate`);
            ``False`` assumes a straight drive.
        flow_quantile: in ``[0, 1)``; ``0`` keeps every well-conditioned pixel.

    The defaults are for real video, whose flow is estimated and whose car turns. Measured on a
    weaving ``DrivingSequence(curves=True)`` at 12 m/s, 96 x 128, with Farneback flow and the
    true depth (16 items, seed 1; the drive of ``tests/test_speed.py``): median relative error
    5.0 % with both defaults, 11.4 % with ``flow_quantile=0``, 9.4 % with ``rotation=False``
    and 18.7 % with neither.
        foe: ``(B, 2)`` pixels, e.g. :func:`estimate_foe`'s, for a camera that does not look
            along its motion (pitched or yawed on its mount) on a straight drive, so only with
            ``rotation=False`` (the yaw estimate assumes the FOE at the principal point);
            default: the principal point, moved by half the yaw.
    """
    flow = _check_flow(flow, "geometric_speed")
    if foe is not None and rotation:
        raise ValueError("geometric_speed takes a foe for a straight drive only: pass "
                         "rotation=False with it (the yaw estimate assumes the FOE at the "
                         "principal point)")
    batch, _, height, width = flow.shape
    depth = torch.as_tensor(depth, dtype=torch.float64)
    depth = depth.expand(batch, height, width) if depth.dim() == 0 else depth.reshape(
        batch, height, width).double()
    use = torch.isfinite(depth) & (depth <= max_depth) & (depth > 0)
    if valid is not None:
        use &= valid.reshape(batch, height, width).bool()
    yaw = estimate_yaw(flow, camera, use) if rotation else torch.zeros(batch, dtype=torch.float64)
    radius, radial, _ = _radial_parts(derotate(flow, yaw, camera), yaw, camera, foe)
    use &= (radius >= (width / 8 if min_radius is None else min_radius)) & (radius + radial > 0)
    if not 0 <= flow_quantile < 1:
        raise ValueError(f"geometric_speed expects 0 <= flow_quantile < 1, got {flow_quantile}")
    if flow_quantile > 0:
        threshold = radial.masked_fill(~use, float("nan")).flatten(1).nanquantile(
            flow_quantile, dim=1)
        use &= radial >= threshold.view(-1, 1, 1)
    forward = (depth * radial / (radius + radial)).masked_fill(~use, float("nan"))
    if foe is None:
        tilt = torch.cos(yaw / 2)          # the motion's angle to the optical axis: half the yaw
    else:                                  # ... or that of the ray through the given FOE
        fx, fy, cx, cy = _camera_values(camera)
        point = torch.as_tensor(foe, dtype=torch.float64).reshape(-1, 2)
        tilt = 1 / torch.sqrt(1 + ((point[:, 0] - cx) / fx) ** 2 + ((point[:, 1] - cy) / fy) ** 2)
    travelled = forward.flatten(1).nanmedian(1).values / tilt
    return (travelled * fps).float()


def fit_scale(estimates, targets) -> float:
    """Least-squares ``a`` minimising ``sum (a e_i - s_i)^2``: ``a = sum e s / sum e^2``."""
    estimates = torch.as_tensor(estimates, dtype=torch.float64)
    targets = torch.as_tensor(targets, dtype=torch.float64)
    return float((estimates * targets).sum() / (estimates ** 2).sum().clamp_min(1e-12))


def disparity_scaled_flow(flow: torch.Tensor, depth: torch.Tensor,
                          valid: torch.Tensor | None = None) -> torch.Tensor:
    """The speed paper's depth scaling of the flow (its section 3.2: "we scale the magnitude of
    optical flow (OF) vectors, of a given image pair, by dividing by the mean of the disparity
    (depth) values"), ``(B,)``:

    .. math:: s = \\frac{\\operatorname{mean}_{x} \\lVert w(x) \\rVert}
                       {\\operatorname{mean}_{x} 1 / Z(x)}

    over the valid pixels with finite depth, disparity taken as inverse depth (a rig's ``f b / Z``
    up to a constant). A speed is ``a s`` with one factor ``a`` fitted on training items
    (:func:`fit_scale`). Unlike the geometric estimator it ignores where a pixel lies: a pixel
    near the focus of expansion moves little at any speed, and it still counts.
    """
    magnitude = flow.norm(dim=1)
    usable = torch.isfinite(depth) & (depth > 0)
    if valid is not None:
        usable = usable & valid
    usable = usable.float()
    count = usable.sum(dim=(-2, -1)).clamp_min(1.0)
    mean_flow = (magnitude * usable).sum(dim=(-2, -1)) / count
    mean_disparity = (torch.where(usable > 0, 1.0 / depth.clamp_min(1e-6), torch.zeros_like(depth))
                      .sum(dim=(-2, -1)) / count)
    return mean_flow / mean_disparity.clamp_min(1e-12)


def geometric_rows(data, train_idx, flows: dict, depths: dict, rotation: bool = True,
                   exclude_hood: bool = True, flow_quantile: float = FLOW_QUANTILE,
                   batch_size: int = 64) -> dict:
    """:func:`geometric_speed` of every item of a drive for every ``flow`` x ``depth``.

    ``data``: a :class:`~course_lib.datasets.DriveData` (its ``valid``, ``hood``, ``speed``,
    ``camera`` and ``fps``). ``flows`` maps names to ``(N, 2, H, W)`` px; ``depths`` maps names
    to ``(N, H, W)`` metres or to ``None`` for the constant-depth baseline: depth 1 for every
    pixel, times the scale (the one depth, metres) that :func:`fit_scale` fits on ``train_idx``.
    The pixels used are ``valid & ~hood`` (``exclude_hood=False``: ``valid``); ``rotation`` and
    ``flow_quantile`` are :func:`geometric_speed`'s (its defaults). Items are estimated
    ``batch_size`` at a time. Returns ``{(flow_name, depth_name): (N,) speeds}``.
    """
    results = {}
    mask = data.valid & ~data.hood if exclude_hood else data.valid
    for flow_name, flow in flows.items():
        for depth_name, depth in depths.items():
            speeds = []
            for start in range(0, len(data), batch_size):
                part = slice(start, start + batch_size)
                speeds.append(geometric_speed(flow[part], 1.0 if depth is None else depth[part],
                                              data.camera, data.fps, mask[part],
                                              rotation=rotation, flow_quantile=flow_quantile))
            speeds = torch.cat(speeds)
            if depth is None:
                speeds = speeds * fit_scale(speeds[train_idx], data.speed[train_idx])
            results[(flow_name, depth_name)] = speeds
    return results


def disparity_scaled_rows(data, train_idx, flows: dict, depths: dict) -> dict:
    """The speed paper's own method for every ``flow`` x ``depth`` (names -> tensors) of a
    drive (``data`` as :func:`geometric_rows`'s): :func:`disparity_scaled_flow` on
    ``valid & ~hood``, times one factor ``a`` fitted by least squares on ``train_idx``
    (:func:`fit_scale`), ``speed = a mean||w|| / mean(1/Z)``. Returns
    ``{(flow_name, depth_name): (N,) speeds}``."""
    results, mask = {}, data.valid & ~data.hood
    for flow_name, flow in flows.items():
        for depth_name, depth in depths.items():
            scaled = disparity_scaled_flow(flow, depth, mask)  # per item, so no batching
            results[(flow_name, depth_name)] = scaled * fit_scale(scaled[train_idx],
                                                                  data.speed[train_idx])
    return results


# ----------------------------------------------------------------------------- errors, timing

def speed_errors(predicted, target) -> dict[str, float]:
    """``mse`` in (m/s)^2, ``rmse`` in m/s and ``rmse_mph`` of predicted speeds (m/s)."""
    predicted = torch.as_tensor(predicted, dtype=torch.float64).reshape(-1)
    target = torch.as_tensor(target, dtype=torch.float64).reshape(-1)
    if predicted.shape != target.shape:
        raise ValueError(f"speed_errors expects as many predictions as targets, got "
                         f"{predicted.numel()} and {target.numel()}")
    mse = float(((predicted - target) ** 2).mean())
    return {"mse": mse, "rmse": math.sqrt(mse), "rmse_mph": math.sqrt(mse) * MPH_PER_MS}


SPEED_ERROR_COLUMNS = [("model", "model", ""), ("depth", "depth", ""),
                       ("mse", "val MSE (m/s)^2", ".3f"), ("rmse_mph", "RMSE mph", ".2f")]
"""The columns of a results table for :func:`course_lib.tables.format_table`: rows
``{"model", "depth", **speed_errors(...)}``."""


def time_stages(stages: dict[str, Callable[[], object]], repeats: int = 20,
                warmup: int = 2) -> dict[str, float]:
    """Seconds per call of each stage (median of ``repeats`` after ``warmup`` calls).

    ``stages``: name -> a function of no arguments that runs the stage on one frame pair
    (e.g. ``lambda: dis(image1, image2)``). Add the entry ``"total"`` (their sum) and
    ``"fps"`` (``1 / total``, frames per second of the pipeline run stage after stage).
    """
    seconds = {}
    with torch.no_grad():
        for name, run in stages.items():
            for _ in range(warmup):
                run()
            times = []
            for _ in range(repeats):
                started = time.perf_counter()
                run()
                times.append(time.perf_counter() - started)
            seconds[name] = float(np.median(times))
    seconds["total"] = sum(seconds.values())
    seconds["fps"] = 1.0 / seconds["total"]
    return seconds
