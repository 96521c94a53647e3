"""Hostile files against every reader: crafted headers of a few hundred bytes that declare
gigabytes, sparse files, FIFOs, mismatched sample files, names that are not UTF-8.

Each file is written here, in ``tmp_path``. The groups follow the items of the issue:
(1) the image-size limit for every format that OpenCV decodes, (2) NYU chunks, (3) the KITTI
object-map writer, (4) sample files of different sizes in the real datasets, (5) ``.flo`` (and
``.pfm``) headers, (6) FIFOs, oversized label files, empty dataset folders and video paths that
are not UTF-8; then property tests, and one child process whose address space is capped, in
which every crafted file must be refused with the clean error.
"""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys
import zlib

import cv2
import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from real_format import write_kitti, write_sintel

from course_lib import io
from course_lib.datasets import formats, real

BIG = 20000
"""A side of the crafted images: 20000 x 20000 is 24 times io.MAX_IMAGE_PIXELS and below
OpenCV's own limit of 2^30 pixels, so that OpenCV would allocate it (1.2 GB in colour)."""
FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


def declares(path, width: int, height: int) -> str:
    """The pattern of the refusal of ``path``, whose header declares ``width x height``."""
    return f"{re.escape(str(path))}.*{width} x {height} pixels.*{io.MAX_IMAGE_PIXELS}"


def sparse_file(path, size: int, head: bytes = b"") -> None:
    """``head``, then zeros up to ``size`` bytes, costing no disk (a hole, not written zeros)."""
    with open(path, "wb") as file:
        file.write(head)
        file.seek(size - 1)
        file.write(b"\0")


# ------------------------------------------------------------------ crafted image headers


def encoded(suffix: str, image: np.ndarray, params=()) -> bytes:
    """``image`` as OpenCV writes it in the format of ``suffix``."""
    ok, buffer = cv2.imencode(suffix, image, list(params))
    assert ok, suffix
    return buffer.tobytes()


def bmp_declaring(width: int, height: int) -> bytes:
    """An 8-bit BMP with RLE8 data that ends at once ("end of bitmap", 00 01): OpenCV fills all
    ``width x height`` pixels with palette entry 0."""
    palette, rle = bytes(4), b"\x00\x01"
    info = struct.pack("<IiiHHIIiiII", 40, width, height, 1, 8, 1, len(rle), 0, 0, 1, 0)
    offset = 14 + len(info) + len(palette)
    return b"BM" + struct.pack("<IHHI", offset + len(rle), 0, 0, offset) + info + palette + rle


def pam_declaring(width: int, height: int) -> bytes:
    return (f"P7\nWIDTH {width}\nHEIGHT {height}\nDEPTH 3\nMAXVAL 255\nTUPLTYPE RGB\nENDHDR\n"
            .encode() + bytes(64))


def pgm_with_a_long_comment(width: int, height: int) -> bytes:
    """A PGM whose size follows a 2000-byte comment (the old check read 1024 bytes)."""
    return b"P5\n#" + b"x" * 2000 + f"\n{width} {height}\n255\n".encode() + bytes(64)


def ppm_with_a_cr_comment(width: int, height: int) -> bytes:
    """A PPM whose comment ends in ``\\r``, which OpenCV takes as the end of a comment too."""
    return f"P6\n# made by hand\r{width} {height}\n255\n".encode() + bytes(64)


