"""A loopback rosbridge server: the rosbridge v2 JSON protocol over a real websocket.

It stands for ``rosbridge_server`` (the ROS 2 side we do not ship). It records every
operation it receives per connection and checks them the way rosbridge does: a
``publish`` needs an ``advertise`` of that topic with a type on the same connection, and a
``std_msgs/String`` message is ``{"data": str}``; ``subscribe`` is answered with the
messages the test sends (:meth:`FakeRosbridge.send`). It can be stopped and started again on
the same port, like a bridge that restarts.
"""

from __future__ import annotations

import json
import threading
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.server import Server, ServerConnection, serve

STRING_TYPES = ("std_msgs/String", "std_msgs/msg/String")


class FakeRosbridge:
    def __init__(self, port: int = 0) -> None:
        self.port = port
        self.connections: list[list[dict[str, Any]]] = []  # operations, per connection
        self.problems: list[str] = []
        self._lock = threading.Lock()
        self._subscribers: dict[str, list[ServerConnection]] = {}
        self._server: Server | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"rosbridge://127.0.0.1:{self.port}"

    def published(self, topic: str = "/carma/triplets") -> list[dict[str, Any]]:
        """The messages published on ``topic``, decoded from their ``data`` JSON, in order."""
        with self._lock:
            ops = [op for conn in self.connections for op in conn]
        return [json.loads(op["msg"]["data"]) for op in ops if op.get("op") == "publish" and op.get("topic") == topic]

    def _handle(self, ws: ServerConnection) -> None:
        ops: list[dict[str, Any]] = []
        with self._lock:
            self.connections.append(ops)
        advertised: dict[str, str] = {}
        try:
            for raw in ws:
                try:
                    op = json.loads(raw)
                except ValueError:
                    self._problem(f"not JSON: {raw!r:.80}")
                    continue
                with self._lock:
                    ops.append(op)
                kind = op.get("op")
                if kind == "advertise":
                    if not op.get("topic") or not op.get("type"):
                        self._problem(f"advertise without topic or type: {op}")
                    advertised[op.get("topic", "")] = op.get("type", "")
                elif kind == "publish":
                    topic = op.get("topic")
                    if topic not in advertised:
                        self._problem(f"publish on {topic} before advertising it on this connection")
                    elif advertised[topic] in STRING_TYPES and not isinstance((op.get("msg") or {}).get("data"), str):
                        self._problem(f"std_msgs/String message without a string data field: {op}")
                elif kind == "subscribe":
                    if not op.get("topic"):
                        self._problem(f"subscribe without a topic: {op}")
                    with self._lock:
                        self._subscribers.setdefault(op.get("topic", ""), []).append(ws)
                else:
                    self._problem(f"unexpected op {kind!r}")
        except ConnectionClosed:
            pass

    def subscribed(self, topic: str) -> int:
        """Connections subscribed to ``topic`` now."""
        with self._lock:
            return len(self._subscribers.get(topic, []))

    def send(self, topic: str, msg: dict[str, Any]) -> int:
        """Publish ``msg`` (rosbridge's JSON encoding of a ROS message) to ``topic``'s
        subscribers, as the bridge forwards a ROS publisher's messages; returns how many got it."""
        with self._lock:
            targets = list(self._subscribers.get(topic, []))
        sent = 0
        for ws in targets:
            try:
                ws.send(json.dumps({"op": "publish", "topic": topic, "msg": msg}))
                sent += 1
            except ConnectionClosed:
                with self._lock:
                    self._subscribers[topic].remove(ws)
        return sent

    def _problem(self, text: str) -> None:
        with self._lock:
            self.problems.append(text)

    def start(self) -> FakeRosbridge:
        self._server = serve(self._handle, "127.0.0.1", self.port)
        self.port = self._server.socket.getsockname()[1]
        self._thread = threading.Thread(target=self._server.serve_forever, name="fake-rosbridge", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Like a bridge that goes away: the listening socket and every connection close."""
        if self._server is not None:
            self._server.shutdown()
            self._server = None
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def __enter__(self) -> FakeRosbridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
