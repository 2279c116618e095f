"""Hands in person crops: the keypoint geometry, and MediaPipe Pose on real scene_009 crops."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from carma.errors import PerceptionError
from carma.perception.hands import (
    L_INDEX,
    L_PINKY,
    L_SHOULDER,
    L_WRIST,
    NOSE,
    R_INDEX,
    R_PINKY,
    R_SHOULDER,
    R_WRIST,
    HandDetector,
    observation_from_keypoints,
)


def _keypoints(
    shoulder_width: float, left_palm: tuple[float, float], vis: float = 0.9, neck: float = 40.0
) -> np.ndarray:
    kp = np.zeros((33, 3))
    kp[:, 2] = vis
    kp[NOSE, :2] = (100, 50 - neck)
    kp[L_SHOULDER, :2] = (100 + shoulder_width / 2, 50)
    kp[R_SHOULDER, :2] = (100 - shoulder_width / 2, 50)
    for i, dx in ((L_WRIST, -3), (L_INDEX, 0), (L_PINKY, 3)):
        kp[i, :2] = (left_palm[0] + dx, left_palm[1] + dx)
    for i in (R_WRIST, R_INDEX, R_PINKY):
        kp[i, :2] = (60, 150)
    return kp


@pytest.mark.parametrize(
    ("shoulder_width", "neck", "height", "expected_scale"),
    [
        (120.0, 40.0, 300, 120.0),  # normal frontal view: the shoulder width is the unit
        (20.0, 40.0, 300, 80.0),  # side view shortens the shoulders: floor at twice the nose's height
        (20.0, 40.0, 3000, 80.0),  # ... from the body, not the crop: a far person in a big crop stays small
        (0.0, 0.0, 3, 1.0),  # degenerate: never below one pixel
    ],
)
def test_scale_is_shoulder_width_with_floor(
    shoulder_width: float, neck: float, height: int, expected_scale: float
) -> None:
    obs = observation_from_keypoints(_keypoints(shoulder_width, (160, 200), neck=neck), (200, height))
    assert obs.scale == pytest.approx(expected_scale)
    assert obs.found


def test_palm_is_mean_of_wrist_index_pinky() -> None:
    obs = observation_from_keypoints(_keypoints(120, (160, 200)), (200, 300))
    left = obs.hand("left")
    assert left is not None and left.palm == pytest.approx((160, 200))


@pytest.mark.parametrize(
    ("keypoints", "error"),
    [
        (np.zeros((10, 3)), PerceptionError),  # too few landmarks
        (np.zeros((33,)), PerceptionError),  # not a table
    ],
)
def test_bad_keypoints_raise(keypoints: np.ndarray, error: type[Exception]) -> None:
    with pytest.raises(error):
        observation_from_keypoints(keypoints, (100, 100))


@pytest.mark.parametrize("image", [np.zeros((10, 10)), np.zeros((10, 10, 4), np.uint8), "not an image"])
def test_detector_rejects_non_bgr(image: object) -> None:
    with pytest.raises(PerceptionError):
        HandDetector().detect(image)  # type: ignore[arg-type]


@pytest.mark.dataset
def test_real_crop_hands_scale_and_mirror(scene_crops: list[np.ndarray], scene_dir: Path) -> None:
    # Frame 30 of scene_009: the person's right hand (image left) holds the yellow apple on
    # the table; shoulders about 120 px apart in a ~260 px wide crop.
    crop = scene_crops[23]
    detector = HandDetector()
    obs = detector.detect(crop)
    assert obs.found
    h, w = crop.shape[:2]
    assert 0.3 * w < obs.scale < 0.7 * w
    right = obs.hand("right")
    assert right is not None and right.visible
    assert right.palm[0] < w / 2 and right.palm[1] > h / 2  # image left, low: on the table
    # Same pixels -> same answer, also from a new detector (static-image mode, no tracking).
    assert detector.detect(crop.copy()) == obs
    assert HandDetector().detect(crop) == obs
    # The mirrored crop shows the hand on the other side, at the mirrored place.
    mirrored = HandDetector().detect(np.ascontiguousarray(crop[:, ::-1]))
    assert mirrored.found
    left = mirrored.hand("left")
    assert left is not None
    assert abs((w - 1 - left.palm[0]) - right.palm[0]) < 0.15 * obs.scale
    assert abs(left.palm[1] - right.palm[1]) < 0.15 * obs.scale