def tiff_declaring(width: int, height: int, bits: int = 8, order: str = "<",
                   tile: int | None = None) -> bytes:
    """An uncompressed grey TIFF (``order`` ``<`` is II, ``>`` is MM) whose pixel data is 64
    bytes: OpenCV allocates the whole image (or one ``tile x tile`` tile) before reading it.

    Tags: 256 ImageWidth, 257 ImageLength, 258 BitsPerSample, 259 Compression (1: none),
    262 PhotometricInterpretation (1: grey), 277 SamplesPerPixel; strips 273 StripOffsets,
    278 RowsPerStrip, 279 StripByteCounts, or tiles 322 TileWidth, 323 TileLength,
    324 TileOffsets, 325 TileByteCounts. Types: 3 SHORT, 4 LONG.
    """
    layout = [(322, 4, tile), (323, 4, tile), (324, 4, 0), (325, 4, 64)] if tile else \
        [(273, 4, 0), (278, 4, height), (279, 4, 64)]
    fields = sorted([(256, 4, width), (257, 4, height), (258, 3, bits), (259, 3, 1), (262, 3, 1),
                     (277, 3, 1)] + layout)
    pixels = 8 + 2 + 12 * len(fields) + 4
    directory = struct.pack(order + "H", len(fields))
    for tag, kind, value in fields:
        value = pixels if tag in (273, 324) else value
        if kind == 3:  # a SHORT fills the first 2 of the entry's 4 value bytes
            packed = struct.pack(order + "HH", value, 0)
        else:
            packed = struct.pack(order + "I", value)
        directory += struct.pack(order + "HHI", tag, kind, 1) + packed
    magic = b"II*\0" if order == "<" else b"MM\0*"
    return magic + struct.pack(order + "I", 8) + directory + struct.pack(order + "I", 0) + bytes(64)


def gif_declaring(screen: tuple[int, int], frame: tuple[int, int]) -> bytes:
    """A GIF with a logical screen ``(width, height)`` and one image descriptor ``frame`` at the
    top left, whose LZW data is a clear code and an end code."""
    header = b"GIF89a" + struct.pack("<HHBBB", *screen, 0, 0, 0)
    descriptor = b"\x2c" + struct.pack("<HHHHB", 0, 0, *frame, 0)
    return header + descriptor + b"\x02\x02\x44\x01\x00" + b"\x3b"


def webp_lossless_declaring(width: int, height: int) -> bytes:
    """OpenCV's lossless WebP of one pixel with the size in its VP8L header changed."""
    pixel = np.zeros((1, 1, 3), np.uint8)
    data = bytearray(encoded(".webp", pixel, [cv2.IMWRITE_WEBP_QUALITY, 101]))
    assert data[12:16] == b"VP8L"
    bits = struct.unpack_from("<I", data, 21)[0] & ~(2**28 - 1) | (width - 1) | (height - 1) << 14
    struct.pack_into("<I", data, 21, bits)
    return bytes(data)


def webp_chunks(*chunks: tuple[bytes, bytes]) -> bytes:
    body = b"WEBP" + b"".join(kind + struct.pack("<I", len(payload)) + payload
                              for kind, payload in chunks)
    return b"RIFF" + struct.pack("<I", len(body)) + body


def webp_lossy_declaring(width: int, height: int) -> bytes:
    """A VP8 (lossy) key frame header: frame tag, start code 9d 01 2a, 14-bit width, height."""
    return webp_chunks((b"VP8 ", b"\x50\x01\x00\x9d\x01\x2a" + struct.pack("<HH", width, height)
                        + bytes(32)))


def webp_extended_declaring(width: int, height: int) -> bytes:
    """A VP8X canvas of ``width x height`` around a one-pixel VP8L image."""
    canvas = bytes(4) + (width - 1).to_bytes(3, "little") + (height - 1).to_bytes(3, "little")
    return webp_chunks((b"VP8X", canvas), (b"VP8L", b"\x2f" + bytes(8)))


def jpeg_with_junk_before_its_frame(width: int, height: int) -> bytes:
    """OpenCV's 8 x 8 JPEG with the size in its frame header changed and one junk byte before
    that marker, which libjpeg skips with a warning (and the old walk stopped at)."""
    data = bytearray(encoded(".jpg", np.zeros((8, 8, 3), np.uint8)))
    frame = data.index(b"\xff\xc0")
    data[frame + 5:frame + 9] = struct.pack(">HH", height, width)
    return bytes(data[:frame] + b"\x00" + data[frame:])


