"""course_lib.datasets.formats against OpenCV, h5py / scipy.io and the published format
definitions: KITTI's devkit, NYU Depth v2's files, the Flying Chairs split, speed labels, video.

The contract that every reader shares (missing files, random and truncated bytes, bombs, bad
arrays) is tested with course_lib.io's in ``test_io.py``."""

from __future__ import annotations

import hashlib

import cv2
import h5py
import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from real_format import write_nyu_mat

from course_lib import io
from course_lib.datasets import formats


# ------------------------------------------------------------------ KITTI PNGs


def test_kitti_flow_png_decodes_like_the_devkit_formula_on_opencv_channels(tmp_path):
    rng = np.random.default_rng(4)
    flow = (rng.standard_normal((5, 7, 2)) * 40).astype(np.float32)
    flow = np.round(flow * 64) / 64  # exactly representable
    valid = rng.random(flow.shape[:2]) > 0.3
    formats.write_kitti_flow(tmp_path / "f.png", flow, valid)
    bgr = cv2.imread(str(tmp_path / "f.png"), cv2.IMREAD_UNCHANGED)
    assert bgr.dtype == np.uint16 and bgr.shape == flow.shape[:2] + (3,)
    red, green, blue = bgr[..., 2].astype(np.float64), bgr[..., 1], bgr[..., 0]
    np.testing.assert_array_equal(blue > 0, valid)
    np.testing.assert_array_equal((red - 2**15)[valid] / 64, flow[valid, 0])
    np.testing.assert_array_equal((green - 2.0**15)[valid] / 64, flow[valid, 1])
    flow_back, valid_back = formats.read_kitti_flow(tmp_path / "f.png")
    np.testing.assert_array_equal(valid_back, valid)
    np.testing.assert_array_equal(flow_back[valid], flow[valid])
    assert np.all(flow_back[~valid] == 0)


def test_kitti_flow_png_made_by_opencv_is_read(tmp_path):
    bgr = np.zeros((2, 3, 3), np.uint16)
    bgr[0, 1] = (1, 2**15 - 64, 2**15 + 128)  # valid, v = -1, u = +2
    cv2.imwrite(str(tmp_path / "o.png"), bgr)
    flow, valid = formats.read_kitti_flow(tmp_path / "o.png")
    assert valid.sum() == 1 and valid[0, 1]
    np.testing.assert_array_equal(flow[0, 1], [2.0, -1.0])


def test_kitti_flow_out_of_range_is_refused(tmp_path):
    flow = np.full((2, 2, 2), 600.0, np.float32)
    with pytest.raises(ValueError, match="512"):
        formats.write_kitti_flow(tmp_path / "big.png", flow)
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_kitti_disparity_is_uint16_over_256_with_zero_invalid(tmp_path):
    disparity = np.array([[0.0, 1.5, 100.25], [np.inf, 3.0, 0.5]], np.float32)
    formats.write_kitti_disparity(tmp_path / "d.png", disparity)
    code = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert code.dtype == np.uint16 and code.ndim == 2
    np.testing.assert_array_equal(code, [[0, 384, 25664], [0, 768, 128]])
    disparity_back, valid = formats.read_kitti_disparity(tmp_path / "d.png")
    np.testing.assert_array_equal(valid, np.isfinite(disparity) & (disparity > 0))
    np.testing.assert_array_equal(disparity_back[valid], disparity[valid])


def test_8bit_png_as_kitti_disparity_raises_format_error_naming_bit_depth(tmp_path):
    cv2.imwrite(str(tmp_path / "eight.png"), np.zeros((3, 3), np.uint8))
    with pytest.raises(io.FormatError, match="eight.png.*16-bit.*uint8"):
        formats.read_kitti_disparity(tmp_path / "eight.png")


def test_colour_png_as_kitti_disparity_raises_format_error(tmp_path):
    cv2.imwrite(str(tmp_path / "rgb16.png"), np.ones((3, 3, 3), np.uint16))
    with pytest.raises(io.FormatError, match="1-channel"):
        formats.read_kitti_disparity(tmp_path / "rgb16.png")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), height=st.integers(1, 6), width=st.integers(1, 6))
