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
rosbag2 folder, ``.mcap``, ``.db3``  :class:`~carma.perception.rosbag.RosbagSource`  ``image`` (``depth``)
``rosbridge://HOST:PORT`` + topic  :class:`~carma.perception.rosbridge_source.RosbridgeSource`  ``image``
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
                               without it frames are 1/fps apart (see "Clocks")

The depth image must be registered to the colour image (same size and pixel grid): a depth
image of another size, or an unreadable one, gets one warning line and that frame is skipped.
``Frame.depth`` is float32 metres (0 where there is no data).

Clocks: every frame carries a real time (seconds since the epoch), so that Memory orders
the events of several recordings correctly and "last seen" means what it says:

* a camera: the wall clock at capture;
* a video: its start plus the frame's position in the file; the start is ``start_time``
  (``--start-time``) if given, else the container's creation time (MP4/MOV ``mvhd``), else
  the file's modification time minus the video's duration (a recorder writes the file
  until the recording ends);
* an image folder or an RGB-D recording: ``timestamps.txt`` (one time per image, as RGB-D
  recorders write it) taken as it is when it holds epoch times; relative times (a clock
  that starts near 0) and folders without the file are placed at ``start_time``, else at
  the first image's modification time, ``1/fps`` apart without the file (``fps`` is then
  required: no rate is guessed, a wrong one would shift every time silently).
"""

from __future__ import annotations

import json
import logging
import math
import os
import struct
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from carma.datasets.paths import is_dataset_scene
from carma.errors import ConfigError, DatasetError, PerceptionError
from carma.registry import Registry, as_kwargs
from carma.types import Frame
from carma.untrusted import check_record, load_json_file, read_text

logger = logging.getLogger(__name__)

VIDEO_SUFFIXES = frozenset({".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv"})
IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"})


#: Seconds from 1904-01-01 (the MP4/QuickTime epoch) to 1970-01-01.
_MP4_EPOCH = 2082844800

#: Timestamps below this (2001-09-09) are taken as relative to the recording's start.
_EPOCH_TIMES_FROM = 1e9


def parse_start_time(value: str | float) -> float:
    """``--start-time``: seconds since the epoch, or an ISO 8601 time (``2026-03-23T19:45:06``,
    local time unless it names a zone)."""
    if isinstance(value, int | float):
        return float(value)
    text = str(value).strip()
    try:
        return float(text)
    except ValueError:
        pass
    try:
        return datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()
    except ValueError:
        raise ConfigError(
            f"--start-time {value!r}: expected seconds since the epoch or an ISO 8601 time (2026-03-23T19:45:06)"
        ) from None


def mp4_creation_time(path: str | Path) -> float | None:
    """The creation time (epoch seconds) in an MP4/MOV file's movie header (``moov/mvhd``),
    or ``None`` when the file has none (0, as many encoders leave it) or is not MP4."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            moov = _find_box(f, 0, size, b"moov")
            mvhd = _find_box(f, moov[0], moov[1], b"mvhd") if moov else None
            if mvhd is None:
                return None
            f.seek(mvhd[0])
            head = f.read(20)
    except OSError:
        return None
    if len(head) < 12:
        return None
    created = struct.unpack(">Q", head[4:12])[0] if head[0] == 1 else struct.unpack(">I", head[4:8])[0]
    return float(created - _MP4_EPOCH) if created > _MP4_EPOCH else None


def _find_box(f: Any, start: int, end: int, kind: bytes) -> tuple[int, int] | None:
    """(payload start, box end) of the first ``kind`` box among the boxes in ``[start, end)``."""
    pos = start
    while pos + 8 <= end:
        f.seek(pos)
        header = f.read(8)
        if len(header) < 8:
            return None
        size, name = struct.unpack(">I4s", header)
        payload = pos + 8
        if size == 1:
            large = f.read(8)
            if len(large) < 8:
                return None
            size = struct.unpack(">Q", large)[0]
            payload = pos + 16
        elif size == 0:
            size = end - pos
        if size < payload - pos:
            return None  # a corrupt header: stop rather than loop
        if name == kind:
            return payload, min(pos + size, end)
        pos += size
    return None