def jpeg_with_a_second_frame(width: int, height: int) -> bytes:
    """OpenCV's 8 x 8 JPEG with a second frame header (SOF2) after its compressed data."""
    data = encoded(".jpg", np.zeros((8, 8, 3), np.uint8))
    frame = b"\xff\xc2" + struct.pack(">HBHHB", 11, 8, height, width, 1) + b"\x01\x11\x00"
    return data[:-2] + frame + data[-2:]


BOMBS = {  # name: (bytes, declared width, declared height)
    "rle8.bmp": (bmp_declaring(BIG, BIG), BIG, BIG),
    "rgb.pam": (pam_declaring(BIG, BIG), BIG, BIG),
    "comment.pgm": (pgm_with_a_long_comment(BIG, BIG), BIG, BIG),
    "cr.ppm": (ppm_with_a_cr_comment(BIG, BIG), BIG, BIG),
    "little8.tif": (tiff_declaring(BIG, BIG), BIG, BIG),
    "big16.tif": (tiff_declaring(BIG, BIG, bits=16, order=">"), BIG, BIG),
    "tiles.tif": (tiff_declaring(16, 16, tile=16368), 16368, 16368),
    "screen.gif": (gif_declaring((BIG, BIG), (1, 1)), BIG, BIG),
    "frame.gif": (gif_declaring((1, 1), (BIG, BIG)), BIG, BIG),
    "lossless.webp": (webp_lossless_declaring(16384, 16384), 16384, 16384),
    "lossy.webp": (webp_lossy_declaring(16383, 16383), 16383, 16383),
    "canvas.webp": (webp_extended_declaring(BIG, BIG), BIG, BIG),
    "junk.jpg": (jpeg_with_junk_before_its_frame(30000, 30000), 30000, 30000),
    "second_frame.jpg": (jpeg_with_a_second_frame(30000, 30000), 30000, 30000),
}


# ------------------------------------------------------------------ 1: the size limit, every format


@pytest.mark.parametrize("name", sorted(BOMBS))
@pytest.mark.parametrize("reader", [io.read_image, io.read_mask, formats.read_kitti_flow])
def test_every_format_declaring_a_huge_image_is_refused_before_decoding(tmp_path, name, reader):
    data, width, height = BOMBS[name]
    assert len(data) < 3000
    (tmp_path / name).write_bytes(data)
    with pytest.raises(io.FormatError, match=declares(tmp_path / name, width, height)):
        reader(tmp_path / name)


RGB = np.random.default_rng(1).integers(0, 256, (5, 7, 3), dtype=np.uint8)
VALID = {  # name: (suffix, image of 7 x 5 pixels, imencode parameters)
    "png": (".png", RGB, ()), "png16": (".png", RGB.astype(np.uint16) * 257, ()),
    "jpg": (".jpg", RGB, ()), "bmp": (".bmp", RGB, ()), "ppm": (".ppm", RGB, ()),
    "pgm": (".pgm", RGB[..., 0], ()), "pbm": (".pbm", RGB[..., 0], ()), "pam": (".pam", RGB, ()),
    "pfm": (".pfm", RGB.astype(np.float32) / 255, ()), "tif": (".tif", RGB, ()),
    "tif16": (".tif", RGB.astype(np.uint16) * 257, ()), "gif": (".gif", RGB, ()),
    "webp": (".webp", RGB, (cv2.IMWRITE_WEBP_QUALITY, 101)), "webp_lossy": (".webp", RGB, ()),
}


