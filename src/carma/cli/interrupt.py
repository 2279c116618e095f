"""Ctrl-C for the live loop: it ends the run at a frame's edge, never inside one.

Python raises ``KeyboardInterrupt`` wherever the main thread happens to be. Inside a frame
that may be an import (a C extension's initialisation then fails as ``ImportError``), a
Memory write or a pose worker's reply, and the run ends with a traceback instead of its
report. So, while a frame is worked on, Ctrl-C only asks to stop; the loop stops after
that frame. While the loop waits for the next frame (a camera, a bridge that has gone
quiet) there is nothing to finish, and Ctrl-C stops the wait at once. A second Ctrl-C
always raises, for a frame that never ends.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterable, Iterator
from types import FrameType, TracebackType
from typing import TypeVar

T = TypeVar("T")


class FrameEdgeInterrupt:
    """A SIGINT handler for a loop over frames, installed for the ``with`` block.

    Usage::

        with FrameEdgeInterrupt() as stop:
            for frame in stop.frames(source):
                work(frame)  # Ctrl-C here: this frame ends, then the loop does
    """

    def __init__(self) -> None:
        self.requested = False
        self._waiting = False
        self._previous: object = None
        # signal handlers can only be set in the main thread; a library caller in another
        # thread keeps Python's default behaviour
        self._installed = threading.current_thread() is threading.main_thread()

    def __enter__(self) -> FrameEdgeInterrupt:
        if self._installed:
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, self._previous)  # type: ignore[arg-type]

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self._waiting or self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def frames(self, source: Iterable[T]) -> Iterator[T]:
        """The source's frames until it ends or Ctrl-C asks to stop (``KeyboardInterrupt``
        while waiting for one)."""
        it = iter(source)
        while not self.requested:
            self._waiting = True
            try:
                frame = next(it)
            except StopIteration:
                return
            finally:
                self._waiting = False
            yield frame