def folder_clock(files: list[Path], timestamps_file: Path, fps: float | None, start_time: float | None) -> list[float]:
    """The time of each image of a folder (see "Clocks" in the module docstring)."""
    n = len(files)
    values: list[float] | None = None
    if timestamps_file.exists():
        try:  # a FIFO or a 10 GB file named timestamps.txt is refused, not waited on
            text = read_text(timestamps_file)
            values = [float(line) for line in text.split() if line.strip()]
        except DatasetError as e:
            raise PerceptionError(str(e)) from e
        except ValueError as e:
            raise PerceptionError(f"{timestamps_file}: timestamps must be numbers, one a line ({e})") from e
        if len(values) != n:
            raise PerceptionError(f"{timestamps_file}: {len(values)} timestamps for {n} images")
        if not all(math.isfinite(v) for v in values):
            raise PerceptionError(f"{timestamps_file}: timestamps must be finite numbers")
        if start_time is None and values and values[0] >= _EPOCH_TIMES_FROM:
            return values
    if fps is not None and not (fps > 0 and math.isfinite(fps)):
        raise ConfigError(f"--fps must be > 0, got {fps}")
    if values is None and fps is None:
        # No default: a guessed rate silently stretches or squeezes every time, and with it when
        # the reasoner is asked and what is scored against the annotations (see the README).
        raise ConfigError(
            f"{timestamps_file.parent}: no clock for these {n} images: add {timestamps_file.name} (one time in "
            "seconds per image, in order) or pass --fps N (and --start-time for the first frame)"
        )
    start = start_time
    if start is None:
        start = files[0].stat().st_mtime if files else 0.0
        logger.info("%s: first frame placed at the first image's modification time", timestamps_file.parent)
    if values is not None:
        return [start + (v - values[0]) for v in values]
    assert fps is not None
    return [start + i / fps for i in range(n)]


class FrameSource:
    """Iterable of frames + context manager. Subclasses implement :meth:`_frames`."""

    name: str = ""
    #: How many frames the source will yield, where it knows (a file, a folder, a bag); ``None``
    #: for a live stream. For progress bars: a frame that turns out unreadable is skipped.
    total: int | None = None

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
    from carma.untrusted import decode_image, read_untrusted

    try:
        data = read_untrusted(path)  # a FIFO named frame.png is refused, not waited on
    except DatasetError:
        return None
    return decode_image(data, path, flags)  # pixels checked first: a 10 KB WebP must not decode to 2.6 GB


