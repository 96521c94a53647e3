"""Real-dataset loaders on tiny files written in each dataset's official layout and format."""

from __future__ import annotations

import hashlib

import cv2
import h5py
import numpy as np
import pytest
import scipy.io
import torch

from course_lib import io
from course_lib.datasets import formats, real
from course_lib.geometry import backward_warp

H, W = 6, 8


def rgb(rng, height=H, width=W):
    return rng.integers(0, 256, (height, width, 3), dtype=np.uint8)


def assert_close(tensor, expected):
    """numpy's comparison: torch.testing imports torch.distributed, seconds on a small CPU."""
    np.testing.assert_allclose(tensor.numpy(), np.asarray(expected), rtol=1e-6, atol=1e-7)


def assert_image(tensor, expected_uint8):
    """(3, H, W) float32 in [0, 1] holding the RGB uint8 image."""
    assert tensor.dtype == torch.float32 and tensor.shape == (3,) + expected_uint8.shape[:2]
    assert_close(tensor, expected_uint8.transpose(2, 0, 1) / 255.0)


# ------------------------------------------------------------------ Flying Chairs


def write_chairs(root, rng, labels):
    (root / "data").mkdir(parents=True)
    truth = {}
    for number in range(1, len(labels) + 1):
        image1, image2 = rgb(rng), rgb(rng)
        flow = rng.normal(0, 3, (H, W, 2)).astype(np.float32)
        stem = root / "data" / f"{number:05d}"
        io.write_image(f"{stem}_img1.ppm", image1)
        io.write_image(f"{stem}_img2.ppm", image2)
        io.write_flo(f"{stem}_flow.flo", flow)
        truth[number] = (image1, image2, flow)
    (root / "FlyingChairs_train_val.txt").write_text("".join(f"{label}\n" for label in labels))
    return truth


def test_flying_chairs_split_file_selects_samples_one_based(tmp_path):
    truth = write_chairs(tmp_path, np.random.default_rng(0), labels=[1, 2, 1, 1])
    train, val = real.FlyingChairs(tmp_path, "train"), real.FlyingChairs(tmp_path, "val")
    assert (len(train), len(val)) == (3, 1)
    image1, image2, flow = truth[2]  # the only val sample is number 00002
    sample = val[0]
    assert_image(sample["image1"], image1)
    assert_image(sample["image2"], image2)
    assert_close(sample["flow"], flow.transpose(2, 0, 1))
    assert sample["valid"].dtype == torch.bool and bool(sample["valid"].all())
    assert_close(train[2]["flow"], truth[4][2].transpose(2, 0, 1))


def test_unknown_flo_values_become_invalid_with_zero_flow(tmp_path):
    write_chairs(tmp_path, np.random.default_rng(1), labels=[1])
    flow = io.read_flo(tmp_path / "data" / "00001_flow.flo")
    flow[2, 3] = 1e10
    io.write_flo(tmp_path / "data" / "00001_flow.flo", flow)
    sample = real.FlyingChairs(tmp_path)[0]
    assert not sample["valid"][2, 3] and sample["valid"].sum() == H * W - 1
    assert torch.all(sample["flow"][:, 2, 3] == 0)


def test_missing_dataset_names_the_download_command(tmp_path):
    with pytest.raises(real.DatasetNotFoundError, match="download.py flyingchairs"):
        real.FlyingChairs(tmp_path / "nothing")
    with pytest.raises(FileNotFoundError, match="download.py kitti2015"):
        real.KittiSceneFlow2015(tmp_path)
    with pytest.raises(FileNotFoundError, match="download.py sintel"):
        real.Sintel(tmp_path)
    with pytest.raises(FileNotFoundError, match="download.py nyu"):
        real.NYUDepthV2(tmp_path / "x.mat", "train", tmp_path / "splits.mat")
    with pytest.raises(FileNotFoundError, match="download.py comma"):
        real.CommaSpeed(tmp_path / "train.mp4", tmp_path / "train.txt")


