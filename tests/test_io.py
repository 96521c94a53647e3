"""course_lib.io against OpenCV and the published format definitions, and the contract its
plumbing gives every reader and writer, those of course_lib.datasets.formats included: missing
files, folders, random, truncated and corrupted bytes, decompression bombs, bad arrays."""

from __future__ import annotations

import hashlib
import os
import signal
import stat
import struct
import subprocess
import sys
import zlib

import cv2
import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from real_format import write_nyu_mat

from course_lib import io
from course_lib.datasets import formats

FUZZ = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


def random_flow(rng, height=5, width=7, scale=40.0):
    return (rng.standard_normal((height, width, 2)) * scale).astype(np.float32)


# ------------------------------------------------------------------ .flo


def test_flo_written_by_us_reads_back_in_opencv(tmp_path):
    flow = random_flow(np.random.default_rng(0))
    io.write_flo(tmp_path / "a.flo", flow)
    np.testing.assert_array_equal(cv2.readOpticalFlow(str(tmp_path / "a.flo")), flow)


def test_flo_written_by_opencv_reads_back_in_course_lib(tmp_path):
    flow = random_flow(np.random.default_rng(1), height=3, width=11)
    assert cv2.writeOpticalFlow(str(tmp_path / "b.flo"), flow)
    np.testing.assert_array_equal(io.read_flo(tmp_path / "b.flo"), flow)


def test_flo_layout_is_tag_width_height_then_interleaved_uv(tmp_path):
    flow = np.zeros((2, 3, 2), np.float32)
    flow[1, 2] = (5.5, -7.25)  # row 1, column 2
    io.write_flo(tmp_path / "c.flo", flow)
    data = (tmp_path / "c.flo").read_bytes()
    assert data[:4] == b"PIEH" and struct.unpack("<f", data[:4])[0] == 202021.25
    assert struct.unpack("<ii", data[4:12]) == (3, 2)
    index = 12 + 8 * (1 * 3 + 2)
    assert struct.unpack("<ff", data[index:index + 8]) == (5.5, -7.25)


def test_flo_values_above_1e9_are_unknown():
    flow = np.zeros((2, 2, 2), np.float32)
    flow[0, 1, 0] = 1e10
    flow[1, 0, 1] = np.nan
    np.testing.assert_array_equal(io.flo_valid(flow), [[True, False], [False, True]])


def test_flo_with_wrong_tag_raises_format_error_naming_the_file(tmp_path):
    path = tmp_path / "bad.flo"
    path.write_bytes(b"XXXX" + bytes(20))
    with pytest.raises(io.FormatError, match="bad.flo.*PIEH"):
        io.read_flo(path)


def test_truncated_flo_raises_format_error(tmp_path):
    io.write_flo(tmp_path / "t.flo", random_flow(np.random.default_rng(2)))
    data = (tmp_path / "t.flo").read_bytes()
    (tmp_path / "t.flo").write_bytes(data[:-3])
    with pytest.raises(io.FormatError, match="t.flo"):
        io.read_flo(tmp_path / "t.flo")


# ------------------------------------------------------------------ PFM


@pytest.mark.parametrize("shape", [(4, 6), (3, 5, 3)])
def test_pfm_round_trip_is_exact(tmp_path, shape):
    array = np.random.default_rng(3).standard_normal(shape).astype(np.float32)
    io.write_pfm(tmp_path / "a.pfm", array)
    np.testing.assert_array_equal(io.read_pfm(tmp_path / "a.pfm"), array)


def test_pfm_rows_are_stored_bottom_up_little_endian_for_negative_scale(tmp_path):
    array = np.array([[1.0, 2.0], [3.0, 4.0]], np.float32)  # top row 1, 2
    io.write_pfm(tmp_path / "b.pfm", array)
    data = (tmp_path / "b.pfm").read_bytes()
    header = b"Pf\n2 2\n-1\n"
    assert data.startswith(header)
    assert struct.unpack("<4f", data[len(header):]) == (3.0, 4.0, 1.0, 2.0)


