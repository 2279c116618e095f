"""What is under a placed object (``CropMeasurer.support``) and what can carry what
(``CropMeasurer.larger``), on composed images: no dataset needed."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from carma.perception.crops import CropMeasurement, CropMeasurer
from carma.perception.hands import HandObservation

TABLE = (250, 250, 250)
PLATE = (205, 192, 180)  # a pale, faintly blue plate (BGR)
FRUIT = (40, 35, 160)  # a red fruit
FRUIT_R = 12
CENTRE = (160, 150)


def _reference(colour: tuple[int, int, int], radius: int) -> np.ndarray:
    img = np.full((80, 80, 3), TABLE, np.uint8)
    cv2.circle(img, (40, 40), radius, colour, -1)
    return img


def _measurer() -> CropMeasurer:
    m = CropMeasurer()
    m.set_references([("fruit", _reference(FRUIT, 12)), ("plate", _reference(PLATE, 34))])
    return m


def _scene(plate: bool, shadow: int) -> CropMeasurement:
    """A table seen from above: optionally a plate under the fruit, and the fruit's (and the
    placing hand's) shadow reaching ``shadow`` pixels from its centre, on whatever is there."""
    img = np.full((300, 320, 3), TABLE, np.uint8)
    if plate:
        cv2.circle(img, CENTRE, 60, PLATE, -1)
    if shadow:
        shade = np.zeros(img.shape[:2], np.uint8)
        cv2.circle(shade, CENTRE, shadow, (1,), -1)
        img[shade > 0] = (img[shade > 0] * 0.55).astype(np.uint8)
    cv2.circle(img, CENTRE, FRUIT_R, FRUIT, -1)
    hands = HandObservation(image_size=(320, 300), scale=120.0, shoulders=(160.0, 0.0), found=True)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    lab = cv2.cvtColor(img, cv2.COLOR_BGR2LAB)
    return CropMeasurement(hands, (), {}, hsv, lab, img, None, 1.0)


@pytest.mark.parametrize(
    ("plate", "shadow", "expected"),
    [
        (True, 0, "plate"),  # a plate in full light around the fruit
        # The shadow covers most of the ring: a pale plate in shadow looks like the table in
        # shadow, so only the lit plate beyond it tells (it used to count as table: 0.28).
        (True, 32, "plate"),
        (False, 0, ""),  # on the bare table
        (False, 32, ""),  # on the bare table, in its shadow: the lit table beyond tells
        (True, 40, ""),  # the whole ring in shadow: no evidence of a support, so none
    ],
)
def test_support_is_told_by_the_lit_pixels_around_the_object(plate: bool, shadow: int, expected: str) -> None:
    m = _measurer()
    support, share, shares = m.support(_scene(plate, shadow), CENTRE, "fruit", ["fruit", "plate"], float(FRUIT_R))
    assert support == expected, shares
    assert 0.0 <= share <= 1.0


@pytest.mark.parametrize(
    ("refs_keep_size", "ref_ratio", "scene_ratio", "expected"),
    [
        (True, 3.6, None, True),  # same camera, the scene has not shown both: references decide
        (True, 3.6, 1.98, True),  # scene's sizes off by a scale step: no veto while larger
        (True, 3.6, 0.9, False),  # the scene shows it no larger: vetoed
        (True, 1.5, 3.0, False),  # the references (exact silhouettes) say it is not larger
        (False, 1.0, None, True),  # tiles of one shape, nothing measured: anything may carry
        (False, 1.0, 2.5, True),  # tiles: the scene's sizes decide
        (False, 1.0, 1.5, False),
    ],
)
def test_what_is_larger(refs_keep_size: bool, ref_ratio: float, scene_ratio: float | None, expected: bool) -> None:
    m = _measurer()
    m.scale.refs_keep_size = refs_keep_size
    _, area, table_l = m.ref_colours["fruit"]
    m.ref_colours["plate"] = (m.ref_colours["plate"][0], area * ref_ratio, table_l)
    if scene_ratio is not None:
        m.scale.calibration = {"fruit": (0.03, 0.44, 120.0), "plate": (0.03 * scene_ratio, 0.44, 120.0)}
    assert m.larger("plate", "fruit") is expected
