"""Perception stages on threads: the same frames, in order, as the sequential loop."""

from __future__ import annotations

import random
import threading
import time

import numpy as np
import pytest
from person_composites import SCRIPT, scripted_frames

from carma.perception.stages import perceive, staged
from carma.perception.tracker import PersonTracker, TrackerOptions


def test_staged_keeps_the_order_whatever_each_stage_takes():
    rng = random.Random(7)
    delays = [rng.random() / 500 for _ in range(200)]

    def slow(k: int, scale: float):
        time.sleep(delays[k] * scale)  # stages finish items at scattered times
        return k

    out = list(staged(range(200), lambda k: slow(k, 1.0), lambda k: (slow(k, 2.0), k * k)[1], depth=3))
    assert out == [k * k for k in range(200)]


def test_staged_raises_at_the_failing_item_and_stops_its_threads():
    def source():
        yield from range(5)
        raise OSError("camera unplugged")

    got = []
    with pytest.raises(OSError, match="camera unplugged"):
        for item in staged(source(), lambda k: k + 1):
            got.append(item)
    assert got == [1, 2, 3, 4, 5]

    def stage(k: int) -> int:
        if k == 3:
            raise ValueError("bad frame 3")
        return k

    got = []
    with pytest.raises(ValueError, match="bad frame 3"):
        for item in staged(range(10), stage):
            got.append(item)
    assert got == [0, 1, 2]
    assert not [t for t in threading.enumerate() if t.name.startswith(("carma-read", "carma-stage"))]


def test_closing_early_stops_the_stages():
    it = staged(iter(range(10**9)), lambda k: k)
    assert [next(it) for _ in range(3)] == [0, 1, 2]
    it.close()
    assert not [t for t in threading.enumerate() if t.name.startswith(("carma-read", "carma-stage"))]


def _persons(frame):
    return [(v.person_id, v.box, v.keypoints.xy.tobytes(), v.crop.tobytes()) for v in frame.persons]


@pytest.mark.dataset
@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_stages_equal_the_sequential_tracker_frame_by_frame(scene_crops, memory, workers):
    # the recorded path: static mode; two to three persons, a swap, one who leaves and returns
    frames = [frame for frame, _ in scripted_frames(scene_crops, SCRIPT)]
    with PersonTracker() as tracker:
        sequential = [tracker.update(frame) for frame in frames]
    seen: list[float] = []
    options = TrackerOptions(workers=workers)
    with PersonTracker(memory=memory, options=options) as tracker:
        staged_frames = list(perceive(iter(frames), tracker, on_first=lambda f: seen.append(f.timestamp)))
    assert seen == [frames[0].timestamp]
    assert [f.index for f in staged_frames] == [f.index for f in frames]
    assert [_persons(f) for f in staged_frames] == [_persons(f) for f in sequential]
    assert sum(len(f.persons) for f in staged_frames) >= 2 * len(frames)
    # Memory was written from the caller's thread (SQLite would refuse another)
    assert {i.id for i in memory.instances(kind="person")} == {v.person_id for f in sequential for v in f.persons}


@pytest.mark.dataset
def test_frames_that_need_no_tracking_pass_unchanged(scene_crops):
    from carma.types import Frame, PersonView

    view = PersonView(person_id="p", timestamp=0.0, crop=np.zeros((20, 20, 3), np.uint8))
    frames = [Frame(0.0, (view,), index=0), Frame(0.25, (), index=1)]

    class NoPose:
        def poses(self, frame):
            raise AssertionError("no pose wanted")

        def track(self, frame, poses):
            raise AssertionError("no tracking wanted")

    assert list(perceive(frames, NoPose())) == frames
