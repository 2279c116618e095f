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


def write_video(path: Path, frames: list[np.ndarray], fps: float = 4.0, codec: str = "mp4v") -> Path:
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*codec), fps, (640, 480))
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


def whole_scene(scene_dir: Path) -> tuple[list[np.ndarray], list[float]]:
    """Every frame of a scene as a 640x480 camera image (its person crop on a plain background), with its time."""
    scene = CarmaScene.open(scene_dir)
    frames, times = [], []
    for ref in scene.frames:
        crop = ref.load().persons[0].crop[:390, :470]
        canvas = np.full((480, 640, 3), 235, np.uint8)
        h, w = crop.shape[:2]
        canvas[45 : 45 + h, 85 : 85 + w] = crop
        frames.append(canvas)
        times.append(ref.timestamp)
    return frames, times


def scene_as_video(scene_dir: Path, path: Path) -> tuple[Path, float]:
    """The scene as a camera at its own rate would have filmed it: an MP4 at the recording's
    median frame rate, each frame at its time's slot, the recording's gaps (dropped frames)
    filled with the frame before, so that a video time is the recorded time within about
    one frame, and the recording's start in the MP4's header (as cameras write it).

    Motion-JPEG in the MP4, as a good camera's quality: OpenCV's default MPEG-4 encoder
    (about 38 dB PSNR here, against 45) changes the crops enough to change ``local``'s answers.
    Returns the file and the time of its first frame."""
    frames, times = whole_scene(scene_dir)
    fps = 1.0 / float(np.median(np.diff(times)))
    video: list[np.ndarray] = []
    for frame, t in zip(frames, times, strict=True):
        slot = max(len(video), round((t - times[0]) * fps))
        video += [video[-1]] * (slot - len(video)) if video else []
        video.append(frame)
    return set_mp4_creation_time(write_video(path, video, fps, codec="MJPG"), times[0]), times[0]


def scene_as_image_folder(scene_dir: Path, folder: Path) -> Path:
    """The scene as an image folder with its clock in ``timestamps.txt``."""
    import cv2

    frames, times = whole_scene(scene_dir)
    folder.mkdir(parents=True)
    for i, frame in enumerate(frames):
        cv2.imwrite(str(folder / f"{i:04d}.jpg"), frame)
    (folder / "timestamps.txt").write_text("".join(f"{t!r}\n" for t in times))
    return folder


def scene_as_rosbag(scene_dir: Path, path: Path, topic: str = "/camera/color/image_raw/compressed") -> Path:
    """The scene as a ROS 2 bag (MCAP) of JPEG CompressedImage messages stamped with the scene's times."""
    import cv2

    from fakes.ros_recordings import TS, header, write_bag

    frames, times = whole_scene(scene_dir)
    msgs = [
        TS.types["sensor_msgs/msg/CompressedImage"](
            header=header(t), format="jpeg", data=np.frombuffer(cv2.imencode(".jpg", f)[1].tobytes(), np.uint8)
        )
        for f, t in zip(frames, times, strict=True)
    ]
    return write_bag(path, {topic: msgs})
