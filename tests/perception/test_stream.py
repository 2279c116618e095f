"""``rtsp://`` / ``http://`` network camera streams, against an MJPEG camera served on loopback."""

from __future__ import annotations

import itertools
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from carma.errors import PerceptionError
from carma.perception.sources import open_source, resolve_input
from fakes.mjpeg_server import MjpegServer


def _dead_url() -> str:
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"http://127.0.0.1:{port}/stream.mjpg"


def test_a_network_camera_is_read_frame_by_frame_on_the_wall_clock() -> None:
    with MjpegServer(frames=6) as camera:
        source = resolve_input(camera.url)
        assert (source.kind, source.live, source.raw, source.depth) == ("stream", True, True, False)
        before = time.time()
        with source.open() as stream:
            frames = list(stream)
    assert [round(float(f.image.mean()) / 20) for f in frames] == [0, 1, 2, 3, 4, 5]  # all, in order
    assert [f.index for f in frames] == list(range(6))
    assert all(before <= f.timestamp <= time.time() for f in frames)
    assert all(b.timestamp >= a.timestamp for a, b in itertools.pairwise(frames))


def test_max_frames_stops_early() -> None:
    with MjpegServer(frames=8) as camera, open_source(camera.url, max_frames=3) as stream:
        assert len(list(stream)) == 3


def test_a_dead_stream_is_one_line_and_its_credentials_are_not_in_it() -> None:
    url = _dead_url().replace("http://", "http://cam:hunter22@")
    with pytest.raises(PerceptionError, match=r"cannot open the stream \(no answer within 1 s") as e:
        open_source(url, timeout_s=1.0)
    assert "hunter22" not in str(e.value) and "cam:***@" in str(e.value)


def test_an_option_a_stream_does_not_take_is_one_line() -> None:
    with pytest.raises(Exception, match=r"fps: not an option of a network stream"):
        resolve_input("rtsp://127.0.0.1:8554/cam", fps=15)


def test_carma_run_checks_the_stream_before_the_first_frame(tmp_path: Path) -> None:
    objects = tmp_path / "objects"
    objects.mkdir()
    (objects / "object_1.jpg").write_bytes(cv2.imencode(".jpg", np.zeros((32, 32, 3), np.uint8))[1].tobytes())
    out = tmp_path / "out"
    run = subprocess.run(
        [sys.executable, "-m", "carma", "run", _dead_url(), "--objects", str(objects), "--out", str(out),
         "--reasoner", "test"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 2, run.stderr
    lines = [line for line in run.stderr.splitlines() if line.startswith("carma: error:")]
    assert len(lines) == 1 and "cannot open the stream" in lines[0]
    assert run.stderr.strip().splitlines() == lines  # FFmpeg's own log lines are filtered
    assert not out.exists()  # a failed start leaves nothing
