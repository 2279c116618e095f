"""ROS 2 recordings without ROS: a rosbag2 bag (MCAP or sqlite3 storage) as a frame source.

Read with ``rosbags`` (pure Python, the ``ros`` extra: ``pip install 'carma-hri[ros]'``). The
colour stream is a ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage`` topic, chosen
with ``topic`` (``--topic``) or, when the bag has one such topic not named ``depth``,
found by itself. A ``depth`` image topic, if there is exactly one, is paired with each
colour frame (the latest depth image at most ``max_depth_lag_s`` older); a
``sensor_msgs/CameraInfo`` beside the colour topic gives :class:`~carma.perception.sources.Intrinsics`.
Frame times are the messages' header stamps (the camera's clock), else the bag's receive
times. Example::

    from carma.perception.rosbag import RosbagSource
    with RosbagSource("recording/", topic="/camera/color/image_raw") as bag:
        for frame in bag:
            ...
    # command line: carma run recording/ --topic /camera/color/image_raw --objects objs/ --out out/bag
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import PerceptionError
from carma.perception.sources import SOURCES, BagOptions, FrameSource, Intrinsics, SourceTraits
from carma.registry import as_kwargs
from carma.types import Frame

logger = logging.getLogger(__name__)

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
EXTRA_HINT = "pip install 'carma-hri[ros]'"

#: Channels and numpy dtype of the ``sensor_msgs/Image`` encodings read here.
ENCODINGS: dict[str, tuple[int, str]] = {
    "bgr8": (3, "u1"), "rgb8": (3, "u1"), "bgra8": (4, "u1"), "rgba8": (4, "u1"), "mono8": (1, "u1"),
    "8UC1": (1, "u1"), "8UC3": (3, "u1"), "mono16": (1, "u2"), "16UC1": (1, "u2"), "32FC1": (1, "f4"),
}  # fmt: skip


def is_rosbag(path: Path) -> bool:
    """A rosbag2 folder (``metadata.yaml``) or a bare ``.mcap`` / ``.db3`` storage file."""
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or (
        path.is_file() and path.suffix.lower() in (".mcap", ".db3")
    )


def decode_image(msg: Any, msgtype: str, where: str) -> np.ndarray:
    """A BGR (colour) or single-channel (depth) numpy image of one Image/CompressedImage."""
    import cv2

    from carma.errors import DatasetError
    from carma.untrusted import check_pixels, decode_image

    try:
        data = np.asarray(msg.data, dtype=np.uint8)
    except (TypeError, ValueError, OverflowError) as e:
        raise PerceptionError(f"{where}: image data is not bytes ({type(e).__name__})") from e
    if msgtype == COMPRESSED:
        try:
            image = decode_image(data.tobytes(), where, cv2.IMREAD_UNCHANGED)  # pixels checked before decoding
        except DatasetError as e:
            raise PerceptionError(str(e)) from e
        if image is None:
            raise PerceptionError(f"{where}: CompressedImage ({str(msg.format)[:40]!r}) does not decode")
        if image.ndim == 3 and image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
        return image
    encoding = str(msg.encoding)
    if encoding not in ENCODINGS:
        raise PerceptionError(f"{where}: image encoding {encoding[:40]!r} not supported ({', '.join(ENCODINGS)})")
    channels, kind = ENCODINGS[encoding]
    dtype = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
    sizes = (msg.height, msg.width, msg.step)
    if not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v < 2**31 for v in sizes):
        raise PerceptionError(f"{where}: height, width and step must be positive integers, got {sizes!r:.80}")
    h, w, step = sizes
    try:
        check_pixels(w, h, where)
    except DatasetError as e:
        raise PerceptionError(str(e)) from e
    row = w * channels * dtype.itemsize
    if step < row or data.size < h * step:
        raise PerceptionError(f"{where}: {data.size} bytes for a {w}x{h} {encoding} image (step {step})")
    # Rows may be padded to ``step`` bytes: cut the padding off before reading pixels.
    rows = data[: h * step].reshape(h, step)[:, :row]
    image = np.ascontiguousarray(rows).view(dtype).reshape(h, w, channels).astype(dtype.newbyteorder("="))
    if channels == 1:
        return image[:, :, 0]
    if encoding.startswith("rgb"):
        return cv2.cvtColor(image, cv2.COLOR_RGB2BGR if channels == 3 else cv2.COLOR_RGBA2BGR)
    return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR) if channels == 4 else image


def _stamp(msg: Any, bag_ns: int) -> float:
    stamp = getattr(getattr(msg, "header", None), "stamp", None)
    if stamp is not None and (stamp.sec or stamp.nanosec):
        return float(stamp.sec) + float(stamp.nanosec) * 1e-9
    return bag_ns * 1e-9


class RosbagSource(FrameSource):
    """The colour frames of a rosbag2 recording (with depth when the bag has it).

    A bag that cannot be read, has no image topic, or several without ``topic`` naming
    one, is a :class:`PerceptionError` naming the bag and the topics it holds. A message
    that does not decode gets one warning and is skipped.
    """

    def __init__(
        self,
        path: str | Path,
        topic: str | None = None,
        depth_topic: str | None = None,
        max_depth_lag_s: float = 0.1,
    ) -> None:
        try:
            from rosbags.highlevel import AnyReader
        except ImportError as e:
            raise PerceptionError(f"reading ROS 2 bags needs rosbags: {EXTRA_HINT}") from e
        self.path = Path(path)
        self.name = str(self.path)
        self.max_depth_lag_s = max_depth_lag_s
        try:
            self._reader: Any = AnyReader([self.path])
            self._reader.open()
        except Exception as e:  # rosbags raises its own errors, OSError and sqlite3/yaml ones
            raise PerceptionError(f"{self.path}: not a readable rosbag2 bag ({type(e).__name__}: {e})") from e
        conns = self._reader.connections
        images = {c.topic: c for c in conns if c.msgtype in (IMAGE, COMPRESSED)}
        listed = ", ".join(f"{t} ({c.msgtype.rsplit('/', 1)[-1]})" for t, c in sorted(images.items())) or "none"
        if topic is not None:
            if topic not in images:
                self.close()
                raise PerceptionError(f"{self.path}: no image topic {topic!r}; image topics: {listed}")
            colour = topic
        else:
            candidates = [t for t in images if "depth" not in t.lower()]
            if len(candidates) != 1:
                self.close()
                why = "no colour image topic" if not candidates else "several image topics"
                raise PerceptionError(f"{self.path}: {why} (image topics: {listed}); choose one with --topic")
            colour = candidates[0]
        depths = [t for t in images if t != colour and "depth" in t.lower() and images[t].msgtype == IMAGE]
        if depth_topic is None and len(depths) == 1:
            depth_topic = depths[0]
        self.topic = colour
        self.depth_topic = depth_topic
        self._colour = images[colour]
        self._depth = images.get(depth_topic) if depth_topic else None
        count = getattr(self._colour, "msgcount", None)  # the bag's index says how many
        self.total = int(count) if isinstance(count, int) and count > 0 else None
        self.intrinsics = self._camera_info([c for c in conns if c.msgtype == CAMERA_INFO])
        logger.info(
            "%s: colour %s, depth %s, camera info %s",
            self.path,
            colour,
            depth_topic or "none",
            "yes" if self.intrinsics else "no",
        )

    def _camera_info(self, infos: list[Any]) -> Intrinsics | None:
        """The CameraInfo of the colour camera: the one in the colour topic's namespace, or
        the only one."""
        namespace = self.topic.rsplit("/", 1)[0]
        near = [c for c in infos if c.topic.rsplit("/", 1)[0] == namespace] or (infos if len(infos) == 1 else [])
        if not near:
            return None
        for conn, _t, raw in self._reader.messages(connections=near[:1]):
            msg = self._reader.deserialize(raw, conn.msgtype)
            k = [float(v) for v in msg.k]
            scale = 1.0 if self._depth_encoding() == "32FC1" else 0.001
            return Intrinsics(k[0], k[4], k[2], k[5], int(msg.width), int(msg.height), scale)
        return None

    def _depth_encoding(self) -> str | None:
        if self._depth is None:
            return None
        for conn, _t, raw in self._reader.messages(connections=[self._depth]):
            return str(self._reader.deserialize(raw, conn.msgtype).encoding)
        return None

    def _frames(self) -> Iterator[Frame]:
        if self._reader is None:
            return
        wanted = [self._colour] + ([self._depth] if self._depth is not None else [])
        depth: tuple[float, np.ndarray] | None = None
        index = 0
        scale = self.intrinsics.depth_scale if self.intrinsics else 0.001
        for conn, bag_ns, raw in self._reader.messages(connections=wanted):
            where = f"{self.path} {conn.topic} at {bag_ns * 1e-9:.3f}"
            try:
                msg = self._reader.deserialize(raw, conn.msgtype)
                image = decode_image(msg, conn.msgtype, where)
            except Exception as e:  # one bad message must not end a recording
                logger.warning("%s: skipped (%s)", where, str(e).splitlines()[0] if str(e) else type(e).__name__)
                continue
            t = _stamp(msg, bag_ns)
            if conn.topic != self.topic:
                depth = (t, image)
                continue
            if image.ndim != 3:
                logger.warning("%s: colour topic carries a single-channel image, skipped", where)
                continue
            frame_depth = None
            if depth is not None and 0 <= t - depth[0] <= self.max_depth_lag_s and depth[1].shape == image.shape[:2]:
                d = depth[1]
                frame_depth = d.astype(np.float32) * np.float32(1.0 if d.dtype == np.float32 else scale)
            yield Frame(timestamp=t, persons=(), index=index, image=image, depth=frame_depth, source=where)
            index += 1

    def close(self) -> None:
        reader, self._reader = getattr(self, "_reader", None), None
        if reader is not None:
            try:
                reader.close()
            except Exception as e:  # closing a half-opened bag: nothing left to save
                logger.debug("%s: error on close: %s", self.path, e)


@SOURCES.register(
    "rosbag",
    options=BagOptions,
    traits=SourceTraits(
        lambda spec: is_rosbag(Path(spec)),
        "a ROS 2 bag, whose messages carry their own times",
        priority=25,
        usage="folder, .mcap, .db3",
    ),
)
def _open(spec: str, options: BagOptions) -> RosbagSource:
    return RosbagSource(Path(spec), **as_kwargs(options))