def test_big_endian_pfm_with_positive_scale_is_read(tmp_path):
    rows_bottom_up = np.array([[3.0, 4.0, 5.0], [6.0, 7.0, 8.0]], ">f4")
    (tmp_path / "c.pfm").write_bytes(b"Pf\n3 2\n1.0\n" + rows_bottom_up.tobytes())
    np.testing.assert_array_equal(io.read_pfm(tmp_path / "c.pfm"), rows_bottom_up[::-1])


@pytest.mark.parametrize("header", [b"Pf\n2 2\n1.2.3\n", b"Pf\n2 2\n.\n", b"P6\n2 2\n-1\n",
                                    b"Pf\n2 2\n0\n", b"Pf\n2\n-1\n"])
def test_malformed_pfm_headers_raise_format_error(tmp_path, header):
    (tmp_path / "h.pfm").write_bytes(header + bytes(16))
    with pytest.raises(io.FormatError, match="h.pfm"):
        io.read_pfm(tmp_path / "h.pfm")


def test_pfm_with_missing_floats_raises_format_error(tmp_path):
    (tmp_path / "d.pfm").write_bytes(b"PF\n4 4\n-1\n" + bytes(10))
    with pytest.raises(io.FormatError, match="d.pfm"):
        io.read_pfm(tmp_path / "d.pfm")


# ------------------------------------------------------------------ images and masks


def test_read_image_returns_rgb_of_what_opencv_wrote_as_bgr(tmp_path):
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[0, 0] = (255, 0, 0)  # pure red
    cv2.imwrite(str(tmp_path / "red.ppm"), rgb[..., ::-1])
    np.testing.assert_array_equal(io.read_image(tmp_path / "red.ppm"), rgb)


def test_write_image_then_opencv_sees_bgr(tmp_path):
    rgb = np.random.default_rng(5).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    io.write_image(tmp_path / "x.png", rgb)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "x.png"))[..., ::-1], rgb)
    np.testing.assert_array_equal(io.read_image(tmp_path / "x.png"), rgb)


def test_mask_is_true_on_white(tmp_path):
    cv2.imwrite(str(tmp_path / "m.png"), np.array([[0, 255], [255, 0]], np.uint8))
    np.testing.assert_array_equal(io.read_mask(tmp_path / "m.png"), [[False, True], [True, False]])


# ------------------------------------------------------------------ every reader


def test_missing_file_raises_file_not_found_naming_the_path(tmp_path):
    readers = [io.read_flo, io.read_pfm, io.read_image, formats.read_kitti_flow,
               formats.read_kitti_disparity, formats.read_speed_labels, formats.read_nyu_splits,
               formats.count_nyu_samples, formats.read_video_info]
    for reader in readers:
        with pytest.raises(FileNotFoundError, match="nowhere.bin"):
            reader(tmp_path / "nowhere.bin")


def test_a_folder_in_place_of_a_file_is_a_format_error_naming_it(tmp_path):
    (tmp_path / "x.flo").mkdir()
    for reader in (io.read_flo, io.read_image, formats.read_speed_labels,
                   formats.count_nyu_samples):
        with pytest.raises(io.FormatError, match="x.flo.*folder"):
            reader(tmp_path / "x.flo")


# ------------------------------------------------------------------ fuzzing the parsers

PARSERS = {
    "flo": io.read_flo,
    "pfm": io.read_pfm,
    "kitti_flow": formats.read_kitti_flow,
    "kitti_disparity": formats.read_kitti_disparity,
    "image": io.read_image,
    "speed": formats.read_speed_labels,
    "nyu": formats.count_nyu_samples,
    "splits": formats.read_nyu_splits,
}


