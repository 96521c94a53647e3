"""Generic file formats and the plumbing of every reader and writer: numpy in, numpy out.

Every function speaks the file's natural layout (the README's "Conventions"): images ``uint8
(H, W, 3)`` RGB, flow ``float32 (H, W, 2)`` (channel 0 = u to the right, channel 1 = v down,
pixels), disparity ``float32 (H, W)``, masks ``bool (H, W)``. OpenCV reads and writes BGR; the
conversion to RGB happens here, once.

Readers raise ``FileNotFoundError`` naming the path when a file is missing, and
:class:`FormatError` (naming the file and what was expected) for anything else: a folder, a FIFO
or a device in its place, damaged or foreign content, or a header that declares an image larger
than any real dataset holds (:data:`MAX_IMAGE_PIXELS`; checked before decoding or reading the
pixels, so a 1.5 MB PNG that claims 16000 x 16000 pixels costs nothing). Writers check their
arrays (real numbers, the documented shape) and are atomic (:func:`atomic_write`), so a crash
never leaves a half-written file under the real name, and the next write cleans up what a killed
one left. The datasets' own formats (KITTI, NYU Depth v2, ...) are read with the same plumbing in
:mod:`course_lib.datasets.formats`.

Formats and their sources:

* 8-bit images (PNG, PPM, JPEG, ...) and black-and-white masks, through ``cv2.imdecode`` /
  ``cv2.imencode``. Only the formats whose header this module reads (:data:`IMAGE_FORMATS`:
  PNG, JPEG, BMP, PBM / PGM / PPM / PFM, PAM, TIFF, GIF, WebP) are decoded, and only once the
  size their header declares is within :data:`MAX_IMAGE_PIXELS`; OpenCV would decode the others
  (JPEG 2000, AVIF, HDR, Sun raster, ...) blind.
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

from course_lib.image_headers import IMAGE_FORMATS, declared_size

__all__ = [
    "FormatError", "atomic_write", "atomic_write_bytes", "remove_stale_temporaries",
    "temporary_prefix", "existing_file", "read_file_bytes", "check_array", "decode_image",
    "encode_image", "read_image", "write_image", "read_mask", "read_flo", "write_flo",
    "flo_valid", "read_pfm", "write_pfm", "check_image_size",
    "FLO_TAG", "FLO_UNKNOWN", "IMAGE_FORMATS", "MAX_IMAGE_PIXELS", "TEMPORARY_MARK",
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
    """``path`` as a ``Path`` once it is known to be a regular file, where every reader starts.

    Raises ``FileNotFoundError`` naming ``path`` when nothing is there, and :class:`FormatError`
    when a folder, a FIFO (named pipe), a device or a socket stands in the file's place (reading
    a FIFO would wait for a writer forever).
    """
    path = Path(path)
    if path.is_dir():
        raise FormatError(f"{path}: is a folder, expected a file")
    if not path.exists():
        raise FileNotFoundError(f"no such file: {path}")
    if not path.is_file():
        raise FormatError(f"{path}: not a regular file (a FIFO, device or socket), expected a file")
    return path


def read_file_bytes(path, max_bytes: int | None = None) -> tuple[Path, bytes]:
    """``(path, content)``: the path checked by :func:`existing_file` and the file's bytes.

    A file larger than ``max_bytes`` (its size from ``os.stat``, before reading) raises
    :class:`FormatError`.
    """
    path = existing_file(path)
    size = path.stat().st_size
    if max_bytes is not None and size > max_bytes:
        raise FormatError(f"{path}: the file has {size} bytes, more than the {max_bytes} bytes "
                          f"expected at most for this format (a wrong file?)")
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
        tail = leftover.name.rpartition(TEMPORARY_MARK)[2]
        written = re.fullmatch(r"([0-9]+)-[a-z0-9_]+", tail)  # pid, then mkstemp's random part
        if written is None or _process_running(int(written[1])):
            continue  # not a temporary (e.g. a user's .notes.tmp-backup), or still being written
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


def check_image_size(path, width: int, height: int, what: str) -> None:
    """Raise :class:`FormatError` when ``width x height`` exceeds :data:`MAX_IMAGE_PIXELS`.

    Every reader calls it with the size a file's header declares, before it decodes or reads the
    pixels; the message names ``path``, the declared size, the limit and ``what`` was expected.
    """
    if width * height > MAX_IMAGE_PIXELS:
        raise FormatError(f"{path}: the header declares {width} x {height} pixels, more than "
                          f"io.MAX_IMAGE_PIXELS = {MAX_IMAGE_PIXELS} (no real dataset of the "
                          f"course comes close); expected {what}")


def _declared_size(path: Path, data: bytes, what: str) -> tuple[int, int]:
    """``(width, height)`` that the header of the image file ``data`` declares, by its format
    (:func:`course_lib.image_headers.declared_size`).

    Raises :class:`FormatError` naming ``path`` when the format is none of
    :data:`IMAGE_FORMATS` (OpenCV would decode it without a size check), or when its header is
    too damaged to tell the size.
    """
    found = declared_size(data)
    if found is None:
        raise FormatError(f"{path}: not an image in a format whose size can be checked before "
                          f"decoding (the file starts with {data[:8]!r}); the accepted formats "
                          f"are {', '.join(IMAGE_FORMATS)}; expected {what}")
    name, size = found
    if size is None:
        raise FormatError(f"{path}: a {name} file whose header is cut short or damaged (its "
                          f"width and height cannot be read); expected {what}")
    return size


def decode_image(path, flags: int, what: str) -> tuple[Path, np.ndarray]:
    """``(path, image)``: the file decoded by ``cv2.imdecode`` with ``flags``, in OpenCV's order.

    ``flags`` is e.g. ``cv2.IMREAD_COLOR`` (8-bit BGR) or ``cv2.IMREAD_UNCHANGED`` (the stored
    bit depth and channels); ``what`` names the expected content in the error messages. Raises
    :class:`FormatError` when the file is empty, broken, in none of :data:`IMAGE_FORMATS`, or
    its header declares more than :data:`MAX_IMAGE_PIXELS` (both checked before decoding).
    """
    path, data = read_file_bytes(path)
    if not data:
        raise FormatError(f"{path}: empty file, expected {what}")
    width, height = _declared_size(path, data, what)
    check_image_size(path, width, height, what)
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as error:  # e.g. a decoder's own check of the header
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
                         f"(lossless), got the suffix {suffix or 'none'!r}")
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

    Unknown pixels keep their huge marker values; :func:`flo_valid` tells them apart. The
    12-byte header is checked (:func:`_flo_size`) before the flow is read.
    """
    path = existing_file(path)
    with path.open("rb") as file:
        width, height = _flo_size(path, file.read(12), os.fstat(file.fileno()).st_size)
        payload = file.read(8 * width * height)
    return np.frombuffer(payload, "<f4").reshape(height, width, 2).astype(np.float32)


