"""Decision rules of the ``local`` reasoner on measurements built by hand: no dataset needed."""

from __future__ import annotations

import numpy as np
import pytest

from carma.perception.crops import CropMeasurement
from carma.perception.hands import HandObservation
from carma.reasoner.local import BODY_SCALE_CHANGE, CARRY_DISTANCE, REACH_SPAN, _body_scale_change


def _measured(person_px: float | None) -> CropMeasurement:
    """A crop whose pose gives the person a shoulder width of ``person_px`` pixels (``None``:
    no pose), measured at the canonical scale of 120 px."""
    found = person_px is not None
    factor = 120.0 / person_px if person_px else 1.0
    hands = HandObservation(image_size=(300, 300), scale=120.0, shoulders=(150.0, 60.0), found=found)
    empty = np.zeros((4, 4, 3), np.uint8)
    return CropMeasurement(hands, (), {}, empty, empty, resample=factor)


def test_the_bound_keeps_a_lying_object_within_a_carry() -> None:
    # An object lying REACH_SPAN from the shoulders seems to move by CARRY_DISTANCE when the
    # person's size changes by the bound.
    assert pytest.approx(CARRY_DISTANCE) == REACH_SPAN * (1.0 - 1.0 / BODY_SCALE_CHANGE)


@pytest.mark.parametrize(
    ("sizes", "low", "high"),
    [
        ([110.0, 112.0, 108.0, 111.0], 1.0, 1.0),  # seated, working: within the pose's error
        ([116.0, 102.6, 133.6, 146.4], BODY_SCALE_CHANGE, 2.0),  # standing up to leave
        ([110.0, 37.0, 112.0, 111.0], 1.0, 1.0),  # one failed pose (a tiny skeleton) is left out
        ([None, None, 110.0, None], 1.0, 1.0),  # one pose: nothing to compare
        ([40.0, 44.0, 46.0, 47.0], 1.0, BODY_SCALE_CHANGE),  # small tiles: 1.18 is pose noise at 40 px
        ([100.0, 108.0, 118.0, 125.0], 1.0, BODY_SCALE_CHANGE),  # leaning while reaching: 1.25 raw
    ],
)
def test_body_scale_change(sizes: list[float | None], low: float, high: float) -> None:
    change = _body_scale_change([_measured(v) for v in sizes])
    assert low <= change <= high, change
