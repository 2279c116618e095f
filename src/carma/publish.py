"""Triplets published while a run writes them: to ROS 2 through rosbridge, or to an MCAP file.

``rosbridge://HOST:PORT`` sends each written triplet as JSON in a ``std_msgs/String`` on
``/carma/triplets`` through a rosbridge server (``ros2 launch rosbridge_server
rosbridge_websocket_launch.xml``), the rosbridge v2 protocol over a websocket: the
standard way a program without ROS talks to ROS 2. It never blocks nor fails the run: a
background thread sends from a bounded queue (the oldest triplet is dropped when it is
full, and counted), reconnects with backoff when the bridge restarts and advertises the
topic again on every connection.

``mcap://FILE`` writes the triplets (JSON, schema ``carma.Triplet``) and the actor's crop
at each (``foxglove.CompressedImage`` on ``/carma/crops``) as an MCAP file Foxglove opens.

Example::

    from carma.publish import open_publisher
    with open_publisher("rosbridge://127.0.0.1:9090") as pub:
        pub.publish(timed_triplet, crop)            # returns at once
    print(pub.stats)                                # {"sent": .., "dropped": .., "reconnects": ..}
"""

from __future__ import annotations

import base64
import collections
import contextlib
import json
import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import ConfigError
from carma.files import open_private
from carma.types import TimedTriplet

logger = logging.getLogger(__name__)

TOPIC = "/carma/triplets"
CROP_TOPIC = "/carma/crops"


def triplet_message(tt: TimedTriplet) -> dict[str, Any]:
    """What a subscriber gets: time, actor and the triplet in the dataset's JSON format."""
    return {"t": tt.t, "actor": tt.actor, **tt.triplet.to_dict()}


class Publisher:
    """Takes each written triplet (and the actor's crop); ``close()`` flushes what it can."""

    spec = ""

    def publish(self, tt: TimedTriplet, crop: np.ndarray | None = None) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def close(self) -> None:
        """Flush and release; safe to call twice."""

    @property
    def stats(self) -> dict[str, Any]:
        return {}

    def __enter__(self) -> Publisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RosbridgePublisher(Publisher):
    """``std_msgs/String`` JSON on ``topic`` through a rosbridge v2 websocket (see module docs).

    Args:
        url: ``ws://HOST:PORT`` (``rosbridge://`` is accepted as the same).
        queue_size: triplets held while the bridge is away; beyond it the oldest is dropped.
        flush_s: how long ``close()`` waits for the queue to drain.
        max_backoff_s: the longest wait between reconnection attempts.
    """

    def __init__(
        self,
        url: str,
        topic: str = TOPIC,
        queue_size: int = 1000,
        flush_s: float = 2.0,
        max_backoff_s: float = 5.0,
    ) -> None:
        try:
            import websockets.sync.client  # noqa: F401
        except ImportError as e:
            raise ConfigError(f"--publish {url}: needs websockets: pip install 'carma-hri[ros]'") from e
        if queue_size < 1:
            raise ConfigError(f"queue_size must be >= 1, got {queue_size}")
        self.spec = url
        self.url = "ws://" + url.split("://", 1)[1] if "://" in url else f"ws://{url}"
        self.topic = topic
        self.flush_s = flush_s
        self.max_backoff_s = max_backoff_s
        self._queue: collections.deque[str] = collections.deque(maxlen=queue_size)
        self._cond = threading.Condition()
        self._closing = False
        self._sent = 0
        self._dropped = 0
        self._reconnects = 0
        self._connected = False
        self._thread = threading.Thread(target=self._run, name="carma-rosbridge", daemon=True)
        self._thread.start()

    def publish(self, tt: TimedTriplet, crop: np.ndarray | None = None) -> None:
        op = {"op": "publish", "topic": self.topic, "msg": {"data": json.dumps(triplet_message(tt))}}
        with self._cond:
            if len(self._queue) == self._queue.maxlen:
                self._dropped += 1  # the deque drops the oldest: a live consumer wants the newest
            self._queue.append(json.dumps(op))
            self._cond.notify()

    @property
    def stats(self) -> dict[str, Any]:
        with self._cond:
            return {
                "sent": self._sent,
                "dropped": self._dropped,
                "unsent": len(self._queue),
                "reconnects": self._reconnects,
            }

    def _run(self) -> None:
        from websockets.sync.client import connect

        backoff = 0.2
        first = True
        while True:
            with self._cond:
                if self._closing and (not self._queue or not self._connected):
                    return
            try:
                with connect(self.url, open_timeout=2.0, close_timeout=1.0) as ws:
                    if not first:
                        self._reconnects += 1
                    first = False
                    # rosbridge forgets a client's advertisements when it drops it: every connection.
                    ws.send(json.dumps({"op": "advertise", "topic": self.topic, "type": "std_msgs/String"}))
                    with self._cond:
                        self._connected = True
                    backoff = 0.2
                    logger.info("rosbridge %s: connected, publishing %s", self.url, self.topic)
                    self._drain(ws)
                    return
            except Exception as e:  # any socket or protocol failure: retry, never fail the run
                with self._cond:
                    was = self._connected
                    self._connected = False
                if was:
                    logger.warning("rosbridge %s: connection lost (%s); reconnecting", self.url, type(e).__name__)
                else:
                    logger.debug("rosbridge %s: cannot connect (%s)", self.url, e)
            with self._cond:
                if self._closing:
                    return
                self._cond.wait(backoff)
            backoff = min(self.max_backoff_s, backoff * 2)

    def _drain(self, ws: Any) -> None:
        """Send until closing with an empty queue; a failed send leaves its message queued."""
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait(0.5)
                if not self._queue:
                    return  # closing, all sent
                message = self._queue[0]
            ws.send(message)
            with self._cond:
                if self._queue and self._queue[0] is message:
                    self._queue.popleft()
                self._sent += 1

    def close(self) -> None:
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout=self.flush_s)
        stats = self.stats
        if stats["unsent"] or stats["dropped"]:
            logger.warning(
                "rosbridge %s: %d triplet(s) not delivered (%d dropped from a full queue)",
                self.url,
                stats["unsent"] + stats["dropped"],
                stats["dropped"],
            )


