"""Image headers read without decoding: PNG IHDR, PGM/PPM (PNM) header, TIFF first IFD.

A frame is decoded (by OpenCV) only after its header has said what it holds: the size, the
channels and the sample type, so that a 389 KB PNG claiming 20000x20000 pixels is refused
before 3.7 GB are allocated. The decoded array is checked against the header afterwards.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

MAX_IMAGE_PIXELS = 50_000_000
"""Largest image (width x height) any reader here decodes: 50 megapixels."""

MAX_IMAGE_BYTES = 256 * 1024 * 1024
"""Largest image file read: 256 MiB (a 50-megapixel float32 TIFF is 200 MB)."""

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}  # palette images decode as colour
_TIFF_MAX_ENTRIES = 4096


@dataclass(frozen=True)
class ImageHeader:
    """What an image file's header says.

    Attributes
    ----------
    format : str
        ``"PNG"``, ``"PGM"``, ``"PPM"``, ``"PBM"`` or ``"TIFF"``.
    width, height : int
        Size in pixels.
    channels : int
        Samples per pixel (1 for grey).
    bits : int
        Bits per sample in the file.
    kind : str
        ``"uint"``, ``"int"`` or ``"float"`` samples.
    maxval : int or None
        The PGM/PPM header's largest code (None for other formats).
    """

    format: str
    width: int
    height: int
    channels: int
    bits: int
    kind: str = "uint"
    maxval: int | None = None

    @property
    def dtype(self) -> np.dtype | None:
        """The array type OpenCV decodes a grey image of this header to (None: not one
        that frame readers accept)."""
        table = {("uint", 8): np.uint8, ("uint", 16): np.uint16}
        if self.format == "TIFF":
            table.update({("float", 32): np.float32, ("float", 64): np.float64})
        found = table.get((self.kind, self.bits))
        return None if found is None else np.dtype(found)

    def describe(self) -> str:
        """E.g. ``"640x480 16-bit grey PNG"``."""
        colour = "grey" if self.channels == 1 else f"{self.channels}-channel"
        kind = {"uint": "", "int": " signed", "float": " float"}[self.kind]
        return f"{self.width}x{self.height} {self.bits}-bit{kind} {colour} {self.format}"


def read_header(read, size: int, name) -> ImageHeader:
    """Parse the header of an image file without reading its pixels.

    Parameters
    ----------
    read : callable
        ``read(offset, length) -> bytes``: at most ``length`` bytes of the file from
        ``offset`` (fewer at its end). A TIFF's directory may sit anywhere in the file.
    size : int
        The file's size in bytes.
    name : str or Path
        The file, for messages.

    Raises
    ------
    ValueError
        Not a PNG, PNM or TIFF file, or a header that is truncated or inconsistent.
    """
    if size == 0:
        raise ValueError(f"image {name} is empty (0 bytes)")

    def bounded(offset, length):  # never past the end, whatever offset a header names
        if offset < 0 or offset >= size:
            return b""
        return read(offset, min(length, size - offset))

    data = bounded(0, 4096)
    if data.startswith(_PNG_MAGIC):
        return _png(data, name)
    if len(data) >= 2 and data[:1] == b"P" and data[1:2] in b"123456":
        return _pnm(data, size, name)
    if data[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return _tiff(bounded, name)
    raise ValueError(
        f"image {name} is unreadable: not a PNG, PGM or TIFF file (it starts with {data[:8]!r})"
    )


def _png(data: bytes, name) -> ImageHeader:
    chunk = data[8:33]
    if len(chunk) < 25:
        raise ValueError(f"image {name}: PNG truncated inside its header ({len(data)} bytes)")
    length, ctype = struct.unpack(">I4s", chunk[:8])
    if ctype != b"IHDR" or length != 13:
        raise ValueError(f"image {name}: PNG's first chunk must be IHDR; got {ctype!r}")
    width, height, depth, colour, comp, filt, interlace = struct.unpack(">IIBBBBB", chunk[8:21])
    if zlib.crc32(chunk[4:21]) != struct.unpack(">I", chunk[21:25])[0]:
        raise ValueError(f"image {name}: PNG header is corrupt (IHDR checksum mismatch)")
    if colour not in _PNG_DEPTHS or depth not in _PNG_DEPTHS[colour]:
        raise ValueError(
            f"image {name}: PNG colour type {colour} with bit depth {depth} is invalid"
        )
    if comp != 0 or filt != 0 or interlace not in (0, 1):
        raise ValueError(f"image {name}: PNG header names an unknown compression or filter")
    _check_size(width, height, name, "PNG")
    return ImageHeader("PNG", width, height, _PNG_CHANNELS[colour], depth)


def _pnm(data: bytes, size: int, name) -> ImageHeader:
    kind = data[1:2]
    n_values = 2 if kind in b"14" else 3
    values, pos = [], 2
    head = data[:4096]
    while len(values) < n_values:
        if pos >= len(head):
            raise ValueError(f"image {name}: PNM header truncated or longer than 4096 bytes")
        c = head[pos : pos + 1]
        if c in b" \t\r\n\x0b\x0c":
            pos += 1
        elif c == b"#":
            end = head.find(b"\n", pos)
            if end < 0:
                raise ValueError(f"image {name}: PNM header truncated inside a comment")
            pos = end + 1
        elif c.isdigit():
            start = pos
            while pos < len(head) and head[pos : pos + 1].isdigit():
                pos += 1
            if pos - start > 10:
                raise ValueError(f"image {name}: PNM header holds a number of {pos - start} digits")
            values.append(int(head[start:pos]))
        else:
            raise ValueError(f"image {name}: PNM header holds {c!r} where a number is expected")
    width, height = values[0], values[1]
    maxval = values[2] if n_values == 3 else 1
    if not 1 <= maxval <= 65535:
        raise ValueError(f"image {name}: PNM maximum value must be 1 to 65535; got {maxval}")
    _check_size(width, height, name, "PNM")
    channels = 3 if kind in b"36" else 1
    fmt = {b"1": "PBM", b"4": "PBM", b"2": "PGM", b"5": "PGM", b"3": "PPM", b"6": "PPM"}[kind]
    bits = 1 if fmt == "PBM" else (8 if maxval < 256 else 16)
    if kind in b"56":  # binary samples: the file must hold them all
        if pos >= len(head) or head[pos : pos + 1] not in b" \t\r\n\x0b\x0c":
            raise ValueError(f"image {name}: PNM header must end with one whitespace byte")
        needed = width * height * channels * (bits // 8)
        held = size - (pos + 1)
        if held < needed:
            raise ValueError(
                f"image {name}: truncated: its header says {width}x{height} pixels "
                f"({needed} bytes of samples); the file holds {max(held, 0)}"
            )
    return ImageHeader(fmt, width, height, channels, bits, "uint", maxval)


def _tiff(read, name) -> ImageHeader:
    data = read(0, 16)
    bo = "<" if data[:2] == b"II" else ">"
    big = data[2:4] in (b"+\x00", b"\x00+")

    def unpack(fmt, offset):
        n = struct.calcsize(bo + fmt)
        got = read(offset, n)
        if len(got) < n:
            raise ValueError(f"image {name}: TIFF truncated (no {n} bytes at offset {offset})")
        return struct.unpack(bo + fmt, got)

    if big:
        bytesize, zero, ifd = unpack("HHQ", 4)
        if bytesize != 8 or zero != 0:
            raise ValueError(f"image {name}: BigTIFF header is invalid")
        (count,) = unpack("Q", ifd)
        entry, first, field = 20, ifd + 8, 8
    else:
        (ifd,) = unpack("I", 4)
        (count,) = unpack("H", ifd)
        entry, first, field = 12, ifd + 2, 4
    if ifd < 8 or not 1 <= count <= _TIFF_MAX_ENTRIES:
        raise ValueError(f"image {name}: TIFF directory is invalid ({count} entries at {ifd})")
    sizes = {1: 1, 3: 2, 4: 4, 16: 8}
    codes = {1: "B", 3: "H", 4: "I", 16: "Q"}
    tags = {}
    for i in range(count):
        at = first + i * entry
        if big:
            tag, typ, n = unpack("HHQ", at)
        else:
            tag, typ, n = unpack("HHI", at)
        if tag not in (256, 257, 258, 262, 277, 278, 322, 323, 339) or typ not in sizes:
            continue
        if not 1 <= n <= 16:
            raise ValueError(f"image {name}: TIFF tag {tag} has {n} values")
        nbytes = n * sizes[typ]
        if nbytes <= field:
            offset = at + entry - field
        else:
            (offset,) = unpack("Q" if big else "I", at + entry - field)
        tags[tag] = unpack(codes[typ] * n, offset)
    if 256 not in tags or 257 not in tags:
        raise ValueError(f"image {name}: TIFF directory lacks the image width or height")
    width, height = tags[256][0], tags[257][0]
    _check_size(width, height, name, "TIFF")
    channels = tags.get(277, (1,))[0]
    bits_all = tags.get(258, (1,))
    formats = tags.get(339, (1,))
    if len(set(bits_all)) != 1 or len(set(formats)) != 1:
        raise ValueError(f"image {name}: TIFF samples of mixed types {bits_all} {formats}")
    if tags.get(262, (1,))[0] == 3:  # palette: decodes as colour
        channels = 3
    for tag, extent, label in ((322, width, "tile width"), (323, height, "tile length")):
        if tag in tags and not 1 <= tags[tag][0] <= -(-extent // 16) * 16:
            raise ValueError(
                f"image {name}: TIFF {label} {tags[tag][0]} does not fit a {width}x{height} image"
            )
    rows = tags.get(278, (height,))[0]
    if not (1 <= rows <= height or rows == 2**32 - 1):
        raise ValueError(f"image {name}: TIFF RowsPerStrip {rows} exceeds the height {height}")
    kind = {1: "uint", 2: "int", 3: "float"}.get(formats[0], "other")
    if kind == "other":
        raise ValueError(f"image {name}: TIFF sample format {formats[0]} is not supported")
    return ImageHeader("TIFF", width, height, channels, bits_all[0], kind)


def _check_size(width: int, height: int, name, fmt: str) -> None:
    if width < 1 or height < 1:
        raise ValueError(f"image {name}: {fmt} header says {width}x{height} pixels (empty image)")
    if width * height > MAX_IMAGE_PIXELS:
        raise ValueError(
            f"image {name}: {width}x{height} pixels ({width * height / 1e6:.1f} megapixels) "
            f"exceeds the limit of {MAX_IMAGE_PIXELS / 1e6:g} megapixels"
        )