def test_default_roots_live_under_the_data_root(monkeypatch, tmp_path):
    monkeypatch.setenv("COURSE_DATA", str(tmp_path))
    write_chairs(tmp_path / "FlyingChairs_release", np.random.default_rng(2), labels=[1, 1])
    assert len(real.FlyingChairs()) == 2


def test_transform_is_applied_to_the_sample_dict(tmp_path):
    write_chairs(tmp_path, np.random.default_rng(3), labels=[1])
    flip = real.FlyingChairs(tmp_path, transform=lambda s, rng: {**s, "flow": -s["flow"]})
    assert_close(flip[0]["flow"], -real.FlyingChairs(tmp_path)[0]["flow"].numpy())
    with pytest.raises(IndexError):
        flip[1]


# ------------------------------------------------------------------ Sintel


def test_sintel_pairs_frames_n_and_n_plus_1_and_masks_invalid_pixels(tmp_path):
    rng = np.random.default_rng(4)
    training = tmp_path / "training"
    frames = {}
    for scene, count in (("alley_1", 3), ("bamboo_2", 2)):
        for folder in ("final", "flow", "invalid", "occlusions"):
            (training / folder / scene).mkdir(parents=True)
        for number in range(1, count + 1):
            frames[scene, number] = rgb(rng)
            io.write_image(training / "final" / scene / f"frame_{number:04d}.png", frames[scene, number])
        for number in range(1, count):
            io.write_flo(training / "flow" / scene / f"frame_{number:04d}.flo",
                         np.full((H, W, 2), number, np.float32))
            invalid = np.zeros((H, W), np.uint8)
            invalid[0, number] = 255
            cv2.imwrite(str(training / "invalid" / scene / f"frame_{number:04d}.png"), invalid)
            cv2.imwrite(str(training / "occlusions" / scene / f"frame_{number:04d}.png"), 255 - invalid)
    dataset = real.Sintel(tmp_path, pass_name="final")
    assert len(dataset) == 3  # 2 pairs in alley_1, 1 in bamboo_2
    sample = dataset[1]  # alley_1, frame 2 -> 3
    assert_image(sample["image1"], frames["alley_1", 2])
    assert_image(sample["image2"], frames["alley_1", 3])
    assert torch.all(sample["flow"] == 2)
    expected_valid = torch.ones(H, W, dtype=torch.bool)
    expected_valid[0, 2] = False
    assert torch.equal(sample["valid"], expected_valid)
    assert torch.equal(sample["occlusion"], expected_valid)
    assert_image(dataset[2]["image2"], frames["bamboo_2", 2])
    with pytest.raises(FileNotFoundError, match="clean"):
        real.Sintel(tmp_path, pass_name="clean")


# ------------------------------------------------------------------ KITTI 2015


@pytest.fixture
def kitti(tmp_path):
    """Two KITTI-layout samples with known images, flow, disparities and masks."""
    rng = np.random.default_rng(5)
    training = tmp_path / "training"
    truth = []
    for number in range(2):
        stem = f"{number:06d}"
        sample = {key: rgb(rng) for key in ("left1", "right1", "left2", "right2")}
        sample["flow"] = np.round(rng.normal(0, 20, (H, W, 2)) * 64) / 64
        sample["flow_valid"] = rng.random((H, W)) > 0.5
        for key in ("disp1", "disp2"):
            sample[key] = np.round(rng.uniform(1, 100, (H, W)) * 256) / 256
            sample[key + "_valid"] = rng.random((H, W)) > 0.4
        io.write_image(training / "image_2" / f"{stem}_10.png", sample["left1"])
        io.write_image(training / "image_3" / f"{stem}_10.png", sample["right1"])
        io.write_image(training / "image_2" / f"{stem}_11.png", sample["left2"])
        io.write_image(training / "image_3" / f"{stem}_11.png", sample["right2"])
        formats.write_kitti_flow(training / "flow_occ" / f"{stem}_10.png", sample["flow"],
                                 sample["flow_valid"])
        formats.write_kitti_disparity(training / "disp_occ_0" / f"{stem}_10.png", sample["disp1"],
                                      sample["disp1_valid"])
        formats.write_kitti_disparity(training / "disp_occ_1" / f"{stem}_10.png", sample["disp2"],
                                      sample["disp2_valid"])
        truth.append(sample)
    return tmp_path, truth


