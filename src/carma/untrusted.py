"""One reading discipline for every file, message and row carma did not just write itself.

A run folder someone sent you, a scene, a bag, a rosbridge message, a Memory database: any of
them may be built to hang, exhaust memory or crash the reader. Everything carma reads from
them passes through here:

- :func:`read_untrusted`: regular files only (a FIFO or a device is refused without blocking
  on it; ``follow=False`` refuses a symlink too), at most ``max_bytes``, checked before
  reading;
- :func:`loads_json`: nesting depth bounded by a linear scan before :func:`json.loads`
  recurses, numbers finite (``NaN``, ``Infinity``, ``1e400``) and integers short;
- :func:`check_record`: a parsed object's fields against a table of types;
- :func:`printable`: text for the terminal, control characters shown, not sent.

Every failure is one :class:`~carma.errors.DatasetError` line naming the file and the entry.
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
import struct
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from carma.errors import DatasetError

#: Largest file carma reads whole (a pickle, a run's ``run.json``): 256 MiB.
MAX_FILE_BYTES = 256 * 2**20
#: Largest JSON or text file carma parses (``run.json``, journals, ``intrinsics.json``, a
#: triplet file): 64 MiB; parsed, that is well under 1 GB of Python objects.
MAX_JSON_BYTES = 64 * 2**20
#: Deepest nesting of arrays and objects in a JSON document.
MAX_JSON_DEPTH = 100
#: Longest integer literal in JSON (Python refuses over 4300 digits, slowly).
MAX_INT_DIGITS = 40


def read_untrusted(path: Path, *, max_bytes: int = MAX_FILE_BYTES, follow: bool = True) -> bytes:
    """The bytes of ``path``, a regular file of at most ``max_bytes``.

    A FIFO, socket or device is refused without blocking on it (``O_NONBLOCK``), a file
    over the cap before a byte is read; ``follow=False`` refuses a symlink (``O_NOFOLLOW``).
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | (0 if follow else getattr(os, "O_NOFOLLOW", 0))
    try:
        fd = os.open(path, flags)
    except OSError as e:
        if not follow and Path(path).is_symlink():
            raise DatasetError(f"{path}: a symlink; carma does not follow links here") from e
        raise DatasetError(f"{path}: cannot read ({e.strerror or e})") from e
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise DatasetError(f"{path}: not a regular file")
        if info.st_size > max_bytes:
            raise DatasetError(f"{path}: {info.st_size} bytes, over the limit of {max_bytes}")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(max_bytes + 1)
        if len(data) > max_bytes:  # grew while we read it
            raise DatasetError(f"{path}: over the limit of {max_bytes} bytes")
        return data
    except OSError as e:
        raise DatasetError(f"{path}: cannot read ({e.strerror or e})") from e
    finally:
        os.close(fd)


def read_text(path: Path, *, max_bytes: int = MAX_JSON_BYTES, follow: bool = True) -> str:
    """:func:`read_untrusted` decoded as UTF-8 (invalid bytes are an error naming the offset)."""
    data = read_untrusted(path, max_bytes=max_bytes, follow=follow)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise DatasetError(f"{path}: not UTF-8 text (byte {e.start})") from e


# A string (the unrolled-loop form: ~10x faster than an alternation on a 200 KB base64
# image of a rosbridge message) or a bracket; brackets inside strings do not count.
_JSON_TOKEN = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"|[\[\]{}]')


def json_depth(text: str) -> int:
    """The deepest nesting of arrays and objects in JSON ``text``; a linear scan, no recursion."""
    depth = deepest = 0
    for match in _JSON_TOKEN.finditer(text):
        token = match.group()
        if token in ("[", "{"):
            depth += 1
            deepest = max(deepest, depth)
        elif token in ("]", "}"):
            depth -= 1
    return deepest


class _NotFinite(ValueError):
    pass


def _constant(name: str) -> Any:
    raise _NotFinite(f"{name} is not a finite number")


def _float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise _NotFinite(f"{text[:40]} is not a finite number")
    return value


def _int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise _NotFinite(f"an integer of {len(text)} digits (at most {MAX_INT_DIGITS})")
    return int(text)