@pytest.mark.parametrize("name", sorted(VALID))
def test_valid_images_read_as_before_and_their_header_sizes_are_exact(tmp_path, monkeypatch, name):
    suffix, image, params = VALID[name]
    data = encoded(suffix, image, params)
    path = tmp_path / f"{name}{suffix}"
    path.write_bytes(data)
    expected = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    monkeypatch.setattr(io, "MAX_IMAGE_PIXELS", 7 * 5)
    np.testing.assert_array_equal(io.decode_image(path, cv2.IMREAD_UNCHANGED, "an image")[1],
                                  expected)
    monkeypatch.setattr(io, "MAX_IMAGE_PIXELS", 7 * 5 - 1)
    with pytest.raises(io.FormatError, match=declares(path, 7, 5)):
        io.read_image(path)


@pytest.mark.parametrize("suffix", [".hdr", ".ras"])
def test_formats_whose_size_is_not_read_are_refused_naming_the_accepted_ones(tmp_path, suffix):
    image = np.ones((5, 7, 3), np.float32 if suffix == ".hdr" else np.uint8)
    (tmp_path / f"x{suffix}").write_bytes(encoded(suffix, image))
    with pytest.raises(io.FormatError, match=f"x{suffix}.*accepted formats are PNG, JPEG, BMP"):
        io.read_image(tmp_path / f"x{suffix}")


DAMAGED = {
    "no_ihdr.png": b"\x89PNG\r\n\x1a\n" + bytes(40),
    "no_frame.jpg": b"\xff\xd8\xff\xd9",
    "short.bmp": b"BM" + bytes(10),
    "no_endhdr.pam": b"P7\nWIDTH 4\nHEIGHT 4\n",
    "no_height.ppm": b"P6\n4\n",
    "directory_beyond_the_end.tif": b"II*\0" + struct.pack("<I", 9999),
    "no_height.tif": tiff_declaring(4, 4)[:8] + struct.pack("<HHHII", 1, 256, 4, 1, 4) + bytes(4),
    "unknown_block.gif": gif_declaring((4, 4), (4, 4))[:13] + b"\x99",
    "no_frame.webp": webp_chunks((b"EXIF", bytes(6))),
}


@pytest.mark.parametrize("name", sorted(DAMAGED))
def test_a_header_too_damaged_to_tell_the_size_is_refused(tmp_path, name):
    (tmp_path / name).write_bytes(DAMAGED[name])
    with pytest.raises(io.FormatError, match=f"{name}: a .* header is cut short or damaged"):
        io.read_image(tmp_path / name)


# ------------------------------------------------------------------ 2: NYU chunks