def test_kitti_flow_reads_image_2_at_t_and_t_plus_1_with_flow_occ(kitti):
    root, truth = kitti
    sample = real.KittiFlow2015(root)[1]
    assert_image(sample["image1"], truth[1]["left1"])
    assert_image(sample["image2"], truth[1]["left2"])
    valid = torch.from_numpy(truth[1]["flow_valid"])
    assert torch.equal(sample["valid"], valid)
    assert sample["flow"].dtype == torch.float32
    assert_close(sample["flow"][:, valid], truth[1]["flow"].transpose(2, 0, 1)[:, valid.numpy()])


def test_kitti_stereo_reads_left_right_and_disp_occ_0(kitti):
    root, truth = kitti
    dataset = real.KittiStereo2015(root)
    sample = dataset[0]
    assert len(dataset) == 2
    assert_image(sample["left"], truth[0]["left1"])
    assert_image(sample["right"], truth[0]["right1"])
    valid = torch.from_numpy(truth[0]["disp1_valid"])
    assert torch.equal(sample["valid"], valid) and sample["disparity"].dtype == torch.float32
    assert_close(sample["disparity"][valid], truth[0]["disp1"][valid.numpy()])


def test_kitti_scene_flow_valid_is_the_intersection_of_all_three_masks(kitti):
    root, truth = kitti
    sample = real.KittiSceneFlow2015(root)[1]
    for key in ("left1", "right1", "left2", "right2"):
        assert_image(sample[key], truth[1][key])
    both = truth[1]["flow_valid"] & truth[1]["disp1_valid"] & truth[1]["disp2_valid"]
    assert torch.equal(sample["valid"], torch.from_numpy(both))
    assert_close(sample["disp2"][sample["valid"]], truth[1]["disp2"][both])


# ------------------------------------------------------------------ NYU Depth v2


def write_nyu(folder, images, depths, train, test, monkeypatch):
    """``nyu_depth_v2_labeled.mat`` (HDF5, MATLAB's column-major layout) and ``splits.mat``
    (MATLAB v5, 1-based ``train`` and ``test`` indices) in ``folder``; ``images`` uint8
    ``(N, H, W, 3)``, ``depths`` float32 ``(N, H, W)``. The splits' SHA-256 is patched in as the
    official one. Returns the path of the ``.mat``."""
    folder.mkdir(parents=True, exist_ok=True)
    with h5py.File(folder / "nyu_depth_v2_labeled.mat", "w") as mat:
        mat["images"] = images.transpose(0, 3, 2, 1)
        mat["depths"] = depths.transpose(0, 2, 1)
    scipy.io.savemat(folder / "splits.mat", {"trainNdxs": np.array(train).reshape(-1, 1),
                                             "testNdxs": np.array(test).reshape(-1, 1)})
    monkeypatch.setattr(formats, "NYU_SPLITS_SHA256",
                        hashlib.sha256((folder / "splits.mat").read_bytes()).hexdigest())
    return folder / "nyu_depth_v2_labeled.mat"