def test_kitti_flow_round_trip_error_is_at_most_half_a_64th_pixel(tmp_path, seed, height, width):
    rng = np.random.default_rng(seed)
    flow = rng.uniform(-511.9, 511.9, (height, width, 2)).astype(np.float32)
    valid = rng.random((height, width)) > 0.2
    formats.write_kitti_flow(tmp_path / "r.png", flow, valid)
    flow_back, valid_back = formats.read_kitti_flow(tmp_path / "r.png")
    np.testing.assert_array_equal(valid_back, valid)
    assert np.all(np.abs(flow_back - flow)[valid] <= 0.5 / 64 + 1e-4)


@pytest.mark.parametrize("suffix", [".jpg", ".bmp", ".webp", ".tif"])
def test_kitti_writers_refuse_every_suffix_but_png(tmp_path, suffix):
    with pytest.raises(ValueError, match=f"x{suffix}.*png"):
        formats.write_kitti_flow(tmp_path / f"x{suffix}", np.zeros((2, 2, 2), np.float32))
    with pytest.raises(ValueError, match=f"x{suffix}.*png"):
        formats.write_kitti_disparity(tmp_path / f"x{suffix}", np.ones((2, 2), np.float32))
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------ NYU Depth v2


def test_nyu_sample_is_transposed_back_to_rows_and_columns(tmp_path):
    rng = np.random.default_rng(6)
    images = rng.integers(0, 256, (3, 4, 6, 3), dtype=np.uint8)  # N, H, W, RGB
    depths = rng.uniform(0.5, 10.0, (3, 4, 6)).astype(np.float32)
    write_nyu_mat(tmp_path / "nyu.mat", images, depths)
    assert formats.count_nyu_samples(tmp_path / "nyu.mat") == 3
    image, depth = formats.read_nyu_sample(tmp_path / "nyu.mat", 2)
    np.testing.assert_array_equal(image, images[2])
    np.testing.assert_array_equal(depth, depths[2])


def test_nyu_file_without_depths_raises_format_error(tmp_path):
    with h5py.File(tmp_path / "x.mat", "w") as mat:
        mat["images"] = np.zeros((1, 3, 4, 2), np.uint8)
    with pytest.raises(io.FormatError, match="x.mat.*depths"):
        formats.count_nyu_samples(tmp_path / "x.mat")


@pytest.mark.parametrize("compressed", [False, True])
@pytest.mark.parametrize("dtype", [np.float64, np.uint16, np.int64])
def test_nyu_splits_written_by_scipy_become_zero_based(tmp_path, compressed, dtype):
    train_1_based = np.array([[1], [3], [700]], dtype)  # MATLAB's (n, 1) column vectors
    scipy.io.savemat(tmp_path / "splits.mat", {"trainNdxs": train_1_based, "note": "text",
                                               "testNdxs": np.array([[2]], dtype)},
                     do_compression=compressed)
    digest = hashlib.sha256((tmp_path / "splits.mat").read_bytes()).hexdigest()
    train, test = formats.read_nyu_splits(tmp_path / "splits.mat", sha256=digest)
    assert train.dtype == np.int64
    np.testing.assert_array_equal(train, [0, 2, 699])
    np.testing.assert_array_equal(test, [1])


def test_nyu_splits_with_zero_index_raise_format_error(tmp_path):
    scipy.io.savemat(tmp_path / "s.mat", {"trainNdxs": [[0]], "testNdxs": [[1]]})
    digest = hashlib.sha256((tmp_path / "s.mat").read_bytes()).hexdigest()
    with pytest.raises(io.FormatError, match="s.mat.*trainNdxs.*1-based"):
        formats.read_nyu_splits(tmp_path / "s.mat", sha256=digest)


def test_a_nyu_mat_declaring_12000_squared_images_is_refused(tmp_path):
    with h5py.File(tmp_path / "bomb.mat", "w") as mat:  # chunked and empty: a few kB on disk
        mat.create_dataset("images", (1, 3, 12000, 12000), np.uint8, chunks=(1, 1, 64, 64),
                           compression="gzip")
        mat.create_dataset("depths", (1, 12000, 12000), np.float32, chunks=(1, 64, 64),
                           compression="gzip")
    assert (tmp_path / "bomb.mat").stat().st_size < 100_000
    with pytest.raises(io.FormatError, match="bomb.mat.*12000 x 12000"):
        formats.count_nyu_samples(tmp_path / "bomb.mat")


