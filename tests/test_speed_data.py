"""Speed data: DrivingSequence's speed log, curves and hood; the paper's preprocessing;
CommaSpeed on a small video; the speed regressors' shapes and the HSV picture they read."""

import math

import cv2
import numpy as np
import pytest
import torch

from course_lib.datasets import formats
from course_lib.datasets.real import CommaSpeed
from course_lib.datasets.scenes3d import DrivingSequence
from course_lib.models.flownet import FlowNetC
from course_lib.models.speed import FlowSpeedNet, NvidiaSpeedNet
from course_lib.models.speed_regressors import hsv_flow_picture
from course_lib.transforms import (NVIDIA_INPUT_SIZE, BrightnessRange, CropRows, hflip,
                                   speed_paper_recipe)

SIZE = (32, 48)


def _log(num_frames: int) -> np.ndarray:
    t = np.arange(num_frames) / 20.0
    return np.clip(15 + 14 * np.sin(t / 1.5), 0, None)  # 1 .. 29 m/s: city and highway


def test_frame_speeds_are_followed_exactly_with_trapezoid_positions():
    speeds = _log(60)
    drive = DrivingSequence(60, SIZE, frame_speeds=speeds, traffic=False)
    trapezoid = np.concatenate([[0], np.cumsum((speeds[1:] + speeds[:-1]) / 2 / 20.0)])
    np.testing.assert_allclose(drive.positions, trapezoid, rtol=0, atol=1e-9)
    np.testing.assert_allclose(drive.speeds, (speeds[1:] + speeds[:-1]) / 2, rtol=1e-6)
    assert float(drive[7]["speed"]) == pytest.approx((speeds[7] + speeds[8]) / 2, rel=1e-6)


def test_scenery_kind_follows_the_given_speeds():
    speeds = np.concatenate([np.zeros(20), np.full(40, 10.0), np.full(40, 25.0)])
    drive = DrivingSequence(100, SIZE, frame_speeds=speeds, traffic=False)
    assert [kind for kind, _, _ in drive.segments] == ["stop", "city", "highway"]
    assert drive.segments[1][1] == pytest.approx(1.0) and drive.segments[2][1] == pytest.approx(3.0)


def test_frame_speeds_of_the_wrong_length_are_refused():
    with pytest.raises(ValueError, match=r"frame_speeds of shape \(10,\)"):
        DrivingSequence(10, SIZE, frame_speeds=np.ones(9))


def test_curves_turn_up_to_about_ten_degrees_per_second_and_keep_the_scenery():
    straight = DrivingSequence(300, SIZE, seed=2)
    curved = DrivingSequence(300, SIZE, seed=2, curves=True)
    np.testing.assert_array_equal(straight.positions, curved.positions)
    top = math.degrees(np.abs(curved.yaw_rates).max())
    assert 3 < top <= 10.5
    # the yaw rate is the heading change between the frames: integrate it back
    headings = np.array([curved.route.heading(k) for k in range(300)])
    np.testing.assert_allclose(np.cumsum(curved.yaw_rates) / 20, headings[1:] - headings[0],
                               atol=1e-6)
    # the weaving path is longer than the road, by less than 0.3 %
    ratio = curved.speeds[straight.speeds > 1] / straight.speeds[straight.speeds > 1]
    assert (ratio >= 1 - 1e-6).all() and ratio.max() < 1.003
    item = curved[150]
    assert float(item["yaw_rate"]) == pytest.approx(float(curved.yaw_rates[150]))
    # the rotation adds a flow on the sky, which is infinitely far (a straight drive has none)
    sky = ~torch.isfinite(item["depth"])
    if float(item["yaw_rate"]) != 0 and sky.any():
        assert item["flow"][0][sky].abs().mean() > 1e-3


def test_hood_mask_marks_the_camera_fixed_box_with_zero_flow():
    drive = DrivingSequence(40, (48, 64), seed=0, occluder=True, curves=True)
    item = drive[20]
    hood = item["hood"]
    assert hood.dtype == torch.bool and 0 < hood.sum() < hood.numel() // 4
    assert hood[-1].all() and not hood[0].any()  # bottom rows, never the top
    assert item["flow"][:, hood].abs().max() < 1e-4  # it moves (and turns) with the camera
    assert ((item["depth"][hood] > 0.3) & (item["depth"][hood] < 3.0)).all()


def test_horizontal_flip_negates_yaw_rate_and_mirrors_the_hood():
    item = DrivingSequence(20, SIZE, seed=0, occluder=True, curves=True)[10]
    flipped = hflip(item)
    assert float(flipped["yaw_rate"]) == -float(item["yaw_rate"])
    assert float(flipped["speed"]) == float(item["speed"])
    torch.testing.assert_close(flipped["hood"], item["hood"].flip(-1))


def test_paper_preprocessing_crops_rows_resizes_and_brightens_both_frames_alike():
    item = DrivingSequence(20, (64, 96), seed=0, occluder=True)[5]
    cropped = CropRows(20, -8)(item)
    assert cropped["image1"].shape == (3, 36, 96) and cropped["hood"].shape == (36, 96)
    torch.testing.assert_close(cropped["image1"], item["image1"][:, 20:56])
    out = speed_paper_recipe(20, 56, seed=0)(item, np.random.default_rng(3))
    assert out["image1"].shape == (3, *NVIDIA_INPUT_SIZE)
    # flow vectors scale with the resize: u by 220/96, v by 66/36
    assert float(out["speed"]) == float(item["speed"])
    plain = speed_paper_recipe(20, 56, augment=False)(item)
    factor = np.random.default_rng(3).uniform(0.2, 1.2)
    torch.testing.assert_close(out["image1"], (plain["image1"] * factor).clamp(0, 1))
    torch.testing.assert_close(out["image2"], (plain["image2"] * factor).clamp(0, 1))
    ratio = plain["flow"][0].abs().sum() / cropped["flow"][0].abs().sum()
    assert float(ratio) == pytest.approx(220 / 96 * (66 * 220) / (36 * 96), rel=0.05)


def test_brightness_range_refuses_a_reversed_range():
    with pytest.raises(ValueError, match="low <= high"):
        BrightnessRange(1.2, 0.2)


def test_comma_speed_reads_a_small_video_with_the_drive_convention(tmp_path):
    speeds = _log(12)
    drive = DrivingSequence(12, SIZE, frame_speeds=speeds, traffic=False)
    video = tmp_path / "train.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 20.0, SIZE[::-1])
    for k in range(12):
        frame = drive[min(k, 10)]["image1" if k <= 10 else "image2"]
        writer.write(cv2.cvtColor((frame.permute(1, 2, 0).numpy() * 255).astype(np.uint8),
                                  cv2.COLOR_RGB2BGR))
    writer.release()
    formats.write_speed_labels(tmp_path / "train.txt", speeds)
    comma = CommaSpeed(video, tmp_path / "train.txt")
    assert len(comma) == len(drive) == 11
    np.testing.assert_allclose([float(comma[k]["speed"]) for k in range(11)], drive.speeds,
                               rtol=1e-5)
    sample = comma[3]
    assert sample["image1"].shape == (3, *SIZE) and sample["image1"].dtype == torch.float32
    assert (sample["image1"] - drive[3]["image1"]).abs().mean() < 0.1  # lossy codec


# ----------------------------------------------------------------------------- HSV picture

def test_hsv_picture_matches_opencv_hsv2rgb():
    rng = np.random.default_rng(0)
    flow = torch.from_numpy(rng.normal(0, 3, (2, 2, 12, 16)).astype(np.float32))
    ours = hsv_flow_picture(flow)
    for b in range(2):
        u, v = flow[b, 0].numpy(), flow[b, 1].numpy()
        magnitude, angle = cv2.cartToPolar(u, v, angleInDegrees=True)
        value = (magnitude - magnitude.min()) / (magnitude.max() - magnitude.min())
        hsv = np.stack([angle, np.ones_like(value), value], axis=-1).astype(np.float32)
        reference = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
        np.testing.assert_allclose(ours[b].permute(1, 2, 0).numpy(), reference, atol=2e-3)


def test_hsv_picture_forgets_the_scale_of_the_flow():
    flow = torch.randn(1, 2, 10, 12)
    torch.testing.assert_close(hsv_flow_picture(3 * flow), hsv_flow_picture(flow))


# ----------------------------------------------------------------------------- models