def test_nyu_split_indices_are_one_based_in_the_file_and_images_transposed(tmp_path, monkeypatch):
    rng = np.random.default_rng(6)
    images = rng.integers(0, 256, (4, H, W, 3), dtype=np.uint8)
    depths = rng.uniform(0.5, 10, (4, H, W)).astype(np.float32)
    depths[3, 0, 0] = 0.0  # a hole
    write_nyu(tmp_path, images, depths, train=[1, 4], test=[2, 3], monkeypatch=monkeypatch)
    train = real.NYUDepthV2(tmp_path / "nyu_depth_v2_labeled.mat", "train", tmp_path / "splits.mat")
    assert len(train) == 2
    sample = train[1]  # MATLAB index 4 = sample 3
    assert_image(sample["image"], images[3])
    assert_close(sample["depth"], depths[3])
    assert not sample["valid"][0, 0] and sample["valid"].sum() == H * W - 1
    assert len(real.NYUDepthV2(tmp_path / "nyu_depth_v2_labeled.mat", "all")) == 4


# ------------------------------------------------------------------ comma.ai speed


def write_comma(tmp_path, brightness, speeds, unit_factor=1.0):
    video = tmp_path / "train.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (W * 2, H * 2))
    for value in brightness:
        writer.write(np.full((H * 2, W * 2, 3), value, np.uint8))
    writer.release()
    (tmp_path / "train.txt").write_text("".join(f"{s / unit_factor}\n" for s in speeds))
    return video, tmp_path / "train.txt"


def test_comma_pairs_consecutive_frames_with_the_mean_speed_in_metres_per_second(tmp_path):
    brightness, speeds = [10, 60, 110, 160, 210], [0.0, 2.0, 4.0, 8.0, 8.0]
    video, labels = write_comma(tmp_path, brightness, speeds, unit_factor=0.44704)  # file in mph
    dataset = real.CommaSpeed(video, labels, label_unit="mph")
    assert len(dataset) == 4
    sample = dataset[2]
    assert sample["speed"].shape == () and sample["speed"].dtype == torch.float32
    assert_close(sample["speed"], 6.0)  # (4 + 8) / 2 m/s
    assert sample["image1"].shape == (3, 2 * H, 2 * W)
    assert abs(sample["image1"].mean().item() * 255 - 110) < 4
    assert abs(sample["image2"].mean().item() * 255 - 160) < 4


def test_comma_label_count_must_match_the_frame_count(tmp_path):
    video, labels = write_comma(tmp_path, [10, 20, 30], [1.0, 2.0])
    with pytest.raises(io.FormatError, match="2 speeds.*3 frames"):
        real.CommaSpeed(video, labels)


# ------------------------------------------------------------------ Middlebury motorcycle


def test_middlebury_disparity_warps_the_right_image_onto_the_left():
    sample = real.MiddleburyMotorcycle()[0]
    left, right, disparity, valid = (sample[k] for k in ("left", "right", "disparity", "valid"))
    assert left.shape[0] == 3 and disparity.shape == left.shape[1:] == valid.shape
    assert 0.2 < valid.float().mean() < 1.0 and torch.all(disparity[~valid] == 0)
    # left[y, x] = right[y, x - d]: a flow of (-d, 0) samples the right image.
    flow = torch.stack([-disparity, torch.zeros_like(disparity)])
    warped, in_frame = backward_warp(right, flow)
    mask = valid & in_frame
    error_with_gt = (warped - left).abs().mean(0)[mask].mean()
    error_without = (right - left).abs().mean(0)[mask].mean()
    assert error_with_gt < 0.5 * error_without


# ------------------------------------------------------------------ issues 9 and 14: protocol


def test_transform_receives_an_rng_seeded_by_seed_and_index(tmp_path):
    write_chairs(tmp_path, np.random.default_rng(7), labels=[1, 1, 1])
    draws = []

    def record(sample, rng):
        draws.append(rng.random())
        return sample

    dataset = real.FlyingChairs(tmp_path, transform=record, seed=5)
    dataset[2], dataset[1], dataset[2]
    expected = [np.random.default_rng([5, index]).random() for index in (2, 1, 2)]
    assert draws == expected and draws[0] != draws[1]
    real.FlyingChairs(tmp_path, transform=record, seed=6)[2]
    assert draws[-1] == np.random.default_rng([6, 2]).random() != draws[0]