# ------------------------------------------------------------------ issue 9 and 14: splits.mat


def saved_splits(path, **variables) -> str:
    scipy.io.savemat(path, variables)
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_splits_mat_with_another_hash_is_a_format_error_naming_both_hashes(tmp_path):
    actual = saved_splits(tmp_path / "splits.mat", trainNdxs=[[1]], testNdxs=[[2]])
    with pytest.raises(io.FormatError, match=f"splits.mat.*{actual}.*{formats.NYU_SPLITS_SHA256}"):
        formats.read_nyu_splits(tmp_path / "splits.mat")


def test_splits_mat_with_the_expected_hash_is_read_by_scipy(tmp_path, monkeypatch):
    digest = saved_splits(tmp_path / "splits.mat", trainNdxs=[[3], [1]], testNdxs=[[2]])
    train, test = formats.read_nyu_splits(tmp_path / "splits.mat", sha256=digest)
    np.testing.assert_array_equal(train, [2, 0])
    monkeypatch.setattr(formats, "NYU_SPLITS_SHA256", digest)
    np.testing.assert_array_equal(formats.read_nyu_splits(tmp_path / "splits.mat")[1], [1])


def test_an_empty_nyu_train_split_is_an_error(tmp_path):
    digest = saved_splits(tmp_path / "splits.mat", trainNdxs=np.zeros((0, 1)), testNdxs=[[2]])
    with pytest.raises(io.FormatError, match="splits.mat.*trainNdxs"):
        formats.read_nyu_splits(tmp_path / "splits.mat", sha256=digest)


def test_the_hand_written_matlab_reader_is_gone():
    assert not [name for name in vars(formats) if name.startswith("_mat5")]


# ------------------------------------------------------------------ speed labels


def test_speed_labels_in_mph_are_converted_to_metres_per_second(tmp_path):
    (tmp_path / "s.txt").write_text("10\n 20.5 \n0\n\n")
    np.testing.assert_allclose(formats.read_speed_labels(tmp_path / "s.txt", unit="mph"),
                               np.array([10, 20.5, 0]) * 1609.344 / 3600, rtol=1e-6)


def test_speed_labels_round_trip(tmp_path):
    speeds = np.array([0.0, 12.345678, 28.1], np.float32)
    formats.write_speed_labels(tmp_path / "t.txt", speeds, unit="mph")
    np.testing.assert_allclose(formats.read_speed_labels(tmp_path / "t.txt", unit="mph"), speeds,
                               rtol=1e-6)


def test_non_number_speed_line_raises_format_error_with_line_number(tmp_path):
    (tmp_path / "s.txt").write_text("1.0\nfast\n")
    with pytest.raises(io.FormatError, match="s.txt, line 2"):
        formats.read_speed_labels(tmp_path / "s.txt")


@pytest.mark.parametrize("speeds", [[1.0, float("nan")], [[1.0, 2.0]], [1.0, -2.0], [float("inf")]])
def test_write_speed_labels_rejects_nan_negative_and_non_1d(tmp_path, speeds):
    with pytest.raises(ValueError, match="speed"):
        formats.write_speed_labels(tmp_path / "s.txt", speeds)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("text", ["1.0\n-2.5\n", "1_000\n", "1\f2\n", "1.0\n2\f.5\n", "0x10\n",
                                  "nan\n", "1e400\n"])
def test_speed_labels_reject_negative_underscore_form_feed_and_non_decimal(tmp_path, text):
    (tmp_path / "s.txt").write_text(text)
    with pytest.raises(io.FormatError, match="s.txt"):
        formats.read_speed_labels(tmp_path / "s.txt")


def test_speed_labels_accept_windows_line_ends_and_exponents(tmp_path):
    (tmp_path / "s.txt").write_bytes(b"1.5\r\n2e1\r\n.25\r\n")
    np.testing.assert_allclose(formats.read_speed_labels(tmp_path / "s.txt"), [1.5, 20.0, 0.25])


# ------------------------------------------------------------------ Flying Chairs split


