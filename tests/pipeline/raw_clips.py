"""Helpers for raw-input tests: frames, videos and a `carma` subprocess from scene_009's real crops."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from carma.datasets import CarmaScene

#: When the ``clip`` fixture was "recorded" (2025-03-23 19:45:00 UTC, the dataset's day).
CLIP_CREATED = 1742759100.0

_SRC = str(Path(__file__).resolve().parents[2] / "src")


def person_frames(scene_dir: Path, start: int = 20, stop: int = 44) -> list[np.ndarray]:
    """Frames of a 640x480 camera: the recorded person crop on a plain background."""
    scene = CarmaScene.open(scene_dir)
    frames = []
    for ref in scene.frames[start:stop]:
        crop = ref.load().persons[0].crop
        canvas = np.full((480, 640, 3), 235, np.uint8)
        h, w = crop.shape[:2]
        canvas[90 : 90 + h, 170 : 170 + w] = crop
        frames.append(canvas)
    return frames


def write_video(path: Path, frames: list[np.ndarray], fps: float = 4.0) -> Path:
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), fps, (640, 480))
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


def run_env() -> dict[str, str]:
    return {"PYTHONPATH": _SRC, "PATH": "/usr/bin:/bin", "HOME": str(Path.home())}


def run_argv(*argv: str, prelude: str = "") -> list[str]:
    """The command line of ``carma ARGV`` in a fresh interpreter (``prelude`` runs first)."""
    code = f"import sys\n{prelude}\nsys.argv = ['carma', *sys.argv[1:]]\nfrom carma.cli.main import main\nmain()\n"
    return [sys.executable, "-c", code, *argv]


def run_carma(*argv: str, prelude: str = "", timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """``carma ARGV`` in a fresh interpreter, as a user runs it."""
    return subprocess.run(
        run_argv(*argv, prelude=prelude), capture_output=True, text=True, timeout=timeout, env=run_env()
    )


def set_mp4_creation_time(path: Path, epoch_s: float) -> Path:
    """Write ``epoch_s`` into the MP4's movie header, as cameras and phones do (OpenCV's
    writer leaves it 0)."""
    data = bytearray(path.read_bytes())
    at = data.find(b"mvhd")
    assert at > 0 and data[at + 4] == 0, "expected a version-0 mvhd box"
    data[at + 8 : at + 12] = int(epoch_s + 2082844800).to_bytes(4, "big")  # seconds since 1904
    path.write_bytes(bytes(data))
    return path