class VideoSource(FrameSource):
    """A video file or a camera through OpenCV's ``VideoCapture``.

    A file that cannot be opened, or yields no frame at all, is a :class:`PerceptionError`
    naming it. A camera that stops delivering frames after it started (unplugged, driver
    reset) ends the stream with one warning: what was captured until then stays usable.
    Timestamps: the file's own position (``CAP_PROP_POS_MSEC``) for files, wall-clock for
    cameras.
    """

    def __init__(
        self,
        spec: str | int | Path,
        fps: float | None = None,
        max_frames: int | None = None,
        start_time: float | None = None,
    ) -> None:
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
        if self.is_camera and start_time is not None:
            self.close()
            raise ConfigError(f"{self.name}: --start-time does not apply to a camera (its frames carry the wall clock)")
        #: When the video's first frame was taken (epoch seconds); cameras use the wall clock.
        self.start_time = 0.0 if self.is_camera else self._start_time(start_time)
        count = 0.0 if self.is_camera else float(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0.0)
        if count > 0 and math.isfinite(count):
            self.total = int(count) if max_frames is None else min(int(count), max_frames)

    def _start_time(self, given: float | None) -> float:
        import cv2

        if given is not None:
            return float(given)
        created = mp4_creation_time(self.name)
        if created is not None:
            return created
        count = float(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0.0)
        duration = count / self.fps if count > 0 and math.isfinite(count) else 0.0
        # No creation time in the container: the file was last written when recording ended.
        return os.stat(self.name).st_mtime - duration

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
                t = self.start_time + (pos if pos > 0 or index == 0 else index / self.fps)
            yield Frame(timestamp=t, persons=(), index=index, image=image, source=self.name)
            index += 1

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ImageFolderSource(FrameSource):
    """A folder of images, sorted by name, timed by its ``timestamps.txt`` or ``fps`` (see
    "Clocks" in the module docstring).

    An unreadable image file gets one warning and is skipped; an empty folder is an error.
    """

    def __init__(self, folder: str | Path, fps: float | None = None, start_time: float | None = None) -> None:
        self.folder = Path(folder)
        self.name = str(self.folder)
        if not self.folder.is_dir():
            raise PerceptionError(f"{self.folder}: no such image folder")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise PerceptionError(f"{self.folder}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        self.timestamps = folder_clock(self.files, self.folder / "timestamps.txt", fps, start_time)
        self.total = len(self.files)

    def _frames(self) -> Iterator[Frame]:
        for index, (path, t) in enumerate(zip(self.files, self.timestamps, strict=True)):
            image = _imread(path)
            if image is None:
                logger.warning("%s: not a readable image, skipped", path)
                continue
            yield Frame(timestamp=t, persons=(), index=index, image=image, source=str(path))


#: The fields of ``intrinsics.json``: finite numbers, the image size in whole pixels.
_INTRINSICS_FIELDS: dict[str, tuple[type | None, ...]] = {
    **dict.fromkeys(("fx", "fy", "cx", "cy", "depth_scale"), (float,)),
    **dict.fromkeys(("width", "height"), (int,)),
}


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
        try:  # regular file, size, depth, finite numbers, then the fields' types
            data = load_json_file(path, max_bytes=2**20)
            if not isinstance(data, dict):
                raise DatasetError(f"{path}: intrinsics must be a JSON object")
            missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in data]
            if missing:
                raise DatasetError(f"{path}: intrinsics lack {', '.join(missing)}")
            check_record(data, _INTRINSICS_FIELDS, set(), str(path))
        except DatasetError as e:
            raise PerceptionError(str(e)) from e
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

    def __init__(self, folder: str | Path, fps: float | None = None, start_time: float | None = None) -> None:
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
        self.timestamps = folder_clock(self.color_files, self.folder / "timestamps.txt", fps, start_time)
        self.total = len(self.color_files)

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

    def __init__(self, scene: Any) -> None:
        from carma.datasets import CarmaScene

        if isinstance(scene, CarmaScene):  # already open (the pipeline read its objects)
            self.scene = scene
        else:
            try:
                self.scene = CarmaScene.open(scene)
            except DatasetError as e:
                raise PerceptionError(str(e)) from e
        self.name = str(self.scene.root)

    def _frames(self) -> Iterator[Frame]:
        return self.scene.iter_frames()


@dataclass(frozen=True)
class ClockOptions:
    """A video's or an image folder's clock (see "Clocks"); ``max_frames`` stops early."""

    fps: float | None = None
    start_time: float | None = None
    max_frames: int | None = None


@dataclass(frozen=True)
class FolderOptions:
    """An image folder's or RGB-D recording's clock (see "Clocks")."""

    fps: float | None = None
    start_time: float | None = None


@dataclass(frozen=True)
class BagOptions:
    """A ROS 2 bag's image ``topic`` (needed when it has several) and depth topic; a bag's
    messages carry their own times."""

    topic: str | None = None
    depth_topic: str | None = None
    max_depth_lag_s: float | None = None


@dataclass(frozen=True)
class TopicOptions:
    """A rosbridge image ``topic``; its messages carry their own times."""

    topic: str | None = None
    idle_s: float | None = None
    max_frames: int | None = None
    max_backoff_s: float | None = None
    queue: int | None = None


@dataclass(frozen=True)
class SourceTraits:
    """What a frame source's name means, declared where it registers (:data:`SOURCES`).

    Attributes:
        recognise: whether a spec (a path or a URL, as the user wrote it) is this kind.
        about: the kind as messages name it ("a video").
        live: frames come as they happen (a camera, a topic): no total, opened only when the
            frames are wanted, and the run is the live loop.
        depth: frames carry depth (the Object Detector finds the objects in the first one).
        raw: frames are whole images (the Person Tracker makes the persons); a dataset scene
            brings its person crops and their labels instead.
        priority: recognisers are asked lowest first (a URL scheme before a folder's layout,
            an RGB-D or dataset layout before "any folder of images").
        check: how a dead input is found before the first frame (``check(spec, options)``);
            ``None``: it is opened and closed once.
    """

    recognise: Callable[[str], bool]
    about: str
    live: bool = False
    depth: bool = False
    raw: bool = True
    priority: int = 50
    check: Callable[[str, dict[str, Any]], None] | None = None
    #: How the spec is written, for help texts (``camera:N``).
    usage: str = ""


def described_inputs() -> str:
    """Every registered input kind with how it is written, for help texts and messages."""
    ranked = sorted((e for e in SOURCES.entries() if e.traits is not None), key=lambda e: e.traits.priority)
    return ", ".join(f"{e.traits.about} ({e.traits.usage})" if e.traits.usage else e.traits.about for e in ranked)


#: Frame sources by kind, each with its :class:`SourceTraits`; :func:`resolve_input` asks
#: their recognisers which one a spec is. Built-ins with dependencies of their own are
#: imported when resolution asks them.
SOURCES: Registry[FrameSource] = Registry(
    "frame source",
    builtin={
        "rosbag": "carma.perception.rosbag",
        "rosbridge": "carma.perception.rosbridge_source",
        "stream": "carma.perception.stream",
    },
)


def _is_video_file(spec: str) -> bool:
    return Path(spec).suffix.lower() in VIDEO_SUFFIXES and "://" not in spec


def _is_folder_with(*parts: str) -> Callable[[str], bool]:
    return lambda spec: Path(spec).is_dir() and all((Path(spec) / part).is_dir() for part in parts)


@SOURCES.register(
    "camera",
    options=ClockOptions,
    traits=SourceTraits(lambda s: s.startswith("camera:"), "a camera", live=True, priority=10, usage="camera:N"),
)
@SOURCES.register(
    "video", options=ClockOptions, traits=SourceTraits(_is_video_file, "a video", priority=30, usage="clip.mp4")
)
def _video(spec: str, options: ClockOptions) -> FrameSource:
    return VideoSource(spec if spec.startswith("camera:") else Path(spec), **as_kwargs(options))


@SOURCES.register(
    "rgbd",
    options=FolderOptions,
    traits=SourceTraits(_is_folder_with("color", "depth"), "an RGB-D recording", depth=True, priority=60),
)
def _rgbd(spec: str, options: FolderOptions) -> FrameSource:
    return RGBDSource(spec, **as_kwargs(options))


@SOURCES.register(
    "images", options=FolderOptions, traits=SourceTraits(lambda s: Path(s).is_dir(), "an image folder", priority=90)
)
def _images(spec: str, options: FolderOptions) -> FrameSource:
    return ImageFolderSource(spec, **as_kwargs(options))


@SOURCES.register(
    "dataset",
    traits=SourceTraits(lambda s: is_dataset_scene(Path(s)), "a dataset scene folder", raw=False, priority=70),
)
def _dataset(spec: str, options: object) -> FrameSource:
    return DatasetSource(spec)


