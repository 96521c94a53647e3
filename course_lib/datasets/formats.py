"""The real datasets' own file formats, as the loaders of :mod:`course_lib.datasets.real` read them.

Built from :mod:`course_lib.io`'s plumbing and following its rules: each file in its natural
layout (flow ``float32 (H, W, 2)`` pixels, disparity and depth ``float32 (H, W)``, validity
``bool (H, W)``, images ``uint8 (H, W, 3)`` RGB); readers raise ``FileNotFoundError`` naming a
missing file and :class:`course_lib.io.FormatError` for anything else, images larger than
``io.MAX_IMAGE_PIXELS`` included; writers check their arrays and are atomic.

Formats and their sources:

* KITTI 2015 16-bit PNGs (devkit ``readme.txt``): flow ``u = (R - 2^15) / 64``,
  ``v = (G - 2^15) / 64``, ``valid = B > 0``; disparity ``d = value / 256``, 0 = invalid; the
  object map ``obj_map`` is an 8-bit grey PNG, 0 on the background (devkit ``io_integer.h``).
* NYU Depth v2 labeled ``.mat`` (Silberman et al., ECCV 2012): MATLAB v7.3, i.e. HDF5;
  ``images`` is stored ``(N, 3, W, H)`` uint8 and ``depths`` ``(N, W, H)`` metres, because
  MATLAB writes column-major arrays. HDF5 inflates a whole chunk to read one sample from it, so
  chunks larger than :data:`NYU_MAX_CHUNK_BYTES` are refused before any data is read.
  ``splits.mat`` (MATLAB v5) holds 1-based ``trainNdxs`` / ``testNdxs``; it is one fixed
  official file, so it is checked against its SHA-256 first and then read by ``scipy.io.loadmat``.
* Flying Chairs ``FlyingChairs_train_val.txt``: one ``1`` (train) or ``2`` (val) per line.
* Speed labels (comma.ai speed challenge ``train.txt``): one non-negative decimal number per
  line, one line per frame; at most :data:`SPEED_LABELS_MAX_BYTES`.
* Video frames through ``cv2.VideoCapture``, decoded in order (:class:`VideoFrames`); the path
  must be valid UTF-8, which OpenCV assumes (it crashes on other names).
"""

from __future__ import annotations

import hashlib
import os
import re
from contextlib import contextmanager
from io import BytesIO
from pathlib import Path
from typing import NamedTuple

import cv2
import h5py
import numpy as np
import scipy.io

from course_lib.conventions import MPH_IN_MS
from course_lib.io import (FormatError, atomic_write_bytes, check_array, check_image_size,
                           decode_image, encode_image, existing_file, read_file_bytes)

__all__ = [
    "read_kitti_flow", "write_kitti_flow", "read_kitti_disparity", "write_kitti_disparity",
    "read_kitti_obj_map", "write_kitti_obj_map", "count_nyu_samples", "read_nyu_sample",
    "read_nyu_splits", "read_chairs_split", "read_speed_labels", "write_speed_labels",
    "VideoInfo", "VideoFrames", "read_video_info", "read_video_frames",
    "KITTI_FLOW_OFFSET", "KITTI_FLOW_SCALE", "KITTI_DISPARITY_SCALE", "SPEED_UNITS",
    "NYU_SPLITS_SHA256", "NYU_MAX_CHUNK_BYTES", "SPEED_LABELS_MAX_BYTES",
]