def test_nvidia_net_has_the_paper_layers_and_returns_one_speed_per_picture():
    net = NvidiaSpeedNet(3, initial_speed=12.0)
    convs = [m for m in net.features if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [24, 36, 48, 64, 64]
    assert [c.kernel_size[0] for c in convs] == [5, 5, 5, 3, 3]
    assert [c.stride[0] for c in convs] == [2, 2, 2, 1, 1]
    linears = [m for m in net.head if isinstance(m, torch.nn.Linear)]
    assert [fc.out_features for fc in linears] == [100, 50, 10, 1]
    speed = net(hsv_flow_picture(torch.randn(4, 2, *NVIDIA_INPUT_SIZE)))
    assert speed.shape == (4,)
    assert (speed - 12.0).abs().max() < 1.0  # starts near the mean
    with pytest.raises(ValueError, match="66, 220"):
        net(torch.zeros(1, 3, 64, 64))


@pytest.mark.parametrize("encoder", ["S", "C", "CSS"])
def test_flow_speed_net_passes_the_speed_gradient_to_every_trainable_layer(encoder):
    torch.manual_seed(0)
    net = FlowSpeedNet(encoder, depth=True, width=0.0625, max_displacement=2, initial_speed=5.0)
    if encoder == "CSS":
        net.load_flow_stage(FlowNetC(0.0625, 2, stride=1))
    image1, image2 = torch.rand(2, 2, 3, 32, 64).unbind(0)
    speed = net(image1, image2, torch.rand(2, 1, 32, 64))
    assert speed.shape == (2,) and (speed - 5.0).abs().max() < 1.0  # starts near the mean
    (speed - torch.tensor([3.0, 8.0])).pow(2).mean().backward()
    for name, parameter in net.named_parameters():
        if encoder == "CSS" and name.startswith("flownetc."):
            assert not parameter.requires_grad and parameter.grad is None  # frozen stage
        elif name.startswith("flownets.") and name != "flownets.refinement.predict.0.weight":
            continue  # the refining S net starts with zero predictors: only they get a gradient
        else:
            assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name
    with pytest.raises(ValueError, match="inverse_depth"):
        net(image1, image2)


def test_smooth_speed_log_passes_through_its_knots_with_zero_acceleration_there():
    from course_lib.synthetic.scenes import smooth_speed_log
    knots = [(0, 12), (5, 12), (12, 28), (20, 0)]
    log = smooth_speed_log(knots, 441, 20.0)
    for time_s, speed in knots:
        assert log[int(time_s * 20)] == pytest.approx(speed)
    acceleration = np.diff(log) * 20
    assert abs(acceleration[int(12 * 20)]) < 0.1 and abs(acceleration[int(12 * 20) - 1]) < 0.1
    # the cosine ramp's peak acceleration is pi |dv| / (2 dt)
    assert np.abs(acceleration).max() == pytest.approx(np.pi * 28 / (2 * 8), rel=0.01)


def test_prepare_video_gives_the_regressors_inputs_of_a_real_video(tmp_path):
    from course_lib.classical import dis, farneback
    from course_lib.datasets import SpeedItems, prepare_video
    from course_lib.models import build_speed_regressor, speed_regressor_output
    speeds = _log(6)
    video = tmp_path / "train.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 20.0, (96, 64))
    rng = np.random.default_rng(0)
    for _ in range(6):
        writer.write(rng.integers(0, 255, (64, 96, 3), dtype=np.uint8))
    writer.release()
    formats.write_speed_labels(tmp_path / "train.txt", speeds)
    data = prepare_video(CommaSpeed(video, tmp_path / "train.txt"), (32, 64), (8, 24), count=4,
                         flow_methods={"farneback": farneback, "dis": dis})
    assert data.image1.shape == (4, 3, 32, 64) and data.farneback.shape == (4, 2, 32, 64)
    np.testing.assert_allclose(data.speed.numpy(), (speeds[1:5] + speeds[:4]) / 2, rtol=1e-5)
    batch = {key: value[None] for key, value in SpeedItems(data, [2])[0].items()}
    assert batch["flow"].shape == (1, 2, 16, 64)
    model = build_speed_regressor("NVIDIA (raw flow)", False, 10.0, 0.125)
    assert speed_regressor_output(model, "NVIDIA (raw flow)", batch).shape == (1,)


def test_chained_flow_is_the_forward_motion_over_two_frames():
    """Two consecutive true flows chained, ``w_02(x) = w_01(x) + w_12(x + w_01(x))``, against
    the closed form of a forward step over two frames, ``u = (x - c_x) T / (Z - T)`` with
    ``T`` the distance driven from frame k to k + 2 and ``Z`` frame k's depth."""
    from course_lib.datasets import chained_flow
    from course_lib.geometry import pixel_grid
    drive = DrivingSequence(40, (48, 64), seed=4, traffic=False, frame_speeds=np.full(40, 12.0))
    first, second = drive[20], drive[21]
    flow, valid = chained_flow(first["flow"], second["flow"], first["valid"], second["valid"])
    step = float(drive.positions[22] - drive.positions[20])
    x, y = pixel_grid(48, 64)
    depth = first["depth"]
    static = valid & torch.isfinite(depth)
    expected = torch.stack([(x - drive.camera.cx), (y - drive.camera.cy)]) * step / (depth - step)
    error = (flow - expected).norm(dim=0)[static]
    assert static.float().mean() > 0.3
    assert float(error.median()) < 0.02 and float(error.quantile(0.95)) < 0.3
    # a single step is half the motion: the chained flow is not the first flow again
    assert float((first["flow"] - expected).norm(dim=0)[static].median()) > 0.2