def test_a_non_utf8_chairs_split_file_is_a_format_error(tmp_path):
    (tmp_path / "split.txt").write_bytes(b"1\n\xff\xfe2\n")
    with pytest.raises(io.FormatError, match="split.txt.*1 \\(train\\) or 2"):
        formats.read_chairs_split(tmp_path / "split.txt")


def test_chairs_split_reads_one_label_per_line(tmp_path):
    (tmp_path / "split.txt").write_text("1\n2\n1\n")
    np.testing.assert_array_equal(formats.read_chairs_split(tmp_path / "split.txt"), [1, 2, 1])


# ------------------------------------------------------------------ video


def write_video(path, frames_rgb, fps=20.0, codec="MJPG"):
    height, width = frames_rgb.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), fps, (width, height))
    assert writer.isOpened()
    for frame in frames_rgb:
        writer.write(np.ascontiguousarray(frame[..., ::-1]))
    writer.release()


def test_video_frames_come_back_in_order_and_in_rgb(tmp_path):
    frames = np.zeros((5, 16, 24, 3), np.uint8)
    for index in range(5):
        frames[index, ..., 0] = 40 * index + 20  # red grows with the frame index
    write_video(tmp_path / "v.avi", frames)
    info = formats.read_video_info(tmp_path / "v.avi")
    assert (info.frames, info.fps, info.height, info.width) == (5, 20.0, 16, 24)
    decoded = formats.read_video_frames(tmp_path / "v.avi", start=2, count=2)
    assert decoded.shape == (2, 16, 24, 3)
    np.testing.assert_allclose(decoded.astype(float).mean(axis=(1, 2)),
                               frames[2:4].astype(float).mean(axis=(1, 2)), atol=3)


@pytest.mark.parametrize("codec, suffix", [("MJPG", ".avi"), ("mp4v", ".mp4")])
def test_seeking_lands_on_the_requested_frame(tmp_path, codec, suffix):
    brightness = (np.arange(12) * 20 + 10).astype(np.uint8)  # frame i has grey level 20 i + 10
    frames = np.broadcast_to(brightness[:, None, None, None], (12, 16, 16, 3))
    write_video(tmp_path / f"v{suffix}", frames, codec=codec)
    for start in (0, 5, 10):
        means = formats.read_video_frames(tmp_path / f"v{suffix}", start, 2).mean(axis=(1, 2, 3))
        np.testing.assert_allclose(means, [20 * start + 10, 20 * start + 30], atol=6)


def test_reading_past_the_end_of_a_video_raises_format_error(tmp_path):
    write_video(tmp_path / "v.avi", np.zeros((2, 8, 8, 3), np.uint8))
    with pytest.raises(io.FormatError, match="frame 2"):
        formats.read_video_frames(tmp_path / "v.avi", start=1, count=2)


def test_text_file_as_video_raises_format_error(tmp_path):
    (tmp_path / "v.mp4").write_text("not a video")
    with pytest.raises(io.FormatError, match="v.mp4"):
        formats.read_video_info(tmp_path / "v.mp4")


def test_video_frames_are_read_in_order_without_seeking(tmp_path, monkeypatch):
    brightness = (np.arange(8) * 25 + 10).astype(np.uint8)
    write_video(tmp_path / "v.avi", np.broadcast_to(brightness[:, None, None, None], (8, 16, 16, 3)))
    seeks, opened = [], cv2.VideoCapture

    class SeekSpy:
        """A VideoCapture that records every ``set`` (a subclass of cv2's type crashes at exit)."""

        def __init__(self, *args):
            self.capture = opened(*args)

        def set(self, prop, value):
            seeks.append((prop, value))
            return self.capture.set(prop, value)

        def __getattr__(self, name):
            return getattr(self.capture, name)

    monkeypatch.setattr(formats.cv2, "VideoCapture", SeekSpy)
    video = formats.VideoFrames(tmp_path / "v.avi")
    for start in (0, 1, 2, 5, 3):  # forward, then back
        means = video.read(start, 2).mean(axis=(1, 2, 3))
        np.testing.assert_allclose(means, [25 * start + 10, 25 * start + 35], atol=6)
    video.close()
    assert not seeks