def loads_json(text: str | bytes, source: object, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """``json.loads`` of untrusted text: nesting bounded first, numbers finite and short;
    every failure a one-line :class:`DatasetError` naming ``source``."""
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as e:
            raise DatasetError(f"{source}: not UTF-8 text (byte {e.start})") from e
    if json_depth(text) > max_depth:
        raise DatasetError(f"{source}: JSON nested deeper than {max_depth} levels")
    try:
        return json.loads(text, parse_constant=_constant, parse_float=_float, parse_int=_int)
    except json.JSONDecodeError as e:
        raise DatasetError(f"{source}: malformed JSON (line {e.lineno}, column {e.colno}: {e.msg})") from e
    except _NotFinite as e:
        raise DatasetError(f"{source}: malformed JSON ({e})") from e
    except (RecursionError, ValueError) as e:
        raise DatasetError(f"{source}: malformed JSON ({type(e).__name__}: {str(e)[:80]})") from e


def load_json_file(path: Path, *, max_bytes: int = MAX_JSON_BYTES, follow: bool = True) -> Any:
    """A JSON file read with the whole discipline (regular, capped, depth, finite)."""
    return loads_json(read_text(path, max_bytes=max_bytes, follow=follow), path)


def json_lines(path: Path, *, max_bytes: int = MAX_JSON_BYTES, follow: bool = True) -> Iterator[tuple[int, Any]]:
    """``(line number, value)`` of a JSON-lines file; a last line without its newline (a
    write cut short by a crash) is yielded as ``(n, None)`` for the caller to judge."""
    data = read_untrusted(path, max_bytes=max_bytes, follow=follow)
    lines = data.split(b"\n")
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        torn = n == len(lines)  # no newline after it
        try:
            yield n, loads_json(line, f"{path} line {n}")
        except DatasetError:
            if not torn:
                raise
            yield n, None


def check_record(value: Any, fields: Mapping[str, tuple[type | None, ...]], required: set[str], source: str) -> dict:
    """``value`` as a dict whose listed fields have one of their types (``None`` meaning
    JSON ``null``; ``float`` any finite number, an ``int`` too, never a ``bool``); fields
    not listed pass unchanged. Raises a one-line :class:`DatasetError`."""
    if not isinstance(value, dict):
        raise DatasetError(f"{source}: expected a JSON object, got {type(value).__name__}")
    missing = sorted(required - value.keys())
    if missing:
        raise DatasetError(f"{source}: missing {', '.join(missing)}")
    for name, types in fields.items():
        if name not in value:
            continue
        item = value[name]
        if item is None and None in types:
            continue
        ok = any(_is(item, t) for t in types if t is not None)
        if not ok:
            names = "/".join("null" if t is None else _TYPE_NAMES.get(t, t.__name__) for t in types)
            raise DatasetError(f"{source}: {name} must be {names}, got {_short(item)}")
    return value


_TYPE_NAMES = {
    float: "a number",
    int: "an integer",
    str: "a string",
    bool: "true/false",
    dict: "an object",
    list: "a list",
}


def _is(item: Any, kind: type) -> bool:
    if kind is float:
        return isinstance(item, int | float) and not isinstance(item, bool) and math.isfinite(item)
    if kind is int:
        return isinstance(item, int) and not isinstance(item, bool)
    return isinstance(item, kind)


def _short(item: Any) -> str:
    text = repr(item)
    return printable(text if len(text) <= 40 else text[:39] + "…")


def finite(value: Any) -> Any:
    """``value`` (JSON-like) with every non-finite float as ``None``: what carma writes, it
    must read back under :func:`loads_json`, which refuses ``NaN`` and ``Infinity``."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    return value


#: Default cap on one image's pixels, read from its header before it is decoded (a crop in
#: a pickle, a reference crop, a frame of a folder, bag or bridge, a depth image, a prompt
#: mosaic); the environment variable ``CARMA_MAX_PIXELS`` sets another.
MAX_PIXELS = 25_000_000
PIXELS_ENV_VAR = "CARMA_MAX_PIXELS"
#: The formats whose header :func:`image_size` reads: nothing else is handed to a decoder.
IMAGE_FORMATS = ("PNG", "JPEG", "WebP", "TIFF", "BMP")


def max_pixels() -> int:
    """The pixel cap of one image: ``$CARMA_MAX_PIXELS`` or :data:`MAX_PIXELS`."""
    value = os.environ.get(PIXELS_ENV_VAR)
    if not value:
        return MAX_PIXELS
    try:
        cap = int(value)
    except ValueError:
        cap = 0
    if cap < 1:
        from carma.errors import ConfigError

        raise ConfigError(f"{PIXELS_ENV_VAR}={value!r}: expected a positive number of pixels")
    return cap


def check_pixels(width: int, height: int, where: object) -> None:
    """Refuse a ``width`` x ``height`` image over :func:`max_pixels`, naming ``where``."""
    cap = max_pixels()
    if width * height > cap:
        raise DatasetError(
            f"{where}: image of {width}x{height} pixels is over the cap of {cap} (set {PIXELS_ENV_VAR} to allow more)"
        )


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def image_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` from the header of a PNG, JPEG, WebP, TIFF or BMP, without
    decoding; ``None`` for anything else (or a header that does not say)."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        if data[12:16] == b"IHDR" and len(data) >= 24:
            width, height = struct.unpack(">II", data[16:24])
            return width, height
        return None
    if data[:2] == b"\xff\xd8":
        return _jpeg_size(data)
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return _webp_size(data)
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return _tiff_size(data)
    if data[:2] == b"BM" and len(data) >= 26:
        width, height = struct.unpack("<ii", data[18:26])
        return abs(width), abs(height)
    return None


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in _JPEG_SOF:
            if i + 9 > len(data):
                return None
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return width, height
        if marker == 0xDA or length < 2:  # image data before any frame header
            return None
        i += 2 + length
    return None


def _webp_size(data: bytes) -> tuple[int, int] | None:
    kind = data[12:16]
    if kind == b"VP8 " and len(data) >= 30:
        width, height = struct.unpack("<HH", data[26:30])
        return width & 0x3FFF, height & 0x3FFF
    if kind == b"VP8L" and len(data) >= 25:
        (bits,) = struct.unpack("<I", data[21:25])
        return 1 + (bits & 0x3FFF), 1 + ((bits >> 14) & 0x3FFF)
    if kind == b"VP8X" and len(data) >= 30:
        return 1 + int.from_bytes(data[24:27], "little"), 1 + int.from_bytes(data[27:30], "little")
    return None


def _tiff_size(data: bytes) -> tuple[int, int] | None:
    """The largest width and height any of the first 64 directories (pages) claims."""
    order = "<" if data[:2] == b"II" else ">"
    (offset,) = struct.unpack(order + "I", data[4:8])
    width = height = 0
    for _ in range(64):
        if not offset or offset + 2 > len(data):
            break
        (count,) = struct.unpack(order + "H", data[offset : offset + 2])
        for k in range(count):
            entry = data[offset + 2 + 12 * k : offset + 14 + 12 * k]
            if len(entry) < 12:
                return None
            tag, kind = struct.unpack(order + "HH", entry[:4])
            if tag in (256, 257):
                value = struct.unpack(order + ("H" if kind == 3 else "I"), entry[8:10] if kind == 3 else entry[8:12])[0]
                width, height = (max(width, value), height) if tag == 256 else (width, max(height, value))
        end = offset + 2 + 12 * count
        if end + 4 > len(data):
            break
        (offset,) = struct.unpack(order + "I", data[end : end + 4])
    return (width, height) if width and height else None


def decode_image(data: bytes | Any, where: object, flags: int | None = None) -> Any:
    """Decode an encoded image (``cv2.imdecode``; BGR by default) only after its header was
    read and its pixels checked against :func:`max_pixels`: a 10 KB WebP, a 2 MB TIFF or a
    PNG of 30000² never reaches a decoder. ``None`` for data that is not one of
    :data:`IMAGE_FORMATS` with a readable header (never decoded), or that the decoder gives up on."""
    import cv2
    import numpy as np

    raw = bytes(data) if not isinstance(data, bytes) else data
    size = image_size(raw)
    if size is None:
        return None
    check_pixels(*size, where)
    return cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR if flags is None else flags)


# C0 controls but newline and tab, DEL, C1 controls, and the bidirectional overrides that
# reorder what a terminal shows.
_CONTROL = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u200e\u200f\u202a-\u202e\u2066-\u2069]")


def printable(text: str) -> str:
    """``text`` safe for a terminal: control characters shown as ``\\x1b``-style escapes
    (newlines and tabs kept), so an id or an answer can never move the cursor, retitle the
    window or hide what follows."""
    return _CONTROL.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)


__all__ = [
    "IMAGE_FORMATS",
    "MAX_FILE_BYTES",
    "MAX_INT_DIGITS",
    "MAX_JSON_BYTES",
    "MAX_JSON_DEPTH",
    "MAX_PIXELS",
    "check_pixels",
    "check_record",
    "decode_image",
    "finite",
    "image_size",
    "json_depth",
    "json_lines",
    "load_json_file",
    "loads_json",
    "max_pixels",
    "printable",
    "read_text",
    "read_untrusted",
]