@dataclass(frozen=True)
class Input:
    """A run's input, resolved once (:func:`resolve_input`): which source kind the spec is, what
    that kind is (:class:`SourceTraits`) and the options it takes, checked. Everything
    downstream asks this, never the spec string again."""

    spec: str
    kind: str
    traits: SourceTraits = field(repr=False, compare=False)
    options: Mapping[str, Any] = field(default_factory=dict)

    @property
    def live(self) -> bool:
        return self.traits.live

    @property
    def depth(self) -> bool:
        return self.traits.depth

    @property
    def raw(self) -> bool:
        return self.traits.raw

    @property
    def path(self) -> Path:
        """The spec as a path (the folder beside which ``object_images/`` is looked for)."""
        return Path(self.spec)

    def open(self) -> FrameSource:
        """The frame source (opened: a file is read, a camera or a stream connected)."""
        return SOURCES.create(self.kind, self.spec, **self.options)

    def check(self) -> None:
        """Find a dead input before the first frame: one line, nothing run (see :class:`SourceTraits`)."""
        if self.traits.check is not None:
            self.traits.check(self.spec, dict(self.options))
        else:
            self.open().close()

    def __str__(self) -> str:
        return self.spec

    def __reduce__(self) -> tuple[Any, ...]:
        # Pickled by what it names (to a worker process): the traits hold functions, and the
        # process on the other side has the same registry.
        return (_restore_input, (self.spec, self.kind, dict(self.options)))


def _restore_input(spec: str, kind: str, options: dict[str, Any]) -> Input:
    return Input(spec, kind, SOURCES.entry(kind).traits, options)


def recognise(spec: str | Path) -> tuple[str, SourceTraits] | None:
    """The kind of source ``spec`` is and its traits, by the registered recognisers; ``None``
    when none of them knows it."""
    text = str(spec)
    ranked = sorted(SOURCES.entries(), key=lambda e: (e.traits.priority if e.traits else 99, e.name))
    for entry in ranked:
        if entry.traits is not None and entry.traits.recognise(text):
            return entry.name, entry.traits
    return None


def is_live_input(spec: str | Path) -> bool:
    """Whether ``spec`` names a live stream (a camera, a topic), without touching any file."""
    # Live kinds are recognised by their scheme alone, so no file is looked at.
    return any(e.traits is not None and e.traits.live and e.traits.recognise(str(spec)) for e in SOURCES.entries())


def resolve_input(spec: str | Path | Input, **options: Any) -> Input:
    """``spec`` (as the user wrote it) and its source ``options`` (``fps=``, ``start_time=``,
    ``topic=``…; ``None`` values left out, ``start_time`` parsed) as an :class:`Input`; an
    unknown input or an option its kind does not take is a one-line error naming it."""
    if isinstance(spec, Input):
        return spec
    text = str(spec)
    options = {k: v for k, v in options.items() if v is not None}
    if "start_time" in options:
        options["start_time"] = parse_start_time(options["start_time"])
    found = recognise(text)
    if found is None:
        path = Path(text)
        if not path.exists():
            raise PerceptionError(f"{path}: no such file or folder")
        raise PerceptionError(f"{path}: not an input carma reads ({described_inputs()})")
    kind, traits = found
    if options and not traits.raw:
        flags = ", ".join("--" + k.replace("_", "-") for k in sorted(options))
        raise ConfigError(f"{text}: {flags} only for raw input (a video, images, a bag), not {traits.about}")
    entry = SOURCES.entry(kind)
    unknown = sorted(k for k in options if k not in entry.option_names())
    if unknown:
        takes = ", ".join(entry.option_names()) or "none"
        raise ConfigError(f"{text}: {', '.join(unknown)}: not an option of {traits.about}; its options: {takes}")
    return Input(text, kind, traits, options)


def open_source(spec: str | Path | Input, **options: Any) -> FrameSource:
    """The frame source for ``spec`` (see the table in this module's docstring).

    ``options`` are the source's (``fps=``, ``start_time=``, ``topic=``, ``max_frames=``…;
    the fields of its options dataclass); those given as ``None`` are left out, and one the
    source does not take is a one-line :class:`ConfigError` naming the spec.
    """
    return resolve_input(spec, **options).open()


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
