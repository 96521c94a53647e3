"""The interactive figures: ``explore`` shows, redraws and closes; each ``explore_*`` figure shows
numbers that independent computations confirm (closed forms, a real conv layer, a plain IoU loop,
shifted features of known motion, the radial flow formula of a forward-moving camera)."""

import math
import re

import matplotlib

matplotlib.use("Agg")

import ipywidgets  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from course_lib.classical import (block_matching, gaussian_blur, image_derivatives,  # noqa: E402
                                  min_eigenvalue, structure_tensor)
from course_lib.datasets import StereoScenes  # noqa: E402
from course_lib.geometry import PinholeCamera, backward_warp  # noqa: E402
from course_lib.planning import grid_search, wall_grid  # noqa: E402
from course_lib.viz import (explore, explore_aperture, explore_block_matching,  # noqa: E402
                            explore_conv_geometry, explore_correlation_range,
                            explore_disparity_error, explore_forward_flow, explore_nms,
                            explore_smooth_l1, explore_weighted_astar)
from course_lib.viz import widgets  # noqa: E402


@pytest.fixture(autouse=True)
def no_figures_left():
    plt.close("all")
    yield
    plt.close("all")


def numbers(text: str) -> list[float]:
    """Every number in ``text``, in order (``-0.5``, ``12``, ``3e-05``, ``1.2e+02``)."""
    return [float(n) for n in re.findall(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?", text)]


# --- explore ---------------------------------------------------------------------------------

class Recorder:
    """Stands in for IPython's ``display``: what was shown, and what each handle updated to."""

    def __init__(self):
        self.shown, self.updates = [], []

    def __call__(self, obj, display_id=None):
        self.shown.append((obj, display_id))
        return self if display_id else None

    def update(self, obj):
        self.updates.append(obj)


@pytest.fixture
def shown(monkeypatch):
    recorder = Recorder()
    monkeypatch.setattr(widgets, "display", recorder)
    return recorder


def test_explore_shows_the_controls_then_the_figure_at_the_defaults_and_closes_it(shown):
    calls = []

    def draw(sigma, mode):
        calls.append((sigma, mode))
        fig, axis = plt.subplots()
        axis.set_title(f"{mode} {sigma}")
        return fig

    sigma = ipywidgets.FloatSlider(value=2.0, min=0.5, max=8.0)
    mode = ipywidgets.Dropdown(options=["sad", "census"], value="census")
    assert explore(draw, sigma=sigma, mode=mode) is None
    (box, box_id), (figure, figure_id) = shown.shown
    assert isinstance(box, ipywidgets.VBox) and box_id is None
    assert list(box.children) == [sigma, mode]
    assert isinstance(figure, matplotlib.figure.Figure) and figure_id is True
    assert calls == [(2.0, "census")] and figure.axes[0].get_title() == "census 2.0"
    assert plt.get_fignums() == [] and shown.updates == []
    assert sigma.continuous_update is False  # redraws on release, not on every step of a drag


def test_moving_a_control_redraws_with_its_value_and_replaces_the_figure(shown):
    calls = []

    def draw(size, cost):
        calls.append((size, cost))
        fig, axis = plt.subplots()
        axis.plot(range(size))
        return fig

    size = ipywidgets.IntSlider(value=3, min=1, max=9)
    cost = ipywidgets.Dropdown(options=["sad", "census"], value="sad")
    explore(draw, size=size, cost=cost)
    size.value = 7
    cost.value = "census"
    assert calls == [(3, "sad"), (7, "sad"), (7, "census")]
    assert len(shown.shown) == 2  # the controls and one figure: the changes update it in place
    assert [len(fig.axes[0].lines[0].get_xdata()) for fig in shown.updates] == [7, 7]
    assert plt.get_fignums() == []


def test_explore_needs_a_control():
    with pytest.raises(ValueError, match="at least one control"):
        explore(lambda: plt.figure())


# --- notebook 01: the geometry of a convolution ----------------------------------------------

@pytest.mark.parametrize("k, s, p, d", [(3, 1, 0, 1), (3, 2, 1, 1), (5, 2, 2, 1), (3, 1, 2, 2),
                                        (7, 3, 0, 1)])
def test_conv_geometry_gives_the_output_size_of_a_real_layer(k, s, p, d):
    image = np.random.default_rng(0).random((37, 45)).astype(np.float32)
    fig = explore_conv_geometry(image, kernel_size=k, stride=s, padding=p, dilation=d)
    layer = torch.nn.Conv2d(1, 1, k, stride=s, padding=p, dilation=d)
    grid_out = layer(torch.zeros(1, 1, 9, 9)).shape[-1]
    photo_out = tuple(layer(torch.zeros(1, 1, 37, 45)).shape[-2:])
    assert numbers(fig._suptitle.get_text())[-1] == grid_out
    assert fig.axes[1].get_title() == f"output {grid_out} x {grid_out}"
    assert fig.axes[2].get_title().endswith(f"(37, 45) -> {photo_out}")
    assert fig.axes[2].images[0].get_array().shape == photo_out
    first_unit = fig.axes[0].lines[0]
    assert len(first_unit.get_xdata()) == k * k
    assert np.ptp(first_unit.get_xdata()) == d * (k - 1)  # taps d apart, the span d(k-1) + 1


def test_conv_geometry_without_output_says_so():
    fig = explore_conv_geometry(np.zeros((20, 20), np.float32), kernel_size=7, dilation=3)
    assert fig._suptitle.get_text().endswith("no output")
    assert fig.axes[1].get_title().startswith("no output")


# --- notebook 02: the aperture problem --------------------------------------------------------

SQUARE = np.zeros((48, 64), np.float32)
SQUARE[12:36, 16:48] = 1.0
POINTS = {"flat": (24, 32), "edge": (12, 32), "corner": (12, 16)}


def shown_flows(fig):
    """``{name: (u, v, largest, smallest)}`` from the point panels' titles."""
    return {axis.get_title().split(":")[0]: numbers(axis.get_title())[:4] for axis in fig.axes[1:]}


def test_aperture_small_window_finds_only_the_normal_flow_and_nothing_on_the_flat():
    flows = shown_flows(explore_aperture(SQUARE, POINTS, window_sigma=1.5, motion=(0.5, 0.5)))
    flat, edge, corner = (flows[name] for name in POINTS)
    assert flat[:2] == [0.0, 0.0] and flat[2] < 1e-6  # no gradient: no equation at all
    assert abs(edge[0]) < 0.02 and abs(edge[1] - 0.5) < 0.06 and edge[3] < 1e-6  # top edge: v only
    assert abs(corner[0] - 0.5) < 0.06 and abs(corner[1] - 0.5) < 0.06 and corner[3] > 1e-3


def test_aperture_large_window_sees_the_corner_from_every_point():
    flows = shown_flows(explore_aperture(SQUARE, POINTS, window_sigma=8.0, motion=(0.5, 0.5)))
    for u, v, _, smallest in flows.values():
        assert abs(u - 0.5) < 0.05 and abs(v - 0.5) < 0.05 and smallest > 1e-4


def test_aperture_eigenvalues_are_those_of_the_structure_tensor():
    fig = explore_aperture(SQUARE, POINTS)  # defaults: sigma 2, motion (0.5, 0.5), presmooth 1
    shift = torch.full((2, *SQUARE.shape), -0.5)
    moved = backward_warp(torch.from_numpy(SQUARE)[None], shift)[0][0].numpy()
    ix, iy, _ = image_derivatives(gaussian_blur(SQUARE, 1.0), gaussian_blur(moved, 1.0))
    tensor = structure_tensor(ix, iy, 2.0)
    lam_min = min_eigenvalue(*tensor)
    for name, (_, _, largest, smallest) in shown_flows(fig).items():
        row, col = POINTS[name]
        sxx, sxy, syy = (float(t[row, col]) for t in tensor)
        expected = np.linalg.eigvalsh(np.array([[sxx, sxy], [sxy, syy]], dtype=np.float64))
        assert largest == pytest.approx(expected[1], rel=0.01, abs=1e-9)
        assert smallest == pytest.approx(lam_min[row, col], rel=0.01, abs=1e-6)


# --- notebook 03: the correlation layer's range ----------------------------------------------

def shifted_features(u=4, v=-3, channels=32, size=(24, 32)):
    """Unit feature vectors, frame 2 = frame 1 moved by the integer motion ``(u, v)``."""
    f1 = torch.randn(channels, *size, generator=torch.Generator().manual_seed(0))
    f1 = f1 / f1.norm(dim=0, keepdim=True)
    f2 = torch.roll(f1, shifts=(v, u), dims=(1, 2))  # f2[y + v, x + u] = f1[y, x]
    flow = torch.tensor([float(u), float(v)])[:, None, None].expand(2, *size).clone()
    valid = torch.zeros(size, dtype=torch.bool)
    valid[5:-5, 5:-5] = True  # the match stays inside the frame
    return f1, f2, flow, valid


def test_the_cost_volume_peaks_at_the_motion_only_when_the_window_reaches_it():
    f1, f2, flow, valid = shifted_features()
    wide = explore_correlation_range(f1, f2, flow, valid, (16, 12), max_displacement=5)
    assert "peak (4, -3)" in wide.axes[0].get_title()
    assert numbers(wide._suptitle.get_text())[-2:] == [100, 100]  # found everywhere, all in range
    narrow = explore_correlation_range(f1[None], f2[None], flow, valid, (16, 12),
                                       max_displacement=2)
    assert "peak (4, -3)" not in narrow.axes[0].get_title()
    assert numbers(narrow._suptitle.get_text())[-2:] == [0, 0]  # no window cell within 1.5 px


# --- notebook 04: smooth-L1 against L1 and L2 -------------------------------------------------

def test_smooth_l1_figure_shows_the_closed_form_losses_and_gradients():
    residuals = np.array([0.5, 0.0, -1.5, 4.0])
    beta = 2.0
    fig = explore_smooth_l1(torch.tensor(residuals), beta=beta)
    huber = np.where(np.abs(residuals) < beta, residuals ** 2 / (2 * beta),
                     np.abs(residuals) - beta / 2)
    title = fig._suptitle.get_text()
    l1, l2, smooth = (numbers(title.split(name)[1])[0] for name in ("L1 ", "L2 ", "smooth-L1 "))
    assert (l1, l2, smooth) == pytest.approx((np.abs(residuals).mean(), (residuals ** 2).mean(),
                                              huber.mean()), abs=1e-3)
    gradient = fig.axes[1].lines[2]
    e = gradient.get_xdata()
    assert np.allclose(gradient.get_ydata(), np.clip(e / beta, -1, 1), atol=1e-9)
    assert np.allclose(fig.axes[1].lines[1].get_ydata(), 2 * e, atol=1e-9)
    share = huber[-1] / huber.sum()
    assert title.endswith(f"{100 * share:.0f} % of the smooth-L1 loss")


# --- notebook 05: block matching's window and range -------------------------------------------

def stereo_scores(title: str) -> list[float]:
    """EPE (px), density, bad-2 with holes and the share beyond the range (%) of the title."""
    found = re.search(r"EPE ([\d.]+) px .* density (\d+)%, bad-2 with holes (\d+)%; (\d+)%", title)
    return [float(value) for value in found.groups()]


@pytest.fixture(scope="module")
def stereo_pair():
    return StereoScenes(2, (48, 64), seed=3, num_textures=4)[0]


def test_block_matching_title_is_a_direct_computation(stereo_pair):
    left, right, true, valid = (stereo_pair[k] for k in ("left", "right", "disparity", "valid"))
    fig = explore_block_matching(left, right, true, valid, block_size=7, max_disparity=20)
    estimate, has = block_matching(left, right, 20, block_size=7, cost="census")
    scored = (has & valid).numpy()
    error = np.abs(estimate.numpy().astype(np.float64) - true.numpy())
    good = (error <= 2) & scored
    expected = [error[scored].mean(), 100 * scored.sum() / valid.sum().item(),
                100 * (1 - good.sum() / valid.sum().item())]
    shown = stereo_scores(fig._suptitle.get_text())
    assert shown[0] == pytest.approx(expected[0], abs=0.006)
    assert shown[1:3] == pytest.approx(expected[1:], abs=0.51)
    assert len(fig.axes) == 6  # four panels and two colour bars


def test_a_range_short_of_the_nearest_point_loses_it(stereo_pair):
    left, right, true, valid = (stereo_pair[k] for k in ("left", "right", "disparity", "valid"))
    top = int(math.ceil(true[valid].max()))
    short = max(2, top // 2)
    bad = {}
    for reach in (short, top + 2):
        fig = explore_block_matching(left, right, true, valid, max_disparity=reach)
        title = fig._suptitle.get_text()
        _, _, bad[reach], beyond = stereo_scores(title)
        assert beyond == pytest.approx(100 * (true[valid] > reach).float().mean().item(), abs=0.51)
    assert bad[short] > bad[top + 2]


# --- notebook 06: a forward-moving camera -----------------------------------------------------

def wall(size=(24, 32), depth=10.0):
    camera = PinholeCamera(30.0, 30.0, (size[1] - 1) / 2, (size[0] - 1) / 2)
    depth_map = torch.full(size, depth) + torch.linspace(0, 6, size[1])  # a slanted wall
    return depth_map, torch.ones(size, dtype=torch.bool), camera


def test_forward_flow_is_radial_with_the_closed_form_magnitude():
    depth, valid, camera = wall()
    speed, scale, fps = 15.0, 1.5, 10.0
    fig = explore_forward_flow(depth, valid, camera, fps, speed=speed, depth_scale=scale)
    radius, radial = fig.axes[2].collections[0].get_offsets().T
    step = speed / fps
    expected = radius * step / (scale * depth.double().flatten().numpy() - step)
    assert np.allclose(radial, expected, atol=1e-4)
    frame, scaled = numbers(fig._suptitle.get_text().split("\n")[1])
    assert frame == pytest.approx(speed / scale, rel=0.01)
    assert scaled == pytest.approx(speed, rel=0.01)


def test_twice_the_speed_through_twice_the_depth_is_the_same_flow():
    depth, valid, camera = wall()
    slow = explore_forward_flow(depth, valid, camera, 20.0, speed=10.0)
    fast = explore_forward_flow(depth, valid, camera, 20.0, speed=20.0, depth_scale=2.0)
    assert np.allclose(slow.axes[2].collections[0].get_offsets(),
                       fast.axes[2].collections[0].get_offsets(), atol=1e-5)
    assert np.array_equal(slow.axes[0].images[0].get_array(), fast.axes[0].images[0].get_array())


# --- notebook 07: disparity error and depth error ----------------------------------------------

def test_disparity_error_title_follows_the_hyperbola():
    fx, baseline, depth, delta = 90.0, 0.3, 8.0, 0.5
    fig = explore_disparity_error(fx, baseline, depth=depth, disparity_error=delta)
    d = fx * baseline / depth
    near, far = fx * baseline / (d + delta), fx * baseline / (d - delta)
    shown = numbers(fig._suptitle.get_text())
    assert shown[:2] == pytest.approx([depth, d], abs=0.006)
    assert shown[3:5] == pytest.approx([near, far], abs=0.006)
    assert shown[-1] == pytest.approx(far - near, abs=0.006)
    far_side, near_side, linear = (line.get_ydata() for line in fig.axes[1].lines[:3])
    finite = np.isfinite(far_side)
    assert np.all(far_side[finite] >= linear[finite]) and np.all(linear >= near_side)  # convexity


# --- notebook 08: weighted A* -----------------------------------------------------------------

def test_weighted_astar_trades_expansions_for_a_bounded_longer_path():
    grid, start, goal = wall_grid(24, seed=0)
    fig = explore_weighted_astar(grid, start, goal, weight=2.0)
    weights, expanded = fig.axes[1].lines[0].get_data()
    ratios = fig.axes[-1].lines[0].get_ydata()
    assert np.all(np.diff(expanded) <= 0)  # on this grid: a larger weight never expands more
    assert np.all(ratios >= 1 - 1e-9) and np.all(ratios <= np.asarray(weights) + 1e-9)
    heavy, optimal = grid_search(grid, start, goal, weight=2.0), grid_search(grid, start, goal)
    title = numbers(fig.axes[0].get_title())
    assert title[:4] == [2.0, heavy.expanded, optimal.expanded,
                         round(heavy.cost / optimal.cost, 3)]


# --- notebook 09: non-maximum suppression -----------------------------------------------------

def plain_iou(a, b):
    width = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    height = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - width * height
    return width * height / union


def scored_boxes():
    """Three objects of two classes, each found 6 times with jittered boxes and random scores."""
    rng = np.random.default_rng(0)
    objects = [([8, 8, 30, 28], 1), ([20, 14, 44, 40], 1), ([40, 6, 58, 50], 2)]
    boxes, labels = [], []
    for box, label in objects:
        for _ in range(6):
            boxes.append(np.array(box, float) + rng.normal(0, 2.0, 4))
            labels.append(label)
    scores = torch.tensor(rng.random(len(boxes)), dtype=torch.float32)
    return torch.tensor(np.array(boxes), dtype=torch.float32), scores, torch.tensor(labels)


def drawn_indices(axis, boxes):
    """Which of ``boxes`` the axes' rectangles are (``draw_boxes`` draws x1 - 0.5, y1 - 0.5)."""
    drawn = [(x + 0.5, y + 0.5, x + 0.5 + w, y + 0.5 + h)
             for x, y, w, h in (patch.get_bbox().bounds for patch in axis.patches)]
    return [int(np.argmin([np.abs(np.array(box) - np.array(b)).max() for b in boxes.tolist()]))
            for box in drawn]


def test_nms_keeps_boxes_that_no_better_box_of_their_class_overlaps_by_more_than_the_threshold():
    boxes, scores, labels = scored_boxes()
    threshold = 0.4
    fig = explore_nms(torch.rand(3, 64, 64), boxes, scores, labels, iou_threshold=threshold,
                      score_threshold=0.2)
    confident = [i for i in range(len(boxes)) if scores[i] >= 0.2]
    kept = drawn_indices(fig.axes[1], boxes)
    assert sorted(drawn_indices(fig.axes[0], boxes)) == confident
    assert numbers(fig._suptitle.get_text())[-1] == len(kept) < len(confident)
    box = boxes.double().tolist()
    for i in confident:
        rivals = [j for j in kept if j != i and labels[j] == labels[i] and scores[j] >= scores[i]]
        overlapped = any(plain_iou(box[i], box[j]) > threshold for j in rivals)
        assert overlapped != (i in kept)  # kept exactly when no better kept box overlaps it
    counts = fig.axes[2].lines[0].get_ydata()
    assert counts[-1] == len(confident)  # at IoU 1 nothing is removed
    assert np.all(np.diff(counts) >= 0)  # on these boxes a higher threshold keeps at least as many