KITTI_FLOW_OFFSET = 2**15
KITTI_FLOW_SCALE = 64.0
KITTI_DISPARITY_SCALE = 256.0
SPEED_UNITS = {"m/s": 1.0, "mph": MPH_IN_MS, "km/h": 1.0 / 3.6}
NYU_SPLITS_SHA256 = "6e081404491a8bfba2f066beaa9713ef6046f9007aa5f799f2a350506a580cee"
"""SHA-256 of the official ``splits.mat`` (2,626 bytes; the copy in the VainF/nyuv2-python-toolkit
repository is the same file)."""
NYU_MAX_CHUNK_BYTES = 64 * 2**20
"""Largest HDF5 chunk (in bytes) of the labeled ``.mat`` that is read: 64 MiB, about 30
samples of a 640 x 480 uint8 RGB image and a float32 depth map (the chunking MATLAB chose for
the official file is not checked here, so the cap leaves room). A 2 MB file can hold one
2.2 GB chunk of zeros."""
SPEED_LABELS_MAX_BYTES = 64 * 2**20
"""Largest speed-label file that is read (the challenge's 20,400 labels take about 400 kB)."""


# ---------------------------------------------------------------- KITTI 16-bit PNGs


def read_kitti_flow(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI flow PNG: ``(flow float32 (H, W, 2), valid bool (H, W))``.

    .. math:: u = (R - 2^{15}) / 64, \\quad v = (G - 2^{15}) / 64, \\quad \\text{valid} = B > 0

    Invalid pixels get flow 0.
    """
    path, bgr = decode_image(path, cv2.IMREAD_UNCHANGED, "a 16-bit 3-channel KITTI flow PNG")
    if bgr.dtype != np.uint16 or bgr.ndim != 3 or bgr.shape[2] != 3:
        raise FormatError(f"{path}: expected a 16-bit 3-channel KITTI flow PNG, got dtype "
                          f"{bgr.dtype} with shape {bgr.shape}")
    valid = bgr[..., 0] > 0
    rg = bgr[..., [2, 1]].astype(np.float32)  # OpenCV's channel order is B, G, R
    flow = (rg - KITTI_FLOW_OFFSET) / KITTI_FLOW_SCALE
    flow[~valid] = 0.0
    return flow, valid


def write_kitti_flow(path, flow, valid=None) -> None:
    """Write ``flow (H, W, 2)`` and ``valid (H, W)`` (default: all valid) as a KITTI flow PNG.

    The path must end in ``.png`` (other formats would lose the 16 bits). The encoding holds
    ``-512 <= u, v < 512`` at a resolution of 1/64 pixel.
    """
    flow = check_array("flow", flow, ndim=3, channels=2)
    valid = np.ones(flow.shape[:2], bool) if valid is None else np.asarray(valid, bool)
    if valid.shape != flow.shape[:2]:
        raise ValueError(f"valid must have shape {flow.shape[:2]}, got {valid.shape}")
    code = np.where(valid[..., None], np.round(flow * KITTI_FLOW_SCALE + KITTI_FLOW_OFFSET),
                    KITTI_FLOW_OFFSET)
    if not np.all(np.isfinite(code)) or code.min() < 0 or code.max() > 65535:
        raise ValueError("KITTI flow PNGs hold -512 <= u, v < 512 on valid pixels; "
                         f"got values in [{np.nanmin(flow[valid])}, {np.nanmax(flow[valid])}]")
    bgr = np.dstack([valid, code[..., 1], code[..., 0]]).astype(np.uint16)
    atomic_write_bytes(path, encode_image(path, bgr, suffixes=(".png",)))


def read_kitti_disparity(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI disparity PNG: ``(disparity float32 (H, W) pixels, valid bool (H, W))``.

    .. math:: d = \\text{value} / 256, \\quad \\text{valid} = \\text{value} > 0
    """
    path, code = decode_image(path, cv2.IMREAD_UNCHANGED, "a 16-bit 1-channel KITTI disparity PNG")
    if code.dtype != np.uint16 or code.ndim != 2:
        raise FormatError(f"{path}: expected a 16-bit 1-channel KITTI disparity PNG, got dtype "
                          f"{code.dtype} with shape {code.shape}")
    return code.astype(np.float32) / KITTI_DISPARITY_SCALE, code > 0


def write_kitti_disparity(path, disparity, valid=None) -> None:
    """Write ``disparity (H, W)`` (pixels) and ``valid`` as a KITTI disparity PNG.

    ``valid`` defaults to the finite, positive disparities. Valid disparities must lie in
    ``[1/256, 256)``: the value 0 is reserved for "invalid". The path must end in ``.png``.
    """
    disparity = check_array("disparity", disparity, ndim=2)
    if valid is None:
        valid = np.isfinite(disparity) & (disparity > 0)
    valid = np.asarray(valid, bool)
    if valid.shape != disparity.shape:
        raise ValueError(f"valid must have shape {disparity.shape}, got {valid.shape}")
    code = np.where(valid, np.round(disparity * KITTI_DISPARITY_SCALE), 0)
    if not np.all(np.isfinite(code)) or np.any(code[valid] < 1) or code.max() > 65535:
        raise ValueError("KITTI disparity PNGs hold 1/256 <= d < 256 on valid pixels; got values "
                         f"in [{np.nanmin(disparity[valid])}, {np.nanmax(disparity[valid])}]")
    atomic_write_bytes(path, encode_image(path, code.astype(np.uint16), suffixes=(".png",)))


def read_kitti_obj_map(path) -> np.ndarray:
    """Read KITTI 2015's object map (``obj_map/NNNNNN_10.png``, 8-bit grey) as ``uint8 (H, W)``:
    0 on the background, the index of the moving object elsewhere (devkit ``io_integer.h``)."""
    path, code = decode_image(path, cv2.IMREAD_UNCHANGED, "an 8-bit 1-channel KITTI object map PNG")
    if code.dtype != np.uint8 or code.ndim != 2:
        raise FormatError(f"{path}: expected an 8-bit 1-channel KITTI object map PNG, got dtype "
                          f"{code.dtype} with shape {code.shape}")
    return code


def write_kitti_obj_map(path, obj_map) -> None:
    """Write whole-number labels ``(H, W)`` in ``[0, 255]`` as a KITTI object map PNG.

    The path must end in ``.png``: a lossy format (JPEG, ...) would change the labels.
    """
    obj_map = check_array("obj_map", obj_map, ndim=2)
    whole = np.isfinite(obj_map) & (obj_map == np.floor(obj_map))
    if not np.all(whole):
        row, column = np.argwhere(~whole)[0]
        raise ValueError(f"{path}: KITTI object maps hold whole-number labels 0..255, got "
                         f"{obj_map[row, column]} at row {row}, column {column}")
    if obj_map.min() < 0 or obj_map.max() > 255:
        raise ValueError(f"{path}: KITTI object maps hold labels 0..255, got [{obj_map.min()}, "
                         f"{obj_map.max()}]")
    atomic_write_bytes(path, encode_image(path, obj_map.astype(np.uint8), suffixes=(".png",)))


# ---------------------------------------------------------------- NYU Depth v2


@contextmanager
def _nyu_datasets(path):
    """Yield the ``images`` and ``depths`` datasets; h5py's errors become FormatError."""
    path = existing_file(path)
    expected = ("a MATLAB v7.3 (HDF5) file with datasets 'images' (N, 3, W, H) uint8 and "
                "'depths' (N, W, H) float")
    try:
        with h5py.File(path, "r") as mat:
            images, depths = mat.get("images"), mat.get("depths")
            datasets = isinstance(images, h5py.Dataset) and isinstance(depths, h5py.Dataset)
            if not datasets or images.ndim != 4 or images.shape[1] != 3 \
                    or depths.shape != images.shape[:1] + images.shape[2:] \
                    or images.dtype != np.uint8 or depths.dtype.kind != "f":
                found = {key: (getattr(mat[key], "shape", "group"), getattr(mat[key], "dtype", ""))
                         for key in mat}
                raise FormatError(f"{path}: expected {expected}, found {found}")
            width, height = images.shape[2:]
            check_image_size(path, width, height, "NYU's 640 x 480 images")
            _check_chunks(path, images)
            _check_chunks(path, depths)
            yield images, depths
    except FormatError:
        raise
    except (OSError, RuntimeError, KeyError, ValueError) as error:  # h5py on a damaged file
        raise FormatError(f"{path}: expected {expected} ({error})") from None


def _check_chunks(path, dataset: h5py.Dataset) -> None:
    """Raise FormatError when one HDF5 chunk of ``dataset`` (``dataset.chunks``, the shape of
    the blocks it is stored and compressed in; None when stored whole, uncompressed) holds more
    than :data:`NYU_MAX_CHUNK_BYTES`: reading one sample inflates every chunk it touches."""
    if dataset.chunks is None:
        return
    size = int(np.prod(dataset.chunks)) * dataset.dtype.itemsize
    if size > NYU_MAX_CHUNK_BYTES:
        raise FormatError(f"{path}: '{dataset.name.lstrip('/')}' is stored in chunks of shape "
                          f"{dataset.chunks}, {size} bytes each, more than "
                          f"formats.NYU_MAX_CHUNK_BYTES = {NYU_MAX_CHUNK_BYTES} (64 MiB); "
                          f"reading one sample would inflate a whole chunk")


def count_nyu_samples(path) -> int:
    """The number ``N`` of image-depth pairs in the labeled ``.mat`` (1449 in NYU Depth v2)."""
    with _nyu_datasets(path) as (images, _):
        return int(images.shape[0])


def read_nyu_sample(path, index: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample ``index`` (0-based) of the labeled ``.mat``: ``(image uint8 (H, W, 3), depth float32 (H, W))``.

    The file stores MATLAB's column-major ``(3, W, H)`` and ``(W, H)``; we transpose to
    row-major. Depth is in metres (the labeled set's depth maps are in-painted, so 0 is rare).
    """
    with _nyu_datasets(path) as (images, depths):
        if not 0 <= index < images.shape[0]:
            raise IndexError(f"{path}: index {index} outside 0..{images.shape[0] - 1}")
        image = np.asarray(images[index]).transpose(2, 1, 0)
        depth = np.asarray(depths[index]).T
    return np.ascontiguousarray(image, np.uint8), np.ascontiguousarray(depth, np.float32)


def read_nyu_splits(path, sha256: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The official split from ``splits.mat`` as 0-based int64 index arrays ``(train, test)``.

    The file (MATLAB v5) stores MATLAB's 1-based ``trainNdxs`` (795) and ``testNdxs`` (654). It
    is one fixed file, so its SHA-256 must equal ``sha256`` (default :data:`NYU_SPLITS_SHA256`)
    before ``scipy.io.loadmat`` reads it: a parser never sees a damaged or crafted file.
    """
    expected = NYU_SPLITS_SHA256 if sha256 is None else sha256
    path, data = read_file_bytes(path)
    actual = hashlib.sha256(data).hexdigest()
    if actual != expected:
        raise FormatError(f"{path}: SHA-256 is {actual}, expected {expected} (the official "
                          f"splits.mat); delete it and run `python data_scripts/download.py nyu`")
    try:
        variables = scipy.io.loadmat(BytesIO(data))
    except Exception as error:  # scipy raises many types; the file's hash matched, so say so
        raise FormatError(f"{path}: has the expected SHA-256 but scipy.io.loadmat fails "
                          f"({error})") from None
    splits = []
    for key in ("trainNdxs", "testNdxs"):
        values = np.asarray(variables.get(key, np.zeros(0)))
        whole = values.dtype.kind in "iuf" and values.size > 0 and \
            np.all((values == np.round(values)) & (values >= 1) & (values < 2**31))
        if not whole:
            numeric = sorted(name for name, value in variables.items()
                             if not name.startswith("__") and np.asarray(value).dtype.kind in "iuf")
            raise FormatError(f"{path}: expected a non-empty numeric variable {key!r} of 1-based "
                              f"indices; numeric variables found: {numeric}")
        splits.append(values.astype(np.int64).ravel() - 1)
    return splits[0], splits[1]


# ---------------------------------------------------------------- Flying Chairs split


def read_chairs_split(path) -> np.ndarray:
    """``FlyingChairs_train_val.txt``: line ``k`` is 1 (train) or 2 (val) for sample ``k``.

    Returns the labels as int8 ``(N,)``.
    """
    path, data = read_file_bytes(path)
    expected = "one 1 (train) or 2 (val) per line"
    try:
        lines = data.decode("ascii").split("\n")
    except UnicodeDecodeError:
        raise FormatError(f"{path}: expected {expected}, found bytes that are not ASCII text "
                          f"(an HTML page or a binary file?)") from None
    while lines and not lines[-1].strip():
        lines.pop()
    for number, line in enumerate(lines):
        if line.strip() not in ("1", "2"):
            raise FormatError(f"{path}, line {number + 1}: expected {expected}, got {line[:40]!r}")
    if not lines:
        raise FormatError(f"{path}: expected {expected}, the file is empty")
    return np.array([int(line) for line in lines], np.int8)


# ---------------------------------------------------------------- speed labels


def _speed_factor(unit: str) -> float:
    if unit not in SPEED_UNITS:
        raise ValueError(f"unit must be one of {sorted(SPEED_UNITS)}, got {unit!r}")
    return SPEED_UNITS[unit]


_DECIMAL = re.compile(r"[ \t]*\+?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?[ \t]*\r?")
"""One label: a non-negative decimal number (an exponent allowed), spaces or tabs around it."""


def read_speed_labels(path, unit: str = "m/s") -> np.ndarray:
    """One speed per line (one line per video frame), from ``unit`` to m/s: ``float32 (N,)``.

    Lines end in ``\\n`` (or ``\\r\\n``) only; each holds one non-negative decimal number. Python's
    ``float`` would also take ``1_000``, ``nan``, ``-3`` or a number split by a form feed, and
    ``str.splitlines`` would break a line at the form feed, shifting every later label against
    its frame; all of these are refused.
    """
    factor = _speed_factor(unit)
    path, data = read_file_bytes(path, max_bytes=SPEED_LABELS_MAX_BYTES)
    try:
        lines = data.decode("ascii").split("\n")
    except UnicodeDecodeError:
        raise FormatError(f"{path}: expected a text file with one number per line") from None
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise FormatError(f"{path}: expected one speed per line, the file is empty")
    speeds = np.empty(len(lines), np.float64)
    for number, line in enumerate(lines):
        if not _DECIMAL.fullmatch(line):
            raise FormatError(f"{path}, line {number + 1}: expected a non-negative decimal number, "
                              f"got {line[:40]!r}")
        speeds[number] = float(line)
    if not np.all(np.isfinite(speeds)):
        raise FormatError(f"{path}, line {np.flatnonzero(~np.isfinite(speeds))[0] + 1}: "
                          f"expected a finite speed")
    return (speeds * factor).astype(np.float32)


def write_speed_labels(path, speeds_ms, unit: str = "m/s") -> None:
    """Write speeds ``(N,)`` in m/s (finite, non-negative) as one number per line, in ``unit``."""
    factor = _speed_factor(unit)
    try:
        speeds = np.asarray(speeds_ms, np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"speeds must be a 1-D array of numbers, got {error}") from None
    if speeds.ndim != 1 or not np.all(np.isfinite(speeds)) or np.any(speeds < 0):
        raise ValueError(f"speeds must be a 1-D array of finite, non-negative m/s, got shape "
                         f"{speeds.shape} with values in [{np.min(speeds, initial=0)}, "
                         f"{np.max(speeds, initial=0)}]")
    atomic_write_bytes(path, "".join(f"{value / factor:.6f}\n" for value in speeds).encode("ascii"))


# ---------------------------------------------------------------- video


class VideoInfo(NamedTuple):
    frames: int
    fps: float
    height: int
    width: int


def _video_path(path) -> Path:
    """``path`` checked by :func:`course_lib.io.existing_file` and known to be valid UTF-8.

    OpenCV converts the path to UTF-8 and crashes (a segmentation fault) on a name that is not,
    e.g. the bytes ``ff fe`` that Python decodes to the surrogates ``\\udcff\\udcfe``; a
    ``ValueError`` says so first.
    """
    path = existing_file(path)
    try:
        os.fsdecode(path).encode("utf-8")
    except UnicodeEncodeError:
        raise ValueError(f"{os.fsdecode(path)!r}: OpenCV cannot open a path that is not valid "
                         f"UTF-8; rename the file or its folders") from None
    return path


def _open_video(path) -> cv2.VideoCapture:
    path = _video_path(path)
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise FormatError(f"{path}: OpenCV cannot open this file as a video")
    return capture


def read_video_info(path) -> VideoInfo:
    """Frame count, frame rate (frames per second) and frame size as OpenCV reports them."""
    capture = _open_video(path)
    try:
        return VideoInfo(frames=int(capture.get(cv2.CAP_PROP_FRAME_COUNT)),
                         fps=float(capture.get(cv2.CAP_PROP_FPS)),
                         height=int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                         width=int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)))
    finally:
        capture.release()


class VideoFrames:
    """The frames of one video, decoded strictly in order: ``read(start, count)``.

    Seeking with ``CAP_PROP_POS_FRAMES`` lands on a neighbouring frame with some FFmpeg builds
    and codecs, which would shift labels against frames without any error. So frames are decoded
    one after the other from frame 0, and the reader keeps its place and the last frames between
    calls: reading ``(i, i + 1)`` and then ``(i + 1, i + 2)`` decodes each frame once. Going back
    reopens the video and decodes from the start again, so visit frames in order where you can.
    Pickling (a DataLoader worker) drops the open capture; the copy reopens it.
    """

    def __init__(self, path):
        self.path = _video_path(path)
        self._capture = None
        self._next = 0  # the index of the frame the capture decodes next
        self._recent: dict[int, np.ndarray] = {}  # index -> RGB frame, the last ones decoded
        self._keep = 2

    def read(self, start: int, count: int) -> np.ndarray:
        """Frames ``start .. start + count - 1`` (0-based) as ``uint8 (count, H, W, 3)`` RGB."""
        if start < 0 or count < 1:
            raise ValueError(f"need start >= 0 and count >= 1, got start={start}, count={count}")
        self._keep = max(self._keep, count)
        return np.stack([self._frame(index) for index in range(start, start + count)])

    def _frame(self, index: int) -> np.ndarray:
        if index in self._recent:
            return self._recent[index]
        if self._capture is None or index < self._next:
            self.close()
            self._capture, self._next = _open_video(self.path), 0
        while self._next <= index:
            ok = self._capture.grab()
            if ok and self._next == index:
                ok, bgr = self._capture.retrieve()
            if not ok:
                raise FormatError(f"{self.path}: cannot decode frame {self._next} "
                                  f"(the video ends earlier or is corrupt)")
            self._next += 1
        self._recent[index] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        while len(self._recent) > self._keep:
            del self._recent[min(self._recent)]
        return self._recent[index]

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
        self._capture, self._next, self._recent = None, 0, {}

    def __enter__(self):
        return self

    def __exit__(self, *exception):
        self.close()

    def __getstate__(self):
        return {**self.__dict__, "_capture": None, "_next": 0, "_recent": {}}


def read_video_frames(path, start: int, count: int) -> np.ndarray:
    """Frames ``start .. start + count - 1`` (0-based) as ``uint8 (count, H, W, 3)`` RGB.

    Decodes from frame 0 (see :class:`VideoFrames`, which keeps its place between calls).
    """
    with VideoFrames(path) as video:
        return video.read(start, count)
