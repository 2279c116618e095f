"""Decision rules of the ``local`` reasoner on measurements built by hand: no dataset needed."""

from __future__ import annotations

import numpy as np
import pytest

from carma.perception.crops import CropMeasurement, HandContent
from carma.perception.hands import HandObservation
from carma.reasoner.local_state import BODY_SCALE_CHANGE, CARRY_DISTANCE, REACH_SPAN, body_scale_change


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
    change = body_scale_change([_measured(v) for v in sizes])
    assert low <= change <= high, change


def _crop_with_hand(rel: tuple[float, float], holds: bool, person_px: float = 110.0) -> CropMeasurement:
    """A crop with one right hand at ``rel`` (shoulder widths from the shoulders), holding
    ``fruit`` there or nothing."""
    sx, sy = 150.0, 60.0
    point = (sx + rel[0] * 120.0, sy + rel[1] * 120.0)
    content = HandContent(
        side="right",
        grasp=point,
        shares={"fruit": 1.0 if holds else 0.0},
        visibility=1.0,
        centroids={"fruit": point} if holds else {},
    )
    hands = HandObservation(image_size=(300, 300), scale=120.0, shoulders=(sx, sy), found=True)
    empty = np.zeros((4, 4, 3), np.uint8)
    return CropMeasurement(hands, (content,), {}, empty, empty, resample=120.0 / person_px)


#: The hand's path over the window: at the fruit's resting place (0, 1.5) empty, then with
#: the fruit, slowly (0.27 shoulder widths within the window, 0.36 from the resting place).
SLOW = [((0.0, 1.5), False), ((0.1, 1.5), True), ((0.2, 1.45), True), ((0.35, 1.4), True)]
#: The fruit's colour in a hand held still above the table (in front of the chest).
STILL_UP = [((0.3, 0.7), True)] * 4
#: A quick carry, lifting the fruit off the table.
QUICK = [((0.0, 1.5), False), ((0.1, 1.4), True), ((0.4, 1.1), True), ((0.7, 0.8), True)]


@pytest.mark.parametrize(
    ("path", "rest", "sizes", "action"),
    [
        (SLOW, (0.0, 1.5), None, "grasp"),  # slow, but away from where it lay: taken
        (SLOW, None, None, "idle"),  # slow, and nothing known of where it lay: not judged a carry
        # The same colour in a hand that never came near where the fruit lies: not the fruit.
        ([((0.1 + 2.0, 1.5), h) for (_, _), h in SLOW], (0.0, 1.5), None, "idle"),
        (QUICK, (0.0, 1.5), None, "grasp"),
        # Held still above the table, in front of the body: its colour may be the clothes'.
        (STILL_UP, None, None, "idle"),
        # ... unless a hand was seen where the fruit lay: then it was lifted from there.
        (STILL_UP, (0.3, 1.0), None, "grasp"),
        # The person's size changes 1.5x in the window (standing up): no carry judged.
        (QUICK, (0.0, 1.5), [110.0, 125.0, 145.0, 165.0], "idle"),
    ],
)
def test_carry(
    path: list[tuple[tuple[float, float], bool]],
    rest: tuple[float, float] | None,
    sizes: list[float] | None,
    action: str,
) -> None:
    from types import SimpleNamespace

    from carma.reasoner.local import LocalReasoner
    from carma.reasoner.local_free import while_free
    from carma.reasoner.local_state import PersonState

    sizes = sizes or [110.0] * len(path)
    analyses = [_crop_with_hand(p, h, s) for (p, h), s in zip(path, sizes, strict=True)]
    state = PersonState(rest={"fruit": rest} if rest else {})
    reasoner = LocalReasoner()
    try:
        triplet, confidence, evidence = while_free(
            reasoner.measurer,
            {},
            SimpleNamespace(person_id="p"),  # type: ignore[arg-type]
            analyses,
            ["fruit"],
            evidence={},
            world=None,
            times=[],
            released={},
            state=state,
        )
    finally:
        reasoner.close()
    assert triplet.action == action, evidence
    assert triplet.object == ("fruit" if action == "grasp" else "")
    assert 0.0 <= confidence <= (1.0 if action == "grasp" else 0.5)


def _still_hand(person_px: float) -> CropMeasurement:
    """A crop whose pose gives the person ``person_px`` pixels of shoulder width, its right
    hand at the same place of the crop as given (60, 70 px from the shoulders) in each."""
    factor = 120.0 / person_px
    sx, sy = 25.0 * factor, 10.0 * factor
    hand = (sx + 60.0 * factor, sy + 70.0 * factor)
    content = HandContent(side="right", grasp=hand, shares={"fruit": 1.0}, visibility=1.0, centroids={"fruit": hand})
    hands = HandObservation(image_size=(300, 300), scale=120.0, shoulders=(sx, sy), found=True)
    empty = np.zeros((4, 4, 3), np.uint8)
    return CropMeasurement(hands, (content,), {}, empty, empty, resample=factor)


