"""A live ROS 2 image topic as a frame source, through rosbridge (no ROS install needed).

``rosbridge://HOST:PORT`` with ``topic`` (``--topic /camera/color/image_raw/compressed``)
subscribes over rosbridge's v2 JSON protocol to a ``sensor_msgs/CompressedImage`` or
``sensor_msgs/Image`` topic (rosbridge sends ``uint8[]`` as base64). Like a camera driver
with a one-frame buffer, the source keeps only the newest message: a slow consumer gets
the latest image, not a growing backlog. ``queue`` (``--topic-queue N``) keeps up to N
messages instead, for a recording played through a bridge where every frame counts; the
oldest is replaced when it is full, and ``replaced`` counts what was never read. It
reconnects (and subscribes again) when the bridge restarts; the stream ends when ``idle_s``
pass without a message (``None``: never, stop with Ctrl-C; ``--topic-idle S``) or after
``max_frames``. Times are the messages' header stamps.
"""

from __future__ import annotations

import base64
import binascii
import json
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import numpy as np

from carma.errors import CarmaError, ConfigError, PerceptionError
from carma.perception.rosbag import COMPRESSED, IMAGE, decode_image
from carma.perception.sources import SOURCES, FrameSource, SourceTraits, TopicOptions
from carma.registry import as_kwargs
from carma.types import Frame
from carma.untrusted import loads_json

logger = logging.getLogger(__name__)

#: The longest backlog ``queue`` may keep (each message is one camera image).
MAX_QUEUE = 1024


def is_rosbridge(spec: str) -> bool:
    """``rosbridge://HOST:PORT`` (also as ``pathlib`` leaves it: ``rosbridge:/HOST:PORT``)."""
    return spec.startswith("rosbridge:/")


def message_image(msg: dict[str, Any], where: str) -> tuple[np.ndarray, float | None]:
    """The BGR image and header time of a rosbridge JSON Image/CompressedImage message."""
    try:
        data = np.frombuffer(base64.b64decode(msg["data"], validate=True), np.uint8)
    except (KeyError, TypeError, binascii.Error, ValueError) as e:
        raise PerceptionError(f"{where}: message data is not base64 ({type(e).__name__})") from e
    fields = {k: v for k, v in msg.items() if k != "data"}
    kind = COMPRESSED if "format" in msg else IMAGE
    image = decode_image(SimpleNamespace(**fields, data=data), kind, where)
    header = msg.get("header")
    stamp: dict[str, Any] = {}
    if isinstance(header, dict) and isinstance(header.get("stamp"), dict):
        stamp = header["stamp"]
    sec, nsec = stamp.get("sec", 0), stamp.get("nanosec", stamp.get("nsec", 0))
    if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in (sec, nsec)):
        raise PerceptionError(f"{where}: header stamp is not a number ({sec!r:.40}, {nsec!r:.40})")
    t = float(sec) + float(nsec) * 1e-9
    return image, t if t else None


#: Seconds :func:`check_bridge` waits for a rosbridge to answer before the run is refused.
CHECK_TIMEOUT_S = 5.0


def _address(spec: str) -> tuple[str, str]:
    """(``HOST:PORT``, websocket URL) of a ``rosbridge://HOST:PORT`` spec; a bad one is one line."""
    rest = spec.split(":", 1)[1].lstrip("/").split("/", 1)[0]
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"{spec!r}: expected rosbridge://HOST:PORT (rosbridge's default port is 9090)")
    return rest, f"ws://{host}:{port}"


def _require_topic(spec: str, topic: str | None) -> str:
    if not topic:
        raise ConfigError(f"{spec}: name the image topic with --topic (e.g. /camera/color/image_raw/compressed)")
    return topic


def check_bridge(spec: str, topic: str | None, timeout_s: float = CHECK_TIMEOUT_S) -> None:
    """Before the first frame: is ``spec`` with ``topic`` a valid input, and does a rosbridge
    answer there? Tried until ``timeout_s`` (a bridge that is starting up gets that long);
    then a one-line :class:`PerceptionError`."""
    try:
        from websockets.sync.client import connect
    except ImportError as e:
        raise ConfigError(f"{spec}: reading a ROS 2 topic needs websockets: pip install 'carma-hri[ros]'") from e

    _require_topic(spec, topic)
    rest, url = _address(spec)
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        try:
            with connect(url, open_timeout=max(0.5, min(2.0, left)), close_timeout=1.0):
                return
        except Exception as e:  # refused, timed out, not a websocket: the same answer for the user
            if time.monotonic() + 0.5 >= deadline:
                raise PerceptionError(
                    f"rosbridge://{rest}: no rosbridge answers at {url} ({type(e).__name__}: {e}) within "
                    f"{timeout_s:g} s; start rosbridge_server there or check HOST:PORT"
                ) from None
            # -v shows the retries; without it the one line below is the whole story.
            logger.info("rosbridge://%s: not answering (%s); trying again", rest, type(e).__name__)
            time.sleep(0.5)