def valid_files(folder):
    """One valid file per parser, to truncate."""
    rng = np.random.default_rng(7)
    io.write_flo(folder / "v.flo", random_flow(rng))
    io.write_pfm(folder / "v.pfm", random_flow(rng)[..., 0])
    formats.write_kitti_flow(folder / "f.png", random_flow(rng, scale=5.0))
    formats.write_kitti_disparity(folder / "d.png", rng.uniform(1, 50, (5, 7)))
    io.write_image(folder / "i.png", rng.integers(0, 256, (5, 7, 3), dtype=np.uint8))
    formats.write_speed_labels(folder / "s.txt", [1.0, 2.0])
    write_nyu_mat(folder / "n.mat", np.zeros((1, 2, 3, 3), np.uint8), np.ones((1, 2, 3)))
    scipy.io.savemat(folder / "splits.mat", {"trainNdxs": [[1]], "testNdxs": [[2]]})
    names = ["v.flo", "v.pfm", "f.png", "d.png", "i.png", "s.txt", "n.mat", "splits.mat"]
    return {kind: (folder / name).read_bytes() for kind, name in zip(PARSERS, names)}


@FUZZ
@given(kind=st.sampled_from(sorted(PARSERS)), data=st.binary(max_size=200))
def test_random_bytes_raise_format_error_only(tmp_path, kind, data):
    path = tmp_path / f"fuzz_{kind}"
    path.write_bytes(data)
    try:
        PARSERS[kind](path)
    except io.FormatError as error:
        assert str(path) in str(error)


@pytest.fixture(scope="module")
def originals(tmp_path_factory):
    return valid_files(tmp_path_factory.mktemp("valid"))


# Every prefix of a label file that ends in a digit is itself a valid label file.
BINARY_FORMATS = sorted(set(PARSERS) - {"speed"})


@FUZZ
@given(kind=st.sampled_from(BINARY_FORMATS), fraction=st.floats(0.0, 0.999))
def test_truncated_files_raise_format_error(tmp_path, originals, kind, fraction):
    data = originals[kind]
    path = tmp_path / f"cut_{kind}"
    path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(io.FormatError, match=str(path)):
        PARSERS[kind](path)


def test_the_untruncated_fuzz_originals_parse(tmp_path, originals, monkeypatch):
    digest = hashlib.sha256(originals["splits"]).hexdigest()
    monkeypatch.setattr(formats, "NYU_SPLITS_SHA256", digest)
    for kind, data in originals.items():
        (tmp_path / kind).write_bytes(data)
        PARSERS[kind](tmp_path / kind)


@FUZZ
@given(kind=st.sampled_from(sorted(PARSERS)), position=st.integers(0, 40),
       patch=st.binary(min_size=1, max_size=4))
def test_corrupted_headers_parse_or_raise_format_error(tmp_path, originals, kind, position, patch):
    data = bytearray(originals[kind])
    data[position:position + len(patch)] = patch
    path = tmp_path / f"patched_{kind}"
    path.write_bytes(bytes(data))
    try:
        PARSERS[kind](path)
    except io.FormatError as error:
        assert str(path) in str(error)


# ------------------------------------------------------------------ issue 14: writers


def test_write_image_with_an_unknown_suffix_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="x.nothing"):
        io.write_image(tmp_path / "x.nothing", np.zeros((2, 2, 3), np.uint8))


WRITERS = {"flo": (io.write_flo, "a.flo", (3, 4, 2)), "pfm": (io.write_pfm, "a.pfm", (3, 4, 3)),
           "kitti_flow": (formats.write_kitti_flow, "f.png", (3, 4, 2)),
           "kitti_disparity": (formats.write_kitti_disparity, "d.png", (3, 4))}


def bad_array(kind: str, shape: tuple) -> np.ndarray:
    if kind == "complex":
        return np.ones(shape, np.complex64)
    if kind == "object":
        return np.full(shape, None, object)
    return np.ones(shape[:-1] + (shape[-1] + 1,) if len(shape) == 3 else shape + (1,), np.float32)


@pytest.mark.parametrize("writer", sorted(WRITERS))
@pytest.mark.parametrize("kind", ["complex", "object", "wrong shape"])
def test_writers_reject_complex_object_and_wrongly_shaped_arrays(tmp_path, writer, kind):
    write, name, shape = WRITERS[writer]
    with pytest.raises(ValueError, match="must be"):
        write(tmp_path / name, bad_array(kind, shape))
    assert not list(tmp_path.iterdir())


