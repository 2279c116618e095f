"""The training-free ``pose`` action detector: synthetic hand tracks and the real scene."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from carma.perception.action import get_detector
from carma.perception.action_pose import PoseActionDetector
from carma.perception.hands import L_INDEX, L_PINKY, L_SHOULDER, L_WRIST, NOSE, R_SHOULDER, R_WRIST
from carma.types import PersonView

CROP = np.zeros((300, 300, 3), np.uint8)


def _view(t: float, hand: tuple[float, float], person: str = "p") -> PersonView:
    """A view whose keypoints put the shoulders 100 px apart and the left hand at ``hand``."""
    kp = np.zeros((33, 3))
    kp[:, 2] = 0.9
    kp[L_SHOULDER, :2] = (200, 50)
    kp[R_SHOULDER, :2] = (100, 50)
    kp[NOSE, :2] = (150, 15)  # the head above the shoulders
    kp[R_WRIST, :2] = (90, 200)
    for i in (L_WRIST, L_INDEX, L_PINKY):
        kp[i, :2] = hand
    return PersonView(person_id=person, timestamp=t, crop=CROP, keypoints=kp)


def _run(detector: PoseActionDetector, track: list[tuple[float, tuple[float, float]]]) -> list[tuple[float, str]]:
    return [(v.timestamp, v.label) for v in (detector.update(_view(t, p)) for t, p in track) if v.trigger]


def test_reach_stop_carry_stop_triggers_each_change() -> None:
    dt = 0.25
    track: list[tuple[float, tuple[float, float]]] = []
    t = 0.0
    # rest 2 s, reach 1 s (1 shoulder width/s), still 1 s, carry 1 s further out, still 1 s
    for vx, n in [(0.0, 8), (100.0, 4), (0.0, 4), (100.0, 4), (0.0, 4)]:
        for _ in range(n):
            last = track[-1][1] if track else (220.0, 200.0)
            track.append((t, (last[0] + vx * dt, last[1])))
            t += dt
    triggers = _run(PoseActionDetector(), track)
    times = [tt for tt, _ in triggers]
    assert times[0] == 0.0  # first frame of a person: the detector has not seen anything yet
    # one trigger per motion change (start reach, stop, start carry, stop), each within 0.75 s
    for change in (2.0, 3.0, 4.0, 5.0):
        assert any(0 <= tt - change <= 0.75 for tt in times), (change, times)
    # plus at most one look-again per movement (moving for RETRIGGER_S without a trigger)
    assert 5 <= len(triggers) <= 7
    labels = [label for _, label in triggers]
    assert labels[0] == "idle" and labels[-1] == "place_down"
    assert labels.index("grasp") < labels.index("hold") < labels.index("place_down")


@pytest.mark.parametrize(
    ("track", "expected_triggers"),
    [
        # a resting hand with pose jitter of 0.05 shoulder widths never triggers after the first frame
        ([(0.25 * i, (220 + 5 * (-1) ** i, 200.0)) for i in range(20)], 1),
        # a gap of 3 s in the frames triggers again
        ([(0.25 * i, (220.0, 200.0)) for i in range(8)] + [(5.0 + 0.25 * i, (220.0, 200.0)) for i in range(4)], 2),
    ],
)
def test_jitter_and_gaps(track: list[tuple[float, tuple[float, float]]], expected_triggers: int) -> None:
    assert len(_run(PoseActionDetector(), track)) == expected_triggers


def test_persons_are_independent_and_reset_forgets() -> None:
    detector = PoseActionDetector()
    assert detector.update(_view(0.0, (220, 200), "a")).trigger
    assert detector.update(_view(0.0, (220, 200), "b")).trigger
    assert not detector.update(_view(0.25, (220, 200), "a")).trigger
    detector.reset()
    assert detector.update(_view(0.5, (220, 200), "a")).trigger


def test_registered_as_pose() -> None:
    assert isinstance(get_detector("pose"), PoseActionDetector)


@pytest.mark.dataset
@pytest.mark.slow  # a whole scene through MediaPipe; the default tier's raw-input runs use this detector
def test_triggers_cover_every_event_of_the_real_scene(scene_dir: Path) -> None:
    from carma.datasets import CarmaScene

    scene = CarmaScene.open(scene_dir)
    runs = []
    for _ in range(2):
        detector = get_detector("pose")
        runs.append(
            [(v.timestamp, v.label) for v in (detector.update(f.persons[0]) for f in scene.iter_frames()) if v.trigger]
        )
    assert runs[0] == runs[1]  # deterministic
    triggers = [t for t, _ in runs[0]]
    events = [r for rows in scene.timeline.values() for r in rows if not r.triplet.is_idle]
    assert len(events) == 6
    for event in events:
        nearest = min(abs(t - event.t) for t in triggers)
        assert nearest <= 1.0, (event.triplet.describe(), event.t, nearest)
    recorded = sum(1 for f in scene.iter_frames() if f.persons[0].trigger)
    assert len(triggers) <= recorded == 32