def deflated_zeros(size: int) -> bytes:
    """A zlib stream of ``size`` (at least 1 MiB) zero bytes, made in microseconds.

    zlib's stream for about 1 MiB of zeros is a block header, a run of 0x00 bytes and a short
    tail. In that block's Huffman code each 0x00 byte is four copies of 258 zeros (two bits a
    copy), so k more 0x00 bytes in the run inflate to 1032 k more zeros. The Adler-32 checksum
    of n zeros is ``(n mod 65521) << 16 | 1``.
    """
    base = 2**20 + (size - 2**20) % 1032
    stream = zlib.compress(bytes(base), 9)
    run = stream.index(bytes(64))
    body = stream[:run] + bytes((size - base) // 1032) + stream[run:-4]
    return body + struct.pack(">I", (size % 65521) << 16 | 1)


def test_deflated_zeros_inflate_to_zeros():
    for size in (2**20, 2**20 + 5 * 1032 + 7, 2 * 921600):
        assert zlib.decompress(deflated_zeros(size)) == bytes(size)


def nyu_mat_in_one_chunk(path, samples: int) -> None:
    """A labeled .mat of ``samples`` 640 x 480 samples whose images are one deflated chunk of
    zeros (``samples`` x 921,600 bytes; a few kB on disk); depths are chunked per sample."""
    with h5py.File(path, "w") as mat:
        images = mat.create_dataset("images", (samples, 3, 640, 480), np.uint8,
                                    chunks=(samples, 3, 640, 480), compression="gzip")
        images.id.write_direct_chunk((0, 0, 0, 0), deflated_zeros(samples * 3 * 640 * 480))
        mat.create_dataset("depths", (samples, 640, 480), np.float32, chunks=(1, 640, 480),
                           compression="gzip")


def test_a_nyu_mat_whose_images_sit_in_one_big_chunk_is_refused(tmp_path):
    nyu_mat_in_one_chunk(tmp_path / "one.mat", samples=80)
    assert (tmp_path / "one.mat").stat().st_size < 200_000
    pattern = "one.mat.*'images'.*chunks of shape \\(80, 3, 640, 480\\), 73728000 bytes.*64 MiB"
    with pytest.raises(io.FormatError, match=pattern):
        formats.read_nyu_sample(tmp_path / "one.mat", 0)
    with pytest.raises(io.FormatError, match=pattern):
        formats.count_nyu_samples(tmp_path / "one.mat")


def test_nyu_chunks_of_one_sample_are_read(tmp_path):
    rng = np.random.default_rng(2)
    images = rng.integers(0, 256, (3, 6, 8, 3), dtype=np.uint8)
    depths = rng.uniform(0.5, 10, (3, 6, 8)).astype(np.float32)
    with h5py.File(tmp_path / "n.mat", "w") as mat:
        mat.create_dataset("images", data=images.transpose(0, 3, 2, 1), chunks=(1, 3, 8, 6),
                           compression="gzip")
        mat.create_dataset("depths", data=depths.transpose(0, 2, 1), chunks=(1, 8, 6),
                           compression="gzip")
    image, depth = formats.read_nyu_sample(tmp_path / "n.mat", 2)
    np.testing.assert_array_equal(image, images[2])
    np.testing.assert_array_equal(depth, depths[2])


# ------------------------------------------------------------------ 3: KITTI object maps


@pytest.mark.parametrize("suffix", [".jpg", ".jpeg", ".webp", ".bmp"])
def test_kitti_obj_map_must_be_written_as_png(tmp_path, suffix):
    with pytest.raises(ValueError, match=f"o{suffix}.*png"):
        formats.write_kitti_obj_map(tmp_path / f"o{suffix}", np.ones((2, 3), np.uint8))
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("label", [np.nan, 1.5, np.inf])
def test_kitti_obj_map_refuses_labels_that_are_not_whole_numbers(tmp_path, label):
    labels = np.zeros((2, 3))
    labels[1, 2] = label
    with pytest.raises(ValueError, match=f"o.png.*whole-number labels.*{label} at row 1, column 2"):
        formats.write_kitti_obj_map(tmp_path / "o.png", labels)
    assert not list(tmp_path.iterdir())


def test_kitti_obj_map_of_whole_numbers_round_trips(tmp_path):
    labels = np.array([[0.0, 3.0, 255.0]])
    formats.write_kitti_obj_map(tmp_path / "o.png", labels)
    np.testing.assert_array_equal(formats.read_kitti_obj_map(tmp_path / "o.png"), [[0, 3, 255]])


# ------------------------------------------------------------------ 4: one size per sample


def write_chairs_pair(root, image2_size=(6, 8), flow_size=(6, 8)) -> None:
    """Flying Chairs sample 00001: image 1 of 8 x 6 pixels, image 2 and flow of other sizes."""
    (root / "data").mkdir(parents=True)
    io.write_image(root / "data" / "00001_img1.ppm", np.zeros((6, 8, 3), np.uint8))
    io.write_image(root / "data" / "00001_img2.ppm", np.zeros((*image2_size, 3), np.uint8))
    io.write_flo(root / "data" / "00001_flow.flo", np.zeros((*flow_size, 2), np.float32))
    (root / "FlyingChairs_train_val.txt").write_text("1\n")


@pytest.mark.parametrize("image2_size, flow_size, pattern", [
    ((6, 9), (6, 8), "00001_img2.ppm is 9 x 6 pixels but .*00001_img1.ppm is 8 x 6"),
    ((6, 8), (5, 8), "00001_flow.flo is 8 x 5 pixels but .*00001_img1.ppm is 8 x 6"),
])
def test_flying_chairs_files_of_other_sizes_are_a_format_error(tmp_path, image2_size, flow_size,
                                                               pattern):
    write_chairs_pair(tmp_path, image2_size, flow_size)
    with pytest.raises(io.FormatError, match=pattern):
        real.FlyingChairs(tmp_path)[0]


@pytest.mark.parametrize("folder", ["invalid", "occlusions"])
def test_a_sintel_mask_of_another_size_is_a_format_error_naming_it(tmp_path, folder):
    write_sintel(tmp_path)
    mask = tmp_path / "training" / folder / "shifted_1" / "frame_0001.png"
    mask.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(mask), np.zeros((10, 10), np.uint8))
    pattern = (f"{folder}/shifted_1/frame_0001.png is 10 x 10 pixels but "
               f".*flow/shifted_1/frame_0001.flo is 112 x 48")
    with pytest.raises(io.FormatError, match=pattern):
        real.Sintel(tmp_path)[0]