def test_written_files_get_0644_under_the_default_umask(tmp_path):
    previous = os.umask(0o022)
    try:
        io.write_flo(tmp_path / "a.flo", np.zeros((1, 1, 2), np.float32))
    finally:
        os.umask(previous)
    assert stat.S_IMODE((tmp_path / "a.flo").stat().st_mode) == 0o644


def test_a_killed_write_leaves_a_temporary_that_the_next_write_removes(tmp_path):
    target = tmp_path / "model.pt"
    killed = subprocess.run(
        [sys.executable, "-c", "import os, signal, sys\nfrom course_lib.io import atomic_write\n"
         "with atomic_write(sys.argv[1]) as file:\n    file.write(b'half')\n"
         "    os.kill(os.getpid(), signal.SIGKILL)\n", str(target)], env={**os.environ})
    assert killed.returncode == -signal.SIGKILL
    leftovers = list(tmp_path.glob(f".model.pt{io.TEMPORARY_MARK}*"))
    assert len(leftovers) == 1 and not target.exists()
    with io.atomic_write(target) as file:
        file.write(b"whole")
    assert target.read_bytes() == b"whole" and sorted(tmp_path.iterdir()) == [target]


def test_the_temporary_of_a_running_writer_is_kept(tmp_path):
    ours = tmp_path / f".model.pt{io.TEMPORARY_MARK}{os.getpid()}-abc"
    ours.write_bytes(b"in progress")
    io.remove_stale_temporaries(tmp_path)
    assert ours.exists()


# ------------------------------------------------------------------ issue 14: bounded parsers


def png_declaring(width: int, height: int, bit_depth: int = 16, colour_type: int = 2) -> bytes:
    """A PNG whose header declares ``width x height`` but whose data is a few empty rows."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    header = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    rows = zlib.compress(bytes((1 + width * 6) * 2))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", rows) + chunk(b"IEND", b"")


@pytest.mark.parametrize("reader", [io.read_image, io.read_mask, formats.read_kitti_flow,
                                    formats.read_kitti_disparity])
def test_a_png_declaring_16000_squared_pixels_is_refused_before_decoding(tmp_path, reader):
    (tmp_path / "bomb.png").write_bytes(png_declaring(16000, 16000))
    with pytest.raises(io.FormatError, match=f"bomb.png.*16000 x 16000.*{io.MAX_IMAGE_PIXELS}"):
        reader(tmp_path / "bomb.png")


def test_a_ppm_declaring_a_huge_image_is_refused(tmp_path):
    (tmp_path / "bomb.ppm").write_bytes(b"P6\n# comment\n40000 40000\n255\n" + bytes(100))
    with pytest.raises(io.FormatError, match="bomb.ppm.*40000 x 40000"):
        io.read_image(tmp_path / "bomb.ppm")


def test_images_of_real_dataset_sizes_are_within_the_limit():
    for width, height in [(1242, 375), (1024, 436), (512, 384), (640, 480), (2964, 2000)]:
        assert width * height <= io.MAX_IMAGE_PIXELS


def test_a_jpeg_whose_frame_header_declares_a_huge_image_is_refused(tmp_path):
    data = bytearray(cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))[1].tobytes())
    (tmp_path / "fine.jpg").write_bytes(bytes(data))
    assert io.read_image(tmp_path / "fine.jpg").shape == (8, 8, 3)
    frame = data.index(b"\xff\xc0")  # baseline start-of-frame: length, precision, height, width
    data[frame + 5:frame + 9] = struct.pack(">HH", 20000, 30000)
    (tmp_path / "bomb.jpg").write_bytes(bytes(data))
    with pytest.raises(io.FormatError, match="bomb.jpg.*30000 x 20000"):
        io.read_image(tmp_path / "bomb.jpg")