class RosbridgeSource(FrameSource):
    def __init__(
        self,
        spec: str,
        topic: str | None = None,
        idle_s: float | None = None,
        max_frames: int | None = None,
        max_backoff_s: float = 5.0,
        queue: int = 1,
    ) -> None:
        try:
            import websockets.sync.client  # noqa: F401
        except ImportError as e:
            raise ConfigError(f"{spec}: reading a ROS 2 topic needs websockets: pip install 'carma-hri[ros]'") from e
        topic = _require_topic(spec, topic)
        rest, self.url = _address(spec)
        self.name = f"rosbridge://{rest}{topic}"
        self.topic = topic
        self.idle_s = idle_s
        self.max_frames = max_frames
        self.max_backoff_s = max_backoff_s
        if not 1 <= queue <= MAX_QUEUE:
            raise ConfigError(f"--topic-queue {queue}: expected 1 to {MAX_QUEUE} messages")
        self._cond = threading.Condition()
        self._queue: deque[dict[str, Any]] = deque(maxlen=queue)
        self._received = 0
        self._read = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, name="carma-rosbridge-in", daemon=True)
        self._thread.start()

    def _subscribe_op(self) -> str:
        op: dict[str, Any] = {"op": "subscribe", "topic": self.topic, "queue_length": self._queue.maxlen}
        if self.topic.endswith("/compressed"):
            op["type"] = "sensor_msgs/msg/CompressedImage"  # else rosbridge takes the topic's own type
        return json.dumps(op)

    def _receive(self) -> None:
        from websockets.sync.client import connect

        backoff = 0.2
        failing = False  # a lost bridge is one warning, not one per retry
        while not self._stop.is_set():
            try:
                with connect(self.url, open_timeout=2.0, close_timeout=1.0, max_size=64 * 2**20) as ws:
                    ws.send(self._subscribe_op())
                    (logger.warning if failing else logger.info)("%s: subscribed to %s", self.url, self.topic)
                    backoff, failing = 0.2, False
                    while not self._stop.is_set():
                        try:
                            raw = ws.recv(timeout=0.5)
                        except TimeoutError:
                            continue
                        try:  # depth and numbers bounded, like every file carma reads
                            op = loads_json(raw, f"{self.url} message")
                        except CarmaError as e:
                            logger.warning("%s; skipped", e)
                            continue
                        if not isinstance(op, dict):
                            continue
                        if op.get("op") == "publish" and op.get("topic") == self.topic:
                            with self._cond:
                                self._queue.append(op.get("msg") or {})  # full: the oldest goes
                                self._received += 1
                                self._cond.notify_all()
            except Exception as e:  # the bridge went away or refused: retry, like a camera driver
                if not failing and not self._stop.is_set():
                    logger.warning("%s: %s (%s); reconnecting until it answers", self.url, type(e).__name__, e)
                else:
                    logger.debug("%s: %s (%s); reconnecting", self.url, type(e).__name__, e)
                failing = True
            self._stop.wait(backoff)
            backoff = min(self.max_backoff_s, backoff * 2)

    def _frames(self) -> Iterator[Frame]:
        index = 0
        while self.max_frames is None or index < self.max_frames:
            deadline = None if self.idle_s is None else time.monotonic() + self.idle_s
            with self._cond:
                while not self._queue and not self._stop.is_set():
                    left = None if deadline is None else deadline - time.monotonic()
                    if left is not None and left <= 0:
                        logger.info("%s: no message for %g s; stream ended after %d frames", self.name, self.idle_s,
                                    index)  # fmt: skip
                        return
                    self._cond.wait(0.5 if left is None else min(left, 0.5))
                if not self._queue:
                    return
                msg = self._queue.popleft()
                self._read += 1
            where = f"{self.name} message {index}"
            try:
                image, stamp = message_image(msg, where)
            except PerceptionError as e:
                logger.warning("%s; skipped", e)
                continue
            if image.ndim != 3:
                logger.warning("%s: single-channel image on the colour topic, skipped", where)
                continue
            yield Frame(timestamp=stamp or time.time(), persons=(), index=index, image=image, source=where)
            index += 1

    @property
    def received(self) -> int:
        """Messages received (kept or replaced by a newer one before being read)."""
        with self._cond:
            return self._received

    @property
    def replaced(self) -> int:
        """Messages received but never read: replaced by newer ones while the consumer was busy."""
        with self._cond:
            return self._received - self._read - len(self._queue)

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=3.0)


def _check(spec: str, options: dict[str, Any]) -> None:
    check_bridge(spec, options.get("topic"))  # opened, it would subscribe: only asked whether it answers


@SOURCES.register(
    "rosbridge",
    options=TopicOptions,
    traits=SourceTraits(
        is_rosbridge,
        "a rosbridge topic, whose messages carry their own times",
        live=True,
        priority=10,
        check=_check,
        usage="rosbridge://HOST:PORT --topic T",
    ),
)
def _open(spec: str, options: TopicOptions) -> RosbridgeSource:
    return RosbridgeSource(spec, **as_kwargs(options))