#: JSON schema of the triplet messages (Foxglove shows the fields).
TRIPLET_SCHEMA = {
    "type": "object",
    "title": "carma.Triplet",
    "properties": {
        "t": {"type": "number"},
        "actor": {"type": "string"},
        "action": {"type": "string"},
        "object": {"type": "string"},
        "on": {"type": "string"},
        "robot_interaction": {"type": "boolean"},
    },
}

#: Foxglove's well-known ``CompressedImage`` schema, JSON encoded (bytes as base64).
COMPRESSED_IMAGE_SCHEMA = {
    "type": "object",
    "title": "foxglove.CompressedImage",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}


class McapPublisher(Publisher):
    """Triplets and crops into an MCAP file (see module docs); written as they come."""

    def __init__(self, path: str | Path) -> None:
        try:
            from mcap.writer import Writer
        except ImportError as e:
            raise ConfigError(f"--publish mcap://{path}: needs mcap: pip install 'carma-hri[ros]'") from e
        self.path = Path(path)
        self.spec = f"mcap://{path}"
        if self.path.is_dir():
            raise ConfigError(f"--publish {self.spec}: is a folder, not a file")
        try:
            self._file: Any = open_private(self.path)  # person crops: 0600, held until close()
        except OSError as e:
            raise ConfigError(f"--publish {self.spec}: cannot write ({e.strerror or e})") from e
        self._writer: Any = Writer(self._file)
        self._writer.start(profile="", library="carma")
        triplet_schema = self._writer.register_schema(
            name="carma.Triplet", encoding="jsonschema", data=json.dumps(TRIPLET_SCHEMA).encode()
        )
        image_schema = self._writer.register_schema(
            name="foxglove.CompressedImage", encoding="jsonschema", data=json.dumps(COMPRESSED_IMAGE_SCHEMA).encode()
        )
        self._triplets = self._writer.register_channel(TOPIC, "json", triplet_schema)
        self._crops = self._writer.register_channel(CROP_TOPIC, "json", image_schema)
        self._lock = threading.Lock()
        self._count = 0
        self._crop_count = 0

    def publish(self, tt: TimedTriplet, crop: np.ndarray | None = None) -> None:
        import cv2

        ns = round(tt.t * 1e9)
        with self._lock:
            if self._writer is None:
                return
            now = time.time_ns()
            self._writer.add_message(
                self._triplets, log_time=ns, publish_time=now, data=json.dumps(triplet_message(tt)).encode(),
                sequence=self._count,
            )  # fmt: skip
            self._count += 1
            if crop is not None:
                ok, buf = cv2.imencode(".jpg", crop)
                if ok:
                    sec, nsec = divmod(ns, 1_000_000_000)
                    image = {
                        "timestamp": {"sec": sec, "nsec": nsec},
                        "frame_id": tt.actor,
                        "data": base64.b64encode(buf.tobytes()).decode(),
                        "format": "jpeg",
                    }
                    self._writer.add_message(self._crops, log_time=ns, publish_time=now,
                                             data=json.dumps(image).encode(), sequence=self._crop_count)  # fmt: skip
                    self._crop_count += 1

    @property
    def stats(self) -> dict[str, Any]:
        return {"triplets": self._count, "crops": self._crop_count, "file": str(self.path)}

    def close(self) -> None:
        with self._lock:
            if self._writer is None:
                return
            self._writer.finish()
            self._writer = None
            with contextlib.suppress(OSError):
                self._file.close()


def open_publisher(spec: str) -> Publisher:
    """``rosbridge://HOST:PORT`` (or ``ws://``) or ``mcap://FILE``; anything else is a ConfigError."""
    text = spec.strip()
    scheme, sep, rest = text.partition("://")
    if sep and scheme in ("rosbridge", "ws") and rest:
        host, _, port = rest.partition("/")[0].rpartition(":")
        if not host or not port.isdigit():
            raise ConfigError(f"--publish {spec!r}: expected rosbridge://HOST:PORT (rosbridge's default port is 9090)")
        return RosbridgePublisher(text)
    if sep and scheme == "mcap" and rest:
        return McapPublisher(rest)
    raise ConfigError(f"--publish {spec!r}: expected rosbridge://HOST:PORT or mcap://FILE")
