"""The person tracker's two pose modes on real frames: video mode tracks where static detects.

Frames are the real scene_009 crops (one person on a camera canvas, and the three-person
composites of ``person_composites``). No timing: the modes are compared by what they find
and by how many model calls they make.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from person_composites import compose, scripted_frames

from carma.perception.pose import STATIC, VIDEO, MediaPipePose
from carma.perception.tracker import DISCOVER_EVERY, PersonTracker, TrackerOptions
from carma.types import Frame

pytestmark = [pytest.mark.dataset, pytest.mark.slow]

#: A stretch of the three-person script: A and B, C arrives, A and B swap.
THREE = [(6, ["A", "B", None]), (10, ["A", "B", "C"]), (8, ["B", "A", "C"])]


def _trace(options: TrackerOptions, frames: list[Frame]) -> tuple[list[list[str]], list[np.ndarray], int, int, int]:
    """Per frame the ids (left to right) and the shoulder landmarks; the model calls, the
    calls that ran person detection, and the calls of the tracked persons' graphs (all but
    the first discovery graph's)."""
    with PersonTracker(options=options) as tracker:
        ids, shoulders = [], []
        for frame in frames:
            views = sorted(tracker.update(frame).persons, key=lambda v: v.box[0])
            ids.append([v.person_id for v in views])
            shoulders.append(np.array([v.keypoints.xy[0, 11:13] + v.box[:2] for v in views]))
        pose = tracker.pose
        return ids, shoulders, pose.calls, pose.detections, pose.calls - pose.model.calls


def _found_late_at_most(ids: list[list[str]], other: list[list[str]], lag: int) -> bool:
    """``other`` has the ids of ``ids`` on every frame, except that a newcomer may be found up
    to ``lag`` frames later (static mode looks for newcomers also when a region loses its
    person, which depends on the model's last digits; video mode only on the period)."""
    for i, (a, b) in enumerate(zip(ids, other, strict=True)):
        if a == b:
            continue
        arrived = any(len(ids[j]) > len(ids[j - 1]) for j in range(max(1, i - lag + 1), i + 1))
        if not (set(b) <= set(a) and arrived):
            return False
    return True


@pytest.fixture(scope="module")
def three_persons(scene_crops) -> list[Frame]:
    return [frame for frame, _ in scripted_frames(scene_crops, THREE)]


@pytest.fixture(scope="module")
def static_trace(three_persons):
    return _trace(TrackerOptions(mode=STATIC), three_persons)


def test_video_mode_gives_the_static_ids_with_few_detections(three_persons, static_trace):
    ids, shoulders, _, detections, _ = static_trace
    v_ids, v_shoulders, _, v_detections, _ = _trace(
        TrackerOptions(mode=VIDEO, discover_every=DISCOVER_EVERY[STATIC]), three_persons
    )
    assert _found_late_at_most(ids, v_ids, DISCOVER_EVERY[STATIC]), (ids, v_ids)
    assert v_ids[-1] == ids[-1] and len(ids[-1]) == 3  # the three persons were all found
    # the same persons' poses: the largest shoulder-landmark difference, in shoulder widths,
    # is small at the median (measured 0.04; up to 0.3 on single frames)
    rel = [
        np.abs(a - b).max(axis=(1, 2)) / np.linalg.norm(a[:, 0] - a[:, 1], axis=1)
        for a, b, same in zip(shoulders, v_shoulders, [x == y for x, y in zip(ids, v_ids, strict=True)], strict=True)
        if len(a) and same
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
    assert procs[2:4] == one[2:4]  # the calls and detections


def test_flow_between_model_calls_keeps_the_ids_and_the_poses(three_persons, static_trace):
    # the live path: each person's model on every second frame, the flow in between
    ids, shoulders, *_ = static_trace
    every = TrackerOptions(mode=VIDEO, discover_every=DISCOVER_EVERY[STATIC])
    *_, graph_calls = _trace(every, three_persons)
    f_ids, f_shoulders, *_, f_graph_calls = _trace(replace(every, model_every=2), three_persons)
    assert _found_late_at_most(ids, f_ids, DISCOVER_EVERY[STATIC]), (ids, f_ids)
    assert f_ids[-1] == ids[-1]
    rel = [
        np.abs(a - b).max(axis=(1, 2)) / np.linalg.norm(a[:, 0] - a[:, 1], axis=1)
        for a, b, same in zip(shoulders, f_shoulders, [x == y for x, y in zip(ids, f_ids, strict=True)], strict=True)
        if len(a) and same
    ]
    # measured: median 0.05 shoulder widths (0.04 with the model on every frame)
    assert float(np.median(np.concatenate(rel))) < 0.1, rel
    # the tracked persons' graphs run about half as often (detections stay)
    assert f_graph_calls <= 0.7 * graph_calls, (f_graph_calls, graph_calls)


def test_flow_follows_a_moved_image_and_gives_up_on_a_new_one(scene_crops):
    # one person, then the same frame moved by (6, 4) px: the landmarks move with it;
    # then a flat grey frame: nothing to follow, so the model runs (and finds nobody)
    image = compose(scene_crops, ["A", None, None], 20)
    moved = np.roll(image, (4, 6), axis=(0, 1))
    with MediaPipePose(mode=VIDEO, max_persons=1, discover_every=100, model_every=2) as pose:
        tracker = PersonTracker(pose=pose)
        # frame 0: discovery; 1: the person's graph detects; 2: their turn for the model;
        # 3: the flow's turn
        poses = [tracker.poses(Frame(1000.0 + i / 4, (), index=i, image=image)) for i in range(3)]
        assert pose.flowed == 0
        second = poses[-1]
        third = tracker.poses(Frame(1000.75, (), index=3, image=moved))
        assert second is not None and third is not None and len(third) == 1
        assert pose.flowed == 1
        seen = second.visibility[0] >= 0.5
        step = (third.xy[0] - second.xy[0])[seen]
        assert np.allclose(np.median(step, axis=0), (6, 4), atol=0.5), np.median(step, axis=0)
        calls = pose.calls
        grey = np.full_like(image, 127)
        tracker.poses(Frame(1001.0, (), index=4, image=grey))
        tracker.poses(Frame(1001.25, (), index=5, image=grey))
        assert pose.flowed == 1  # the flow found nothing to follow on grey
        assert pose.calls > calls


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
