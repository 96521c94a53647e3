"""Datasets of the 3D world: physical truth of their labels, determinism, and sample dicts."""

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from course_lib.datasets.scenes3d import (DrivingSequence, IndoorScenes, SceneFlowScenes,
                                          StereoScenes)
from course_lib.geometry import backward_warp, pixel_grid
from course_lib.synthetic.scenes import MAX_ACCELERATION, speed_profile

SIZE = (48, 64)


@pytest.fixture(scope="module")
def indoor():
    return IndoorScenes(4, size=SIZE, seed=3, num_textures=8)


def test_indoor_sample_is_a_pure_function_of_seed_and_index(indoor):
    sample, again = indoor[2], IndoorScenes(4, size=SIZE, seed=3, num_textures=8)[2]
    other_seed = IndoorScenes(4, size=SIZE, seed=4, num_textures=8)[2]
    assert torch.equal(sample["image"], again["image"])
    assert torch.equal(sample["depth"], again["depth"])
    assert not torch.equal(sample["depth"], indoor[1]["depth"])
    assert not torch.equal(sample["depth"], other_seed["depth"])


def test_indoor_depths_are_room_sized_and_valid_marks_the_kinect_range(indoor):
    for sample in indoor:
        depth = sample["depth"]
        assert sample["image"].shape == (3, *SIZE) and sample["image"].dtype == torch.float32
        assert 0 <= sample["image"].min() and sample["image"].max() <= 1
        assert torch.isfinite(depth).all() and depth.min() > 0.2 and depth.max() < 12
        assert 1.0 < depth.median() < 8.0
        assert torch.equal(sample["valid"], (depth >= 0.5) & (depth <= 10))
        assert sample["valid"].float().mean() > 0.8


def test_indoor_noise_changes_the_image_but_not_the_depth():
    clean = IndoorScenes(1, size=SIZE, seed=3, num_textures=8)[0]
    noisy = IndoorScenes(1, size=SIZE, seed=3, num_textures=8, noise_std=0.05)[0]
    assert torch.equal(clean["depth"], noisy["depth"])
    assert 0.02 < (noisy["image"] - clean["image"]).std() < 0.06


def test_indoor_transform_receives_the_sample_and_its_generator(indoor):
    seen = []

    def invert(sample, rng):
        seen.append(rng.random())
        return {**sample, "image": 1 - sample["image"]}

    inverted = IndoorScenes(4, size=SIZE, seed=3, num_textures=8, transform=invert)
    assert torch.equal(inverted[1]["image"], 1 - indoor[1]["image"])
    inverted[1]
    assert seen[0] == seen[1]  # the same generator state: still a pure function of (seed, i)


def test_indoor_batches_collate_and_bad_arguments_raise(indoor):
    batch = next(iter(DataLoader(indoor, batch_size=2)))
    assert batch["image"].shape == (2, 3, *SIZE) and batch["valid"].dtype == torch.bool
    with pytest.raises(IndexError, match="4 samples"):
        indoor[4]
    with pytest.raises(ValueError, match="size"):
        IndoorScenes(2, size=(4, 64))


def warp_error(image, target, flow, mask):
    """Mean absolute colour difference between ``target`` and ``image`` warped by ``flow``."""
    warped, _ = backward_warp(image, flow)
    return (warped - target).abs().mean(0)[mask].mean()


def disparity_flow(disparity):
    """A disparity as the flow from the left to the right view, ``(-d, 0)``."""
    return torch.stack([-disparity, torch.zeros_like(disparity)])


@pytest.fixture(scope="module")
def stereo():
    return StereoScenes(2, size=SIZE, seed=1, num_textures=8)