@pytest.mark.parametrize("loader, file", [
    (real.KittiStereo2015, "image_3/000000_10.png"),
    (real.KittiFlow2015, "image_2/000000_11.png"),
    (real.KittiFlow2015, "flow_occ/000000_10.png"),
    (real.KittiSceneFlow2015, "disp_occ_1/000000_10.png"),
])
def test_a_kitti_file_of_another_size_is_a_format_error_naming_both(tmp_path, loader, file):
    write_kitti(tmp_path)
    path = tmp_path / "training" / file
    if file.startswith("image"):
        io.write_image(path, np.zeros((10, 20, 3), np.uint8))
    elif file.startswith("flow"):
        formats.write_kitti_flow(path, np.zeros((10, 20, 2), np.float32))
    else:
        formats.write_kitti_disparity(path, np.ones((10, 20), np.float32))
    with pytest.raises(io.FormatError,
                       match=f"{file} is 20 x 10 pixels but .*image_2/000000_10.png is 200 x 64"):
        loader(tmp_path)[0]


# ------------------------------------------------------------------ 5: .flo and .pfm headers


def test_a_sparse_flo_declaring_4200_squared_pixels_is_refused_before_reading(tmp_path):
    header = io.FLO_TAG + struct.pack("<ii", 4200, 4200)
    sparse_file(tmp_path / "big.flo", 12 + 8 * 4200 * 4200, header)  # the exact size: 141 MB
    with pytest.raises(io.FormatError, match=declares(tmp_path / "big.flo", 4200, 4200)):
        io.read_flo(tmp_path / "big.flo")


def test_a_flo_header_is_checked_against_the_file_size_before_reading(tmp_path):
    sparse_file(tmp_path / "short.flo", 1000, io.FLO_TAG + struct.pack("<ii", 100, 100))
    with pytest.raises(io.FormatError, match="short.flo: a 100 x 100 .flo file has 80012 bytes, "
                                             "this one has 1000"):
        io.read_flo(tmp_path / "short.flo")


def test_a_sparse_pfm_declaring_4200_squared_pixels_is_refused_before_reading(tmp_path):
    header = b"Pf\n4200 4200\n-1\n"
    sparse_file(tmp_path / "big.pfm", len(header) + 4 * 4200 * 4200, header)
    with pytest.raises(io.FormatError, match=declares(tmp_path / "big.pfm", 4200, 4200)):
        io.read_pfm(tmp_path / "big.pfm")


# ------------------------------------------------------------------ 6: FIFOs, caps, folders, names


@pytest.mark.parametrize("reader", [
    io.read_flo, io.read_pfm, io.read_image, formats.read_kitti_flow, formats.read_speed_labels,
    formats.read_chairs_split, formats.count_nyu_samples, formats.read_nyu_splits,
    formats.read_video_info, formats.VideoFrames,
])
def test_a_fifo_in_place_of_a_file_is_a_format_error_not_a_hang(tmp_path, reader):
    os.mkfifo(tmp_path / "pipe")
    with pytest.raises(io.FormatError, match="pipe: not a regular file"):
        reader(tmp_path / "pipe")