def _flo_size(path: Path, header: bytes, file_size: int) -> tuple[int, int]:
    """``(width, height)`` from a .flo ``header`` (the tag ``PIEH``, then int32 width and height)
    once they are positive, within :data:`MAX_IMAGE_PIXELS` and match ``file_size``, which must
    be ``12 + 8 * width * height`` bytes; else :class:`FormatError` naming ``path``."""
    if header[:4] != FLO_TAG:
        raise FormatError(f"{path}: expected a .flo file starting with the tag b'PIEH', "
                          f"got {header[:4]!r}")
    if len(header) < 12:
        raise FormatError(f"{path}: .flo header needs 12 bytes, the file has {len(header)}")
    width, height = struct.unpack_from("<ii", header, 4)
    if width <= 0 or height <= 0:
        raise FormatError(f"{path}: .flo width and height must be positive, got {width} x {height}")
    check_image_size(path, width, height, "a .flo file")
    expected = 12 + 8 * width * height
    if file_size != expected:
        raise FormatError(f"{path}: a {width} x {height} .flo file has {expected} bytes, "
                          f"this one has {file_size} (truncated or not a .flo file)")
    return width, height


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

    The magnitude of the scale is returned untouched (it is 1 in every dataset we use). The
    header is checked (the size within :data:`MAX_IMAGE_PIXELS`, the file's length) before the
    floats are read.
    """
    path = existing_file(path)
    with path.open("rb") as file:
        start = file.read(256)
        header = _PFM_HEADER.match(start)
        if header is None:
            raise FormatError(f"{path}: expected a PFM header 'PF' or 'Pf', 'width height', "
                              f"'scale'; got {start[:24]!r}")
        tag, width, height, scale = header.groups()
        width, height, scale = int(width), int(height), float(scale)
        if width == 0 or height == 0 or scale == 0.0:
            raise FormatError(f"{path}: PFM needs positive width/height and a non-zero scale, "
                              f"got {width} x {height}, scale {scale}")
        check_image_size(path, width, height, "a .pfm file")
        channels = 3 if tag == b"PF" else 1
        expected = 4 * width * height * channels
        payload = os.fstat(file.fileno()).st_size - header.end()
        if payload != expected:
            raise FormatError(f"{path}: a {width} x {height} x {channels} PFM holds {expected} "
                              f"bytes of floats, this one has {payload}")
        file.seek(header.end())
        floats = file.read()
    order = "<" if scale < 0 else ">"
    rows = np.frombuffer(floats, f"{order}f4").reshape(height, width, channels)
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