def test_describe_names_the_class_the_paths_the_split_the_seed_and_the_transform(tmp_path):
    write_chairs(tmp_path, np.random.default_rng(8), labels=[1, 2])
    flip = lambda sample, rng: sample  # noqa: E731
    description = real.FlyingChairs(tmp_path, split="val", transform=flip, seed=3).describe()
    assert description == {"class": "course_lib.datasets.real.FlyingChairs",
                           "arguments": {"root": str(tmp_path), "split": "val"},
                           "seed": 3, "options": {}, "transform": flip}
    assert real.MiddleburyMotorcycle().describe()["arguments"] == {}
    assert real.FlyingChairs(tmp_path, seed=4).describe()["seed"] == 4


def test_indices_behave_like_torch_datasets(tmp_path):
    write_chairs(tmp_path, np.random.default_rng(9), labels=[1, 1])
    dataset = real.FlyingChairs(tmp_path)
    assert_close(dataset[torch.tensor(1)]["flow"], dataset[1]["flow"].numpy())
    assert_close(dataset[np.int64(-1)]["flow"], dataset[1]["flow"].numpy())
    with pytest.raises(TypeError, match="FlyingChairs indices must be integers"):
        dataset[1.5]
    with pytest.raises(IndexError, match="2 samples"):
        dataset[2]


@pytest.mark.parametrize("seed", [1.5, -1, "0", True])
def test_a_bad_seed_is_a_clear_error(tmp_path, seed):
    write_chairs(tmp_path, np.random.default_rng(10), labels=[1])
    with pytest.raises((TypeError, ValueError), match="seed"):
        real.FlyingChairs(tmp_path, seed=seed)


def test_a_stray_flo_file_in_sintel_is_a_format_error_naming_it(tmp_path):
    flow = tmp_path / "training" / "flow" / "alley_1"
    flow.mkdir(parents=True)
    (tmp_path / "training" / "clean").mkdir()
    io.write_flo(flow / "prediction.flo", np.zeros((2, 2, 2), np.float32))
    with pytest.raises(io.FormatError, match="prediction.flo.*frame_NNNN.flo"):
        real.Sintel(tmp_path)


def test_a_missing_file_after_install_names_the_command_that_repairs_it(kitti):
    root, _ = kitti
    (root / "training" / "disp_occ_0" / "000001_10.png").unlink()
    dataset = real.KittiStereo2015(root)
    with pytest.raises(real.DatasetNotFoundError,
                       match="000001_10.png.*download.py kitti2015.*repairs"):
        dataset[1]


def test_nyu_split_indices_beyond_the_file_are_a_format_error(tmp_path, monkeypatch):
    with h5py.File(tmp_path / "n.mat", "w") as mat:
        mat["images"] = np.zeros((2, 3, W, H), np.uint8)
        mat["depths"] = np.ones((2, W, H), np.float32)
    scipy.io.savemat(tmp_path / "splits.mat", {"trainNdxs": [[1], [3]], "testNdxs": [[2]]})
    monkeypatch.setattr(formats, "NYU_SPLITS_SHA256",
                        hashlib.sha256((tmp_path / "splits.mat").read_bytes()).hexdigest())
    with pytest.raises(io.FormatError, match="splits.mat.*3.*2 samples"):
        real.NYUDepthV2(tmp_path / "n.mat", "train", tmp_path / "splits.mat")


def test_comma_frames_match_their_labels_in_order_and_out_of_order(tmp_path):
    brightness = [10, 40, 70, 100, 130, 160, 190]
    video, labels = write_comma(tmp_path, brightness, [float(i) for i in range(7)])
    dataset = real.CommaSpeed(video, labels)
    for index in [0, 1, 2, 5, 3, 4, 0]:
        sample = dataset[index]
        assert abs(sample["image1"].mean().item() * 255 - brightness[index]) < 4
        assert abs(sample["image2"].mean().item() * 255 - brightness[index + 1]) < 4
        assert_close(sample["speed"], index + 0.5)