def test_speed_labels_larger_than_the_cap_are_refused_before_reading(tmp_path):
    sparse_file(tmp_path / "train.txt", formats.SPEED_LABELS_MAX_BYTES + 1)
    size = formats.SPEED_LABELS_MAX_BYTES + 1
    with pytest.raises(io.FormatError, match=f"train.txt: the file has {size} bytes, more than"):
        formats.read_speed_labels(tmp_path / "train.txt")


def test_an_empty_sintel_folder_is_an_error_naming_what_was_expected(tmp_path):
    for folder in ("clean", "flow/alley_1"):
        (tmp_path / "training" / folder).mkdir(parents=True)
    with pytest.raises(real.DatasetNotFoundError,
                       match="no samples in .*training/flow, expected flow files "
                             "SCENE/frame_NNNN.flo.*download.py sintel"):
        real.Sintel(tmp_path)


@pytest.mark.parametrize("loader", [real.KittiFlow2015, real.KittiStereo2015,
                                    real.KittiSceneFlow2015])
def test_empty_kitti_folders_are_an_error_naming_what_was_expected(tmp_path, loader):
    for folder in ("image_2", "image_3", "flow_occ", "disp_occ_0", "disp_occ_1"):
        (tmp_path / "training" / folder).mkdir(parents=True)
    with pytest.raises(real.DatasetNotFoundError,
                       match="no samples in .*training/image_2, expected images NNNNNN_10.png"):
        loader(tmp_path)