def test_a_pose_whose_width_jitters_within_its_error_does_not_move_a_still_hand() -> None:
    from carma.perception.crops_types import distance
    from carma.reasoner.local_state import steady_unit

    # Widths of a person seen small (a 128 px tile), within the pose's error of each other.
    window = [_still_hand(v) for v in (49.0, 44.4, 45.9, 42.3)]
    assert body_scale_change(window) == 1.0
    own = [a.rel(a.contents[0].grasp) for a in window]
    assert distance(own[0], own[-1]) > 0.2  # each crop's own width: the still hand "travels"
    steady = steady_unit(window)
    rel = [a.rel(a.contents[0].grasp) for a in steady]
    assert max(distance(rel[0], p) for p in rel) < 1e-9
    assert rel[0] == pytest.approx((60.0 / 45.15, 70.0 / 45.15))  # in the window's median width
    for a, before in zip(steady, window, strict=True):
        assert a.pixel(a.rel(a.contents[0].grasp)) == pytest.approx(before.contents[0].grasp)
    # A person standing up changes size beyond the pose's error: each crop keeps its own.
    moving = [_still_hand(v) for v in (110.0, 125.0, 145.0, 165.0)]
    assert steady_unit(moving) == moving


def test_what_a_person_put_down_last_is_their_placement_and_what_they_let_go_at_rest() -> None:
    from carma.reasoner.local_state import PersonState
    from carma.types import Triplet

    state = PersonState()
    assert state.put_down() == set()
    state.last_place = Triplet("place_down", "apple", on="plate")
    state.rested = "orange"
    assert state.put_down() == {"apple", "orange"}


def _located(obj: str, centre: tuple[float, float], score: float):  # type: ignore[no-untyped-def]
    from carma.perception.localize import ObjectLocation

    box = (centre[0] - 10.0, centre[1] - 10.0, centre[0] + 10.0, centre[1] + 10.0)
    return ObjectLocation(obj, box, box, centre, score, score, score, 1.0)


@pytest.mark.parametrize(
    ("score", "at_hand", "where", "lies"),
    [
        (0.64, 0.47, (1.2, 1.3), True),  # a squeezed view: below ELSEWHERE_SCORE, yet far better there
        (0.64, 0.60, (1.2, 1.3), False),  # about as good at the hand: which one is not told
        (0.45, 0.20, (1.2, 1.3), False),  # no clear sighting anywhere
        (0.80, 0.40, (0.2, 1.35), False),  # localised at the hand itself: that is the held one
        (0.80, 0.40, (1.2, 0.6), False),  # in front of the body: clothes of its colour, not lying
    ],
)
def test_an_object_that_matches_better_lying_on_the_table_is_not_carried(
    score: float, at_hand: float, where: tuple[float, float], lies: bool
) -> None:
    from carma.reasoner.local_free import lies_on_table

    hand = HandContent(
        side="right",
        grasp=(150.0, 60.0 + 1.3 * 120.0),
        shares={"fruit": 1.0},
        visibility=1.0,
        matches={"fruit": at_hand},
    )
    hands = HandObservation(image_size=(300, 300), scale=120.0, shoulders=(150.0, 60.0), found=True)
    empty = np.zeros((4, 4, 3), np.uint8)
    seen = {"fruit": _located("fruit", (150.0 + where[0] * 120.0, 60.0 + where[1] * 120.0), score)}
    assert lies_on_table(CropMeasurement(hands, (hand,), seen, empty, empty), "fruit", hand) is lies
    assert lies_on_table(CropMeasurement(hands, (hand,), {}, empty, empty), "fruit", hand) is False


def test_what_lies_clearly_elsewhere_is_no_support() -> None:
    from carma.reasoner.local_holding import lying_elsewhere
    from carma.reasoner.local_state import PersonState

    hands = HandObservation(image_size=(300, 300), scale=120.0, shoulders=(150.0, 60.0), found=True)
    empty = np.zeros((4, 4, 3), np.uint8)
    placed = (150.0 + 1.5 * 120.0, 60.0 + 1.5 * 120.0)  # where the orange is put down
    locations = {
        "apple": _located("apple", (150.0, 60.0 + 1.2 * 120.0), 0.64),  # lying across the table
        "bowl": _located("bowl", (placed[0] + 0.2 * 120.0, placed[1]), 0.7),  # right under it
        "banana": _located("banana", (150.0, 60.0 + 1.3 * 120.0), 0.4),  # not clearly seen
        "plate": _located("plate", (150.0 - 0.8 * 120.0, 60.0 + 1.3 * 120.0), 0.6),  # away from its rest
    }
    a = CropMeasurement(hands, (), locations, empty, empty)
    ids = ["apple", "bowl", "banana", "plate", "cup"]
    # The person saw the apple rest where it lies now and the plate elsewhere.
    state = PersonState(rest={"apple": (0.0, 1.2), "plate": (1.0, 1.3)})
    assert lying_elsewhere(a, placed, ids, state) == ["apple"]
    # Nothing known of where things rest: what is clearly seen away from it is elsewhere.
    assert lying_elsewhere(a, placed, ids, PersonState()) == ["apple", "plate"]
