"""Person Tracker on frames composed from the real scene_009 crops (2-3 people, swaps, re-entry)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from person_composites import SCRIPT, TILE_W, id_switches, scripted_frames

from carma.perception.pose import KeyPoints, MediaPipePose
from carma.perception.tracker import PersonTracker, PoseTracker
from carma.types import Frame

pytestmark = [pytest.mark.dataset, pytest.mark.slow]


def _run(tracker: PersonTracker, crops, script=SCRIPT):
    """Per frame ``{actor: id}`` (by which slot the crop's centre is in), misses, extras."""
    assignments, missed, extra = [], 0, 0
    for frame, truth in scripted_frames(crops, script):
        out = tracker.update(frame)
        seen: dict[str, str] = {}
        for view in out.persons:
            assert view.crop.ndim == 3 and view.crop.shape[2] == 3
            cx = (view.box[0] + view.box[2]) / 2
            hit = [name for name, (x0, x1) in truth.items() if x0 <= cx < x1]
            if not hit or hit[0] in seen:
                extra += 1
            else:
                seen[hit[0]] = view.person_id
        missed += len(truth) - len(seen)
        assignments.append(seen)
    return assignments, missed, extra


def test_pose_finds_the_person_in_real_crops(scene_crops):
    # the premise of everything else: MediaPipe sees the person at the table in these crops
    with MediaPipePose(max_persons=1) as model:
        sample = scene_crops[::4]
        found = sum(len(model.detect(c)) == 1 for c in sample)
    assert found / len(sample) >= 0.9, f"pose found in {found}/{len(sample)} crops"


def test_ids_stay_stable_through_arrival_swap_leave_and_return(scene_crops, pose_model, caplog):
    tracker = PersonTracker(pose=pose_model)
    pose_model.reset()
    assignments, missed, extra = _run(tracker, scene_crops)
    switches, conflicts = id_switches(assignments)
    total = sum(n * sum(1 for s in layout if s) for n, layout in SCRIPT)
    logging.getLogger(__name__).info("id switches %d, conflicts %d, missed %d/%d", switches, conflicts, missed, total)
    assert switches == 0 and conflicts == 0, assignments
    assert extra == 0
    assert missed <= 0.1 * total, f"missed {missed} of {total} person-frames"
    # three people, three ids, and C got its old id back after leaving
    ids = {pid for frame in assignments for pid in frame.values()}
    assert len(ids) == 3


def test_reentry_is_recognised_through_memory_after_a_reset(scene_crops, pose_model, memory):
    script = [(4, ["A", "B", None])]
    tracker = PersonTracker(pose=pose_model, memory=memory)
    first, _, _ = _run(tracker, scene_crops, script)
    known = {i.id for i in memory.instances("person")}
    assert len(known) == 2
    tracker.reset()  # forget every track: only Memory can give the ids back
    second, _, _ = _run(tracker, scene_crops, [(4, [None, "B", "A"])])
    assert second[-1]["A"] == first[-1]["A"] and second[-1]["B"] == first[-1]["B"]
    assert {i.id for i in memory.instances("person")} == known
    # and the observations were written with boxes and embeddings
    obs = memory.observations(first[-1]["A"]) if hasattr(memory, "observations") else None
    if obs is not None:
        assert len(obs) >= 4 and obs[0].embedding is not None


def test_frame_with_nobody_gives_no_persons(pose_model):
    tracker = PersonTracker(pose=pose_model)
    grey = np.full((300, 640, 3), 127, np.uint8)
    out = tracker.update(Frame(timestamp=0.0, persons=(), index=0, image=grey))
    assert out.persons == ()


def test_crop_covers_upper_body_and_the_table_in_front(scene_crops, pose_model):
    pose_model.reset()
    frame, _ = next(iter(scripted_frames(scene_crops, [(1, ["A", None, None])])))
    out = PersonTracker(pose=pose_model).update(frame)
    assert len(out.persons) == 1
    view = out.persons[0]
    _x0, y0, x1, y1 = view.box
    assert x1 <= TILE_W + 40 and y1 - y0 > 200  # head to table edge, one person's width
    kp = view.keypoints
    assert isinstance(kp, KeyPoints) and kp.xy.shape == (1, 33, 2)
    wrists = kp.xy[0, [15, 16]]
    assert (wrists[:, 1] < view.crop.shape[0]).all()  # the hands are inside the crop


@pytest.mark.parametrize(
    ("iou_shift", "same"),
    [
        (0, True),  # the same person in the same place keeps the id
        (400, True),  # the same person somewhere else (a jump, re-entry) is re-identified by appearance
    ],
)
def test_pose_tracker_unit(iou_shift, same):
    # a synthetic "pose" on a coloured image: the tracker needs no model for this
    img = np.zeros((300, 800, 3), np.uint8)
    img[:, :, 2] = 180
    xy = np.zeros((1, 33, 2), np.float32)
    xy[0, :, :] = (100, 100)
    xy[0, 11], xy[0, 12] = (60, 80), (140, 80)
    xy[0, 23], xy[0, 24] = (70, 200), (130, 200)
    vis = np.ones((1, 33), np.float32)
    tracker = PoseTracker()
    a = tracker.update(KeyPoints(xy, vis), Frame(0.0, (), image=img))
    moved = KeyPoints(xy + np.array([iou_shift, 0], np.float32), vis)
    for _ in range(7):  # beyond max_gap: position no longer counts
        tracker.update(KeyPoints.empty(), Frame(0.1, (), image=img))
    b = tracker.update(moved, Frame(1.0, (), image=img))
    assert (a.ids == b.ids) is same
