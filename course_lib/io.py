"""Generic file formats and the plumbing of every reader and writer: numpy in, numpy out.

Every function speaks the file's natural layout (the README's "Conventions"): images ``uint8
(H, W, 3)`` RGB, flow ``float32 (H, W, 2)`` (channel 0 = u to the right, channel 1 = v down,
pixels), disparity ``float32 (H, W)``, masks ``bool (H, W)``. OpenCV reads and writes BGR; the
conversion to RGB happens here, once.

Readers raise ``FileNotFoundError`` naming the path when a file is missing, and
:class:`FormatError` (naming the file and what was expected) for anything else: a folder in its
place, damaged or foreign content, or a header that declares an image larger than any real
dataset holds (:data:`MAX_IMAGE_PIXELS`; checked before decoding, so a 1.5 MB PNG that claims
16000 x 16000 pixels costs nothing). Writers check their arrays (real numbers, the documented
shape) and are atomic (:func:`atomic_write`), so a crash never leaves a half-written file under
the real name, and the next write cleans up what a killed one left. The datasets' own formats
(KITTI, NYU Depth v2, ...) are read with the same plumbing in :mod:`course_lib.datasets.formats`.

Formats and their sources:

* 8-bit images (PNG, PPM, JPEG, ...) and black-and-white masks, through ``cv2.imdecode`` /
  ``cv2.imencode``; the size declared in a PNG's IHDR chunk, a PNM's header or a JPEG's
  start-of-frame segment is checked before decoding.
* Middlebury ``.flo`` (Baker et al., "A Database and Evaluation Methodology for Optical Flow",
  IJCV 2011): the 4 bytes ``PIEH`` (the float 202021.25), int32 width, int32 height, then
  float32 ``u, v`` interleaved row by row, all little-endian; ``|value| > 1e9`` means unknown.
* ``.pfm`` (portable float map): ``PF`` (3 channels) or ``Pf`` (1 channel), ``width height``,
  a scale whose sign gives the byte order (negative = little-endian), float32 rows bottom-up.
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import struct
import tempfile
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

__all__ = [
    "FormatError", "atomic_write", "atomic_write_bytes", "remove_stale_temporaries",
    "temporary_prefix", "existing_file", "read_file_bytes", "check_array", "decode_image",
    "encode_image", "read_image", "write_image", "read_mask", "read_flo", "write_flo",
    "flo_valid", "read_pfm", "write_pfm",
    "FLO_TAG", "FLO_UNKNOWN", "MAX_IMAGE_PIXELS", "TEMPORARY_MARK",
]

FLO_TAG = b"PIEH"
FLO_UNKNOWN = 1e9
"""A .flo component with ``|value| > FLO_UNKNOWN`` marks a pixel whose flow is unknown."""
MAX_IMAGE_PIXELS = 4096 * 4096
"""Largest image (width x height) a reader decodes. The real datasets stay far below it: KITTI
1242 x 375, Sintel 1024 x 436, Flying Chairs 512 x 384, NYU 640 x 480, Middlebury 2014 about
2964 x 2000. Larger headers are refused before any pixel is decoded (decompression bombs)."""
TEMPORARY_MARK = ".tmp-"
"""Temporary files of :func:`atomic_write`, and the download script's staging folders, are named
``.<target name>.tmp-<process id>-<random>``, so that :func:`remove_stale_temporaries` can tell
what a killed writer left from what a running one is writing."""


class FormatError(ValueError):
    """A file's content does not match its format; the message names the file and what was expected."""


# ---------------------------------------------------------------- shared plumbing
# The readers and writers here and in course_lib.datasets.formats are built from these.


def existing_file(path) -> Path:
    """``path`` as a ``Path`` once it is known to be a file, where every reader starts.

    Raises ``FileNotFoundError`` naming ``path`` when nothing is there, and :class:`FormatError`
    when a folder stands in the file's place.
    """
    path = Path(path)
    if path.is_dir():
        raise FormatError(f"{path}: is a folder, expected a file")
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    return path


