"""The width and height that an image file's header declares, read without decoding a pixel.

:func:`course_lib.io.decode_image` refuses an image whose header declares more than
``io.MAX_IMAGE_PIXELS`` before OpenCV allocates it, for every format it decodes
(:data:`IMAGE_FORMATS`): a few hundred bytes of BMP, PAM, TIFF, GIF or JPEG could otherwise make
OpenCV ask for gigabytes. Each reader takes a file's bytes and returns the ``(width, height)``
its header declares, or ``None`` when the header is cut short or damaged; where a file may
declare several sizes (frames, tiles, chunks), the largest counts. :func:`declared_size` picks
the reader by the file's signature.
"""

from __future__ import annotations

import re
import struct

__all__ = ["IMAGE_FORMATS", "declared_size"]


def _largest(sizes) -> tuple[int, int] | None:
    """The ``(width, height)`` of most pixels among ``sizes``; None when there is none."""
    return max(sizes, key=lambda size: size[0] * size[1], default=None)


def _png_size(data: bytes) -> tuple[int, int] | None:
    """PNG: width and height, big-endian uint32, in the IHDR chunk right after the signature."""
    if data[12:16] != b"IHDR" or len(data) < 24:
        return None
    return struct.unpack_from(">II", data, 16)


_JPEG_MARKER = re.compile(rb"\xff+([^\x00\xff])")
"""A JPEG marker: 0xFF (repeated as fill) and a code byte that is neither 0x00 (``FF 00`` is an
escaped 0xFF inside compressed data) nor 0xFF."""
_JPEG_WITHOUT_LENGTH = {0x01, *range(0xD0, 0xD9)}
"""Markers that carry no segment: TEM, RST0-RST7 (restart) and SOI (start of image)."""
_JPEG_FRAMES = set(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
"""Start-of-frame markers SOF0-SOF15 (0xC4, 0xC8 and 0xCC are DHT, JPG and DAC)."""
_JPEG_END = 0xD9


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """JPEG: the largest size among all start-of-frame segments (SOFn: a big-endian uint16
    length, the precision byte, then height and width as big-endian uint16).

    Segments are walked by their length fields from the SOI marker to the EOI marker. Where
    other bytes stand before a marker (the compressed data after a start of scan, or junk, which
    libjpeg skips with a warning) the walk goes on at the next marker, as libjpeg does, so that a
    junk byte cannot hide a frame header. A length below 2 counts as 2, as in libjpeg.
    """
    sizes, offset = [], 2
    while (marker := _JPEG_MARKER.search(data, offset)) is not None:
        code, offset = marker.group(1)[0], marker.end()
        if code == _JPEG_END:
            break
        if code in _JPEG_WITHOUT_LENGTH:
            continue
        if offset + 2 > len(data):
            break
        if code in _JPEG_FRAMES and offset + 7 <= len(data):
            height, width = struct.unpack_from(">HH", data, offset + 3)
            sizes.append((width, height))
        offset += max(struct.unpack_from(">H", data, offset)[0], 2)
    return _largest(sizes)


def _bmp_size(data: bytes) -> tuple[int, int] | None:
    """BMP: the info header's own size (uint32 at byte 14) tells its layout. 12 bytes (OS/2's
    BITMAPCOREHEADER) hold width and height as uint16 at bytes 18 and 20; the longer ones
    (BITMAPINFOHEADER and its successors) as int32 at 18 and 22, a negative height meaning
    rows stored top-down. All little-endian."""
    if len(data) < 26:
        return None
    if struct.unpack_from("<I", data, 14)[0] == 12:
        return struct.unpack_from("<HH", data, 18)
    width, height = struct.unpack_from("<ii", data, 18)
    return abs(width), abs(height)


_PNM_SPACE = rb"(?:\s|#[^\n\r]*[\n\r])+"
_PNM_HEADER = re.compile(rb"P[1-6Ff]" + _PNM_SPACE + rb"(\d{1,20})" + _PNM_SPACE + rb"(\d{1,20})")
"""The magic, then width and height in ASCII decimal, with whitespace and ``#`` comments around
them (a comment ends at ``\\n`` or ``\\r``, as OpenCV reads it)."""


def _pnm_size(data: bytes) -> tuple[int, int] | None:
    """PBM, PGM, PPM (P1-P6) and PFM (Pf, PF): the two numbers after the magic."""
    header = _PNM_HEADER.match(data)
    return None if header is None else (int(header.group(1)), int(header.group(2)))


_HEADER_LINE = re.compile(rb"[^\r\n]+")
"""One line of a text header, ended by ``\\n`` or ``\\r``."""
_DECIMAL_SIZE = re.compile(rb"\d{1,20}")
"""A width or height in ASCII decimal (at most 20 digits, which Python's ``int`` always takes)."""


def _pam_size(data: bytes) -> tuple[int, int] | None:
    """PAM (P7): the values of the header lines ``WIDTH w`` and ``HEIGHT h``, among the lines
    (``#`` starts a comment line, in any order) that come before the line ``ENDHDR``."""
    fields = {}
    for line in _HEADER_LINE.finditer(data, 3):
        words = line.group().split()
        if not words or words[0].startswith(b"#"):
            continue
        if words[0] == b"ENDHDR":
            break
        fields[words[0]] = words[1] if len(words) == 2 else b""
    else:
        return None
    width, height = fields.get(b"WIDTH", b""), fields.get(b"HEIGHT", b"")
    if not (_DECIMAL_SIZE.fullmatch(width) and _DECIMAL_SIZE.fullmatch(height)):
        return None
    return int(width), int(height)


_TIFF_INTEGERS = {1: "B", 3: "H", 4: "I", 6: "b", 8: "h", 9: "i"}
"""The integer types of a TIFF field (BYTE, SHORT, LONG, SBYTE, SSHORT, SLONG) as struct codes."""
_TIFF_SIZE_TAGS = (256, 257, 322, 323)
"""ImageWidth, ImageLength, TileWidth, TileLength."""


def _tiff_size(data: bytes) -> tuple[int, int] | None:
    """TIFF: ImageWidth (tag 256) and ImageLength (257) of the first image file directory, the
    page that OpenCV decodes, or TileWidth (322) and TileLength (323) where one tile is larger
    (OpenCV allocates a whole tile).

    Bytes 0-1 give the byte order (``II`` little-endian, ``MM`` big-endian) and bytes 4-7 the
    directory's offset; the directory is a uint16 count of 12-byte entries ``tag, type, count,
    value``, where a value of up to 4 bytes sits in the entry itself.
    """
    order = "<" if data[:2] == b"II" else ">"
    if len(data) < 8:
        return None
    start = struct.unpack_from(order + "I", data, 4)[0]
    if start + 2 > len(data):
        return None
    end = start + 2 + 12 * struct.unpack_from(order + "H", data, start)[0]
    if end > len(data):
        return None
    values = {}
    for tag, kind, _, value in struct.iter_unpack(order + "HHI4s", data[start + 2:end]):
        if tag in _TIFF_SIZE_TAGS:
            if kind not in _TIFF_INTEGERS:
                return None
            number = abs(struct.unpack_from(order + _TIFF_INTEGERS[kind], value)[0])
            values[tag] = max(values.get(tag, 0), number)  # libtiff may keep either duplicate
    if 256 not in values or 257 not in values:
        return None
    return _largest([(values[256], values[257]), (values.get(322, 0), values.get(323, 0))])


def _gif_colour_table(flags: int) -> int:
    """The bytes of the colour table that GIF ``flags`` announce: bit 7 set, ``3 * 2^(n + 1)``
    for ``n`` in bits 0-2."""
    return 3 << ((flags & 7) + 1) if flags & 0x80 else 0


def _gif_skip_sub_blocks(data: bytes, offset: int) -> int:
    """The offset after a chain of GIF sub-blocks (a length byte, that many bytes; 0 ends it)."""
    while offset < len(data) and data[offset]:
        offset += 1 + data[offset]
    return offset + 1


def _gif_size(data: bytes) -> tuple[int, int] | None:
    """GIF: the logical screen (width and height, uint16 at bytes 6 and 8), widened to every
    image descriptor's ``left + width`` and ``top + height`` (block 0x2C: left, top, width,
    height as uint16, then flags). All little-endian.

    The blocks are walked to the trailer 0x3B: colour tables skipped by the size their flags
    give, extensions (0x21) and image data by their sub-blocks.
    """
    if len(data) < 13:
        return None
    width, height, flags = struct.unpack_from("<HHB", data, 6)
    offset = 13 + _gif_colour_table(flags)
    while offset < len(data) and data[offset] != 0x3B:
        if data[offset] == 0x21:
            offset = _gif_skip_sub_blocks(data, offset + 2)
        elif data[offset] == 0x2C and offset + 10 <= len(data):
            left, top, frame_width, frame_height, flags = struct.unpack_from(
                "<HHHHB", data, offset + 1)
            width, height = max(width, left + frame_width), max(height, top + frame_height)
            offset = _gif_skip_sub_blocks(data, offset + 11 + _gif_colour_table(flags))
        else:
            return None
    return width, height


def _webp_chunk_size(kind: bytes, payload: bytes) -> tuple[int, int] | None:
    """The size one WebP chunk declares: ``VP8X`` the canvas (width - 1 and height - 1 as
    24-bit at payload bytes 4 and 7), ``VP8 `` a lossy frame (14-bit width and height at
    payload bytes 6 and 8, after the frame tag and start code), ``VP8L`` a lossless one (14-bit
    width - 1 and height - 1 packed after the signature byte). All little-endian."""
    if kind == b"VP8X" and len(payload) >= 10:
        return (int.from_bytes(payload[4:7], "little") + 1,
                int.from_bytes(payload[7:10], "little") + 1)
    if kind == b"VP8 " and len(payload) >= 10:
        width, height = struct.unpack_from("<HH", payload, 6)
        return width & 0x3FFF, height & 0x3FFF
    if kind == b"VP8L" and len(payload) >= 5:
        bits = struct.unpack_from("<I", payload, 1)[0]
        return (bits & 0x3FFF) + 1, (bits >> 14 & 0x3FFF) + 1
    return None


def _webp_size(data: bytes) -> tuple[int, int] | None:
    """WebP: the largest size among its chunks ``VP8X``, ``VP8 `` and ``VP8L``.

    After the 12-byte ``RIFF size WEBP`` header come chunks: a fourcc, a little-endian uint32
    length, the payload, padded to an even length. Animation frames must lie inside the
    ``VP8X`` canvas, which libwebp checks.
    """
    sizes, offset = [], 12
    while offset + 8 <= len(data):
        kind, length = data[offset:offset + 4], struct.unpack_from("<I", data, offset + 4)[0]
        size = _webp_chunk_size(kind, data[offset + 8:offset + 18])
        if size is not None:
            sizes.append(size)
        offset += 8 + length + (length & 1)
    return _largest(sizes)


_IMAGE_HEADERS = (
    ("PNG", re.compile(rb"\x89PNG\r\n\x1a\n"), _png_size),
    ("JPEG", re.compile(rb"\xff\xd8"), _jpeg_size),
    ("BMP", re.compile(rb"BM"), _bmp_size),
    ("PBM/PGM/PPM/PFM", re.compile(rb"P[1-6Ff]\s"), _pnm_size),
    ("PAM", re.compile(rb"P7\s"), _pam_size),
    ("TIFF", re.compile(rb"II\*\x00|MM\x00\*"), _tiff_size),
    ("GIF", re.compile(rb"GIF8[79]a"), _gif_size),
    ("WebP", re.compile(rb"RIFF.{4}WEBP", re.DOTALL), _webp_size),
)
"""Each format that :func:`course_lib.io.decode_image` accepts: its name, the signature its
files start with (as OpenCV recognises them) and the function that reads the size its header
declares."""
IMAGE_FORMATS = tuple(name for name, _, _ in _IMAGE_HEADERS)
"""The image formats that the readers decode: those whose declared size is read here."""


def declared_size(data: bytes) -> tuple[str, tuple[int, int] | None] | None:
    """``(format, (width, height))`` that the header of the image file ``data`` declares;
    ``(format, None)`` when the header of a known format is damaged, ``None`` when the format
    is none of :data:`IMAGE_FORMATS`."""
    for name, signature, read_size in _IMAGE_HEADERS:
        if signature.match(data):
            return name, read_size(data)
    return None
