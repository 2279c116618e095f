"""Frame sources: where perception's images come from, all behind one small interface.

A :class:`FrameSource` is an iterable of :class:`carma.types.Frame` and a context manager
(``close()`` releases the camera or file). :func:`open_source` picks the implementation from
what the spec is:

=================================  ==============================  =====================
spec                               source                          frames carry
=================================  ==============================  =====================
``camera:0``                       :class:`VideoSource` (device)   ``image``
``clip.mp4`` (any video suffix)    :class:`VideoSource` (file)     ``image``
folder with ``color/`` ``depth/``  :class:`RGBDSource`             ``image``, ``depth``
folder with ``person_actions/``    :class:`DatasetSource`          ``persons`` (crops)
folder of images                   :class:`ImageFolderSource`      ``image``
=================================  ==============================  =====================

RGB-D recording layout (what :class:`RGBDSource` reads; what
:func:`write_rgbd_recording` writes)::

    recording/
      color/000000.png ...     BGR colour images (PNG or JPEG), sorted by name
      depth/000000.png ...     16-bit single-channel PNG, same stem as its colour image;
                               raw units (millimetres with the default depth_scale), 0 = no data
      intrinsics.json          {"fx": .., "fy": .., "cx": .., "cy": .., "width": W, "height": H,
                                "depth_scale": 0.001}   (metres per depth unit)
      timestamps.txt           optional: one timestamp (seconds) per colour image, in order;
                               without it frames are 1/fps apart starting at 0

The depth image must be registered to the colour image (same size and pixel grid): a depth
image of another size, or an unreadable one, gets one warning line and that frame is skipped.
``Frame.depth`` is float32 metres (0 where there is no data).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import DatasetError, PerceptionError
from carma.types import Frame

logger = logging.getLogger(__name__)

VIDEO_SUFFIXES = frozenset({".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv"})
IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"})


class FrameSource:
    """Iterable of frames + context manager. Subclasses implement :meth:`_frames`."""

    name: str = ""

    def __iter__(self) -> Iterator[Frame]:
        return self._frames()

    def _frames(self) -> Iterator[Frame]:  # pragma: no cover - abstract
        raise NotImplementedError

    def close(self) -> None:
        """Release what the source holds (camera, file); safe to call twice."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


def _imread(path: Path, flags: int | None = None) -> np.ndarray | None:
    import cv2

    from carma.datasets.carma import check_image_pixels
    from carma.datasets.safe_pickle import read_regular_file

    try:
        data = read_regular_file(path)  # a FIFO named frame.png is refused, not waited on
    except DatasetError:
        return None
    check_image_pixels(data, path)  # a 2 MB PNG must not decode to 15 GB
    buf = np.frombuffer(data, np.uint8)
    if not buf.size:
        return None
    return cv2.imdecode(buf, cv2.IMREAD_COLOR if flags is None else flags)


