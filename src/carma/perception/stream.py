"""Network camera streams: ``rtsp://`` and ``http(s)://`` (MJPEG, HLS, …) through OpenCV's FFmpeg.

An IP camera or a phone app serves its picture at a URL; carma reads it like a local camera:
frames carry the wall clock at capture, the run is the live loop, and a stream that stops
delivering ends the run with one warning (what came until then is kept). A URL that does not
answer within ``timeout_s`` is one line before the first frame. Credentials in the URL
(``rtsp://user:pass@cam/stream``) reach OpenCV, and never a log line, an error or
``run.json``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from carma.errors import PerceptionError
from carma.perception.sources import SOURCES, SourceTraits, VideoSource
from carma.redaction import redact_url
from carma.registry import as_kwargs

#: URL schemes read as a network stream.
STREAM_SCHEMES = ("rtsp://", "rtsps://", "http://", "https://")

#: Seconds to wait for a stream to answer, and then for each frame: a camera on the local
#: network answers in well under a second; five leaves room for one on Wi-Fi waking up.
TIMEOUT_S = 5.0


@dataclass(frozen=True)
class StreamOptions:
    """``max_frames`` stops early; ``timeout_s`` bounds opening the stream and each read."""

    max_frames: int | None = None
    timeout_s: float | None = None


class StreamSource(VideoSource):
    """A network stream through ``cv2.VideoCapture(url, CAP_FFMPEG)``, read as a camera."""

    def __init__(self, url: str, max_frames: int | None = None, timeout_s: float | None = None) -> None:
        import cv2

        timeout_ms = int(1000 * (timeout_s or TIMEOUT_S))
        self.is_camera = True  # a camera on the network: wall clock, ends with a warning
        self.name = redact_url(url)
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, timeout_ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, timeout_ms]
        self._cap: Any = cv2.VideoCapture(url, cv2.CAP_FFMPEG, params)
        if not self._cap.isOpened():
            self._cap.release()
            raise PerceptionError(
                f"{self.name}: cannot open the stream (no answer within {timeout_ms / 1000:g} s, or not a video)"
            )
        native = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = native if native > 0 and math.isfinite(native) else 30.0
        self.max_frames = max_frames
        self.start_time = 0.0


def is_stream(spec: str) -> bool:
    return spec.lower().startswith(STREAM_SCHEMES)


@SOURCES.register(
    "stream",
    options=StreamOptions,
    traits=SourceTraits(is_stream, "a network stream", live=True, priority=20, usage="rtsp://… or http://… MJPEG"),
)
def _open(spec: str, options: StreamOptions) -> StreamSource:
    return StreamSource(spec, **as_kwargs(options))
