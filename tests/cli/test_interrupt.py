"""Ctrl-C in the live loop ends the run at a frame's edge (carma.cli.interrupt)."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator

import pytest

from carma.cli.interrupt import FrameEdgeInterrupt


def _ctrl_c() -> None:
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.05)  # the handler runs in the main thread at its next instruction


def test_ctrl_c_inside_a_frame_finishes_that_frame_then_stops() -> None:
    pulled, finished = [], []
    source = iter(range(10))

    def frames() -> Iterator[int]:
        for i in source:
            pulled.append(i)
            yield i

    with FrameEdgeInterrupt() as stop:
        for i in stop.frames(frames()):
            if i == 2:
                _ctrl_c()
                __import__("json.decoder")  # what broke before: an import under way when Ctrl-C came
            finished.append(i)
    assert stop.requested
    assert finished == [0, 1, 2] and pulled == [0, 1, 2]  # frame 2 ran to its end; 3 was never taken


def test_ctrl_c_while_waiting_for_a_frame_stops_the_wait() -> None:
    def quiet_camera() -> Iterator[int]:
        yield 0
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT)).start()
        threading.Event().wait(30)  # a bridge that has gone quiet
        yield 1

    got = []
    started = time.monotonic()
    with pytest.raises(KeyboardInterrupt), FrameEdgeInterrupt() as stop:
        for i in stop.frames(quiet_camera()):
            got.append(i)
    assert got == [0] and time.monotonic() - started < 10


def test_a_second_ctrl_c_inside_a_frame_raises() -> None:
    with pytest.raises(KeyboardInterrupt), FrameEdgeInterrupt() as stop:
        for _ in stop.frames(range(3)):
            _ctrl_c()
            assert stop.requested
            _ctrl_c()  # the frame never ends: the second one raises
            pytest.fail("the second Ctrl-C did not raise")


def test_the_previous_handler_comes_back_and_a_source_that_ends_ends_the_loop() -> None:
    before = signal.getsignal(signal.SIGINT)
    with FrameEdgeInterrupt() as stop:
        assert signal.getsignal(signal.SIGINT) is not before
        assert list(stop.frames(range(4))) == [0, 1, 2, 3]
    assert signal.getsignal(signal.SIGINT) is before and not stop.requested