def read_file_bytes(path) -> tuple[Path, bytes]:
    """``(path, content)``: the path checked by :func:`existing_file` and the file's bytes."""
    path = existing_file(path)
    return path, path.read_bytes()


@contextmanager
def atomic_write(path):
    """Open ``path`` for binary writing so that it appears whole or not at all.

    The bytes go to a temporary file ``.<name>.tmp-<pid>-<random>`` in the target's folder,
    which replaces ``path`` with ``os.replace`` (atomic on one file system) when the ``with``
    block ends without an error. On any error, Ctrl-C included, the temporary file is removed and
    the old ``path`` stays; what a killed process left is removed by the next write of the same
    ``path`` (:func:`remove_stale_temporaries`). The new file gets the usual permissions
    (``0o666`` less the umask, e.g. 0644), not ``mkstemp``'s private 0600, because a class may
    share one data root::

        with atomic_write("model.pt") as file:
            torch.save(state, file)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path.parent, path.name)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=temporary_prefix(path.name))
    try:
        with os.fdopen(handle, "wb") as file:
            yield file
        os.chmod(temporary, 0o666 & ~_umask())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def temporary_prefix(name: str) -> str:
    """The name prefix of this process's temporaries for the target ``name`` (TEMPORARY_MARK)."""
    return f".{name}{TEMPORARY_MARK}{os.getpid()}-"


def remove_stale_temporaries(folder, name: str | None = None) -> list[Path]:
    """Delete the temporary files and folders in ``folder`` whose writing process has ended.

    Only temporaries of the target ``name`` when given, else all of them. Those of running
    processes (this one included) are kept. Returns what was removed.
    """
    pattern = "*" if name is None else glob.escape(name)
    removed = []
    for leftover in Path(folder).glob(f".{pattern}{TEMPORARY_MARK}*"):
        pid = leftover.name.rpartition(TEMPORARY_MARK)[2].partition("-")[0]
        if pid.isdigit() and _process_running(int(pid)):
            continue
        if leftover.is_dir() and not leftover.is_symlink():
            shutil.rmtree(leftover, ignore_errors=True)
        else:
            leftover.unlink(missing_ok=True)
        removed.append(leftover)
    return removed


def _process_running(pid: int) -> bool:
    """Whether process ``pid`` exists (signal 0 checks without sending; POSIX only)."""
    if pid == os.getpid() or os.name != "posix":
        return True  # elsewhere we cannot tell, so nothing is deleted
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # e.g. PermissionError: it exists but belongs to someone else
        return True
    return True


def _umask() -> int:
    """The process's file-creation mask (reading it means setting it, so set it straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` through :func:`atomic_write`."""
    with atomic_write(path) as file:
        file.write(data)


def check_array(name: str, array, ndim: int, channels: int | None = None) -> np.ndarray:
    """``array`` as a non-empty real-valued array of ``ndim`` dimensions (and ``channels``).

    What every writer checks first; a ``ValueError`` names ``name`` and the expected layout,
    ``(H, W)`` or ``(H, W, channels)``.
    """
    layout = "(H, W)" if ndim == 2 else f"(H, W, {channels})"
    try:
        array = np.asarray(array)
    except (TypeError, ValueError) as error:  # e.g. ragged nested lists
        raise ValueError(f"{name} must be a numeric array {layout}, got {error}") from None
    if array.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be a real-valued array {layout} (bool, int or float), "
                         f"got dtype {array.dtype}")
    ok = array.ndim == ndim and (channels is None or array.shape[-1] == channels)
    if not ok or array.size == 0:
        raise ValueError(f"{name} must be a non-empty array {layout}, got shape {array.shape}")
    return array