def test_stereo_right_image_warped_by_the_disparity_reproduces_the_left(stereo):
    for sample in stereo:
        valid = sample["valid"]
        assert 0.5 < valid.float().mean() < 1.0
        to_right = disparity_flow(sample["disparity"])
        error = warp_error(sample["right"], sample["left"], to_right, valid)
        unwarped = (sample["right"] - sample["left"]).abs().mean(0)[valid].mean()
        assert error < 0.01 and error < unwarped / 4
        occluded = ~valid
        occluded[:, :SIZE[1] // 4] = False  # away from the left border, where the view ends
        if occluded.sum() > 20:  # occluded pixels show another surface in the right view
            assert warp_error(sample["right"], sample["left"], to_right, occluded) > 2 * error


def test_stereo_disparity_times_depth_equals_fx_times_baseline(stereo):
    sample = stereo[0]
    camera = sample["camera"]
    product = sample["disparity"] * sample["depth"]
    fx_b = camera["fx"] * camera["baseline"]
    assert torch.allclose(product, fx_b.expand_as(product), rtol=1e-4)
    assert (sample["disparity"] > 0).all()


def test_stereo_brightness_change_scales_the_right_image_only():
    clean = StereoScenes(1, size=SIZE, seed=1, num_textures=8)[0]
    bright = StereoScenes(1, size=SIZE, seed=1, num_textures=8, brightness_change=0.3)[0]
    assert torch.equal(clean["left"], bright["left"])
    assert torch.allclose(bright["right"], (1.3 * clean["right"]).clamp(0, 1))


def test_scene_flow_labels_warp_every_view_onto_left1():
    sample = SceneFlowScenes(1, size=SIZE, seed=2, num_textures=8)[0]
    valid, flow = sample["valid"], sample["flow"]
    assert valid.float().mean() > 0.4
    assert warp_error(sample["left2"], sample["left1"], flow, valid) < 0.015
    to_right1 = disparity_flow(sample["disp1"])
    assert warp_error(sample["right1"], sample["left1"], to_right1, valid) < 0.015
    # the point at t + 1 sits at (x + u, y + v) in left2 and (x + u - disp2, y + v) in right2
    to_right2 = flow + disparity_flow(sample["disp2"])
    assert warp_error(sample["right2"], sample["left1"], to_right2, valid) < 0.015
    assert warp_error(sample["left2"], sample["left1"], torch.zeros_like(flow), valid) > 0.02
    camera = sample["camera"]
    assert torch.allclose(sample["disp1"] * sample["depth"], camera["fx"] * camera["baseline"]
                          * torch.ones(SIZE), rtol=1e-4)


def test_scene_flow_nuisances_change_the_pictures_but_not_the_labels():
    clean = SceneFlowScenes(1, size=SIZE, seed=2, num_textures=8)[0]
    blurred = SceneFlowScenes(1, size=SIZE, seed=2, num_textures=8, blur_sigma=1.5)[0]
    hard = SceneFlowScenes(1, size=SIZE, seed=2, num_textures=8, brightness_change=0.2,
                           noise_std=0.03, blur_sigma=1.0, textureless=0.25)[0]
    for key in ("flow", "disp1", "disp2", "valid", "obj_map"):
        assert torch.equal(clean[key], hard[key]), key
    # the right lens is out of focus at both times; the left views are untouched
    for key in ("left1", "left2"):
        assert torch.equal(blurred[key], clean[key])
    for key in ("right1", "right2"):
        sharpness = lambda image: image.diff(dim=2).abs().mean()
        assert sharpness(blurred[key]) < 0.7 * sharpness(clean[key]), key
    assert (hard["left2"] - clean["left2"]).abs().mean() > 0.02


@pytest.fixture(scope="module")
def drive():
    return DrivingSequence(400, size=SIZE, seed=5, traffic=False, num_textures=8)


def test_driving_speed_is_the_camera_displacement_per_frame_times_fps(drive):
    displacement = np.diff(drive.positions)
    assert np.allclose(drive.speeds, displacement * drive.fps, rtol=1e-5)
    k = 300
    assert drive[k]["speed"].item() == pytest.approx(float(drive.speeds[k]), rel=1e-6)


def test_driving_static_flow_is_the_radial_flow_of_forward_motion(drive):
    # The camera moves t_z = speed / fps along its optical axis; a static point at depth Z moves
    # to Z - t_z, hence x2 - c_x = (x1 - c_x) Z / (Z - t_z): u = (x1 - c_x) t_z / (Z - t_z).
    k = 300
    sample = drive[k]
    camera, depth = drive.camera, sample["depth"]
    tz = sample["speed"] / drive.fps
    assert tz > 0.2  # moving at more than 4 m/s
    x, y = pixel_grid(*SIZE)
    finite = torch.isfinite(depth)
    expected_u = (x - camera.cx) * tz / (depth - tz)
    expected_v = (y - camera.cy) * tz / (depth - tz)
    assert torch.allclose(sample["flow"][0][finite], expected_u[finite], atol=1e-3, rtol=1e-3)
    assert torch.allclose(sample["flow"][1][finite], expected_v[finite], atol=1e-3, rtol=1e-3)
    assert sample["flow"][:, ~finite].abs().max() < 1e-6  # the sky is infinitely far


def test_driving_image2_warped_by_the_flow_reproduces_image1():
    drive = DrivingSequence(400, size=SIZE, seed=6, num_textures=8, occluder=True)
    sample = drive[330]
    valid = sample["valid"]
    assert valid.float().mean() > 0.6
    assert warp_error(sample["image2"], sample["image1"], sample["flow"], valid) < 0.01
    moving = valid & (sample["flow"].norm(dim=0) > 1)  # not the sky, hood or far away
    assert moving.float().mean() > 0.1
    error = warp_error(sample["image2"], sample["image1"], sample["flow"], moving)
    still = torch.zeros_like(sample["flow"])
    assert error < warp_error(sample["image2"], sample["image1"], still, moving) / 2
    hood = (slice(SIZE[0] - 3, SIZE[0]), slice(SIZE[1] // 4, 3 * SIZE[1] // 4))  # bottom middle
    assert sample["flow"][:, hood[0], hood[1]].abs().max() < 1e-6  # the hood moves with the camera
    assert sample["valid"][hood].all() and (sample["depth"][hood] < 3).all()


def test_speed_profile_has_city_stops_and_highway_with_smooth_accelerations():
    profile = speed_profile(np.random.default_rng(0), 20 * 600, 20.0)
    kinds = {kind for kind, _, _ in profile.segments}
    assert kinds == {"city", "stop", "highway"}
    speeds = profile.speeds
    assert speeds.min() >= 0 and (speeds < 0.1).any() and (speeds > 22).any()
    assert ((speeds > 8) & (speeds < 14)).mean() > 0.1
    acceleration = np.diff(speeds) * 20.0
    assert np.abs(acceleration).max() < 1.3 * MAX_ACCELERATION  # ramps plus the slow wander



def test_independent_scenery_does_not_depend_on_the_speed_where_coupled_scenery_does():
    """Two drives of one seed at 10 and at 30 m/s: the independent scenery lines each side of
    the road with the same alternating stretches in both (the slow drive's road is shorter);
    the coupled one is all city for the slow drive and all highway for the fast one."""
    def drive(speed, scenery):
        return DrivingSequence(200, size=(16, 24), seed=3, traffic=False, num_textures=4,
                               frame_speeds=np.full(200, speed), scenery=scenery)
    slow, fast = drive(10.0, "independent"), drive(30.0, "independent")
    for side in (-1, 1):
        common = slow.route.stretches[side][:-1]  # the last one is cut where the road ends
        assert len(common) >= 10 and fast.route.stretches[side][:len(common)] == common
        kinds = [kind for kind, _, _ in fast.route.stretches[side]]
        assert all(a != b for a, b in zip(kinds, kinds[1:]))  # city and highway in turn
        lengths = [stop - start for _, start, stop in fast.route.stretches[side][:-1]]
        assert 10.0 <= min(lengths) and max(lengths) <= 30.0
    assert slow.route.stretches[-1] != slow.route.stretches[1]  # each side has its own
    def kinds(d):
        return {kind for stretches in d.route.stretches.values() for kind, _, _ in stretches}
    assert kinds(drive(10.0, "coupled")) == {"city"} and kinds(drive(30.0, "coupled")) == {"highway"}
    with pytest.raises(ValueError, match="scenery"):
        DrivingSequence(10, size=(16, 24), scenery="matched")