def test_a_video_path_that_is_not_utf8_is_a_value_error_before_opencv_sees_it(tmp_path):
    """In a child process: OpenCV crashes (a segmentation fault) on such a name."""
    writer = cv2.VideoWriter(str(tmp_path / "v.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (8, 8))
    writer.write(np.zeros((8, 8, 3), np.uint8))
    writer.release()
    folder = os.fsencode(tmp_path) + b"/\xff\xfe"
    os.mkdir(folder)
    os.rename(os.fsencode(tmp_path / "v.avi"), folder + b"/v.avi")
    code = ("import sys\nfrom course_lib.datasets import formats\n"
            "for open_video in (formats.read_video_info, formats.VideoFrames):\n"
            "    try:\n        open_video(sys.argv[1])\n"
            "    except ValueError as error:\n        print(type(error).__name__, error)\n")
    child = subprocess.run([sys.executable, "-c", code, folder + b"/v.avi"], capture_output=True,
                           text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=120)
    assert child.returncode == 0, child.stderr[-2000:]
    lines = child.stdout.splitlines()
    assert len(lines) == 2 and all(line.startswith("ValueError") for line in lines), child.stdout
    assert all("\\udcff\\udcfe/v.avi" in line and "not valid UTF-8" in line for line in lines)


# ------------------------------------------------------------------ properties


HEADERS = {name: encoded(*VALID[name]) for name in ("png", "jpg", "bmp", "ppm", "pam", "tif",
                                                    "gif", "webp")}


@FUZZ
@given(name=st.sampled_from(sorted(HEADERS)), keep=st.integers(2, 80),
       tail=st.binary(max_size=300))
def test_random_bytes_after_a_valid_image_header_raise_format_error_only(tmp_path, name, keep,
                                                                         tail):
    path = tmp_path / f"fuzz_{name}"
    path.write_bytes(HEADERS[name][:keep] + tail)
    try:
        image = io.read_image(path)
    except io.FormatError as error:
        assert str(path) in str(error)
    else:
        assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3


@FUZZ
@given(width=st.integers(-3, 5000), height=st.integers(-3, 5000), payload=st.binary(max_size=400))
def test_random_bytes_after_a_flo_header_raise_format_error_only(tmp_path, width, height, payload):
    path = tmp_path / "fuzz.flo"
    path.write_bytes(io.FLO_TAG + struct.pack("<ii", width, height) + payload)
    try:
        flow = io.read_flo(path)
    except io.FormatError as error:
        assert str(path) in str(error)
    else:
        assert flow.shape == (height, width, 2) and len(payload) == 8 * width * height


# ------------------------------------------------------------------ memory: a capped child process

HEADROOM = 512 * 2**20
"""Address space the child may take beyond what its imports took; every crafted file below
would make the old readers ask for more (1.2 GB for a 20000 x 20000 colour image)."""
CHILD = f"""
import json, resource, sys
import cv2
from course_lib import io
from course_lib.datasets import formats

readers = {{"image": io.read_image, "kitti_flow": formats.read_kitti_flow, "flo": io.read_flo,
           "pfm": io.read_pfm, "speed": formats.read_speed_labels,
           "nyu": lambda path: formats.read_nyu_sample(path, 0)}}
cv2.setNumThreads(1)  # no thread pool, whose stacks and heaps would count
status = dict(line.split(":", 1) for line in open("/proc/self/status"))
imported = int(status["VmSize"].split()[0]) * 1024
resource.setrlimit(resource.RLIMIT_AS, (imported + {HEADROOM}, resource.RLIM_INFINITY))
results = []
for reader, path in json.loads(sys.argv[1]):
    try:
        readers[reader](path)
        results.append(["read", ""])
    except BaseException as error:
        results.append([type(error).__name__, str(error)])
print(json.dumps(results))
"""


def test_every_crafted_file_is_refused_cleanly_under_an_address_space_cap(tmp_path):
    """The cap is set in the child after its imports, relative to what they took: torch (which
    formats imports) maps a few hundred MB on CPU builds and GBs with CUDA, so a fixed cap
    through ``preexec_fn`` would fail at import on one machine and be loose on another."""
    cases = []  # (reader, path, pattern of the clean refusal)
    for name, (data, width, height) in BOMBS.items():
        (tmp_path / name).write_bytes(data)
        cases.append(("image", tmp_path / name, declares(tmp_path / name, width, height)))
    cases.append(("kitti_flow", tmp_path / "big16.tif", declares(tmp_path / "big16.tif", BIG, BIG)))
    nyu_mat_in_one_chunk(tmp_path / "bomb.mat", samples=2400)  # one 2.2 GB chunk in 2 MB
    cases.append(("nyu", tmp_path / "bomb.mat", "bomb.mat.*'images'.*chunks of shape"))
    for side in (4200, 19000):
        path = tmp_path / f"{side}.flo"
        sparse_file(path, 12 + 8 * side * side, io.FLO_TAG + struct.pack("<ii", side, side))
        cases.append(("flo", path, declares(path, side, side)))
    header = b"Pf\n19000 19000\n-1\n"
    sparse_file(tmp_path / "big.pfm", len(header) + 4 * 19000**2, header)
    cases.append(("pfm", tmp_path / "big.pfm", declares(tmp_path / "big.pfm", 19000, 19000)))
    sparse_file(tmp_path / "train.txt", 2**30)
    cases.append(("speed", tmp_path / "train.txt", "train.txt: the file has 1073741824 bytes"))
    assert all(path.stat().st_blocks * 512 < 10**7 for _, path, _ in cases)  # on disk
    arguments = json.dumps([(reader, str(path)) for reader, path, _ in cases])
    child = subprocess.run([sys.executable, "-c", CHILD, arguments], capture_output=True,
                           text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)
    assert child.returncode == 0, child.stderr[-3000:]
    for (reader, path, pattern), (error, message) in zip(cases, json.loads(child.stdout)):
        assert error == "FormatError" and re.search(pattern, message), (reader, path.name, error,
                                                                        message)
