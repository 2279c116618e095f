"""Building blocks of hostile dataset files (issue 15): pickles that name any callable, and
image headers that claim any size."""

from __future__ import annotations

import os
import pickle
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np

try:
    from numpy._core.multiarray import _reconstruct  # type: ignore[attr-defined,unused-ignore]
except ImportError:  # numpy < 2
    from numpy.core.multiarray import _reconstruct  # type: ignore[no-redef,unused-ignore]

__all__ = ["T0", "Reduce", "_reconstruct", "frame_pickle", "make_scene", "png_header", "run_cli"]

SRC = Path(__file__).resolve().parents[2] / "src"
#: The first frame's time of :func:`make_scene`.
T0 = 1742756710.0


class Reduce:
    """Pickles as ``func(*args)`` (with ``state`` for BUILD): the attacker's free hand."""

    def __init__(self, func: object, args: tuple[object, ...], state: object = None) -> None:
        self.func, self.args, self.state = func, args, state

    def __reduce__(self) -> tuple[object, ...]:
        return (self.func, self.args) if self.state is None else (self.func, self.args, self.state)


def png_header(width: int, height: int) -> bytes:
    """A PNG whose header claims ``width`` x ``height`` (its body is a few hundred bytes)."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    body = chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 1000)) + chunk(b"IEND", b"")
    return b"\x89PNG\r\n\x1a\n" + body


def frame_pickle(
    t: float, person: str = "p1", image: object = None, key: str | None = None, trigger: bool = False
) -> bytes:
    """One frame file's bytes: a message of ``person`` (under ``key``) with ``image``."""
    if image is None:
        image = np.random.default_rng(int(t * 10) % 1000).integers(0, 255, (120, 90, 3), dtype=np.uint8)
    message = {"action": "idle", "image": image, "timestamp": t, "trigger": trigger}
    return pickle.dumps({key or f"id_{person}": [message]}, protocol=4)


def make_scene(root: Path, frames: int = 6) -> Path:
    """A tiny valid scene: ``frames`` frames of person p1 (a trigger at the third), one object."""
    import cv2

    scene = root / "scene"
    (scene / "person_actions").mkdir(parents=True)
    (scene / "object_images").mkdir()
    for i in range(frames):
        t = T0 + 0.2 * i
        (scene / "person_actions" / f"{t!r}_id_p1.pkl").write_bytes(frame_pickle(t, trigger=i == 2))
    rng = np.random.default_rng(0)
    cv2.imwrite(str(scene / "object_images" / "object_1.png"), rng.integers(0, 255, (40, 40, 3), dtype=np.uint8))
    return scene


def run_cli(
    scene: Path,
    out: Path,
    *extra: str,
    timeout: float = 90,
    env: dict[str, str] | None = None,
    verbose: bool = False,
) -> subprocess.CompletedProcess[str]:
    """``carma [-vv] run SCENE --out OUT …`` in a subprocess of this checkout's carma."""
    env = {**os.environ, "PYTHONPATH": str(SRC), **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "carma", *(["-vv"] if verbose else []), "run", str(scene), "--out", str(out), *extra],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )
