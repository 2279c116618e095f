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


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_JSON_BRACKET = re.compile(r"[\[\]{}]")


def json_depth(text: str) -> int:
    """The deepest nesting of arrays and objects in JSON ``text``; a linear scan, no recursion."""
    depth = deepest = 0
    for match in _JSON_BRACKET.finditer(_JSON_STRING.sub("", text)):
        if match.group() in "[{":
            depth += 1
            deepest = max(deepest, depth)
        else:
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


# C0 controls but newline and tab, DEL, C1 controls, and the bidirectional overrides that
# reorder what a terminal shows.
_CONTROL = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u200e\u200f\u202a-\u202e\u2066-\u2069]")


def printable(text: str) -> str:
    """``text`` safe for a terminal: control characters shown as ``\\x1b``-style escapes
    (newlines and tabs kept), so an id or an answer can never move the cursor, retitle the
    window or hide what follows."""
    return _CONTROL.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)


__all__ = [
    "MAX_FILE_BYTES",
    "MAX_INT_DIGITS",
    "MAX_JSON_BYTES",
    "MAX_JSON_DEPTH",
    "check_record",
    "json_depth",
    "json_lines",
    "load_json_file",
    "loads_json",
    "printable",
    "read_text",
    "read_untrusted",
]