class VideoSource(FrameSource):
    """A video file or a camera through OpenCV's ``VideoCapture``.

    A file that cannot be opened, or yields no frame at all, is a :class:`PerceptionError`
    naming it. A camera that stops delivering frames after it started (unplugged, driver
    reset) ends the stream with one warning: what was captured until then stays usable.
    Timestamps: the file's own position (``CAP_PROP_POS_MSEC``) for files, wall-clock for
    cameras.
    """

    def __init__(self, spec: str | int | Path, fps: float | None = None, max_frames: int | None = None) -> None:
        import cv2

        self.is_camera = isinstance(spec, int) or (isinstance(spec, str) and spec.startswith("camera:"))
        if self.is_camera:
            text = str(spec).removeprefix("camera:")
            try:
                device: int | str = int(text)
            except ValueError:
                device = text
            self.name = f"camera:{device}"
            self._cap: Any = cv2.VideoCapture(device)
        else:
            path = Path(str(spec))
            self.name = str(path)
            if not path.is_file():
                raise PerceptionError(f"{path}: no such video file")
            self._cap = cv2.VideoCapture(str(path))
        if not self._cap.isOpened():
            self._cap.release()
            what = "camera" if self.is_camera else "video"
            raise PerceptionError(f"{self.name}: cannot open {what} (unreadable or unsupported)")
        native = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps or (native if native > 0 and math.isfinite(native) else 30.0)
        self.max_frames = max_frames

    def read(self) -> tuple[bool, Any]:
        """One raw ``VideoCapture.read()``; override point for cameras with odd drivers."""
        return self._cap.read()

    def _frames(self) -> Iterator[Frame]:
        import time

        import cv2

        index = 0
        while self.max_frames is None or index < self.max_frames:
            if self._cap is None:
                return
            ok, image = self.read()
            if not ok or image is None:
                if index == 0:
                    raise PerceptionError(f"{self.name}: no frame could be read (unreadable or empty)")
                if self.is_camera:
                    logger.warning("%s: camera stopped delivering frames after %d; stream ended", self.name, index)
                else:
                    logger.debug("%s: end of video after %d frames", self.name, index)
                return
            if self.is_camera:
                t = time.time()
            else:
                pos = float(self._cap.get(cv2.CAP_PROP_POS_MSEC) or 0.0) / 1000.0
                t = pos if pos > 0 or index == 0 else index / self.fps
            yield Frame(timestamp=t, persons=(), index=index, image=image, source=self.name)
            index += 1

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ImageFolderSource(FrameSource):
    """A folder of images, sorted by name, ``1/fps`` seconds apart from ``start``.

    An unreadable image file gets one warning and is skipped; an empty folder is an error.
    """

    def __init__(self, folder: str | Path, fps: float = 15.0, start: float = 0.0) -> None:
        self.folder = Path(folder)
        self.name = str(self.folder)
        if not self.folder.is_dir():
            raise PerceptionError(f"{self.folder}: no such image folder")
        if fps <= 0:
            raise PerceptionError(f"fps must be > 0, got {fps}")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise PerceptionError(f"{self.folder}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        self.fps = fps
        self.start = start

    def _frames(self) -> Iterator[Frame]:
        for index, path in enumerate(self.files):
            image = _imread(path)
            if image is None:
                logger.warning("%s: not a readable image, skipped", path)
                continue
            yield Frame(timestamp=self.start + index / self.fps, persons=(), index=index, image=image, source=str(path))


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the colour camera (depth registered to it), ``depth_scale`` m/unit."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float = 0.001

    @classmethod
    def load(cls, path: str | Path) -> Intrinsics:
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except OSError as e:
            raise PerceptionError(f"{path}: cannot read intrinsics ({e.strerror or e})") from e
        except json.JSONDecodeError as e:
            raise PerceptionError(f"{path}: malformed JSON ({e.msg}, line {e.lineno})") from e
        if not isinstance(data, dict):
            raise PerceptionError(f"{path}: intrinsics must be a JSON object")
        missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in data]
        if missing:
            raise PerceptionError(f"{path}: intrinsics lack {', '.join(missing)}")
        try:
            return cls(
                fx=float(data["fx"]),
                fy=float(data["fy"]),
                cx=float(data["cx"]),
                cy=float(data["cy"]),
                width=int(data["width"]),
                height=int(data["height"]),
                depth_scale=float(data.get("depth_scale", 0.001)),
            )
        except (TypeError, ValueError) as e:
            raise PerceptionError(f"{path}: bad intrinsics value ({e})") from e

    def to_dict(self) -> dict[str, float | int]:
        return {
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "width": self.width, "height": self.height, "depth_scale": self.depth_scale,
        }  # fmt: skip


