"""course_lib.speed: leak-free splits, the geometric speed estimator, errors and timing."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

from course_lib.datasets.scenes3d import DrivingSequence
from course_lib.speed import (MPH_PER_MS, block_split, derotate, estimate_yaw, fit_scale,
                              geometric_speed, nearest_distance, random_split, speed_errors,
                              time_stages)

SIZE = (48, 64)


@pytest.fixture(scope="module")
def straight():
    return DrivingSequence(200, SIZE, seed=1, occluder=True)


@pytest.fixture(scope="module")
def curved():
    return DrivingSequence(200, SIZE, seed=1, occluder=True, curves=True)


def _batch(dataset, indices):
    items = [dataset[i] for i in indices]
    return {key: torch.stack([item[key] for item in items]) for key in items[0]}


# ----------------------------------------------------------------------------- splits

@settings(max_examples=60, deadline=None)
@given(num_items=st.integers(200, 3000), num_blocks=st.integers(1, 6), gap=st.integers(0, 25),
       val_fraction=st.floats(0.1, 0.4), seed=st.integers(0, 1000))
def test_block_split_keeps_every_validation_item_farther_than_gap_from_training(
        num_items, num_blocks, gap, val_fraction, seed):
    try:
        train, val = block_split(num_items, val_fraction, num_blocks, gap, seed)
    except ValueError:
        return  # the blocks and gaps do not fit: refused with a message, never a leaky split
    assert len(val) == round(val_fraction * num_items)
    assert len(np.intersect1d(train, val)) == 0
    assert 0 <= val.min() and val.max() < num_items and train.max() < num_items
    # naive definition: the smallest |i - j| over all pairs
    assert np.abs(train[:, None] - val[None, :]).min() > gap
    # contiguous blocks: at most num_blocks runs
    assert (np.diff(val) != 1).sum() + 1 <= num_blocks


def test_block_split_drops_only_the_gaps():
    train, val = block_split(1000, 0.2, num_blocks=5, gap=20, seed=3)
    # 5 blocks of 40, each with at most 2 gaps of 20 dropped
    assert len(val) == 200 and 1000 - 200 - 5 * 40 <= len(train) < 800


def test_block_split_refuses_blocks_that_do_not_fit():
    with pytest.raises(ValueError, match="cannot fit"):
        block_split(100, 0.2, num_blocks=5, gap=20)


def test_random_split_puts_most_validation_items_next_to_a_training_item():
    train, val = random_split(2000, 0.2, seed=0)
    assert len(train) + len(val) == 2000 and len(np.intersect1d(train, val)) == 0
    distance = nearest_distance(train, val)
    assert np.mean(distance <= 5) > 0.99  # 5 items = 0.25 s at 20 fps


def test_nearest_distance_matches_the_naive_minimum():
    rng = np.random.default_rng(0)
    train = np.sort(rng.choice(500, 100, replace=False))
    val = np.setdiff1d(np.arange(500), train)[:80]
    naive = np.abs(val[:, None] - train[None, :]).min(1)
    np.testing.assert_array_equal(nearest_distance(train, val), naive)


# ----------------------------------------------------------------------------- geometry

def test_geometric_speed_with_true_flow_and_depth_reproduces_the_label_on_a_straight_road(
        straight):
    indices = [0, 1, 3, 30, 80, 120, 160, 198]
    batch = _batch(straight, indices)
    estimate = geometric_speed(batch["flow"], batch["depth"], straight.camera, straight.fps,
                               batch["valid"] & ~batch["hood"]).double()
    speed = batch["speed"].double()
    fast = speed >= 1
    assert fast.sum() >= 4 and (~fast).sum() >= 1
    assert ((estimate - speed).abs() / speed)[fast].max() < 1e-3
    assert (estimate - speed).abs()[~fast].max() < 1e-3


def test_dropping_the_pixels_with_the_least_flow_keeps_the_true_flow_exact(straight):
    """The flow quantile only drops static pixels (or cars): with the true flow the rest are
    still exact, at a stop as on the highway."""
    indices = [0, 1, 3, 30, 80, 160, 198]
    batch = _batch(straight, indices)
    speed = batch["speed"].double()
    for quantile in (0.25, 0.75):
        estimate = geometric_speed(batch["flow"], batch["depth"], straight.camera, straight.fps,
                                   batch["valid"] & ~batch["hood"],
                                   flow_quantile=quantile).double()
        assert ((estimate - speed).abs() / speed.clamp_min(1.0)).max() < 1e-3


def test_flow_quantile_keeps_the_pixels_the_naive_definition_keeps():
    """float64 NumPy reference: radial flow from the principal point, the pixels at or above
    the item's quantile of it, the lower median of ``T = Z w_r / (r + w_r)``, times fps."""
    rng = np.random.default_rng(3)
    camera = DrivingSequence(2, SIZE).camera
    flow = torch.from_numpy(rng.normal(0.0, 2.0, (2, 2, *SIZE)))
    depth = torch.from_numpy(rng.uniform(2.0, 80.0, (2, *SIZE)))
    estimate = geometric_speed(flow, depth, camera, 20.0, rotation=False,
                               flow_quantile=0.4).double().numpy()
    y, x = np.mgrid[0:SIZE[0], 0:SIZE[1]].astype(np.float64)
    dx, dy = x - camera.cx, y - camera.cy
    r = np.hypot(dx, dy)
    for b in range(2):
        u, v, z = flow[b, 0].numpy(), flow[b, 1].numpy(), depth[b].numpy()
        radial = (u * dx + v * dy) / r
        use = (z <= 60) & (r >= SIZE[1] / 8) & (r + radial > 0)
        use &= radial >= np.quantile(radial[use], 0.4)
        forward = np.sort((z * radial / (r + radial))[use])
        assert estimate[b] == pytest.approx(20.0 * forward[(len(forward) - 1) // 2], rel=1e-5)


def test_geometric_speed_refuses_a_flow_quantile_outside_0_1():
    with pytest.raises(ValueError, match="0 <= flow_quantile < 1, got 1.0"):
        geometric_speed(torch.ones(1, 2, 8, 8), 1.0, DrivingSequence(2, SIZE).camera, 20,
                        flow_quantile=1.0)


def test_geometric_speed_with_curves_removes_the_rotation(curved):
    indices = [20, 60, 100, 140, 180]
    batch = _batch(curved, indices)
    mask = batch["valid"] & ~batch["hood"]
    turning = batch["yaw_rate"].abs().max()
    assert turning > math.radians(2)  # the drive really turns
    estimate = geometric_speed(batch["flow"], batch["depth"], curved.camera, curved.fps, mask,
                               rotation=True)
    relative = (estimate - batch["speed"]).abs() / batch["speed"]
    assert relative.max() < 0.02
    # without removing the rotation the same pixels give a worse estimate
    ignored = geometric_speed(batch["flow"], batch["depth"], curved.camera, curved.fps, mask,
                              rotation=False)
    assert ((ignored - batch["speed"]).abs() / batch["speed"]).max() > relative.max()


def test_estimated_yaw_matches_the_drive_heading_change(curved):
    batch = _batch(curved, [40, 90, 150])
    yaw = estimate_yaw(batch["flow"], curved.camera, batch["valid"])
    truth = batch["yaw_rate"].double() / curved.fps
    np.testing.assert_allclose(yaw.numpy(), truth.numpy(), atol=2e-5)


def test_derotate_undoes_a_pure_rotation_homography():
    """Flow of a pure yaw is K R K^-1 applied to the pixels (any depth): derotating it gives 0."""
    camera = DrivingSequence(2, SIZE).camera
    yaw = 0.01
    K = camera.matrix(torch.float64)
    beta = -yaw
    R = torch.tensor([[math.cos(beta), 0, math.sin(beta)], [0, 1, 0],
                      [-math.sin(beta), 0, math.cos(beta)]], dtype=torch.float64)
    y, x = torch.meshgrid(torch.arange(SIZE[0]),
                          torch.arange(SIZE[1]), indexing="ij")
    pixels = torch.stack([x, y, torch.ones_like(x)]).double().reshape(3, -1)
    moved = torch.linalg.inv(K @ R @ torch.linalg.inv(K)) @ pixels
    flow = (moved[:2] / moved[2] - pixels[:2]).reshape(1, 2, *SIZE)
    assert flow.abs().max() > 0.3
    np.testing.assert_allclose(derotate(flow, torch.tensor([yaw]), camera).numpy(), 0, atol=1e-6)


def test_constant_depth_scale_is_the_least_squares_fit():
    rng = np.random.default_rng(0)
    estimates, targets = rng.uniform(1, 5, 50), rng.uniform(1, 5, 50)
    scale = fit_scale(estimates, targets)
    best = np.linalg.lstsq(estimates[:, None], targets, rcond=None)[0][0]
    assert scale == pytest.approx(best, rel=1e-9)


def test_geometric_speed_scales_with_depth(straight):
    """Flow fixes only T / Z: doubling the depth doubles the speed (near-slow vs far-fast)."""
    batch = _batch(straight, [100, 150])
    mask = batch["valid"] & ~batch["hood"]
    once = geometric_speed(batch["flow"], batch["depth"], straight.camera, 20, mask,
                           max_depth=1e9)
    twice = geometric_speed(batch["flow"], 2 * batch["depth"], straight.camera, 20, mask,
                            max_depth=1e9)
    np.testing.assert_allclose(twice.numpy(), 2 * once.numpy(), rtol=1e-5)


def test_geometric_speed_rejects_a_flow_without_two_channels():
    with pytest.raises(ValueError, match=r"flow \(B, 2, H, W\)"):
        geometric_speed(torch.zeros(1, 3, 8, 8), 1.0, DrivingSequence(2, SIZE).camera, 20)


# ----------------------------------------------------------------------------- errors, timing

def test_speed_errors_are_mse_and_rmse_in_mph():
    errors = speed_errors([1.0, 2.0, 4.0], [1.0, 1.0, 1.0])
    assert errors["mse"] == pytest.approx(10 / 3)
    assert errors["rmse_mph"] == pytest.approx(math.sqrt(10 / 3) * 2.2369363, rel=1e-6)
    assert MPH_PER_MS == pytest.approx(2.2369363, rel=1e-7)


def test_time_stages_sums_the_stages_into_frames_per_second():
    timing = time_stages({"a": lambda: sum(range(1000)), "b": lambda: None}, repeats=3)
    assert timing["total"] == pytest.approx(timing["a"] + timing["b"])
    assert timing["fps"] == pytest.approx(1 / timing["total"])


def test_disparity_scaled_flow_is_mean_flow_over_mean_inverse_depth():
    from course_lib.speed import disparity_scaled_flow
    flow = torch.zeros(2, 2, 4, 6)
    flow[0, 0] = 3.0                                   # |w| = 3 everywhere in item 0
    flow[1, 1, :, :3], flow[1, 1, :, 3:] = 1.0, 5.0    # |w| = 1 and 5 in the two halves of item 1
    depth = torch.full((2, 4, 6), 10.0)
    depth[1, :, 3:] = 20.0
    depth[0, 0, 0] = float("inf")                      # the sky does not count
    valid = torch.ones(2, 4, 6, dtype=torch.bool)
    got = disparity_scaled_flow(flow, depth, valid)
    assert got[0].item() == pytest.approx(3.0 / (1 / 10.0))
    assert got[1].item() == pytest.approx(3.0 / ((1 / 10.0 + 1 / 20.0) / 2))


def test_estimate_foe_finds_where_a_pitched_cameras_flow_lines_meet():
    """A camera pitched by 10 degrees on its mount moves along the road, not along its
    axis: the FOE sits f tan(10 deg) above the principal point. The least-squares intersection
    of the flow lines (rigid_flow of the motion, an independent renderer) finds it."""
    from course_lib.geometry import PinholeCamera, rigid_flow
    from course_lib.speed import estimate_foe, geometric_speed
    camera = PinholeCamera.from_fov((48, 64), 70.0)
    pitch, step = math.radians(10.0), 0.5                     # metres per frame
    depth = torch.linspace(5.0, 40.0, 48)[:, None].expand(48, 64).contiguous()
    t = torch.tensor([0.0, step * math.sin(pitch), -step * math.cos(pitch)])
    flow = rigid_flow(depth, camera.matrix(dtype=torch.float32), torch.eye(3), t)[None]
    foe = estimate_foe(flow)[0]
    assert foe[0].item() == pytest.approx(camera.cx, abs=1e-3)
    assert foe[1].item() == pytest.approx(camera.cy - camera.fy * math.tan(pitch), abs=1e-3)
    # the speed from the flow, with the estimated FOE: exact; with the principal point: off
    exact = geometric_speed(flow, depth[None], camera, 1.0, foe=foe[None], min_radius=0.0,
                            rotation=False)
    naive = geometric_speed(flow, depth[None], camera, 1.0, min_radius=0.0, rotation=False)
    with pytest.raises(ValueError, match="rotation=False"):
        geometric_speed(flow, depth[None], camera, 1.0, foe=foe[None])
    assert exact.item() == pytest.approx(step, rel=1e-3)
    assert abs(naive.item() - step) > 0.01 * step


def test_median_smooth_removes_a_single_frame_spike_and_keeps_a_ramp():
    from course_lib.speed import median_smooth
    ramp = torch.arange(10.0)
    spiked = ramp.clone(); spiked[5] = 40.0
    assert torch.equal(median_smooth(ramp, 3), ramp)
    assert median_smooth(spiked, 3)[5].item() == pytest.approx(5.0, abs=1.0)
    with pytest.raises(ValueError, match="odd window"):
        median_smooth(ramp, 4)


def test_geometric_speed_defaults_hold_on_a_turning_drive_with_estimated_flow():
    """The defaults are for real video: a weaving drive at 12 m/s (yaw rates up to 4 deg/s),
    OpenCV's Farneback flow, the true depth. At default arguments the median relative error is
    within 10 %; with the rotation ignored and every pixel voting (the old defaults) it is not,
    and switching off either default alone is worse than both on."""
    from course_lib.classical import farneback
    drive = DrivingSequence(201, (96, 128), seed=1, occluder=True, curves=True,
                            frame_speeds=np.full(201, 12.0))
    batch = _batch(drive, list(range(10, 200, 12)))
    flow = torch.stack([farneback(a, b) for a, b in zip(batch["image1"], batch["image2"])])
    mask = batch["valid"] & ~batch["hood"]

    def median_error(**options):
        estimate = geometric_speed(flow, batch["depth"], drive.camera, drive.fps, mask, **options)
        return float(((estimate - batch["speed"]).abs() / batch["speed"]).median())

    defaults = median_error()
    assert defaults < 0.10
    assert median_error(rotation=False, flow_quantile=0.0) > 0.10
    assert median_error(rotation=False) > defaults and median_error(flow_quantile=0.0) > defaults
