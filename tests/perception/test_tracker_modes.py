"""The person tracker's two pose modes on real frames: video mode tracks where static detects.

Frames are the real scene_009 crops (one person on a camera canvas, and the three-person
composites of ``person_composites``). No timing: the modes are compared by what they find
and by how many model calls they make.
"""

from __future__ import annotations

import numpy as np
import pytest
from person_composites import compose, scripted_frames

from carma.perception.pose import STATIC, VIDEO, MediaPipePose
from carma.perception.tracker import DISCOVER_EVERY, PersonTracker, TrackerOptions
from carma.types import Frame

pytestmark = [pytest.mark.dataset, pytest.mark.slow]

#: A stretch of the three-person script: A and B, C arrives, A and B swap.
THREE = [(6, ["A", "B", None]), (10, ["A", "B", "C"]), (8, ["B", "A", "C"])]


def _trace(options: TrackerOptions, frames: list[Frame]) -> tuple[list[list[str]], list[np.ndarray], int, int]:
    """Per frame the ids (left to right) and the shoulder landmarks; the model calls and
    the calls that ran person detection."""
    with PersonTracker(options=options) as tracker:
        ids, shoulders = [], []
        for frame in frames:
            views = sorted(tracker.update(frame).persons, key=lambda v: v.box[0])
            ids.append([v.person_id for v in views])
            shoulders.append(np.array([v.keypoints.xy[0, 11:13] + v.box[:2] for v in views]))
        return ids, shoulders, tracker.pose.calls, tracker.pose.detections


@pytest.fixture(scope="module")
def three_persons(scene_crops) -> list[Frame]:
    return [frame for frame, _ in scripted_frames(scene_crops, THREE)]


@pytest.fixture(scope="module")
def static_trace(three_persons):
    return _trace(TrackerOptions(mode=STATIC), three_persons)


def test_video_mode_gives_the_static_ids_with_few_detections(three_persons, static_trace):
    ids, shoulders, _, detections = static_trace
    v_ids, v_shoulders, _, v_detections = _trace(
        TrackerOptions(mode=VIDEO, discover_every=DISCOVER_EVERY[STATIC]), three_persons
    )
    assert v_ids == ids
    assert max(len(i) for i in ids) == 3  # the three persons were all found
    # the same persons' poses: the largest shoulder-landmark difference, in shoulder widths,
    # is small at the median (measured 0.04; up to 0.3 on single frames)
    rel = [
        np.abs(a - b).max(axis=(1, 2)) / np.linalg.norm(a[:, 0] - a[:, 1], axis=1)
        for a, b in zip(shoulders, v_shoulders, strict=True)
        if len(a)
    ]
    assert float(np.median(np.concatenate(rel))) < 0.1, rel
    # between detections the pose comes from the last landmarks: at most half the detections
    assert v_detections <= detections / 2, (v_detections, detections)


@pytest.mark.parametrize("mode", [STATIC, VIDEO])
def test_workers_do_not_change_the_result(three_persons, static_trace, mode):
    # threads run the independent model calls; every pose is the same, to the bit
    one = static_trace if mode == STATIC else _trace(TrackerOptions(mode=mode), three_persons)
    two = _trace(TrackerOptions(mode=mode, workers=2), three_persons)
    assert two[0] == one[0]
    assert all(np.array_equal(a, b) for a, b in zip(one[1], two[1], strict=True))
    assert two[2] == one[2]


@pytest.mark.parametrize("mode", [STATIC, VIDEO])
def test_worker_processes_do_not_change_the_result(three_persons, static_trace, mode):
    # the live path's graphs in processes of their own: every pose the same, to the bit
    one = static_trace if mode == STATIC else _trace(TrackerOptions(mode=mode), three_persons)
    procs = _trace(TrackerOptions(mode=mode, workers=3, processes=True), three_persons)
    assert procs[0] == one[0]
    assert all(np.array_equal(a, b) for a, b in zip(one[1], procs[1], strict=True))
    assert procs[2:] == one[2:]


def test_video_mode_finds_a_person_back_after_they_leave(scene_crops):
    # C leaves (an empty slot) and comes back: the lost track's graph is dropped, discovery
    # finds C again and a new graph tracks them
    script = [(4, ["A", "B", "C"]), (4, ["A", "B", None]), (20, ["A", "B", "C"])]
    frames = [frame for frame, _ in scripted_frames(scene_crops, script)]
    ids, *_ = _trace(TrackerOptions(mode=VIDEO), frames)
    assert [len(i) for i in ids[1:4]] == [3] * 3  # (the first discovery finds two of them)
    assert [len(i) for i in ids[4:8]] == [2] * 4
    assert all(len(i) == 3 for i in ids[8 + DISCOVER_EVERY[VIDEO] :])
    assert ids[-1] == ids[3]  # C re-identified by appearance: the same three ids


def test_video_mode_redetects_on_its_period(scene_crops):
    # a person sitting still (one frame twelve times): only the period makes a detection
    frames = [Frame(1000.0 + i / 4, (), index=i, image=compose(scene_crops, ["A", None, None], 20)) for i in range(12)]
    with MediaPipePose(mode=VIDEO, max_persons=1, discover_every=100, redetect_every=4) as pose:
        tracker = PersonTracker(pose=pose)
        for frame in frames:
            kp = tracker.poses(frame)  # looks where the last pose was
            assert kp is not None and len(kp) == 1
        # frame 0: discovery (static); frames 1-11 on the person's graph, which detects at
        # its first call and after every 4 (a grey image first makes it forget the person)
        graph_calls = pose.calls - pose.model.calls
        graph_detections = pose.detections - pose.model.detections
        assert graph_detections == 3, graph_detections  # calls 1, 5, 9
        assert graph_calls == 11 + 2, graph_calls


def test_options_refuse_an_unknown_mode():
    with pytest.raises(ValueError, match="static, video"):
        TrackerOptions(mode="fast")