class RGBDSource(FrameSource):
    """An RGB-D recording in the layout of this module's docstring."""

    def __init__(self, folder: str | Path, fps: float = 15.0) -> None:
        self.folder = Path(folder)
        self.name = str(self.folder)
        color, depth = self.folder / "color", self.folder / "depth"
        if not color.is_dir() or not depth.is_dir():
            raise PerceptionError(f"{self.folder}: an RGB-D recording needs color/ and depth/ folders")
        self.intrinsics = Intrinsics.load(self.folder / "intrinsics.json")
        self.color_files = sorted(p for p in color.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.color_files:
            raise PerceptionError(f"{color}: no colour images")
        self.depth_dir = depth
        self.timestamps = self._timestamps(fps)

    def _timestamps(self, fps: float) -> list[float]:
        path = self.folder / "timestamps.txt"
        n = len(self.color_files)
        if not path.exists():
            return [i / fps for i in range(n)]
        try:
            values = [float(line) for line in path.read_text(encoding="utf-8").split() if line.strip()]
        except ValueError as e:
            raise PerceptionError(f"{path}: timestamps must be numbers, one a line ({e})") from e
        if len(values) != n:
            raise PerceptionError(f"{path}: {len(values)} timestamps for {n} colour images")
        return values

    def _depth_path(self, stem: str) -> Path | None:
        for suffix in (".png", ".tif", ".tiff"):
            candidate = self.depth_dir / f"{stem}{suffix}"
            if candidate.exists():
                return candidate
        return None

    def _frames(self) -> Iterator[Frame]:
        import cv2

        k = self.intrinsics
        for index, (path, t) in enumerate(zip(self.color_files, self.timestamps, strict=True)):
            image = _imread(path)
            if image is None:
                logger.warning("%s: not a readable colour image, frame skipped", path)
                continue
            dpath = self._depth_path(path.stem)
            if dpath is None:
                logger.warning("%s: no depth image for this frame, skipped", path)
                continue
            raw = _imread(dpath, cv2.IMREAD_UNCHANGED)
            if raw is None or raw.ndim != 2:
                logger.warning("%s: not a single-channel depth image, frame skipped", dpath)
                continue
            if raw.shape != image.shape[:2] or (k.height, k.width) != image.shape[:2]:
                logger.warning(
                    "%s: depth is %dx%d, colour %dx%d, intrinsics %dx%d: frame skipped",
                    dpath,
                    raw.shape[1],
                    raw.shape[0],
                    image.shape[1],
                    image.shape[0],
                    k.width,
                    k.height,
                )
                continue
            depth = raw.astype(np.float32) * np.float32(k.depth_scale)
            yield Frame(timestamp=t, persons=(), index=index, image=image, depth=depth, source=str(path))


class DatasetSource(FrameSource):
    """A CARMA dataset scene's person crops (``person_actions/``), as the scene reader gives them."""

    def __init__(self, scene: str | Path) -> None:
        from carma.datasets import CarmaScene

        try:
            self.scene = CarmaScene.open(scene)
        except DatasetError as e:
            raise PerceptionError(str(e)) from e
        self.name = str(self.scene.root)

    def _frames(self) -> Iterator[Frame]:
        return self.scene.iter_frames()


def open_source(spec: str | Path, **options: Any) -> FrameSource:
    """The frame source for ``spec`` (see the table in this module's docstring).

    ``options`` go to the source's constructor (``fps=``, ``max_frames=``, ...).
    """
    text = str(spec)
    if text.startswith("camera:"):
        return VideoSource(text, **options)
    path = Path(spec)
    if path.suffix.lower() in VIDEO_SUFFIXES:
        return VideoSource(path, **options)
    if not path.exists():
        raise PerceptionError(f"{path}: no such file or folder")
    if path.is_dir():
        if (path / "color").is_dir() and (path / "depth").is_dir():
            return RGBDSource(path, **options)
        if (path / "person_actions").is_dir():
            return DatasetSource(path, **options)
        return ImageFolderSource(path, **options)
    raise PerceptionError(f"{path}: not a video ({', '.join(sorted(VIDEO_SUFFIXES))}) nor a folder")


def write_rgbd_recording(
    folder: str | Path,
    frames: list[tuple[np.ndarray, np.ndarray]],
    intrinsics: Intrinsics,
    timestamps: list[float] | None = None,
) -> Path:
    """Write ``(bgr, depth_metres)`` pairs in the layout :class:`RGBDSource` reads."""
    import cv2

    folder = Path(folder)
    (folder / "color").mkdir(parents=True, exist_ok=True)
    (folder / "depth").mkdir(parents=True, exist_ok=True)
    for i, (bgr, depth) in enumerate(frames):
        cv2.imwrite(str(folder / "color" / f"{i:06d}.png"), bgr)
        raw = np.clip(np.round(np.nan_to_num(depth) / intrinsics.depth_scale), 0, 65535).astype(np.uint16)
        cv2.imwrite(str(folder / "depth" / f"{i:06d}.png"), raw)
    (folder / "intrinsics.json").write_text(json.dumps(intrinsics.to_dict(), indent=2), encoding="utf-8")
    if timestamps is not None:
        (folder / "timestamps.txt").write_text("".join(f"{t!r}\n" for t in timestamps), encoding="utf-8")
    return folder
