"""A network camera on loopback: ``GET /stream.mjpg`` serves ``frames`` JPEGs as an MJPEG
stream (``multipart/x-mixed-replace``, as IP cameras and phone apps send it), then ends."""

from __future__ import annotations

import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import cv2
import numpy as np

BOUNDARY = b"carmaframe"


def frame_image(i: int, size: tuple[int, int] = (160, 120)) -> np.ndarray:
    """The ``i``-th frame: one grey level per frame, so order and count can be checked."""
    return np.full((size[1], size[0], 3), min(250, 20 * i), np.uint8)


class MjpegServer:
    def __init__(self, frames: int = 8, interval_s: float = 0.01) -> None:
        self.frames, self.interval_s = frames, interval_s
        self.requests: list[str] = []
        self._httpd: ThreadingHTTPServer | None = None

    @property
    def url(self) -> str:
        assert self._httpd is not None
        return f"http://127.0.0.1:{self._httpd.server_address[1]}/stream.mjpg"

    def __enter__(self) -> MjpegServer:
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, format: str, *args: Any) -> None:
                pass

            def do_GET(self) -> None:
                server.requests.append(self.path)
                if self.path != "/stream.mjpg":
                    self.send_error(404)
                    return
                self.send_response(200)
                self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY.decode()}")
                self.end_headers()
                for i in range(server.frames):
                    data = cv2.imencode(".jpg", frame_image(i))[1].tobytes()
                    part = b"--%s\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % (BOUNDARY, len(data))
                    try:
                        self.wfile.write(part + data + b"\r\n")
                        self.wfile.flush()
                    except OSError:
                        return
                    time.sleep(server.interval_s)

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True).start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
