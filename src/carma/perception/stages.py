"""Perception as a pipeline of stages over the cores: read/decode, pose, tracking.

:func:`perceive` runs :class:`~carma.perception.tracker.PersonTracker` as three stages, each
on its own thread, joined by small bounded queues:

1. *read*: the frame source is iterated (a video decoded, a folder's or a bag's JPEGs read);
2. *pose*: :meth:`PersonTracker.poses` (person detection and pose, MediaPipe), which looks
   where its own previous poses were and needs nothing from the stage after it;
3. *track*: :meth:`PersonTracker.track` (ids, crops, Memory) and whatever the caller does
   with the frame (the action detector, prompts), in the caller's thread, where Memory's
   connection lives.

Threads, not processes: measured here, two MediaPipe graphs on two threads ran a call in
27 ms each against 45 ms on one (MediaPipe and OpenCV's decoders release the GIL), and
threads pass frames without pickling them. Each stage takes its frames in order from the
one before, so the frames come out in their order with exactly the poses, ids and triggers
of the sequential loop (``tests/perception/test_stages.py`` compares them frame by frame):
the recorded path stays deterministic. An exception in a stage comes out of the iterator at
the frame where it happened; closing the iterator early stops the stages.

The pose stage may itself use several threads (``TrackerOptions.workers``) for the model
calls of one frame that do not depend on each other.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Generator, Iterable
from typing import Any

from carma.types import Frame

#: Frames each queue holds: enough to keep a stage busy while the next one catches up, few
#: enough that a live source is not read far ahead.
DEPTH = 2

_END = object()


def needs_tracking(frame: Frame) -> bool:
    """A whole image without persons yet (a dataset frame brings its crops)."""
    return frame.image is not None and not frame.persons


def staged(items: Iterable[Any], *stages: Callable[[Any], Any], depth: int = DEPTH) -> Generator[Any, None, None]:
    """``stage_n(...stage_1(item))`` for each item, in order: iterating ``items`` and each
    stage on a thread of its own, ``depth`` items between two of them."""
    stop = threading.Event()
    queues: list[queue.Queue[Any]] = [queue.Queue(depth) for _ in range(len(stages) + 1)]

    def put(q: queue.Queue[Any], item: Any) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def get(q: queue.Queue[Any]) -> Any:
        while not stop.is_set():
            try:
                return q.get(timeout=0.1)
            except queue.Empty:
                continue
        return _END

    def read() -> None:
        try:
            for item in items:
                if not put(queues[0], (item, None)):
                    return
        except BaseException as e:  # handed to the consumer, raised there in order
            put(queues[0], (None, e))
            return
        put(queues[0], _END)

    def run(k: int) -> None:
        stage, source, sink = stages[k], queues[k], queues[k + 1]
        while True:
            entry = get(source)
            if entry is _END:
                put(sink, _END)
                return
            item, error = entry
            if error is None:
                try:
                    item = stage(item)
                except BaseException as e:  # as above
                    item, error = None, e
            if not put(sink, (item, error)) or error is not None:
                return

    threads = [threading.Thread(target=read, name="carma-read", daemon=True)]
    threads += [
        threading.Thread(target=run, args=(k,), name=f"carma-stage{k + 1}", daemon=True) for k in range(len(stages))
    ]
    for thread in threads:
        thread.start()
    try:
        while True:
            entry = get(queues[-1])
            if entry is _END:
                return
            item, error = entry
            if error is not None:
                raise error
            yield item
    finally:
        stop.set()
        for thread in threads:
            thread.join(timeout=5)


def perceive(
    frames: Iterable[Frame],
    tracker: Any,
    *,
    on_first: Callable[[Frame], None] | None = None,
    depth: int = DEPTH,
) -> Generator[Frame, None, None]:
    """``frames`` with their persons found by ``tracker`` (a :class:`PersonTracker`), in
    order, over three stages (see the module docstring). Frames that need no tracking
    (:func:`needs_tracking`) pass unchanged. ``on_first`` is called, in the caller's thread,
    with the first frame to be tracked before it is (e.g. to note the objects seen then)."""

    def pose(frame: Frame) -> tuple[Frame, Any]:
        return frame, tracker.poses(frame) if needs_tracking(frame) else None

    first = True
    for frame, poses in staged(frames, pose, depth=depth):
        if needs_tracking(frame):
            if first and on_first is not None:
                on_first(frame)
            first = False
            frame = tracker.track(frame, poses)
        yield frame


__all__ = ["DEPTH", "needs_tracking", "perceive", "staged"]