def _declared_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG, PNM (PPM / PGM) or JPEG header; None for other formats.

    PNG: the IHDR chunk right after the 8-byte signature; PNM: the two numbers after the magic
    (comments allowed); JPEG: the first start-of-frame segment (markers C0-CF but C4, C8, CC).
    """
    if data.startswith(b"\x89PNG\r\n\x1a\n") and data[12:16] == b"IHDR" and len(data) >= 24:
        return struct.unpack(">II", data[16:24])
    pnm = _PNM_HEADER.match(data[:1024])
    if pnm:
        return int(pnm.group(1)), int(pnm.group(2))
    if data.startswith(b"\xff\xd8"):
        return _jpeg_size(data)
    return None


_PNM_HEADER = re.compile(rb"P[1-6](?:\s|#[^\n]*\n)+(\d+)(?:\s|#[^\n]*\n)+(\d+)")


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    offset = 2
    while offset + 9 <= len(data) and data[offset] == 0xFF:
        marker = data[offset + 1]
        if marker == 0xFF:  # fill byte
            offset += 1
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            height, width = struct.unpack_from(">HH", data, offset + 5)
            return width, height
        offset += 2 + struct.unpack_from(">H", data, offset + 2)[0]
    return None


def decode_image(path, flags: int, what: str) -> tuple[Path, np.ndarray]:
    """``(path, image)``: the file decoded by ``cv2.imdecode`` with ``flags``, in OpenCV's order.

    ``flags`` is e.g. ``cv2.IMREAD_COLOR`` (8-bit BGR) or ``cv2.IMREAD_UNCHANGED`` (the stored
    bit depth and channels); ``what`` names the expected content in the error messages. Raises
    :class:`FormatError` when the file is empty, broken, or its header declares more than
    :data:`MAX_IMAGE_PIXELS` (checked before decoding).
    """
    path, data = read_file_bytes(path)
    if not data:
        raise FormatError(f"{path}: empty file, expected {what}")
    size = _declared_size(data)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise FormatError(f"{path}: the header declares {size[0]} x {size[1]} pixels, more than "
                          f"io.MAX_IMAGE_PIXELS = {MAX_IMAGE_PIXELS} (no real dataset of the "
                          f"course comes close); expected {what}")
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as error:  # e.g. OpenCV's own limit of 2^30 pixels for other formats
        raise FormatError(f"{path}: OpenCV refuses it ({error.err}); expected {what}") from None
    if image is None:
        raise FormatError(f"{path}: not a readable image (truncated or corrupt), expected {what}")
    return path, image


def encode_image(path, image: np.ndarray, suffixes: tuple[str, ...] | None = None) -> bytes:
    """The bytes of ``image`` (OpenCV's channel order) in the format of ``path``'s suffix.

    No suffix means PNG. ``suffixes`` (e.g. ``(".png",)`` for 16-bit maps) restricts the
    formats; a ``ValueError`` names ``path`` when the suffix is not allowed or OpenCV cannot
    write this dtype in that format.
    """
    suffix = Path(path).suffix.lower()
    if suffixes is not None and suffix not in suffixes:
        raise ValueError(f"{path}: this format must be written as {' or '.join(suffixes)} "
                         f"(lossless 16-bit), got the suffix {suffix or 'none'!r}")
    try:
        ok, buffer = cv2.imencode(suffix or ".png", image)
    except cv2.error:
        ok = False
    if not ok:
        raise ValueError(f"{path}: OpenCV cannot write a {image.dtype} image as {suffix!r}; "
                         f"use .png (or .ppm, .jpg, ...)")
    return buffer.tobytes()


# ---------------------------------------------------------------- images and masks


def read_image(path) -> np.ndarray:
    """An 8-bit colour image (PNG, PPM, JPEG, ...) as ``uint8 (H, W, 3)`` RGB."""
    _, bgr = decode_image(path, cv2.IMREAD_COLOR, "an 8-bit colour image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def write_image(path, image) -> None:
    """Write ``uint8 (H, W, 3)`` RGB; the format follows the suffix (``.png``, ``.ppm``, ...)."""
    image = check_array("image", image, ndim=3, channels=3)
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8 RGB, got dtype {image.dtype}")
    atomic_write_bytes(path, encode_image(path, cv2.cvtColor(image, cv2.COLOR_RGB2BGR)))


def read_mask(path) -> np.ndarray:
    """A black-and-white mask image (e.g. Sintel's ``invalid``, ``occlusions``) as bool ``(H, W)``.

    A pixel is True where its grey value exceeds half the range (Sintel stores 0 and 255).
    """
    _, grey = decode_image(path, cv2.IMREAD_GRAYSCALE, "a mask image")
    return grey > 127


# ---------------------------------------------------------------- Middlebury .flo


def read_flo(path) -> np.ndarray:
    """Read a Middlebury ``.flo`` file as ``float32 (H, W, 2)`` in pixels.

    Unknown pixels keep their huge marker values; :func:`flo_valid` tells them apart.
    """
    path, data = read_file_bytes(path)
    if data[:4] != FLO_TAG:
        raise FormatError(f"{path}: expected a .flo file starting with the tag b'PIEH', "
                          f"got {data[:4]!r}")
    if len(data) < 12:
        raise FormatError(f"{path}: .flo header needs 12 bytes, the file has {len(data)}")
    width, height = (int(value) for value in np.frombuffer(data, "<i4", count=2, offset=4))
    if width <= 0 or height <= 0:
        raise FormatError(f"{path}: .flo width and height must be positive, got {width} x {height}")
    expected = 12 + 8 * width * height
    if len(data) != expected:
        raise FormatError(f"{path}: a {width} x {height} .flo file has {expected} bytes, "
                          f"this one has {len(data)} (truncated or not a .flo file)")
    flow = np.frombuffer(data, "<f4", offset=12).reshape(height, width, 2)
    return flow.astype(np.float32)


def flo_valid(flow: np.ndarray) -> np.ndarray:
    """Bool ``(H, W)``: True where both components are finite and ``|u|, |v| <= 1e9``."""
    return np.all(np.isfinite(flow) & (np.abs(flow) <= FLO_UNKNOWN), axis=-1)


def write_flo(path, flow) -> None:
    """Write ``flow (H, W, 2)`` (pixels) as a Middlebury ``.flo`` file."""
    flow = check_array("flow", flow, ndim=3, channels=2)
    height, width = flow.shape[:2]
    header = FLO_TAG + np.array([width, height], "<i4").tobytes()
    atomic_write_bytes(path, header + np.ascontiguousarray(flow, "<f4").tobytes())


# ---------------------------------------------------------------- PFM

_PFM_HEADER = re.compile(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s")


def read_pfm(path) -> np.ndarray:
    """Read a ``.pfm`` file as ``float32 (H, W)`` (``Pf``) or ``(H, W, 3)`` (``PF``), top row first.

    The magnitude of the scale is returned untouched (it is 1 in every dataset we use).
    """
    path, data = read_file_bytes(path)
    header = _PFM_HEADER.match(data[:256])
    if header is None:
        raise FormatError(f"{path}: expected a PFM header 'PF' or 'Pf', 'width height', 'scale'; "
                          f"got {data[:24]!r}")
    tag, width, height, scale = header.groups()
    width, height, scale = int(width), int(height), float(scale)
    if width == 0 or height == 0 or scale == 0.0:
        raise FormatError(f"{path}: PFM needs positive width/height and a non-zero scale, "
                          f"got {width} x {height}, scale {scale}")
    channels = 3 if tag == b"PF" else 1
    expected = 4 * width * height * channels
    payload = len(data) - header.end()
    if payload != expected:
        raise FormatError(f"{path}: a {width} x {height} x {channels} PFM holds {expected} bytes "
                          f"of floats, this one has {payload}")
    order = "<" if scale < 0 else ">"
    rows = np.frombuffer(data, f"{order}f4", offset=header.end()).reshape(height, width, channels)
    image = rows[::-1].astype(np.float32)  # stored bottom row first
    return image[..., 0] if channels == 1 else image


def write_pfm(path, array) -> None:
    """Write ``float32 (H, W)`` or ``(H, W, 3)`` as a little-endian PFM (scale -1)."""
    array = np.asarray(array)
    if array.ndim == 3:
        array = check_array("PFM data", array, ndim=3, channels=3)
    else:
        array = check_array("PFM data", array, ndim=2)
    tag = b"PF" if array.ndim == 3 else b"Pf"
    height, width = array.shape[:2]
    header = tag + f"\n{width} {height}\n-1\n".encode("ascii")
    atomic_write_bytes(path, header + np.ascontiguousarray(array[::-1], "<f4").tobytes())
