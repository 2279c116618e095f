"""Event matching rules, table-driven, and the published figures on scene_009."""

from __future__ import annotations

from pathlib import Path

import pytest

from carma.datasets import CarmaScene
from carma.evaluation import flatten_timeline, score_events
from carma.types import TimedTriplet, Triplet

P, Q = "p1", "p2"


def ev(t: float, action: str, obj: str = "", on: str = "", who: str = P, robot: bool = False) -> TimedTriplet:
    return TimedTriplet(t=t, actor=who, triplet=Triplet(action=action, object=obj, on=on, robot_interaction=robot))


@pytest.mark.parametrize(
    ("gt", "pred", "tolerance", "expected"),
    [
        # exact hit
        ([ev(10, "grasp", "o1")], [ev(10, "grasp", "o1")], 5.0, (1, 0, 0)),
        # tolerance edge is inclusive
        ([ev(10, "grasp", "o1")], [ev(15, "grasp", "o1")], 5.0, (1, 0, 0)),
        # just past the edge: a miss and a false positive
        ([ev(10, "grasp", "o1")], [ev(15.01, "grasp", "o1")], 5.0, (0, 1, 1)),
        # synonyms: grasp, pick_up and hold are one class; place = place_down; fill = pour
        ([ev(10, "grasp", "o1")], [ev(11, "hold", "o1")], 5.0, (1, 0, 0)),
        ([ev(10, "pick_up", "o1")], [ev(11, "grasp", "o1")], 5.0, (1, 0, 0)),
        ([ev(10, "place_down", "o1", "o2")], [ev(11, "place", "o1", "o2")], 5.0, (1, 0, 0)),
        ([ev(10, "pour", "o1", "o3")], [ev(11, "fill", "o1", "o3")], 5.0, (1, 0, 0)),
        # a missing `on` is not a match for a placement on something
        ([ev(10, "place_down", "o1", "o2")], [ev(10, "place_down", "o1")], 5.0, (0, 1, 1)),
        # wrong object
        ([ev(10, "grasp", "o1")], [ev(10, "grasp", "o2")], 5.0, (0, 1, 1)),
        # robot interaction must agree
        ([ev(10, "handover", "o1")], [ev(10, "handover", "o1", robot=True)], 5.0, (0, 1, 1)),
        # one prediction never matches two events
        ([ev(10, "grasp", "o1"), ev(12, "hold", "o1")], [ev(11, "grasp", "o1")], 5.0, (1, 0, 1)),
        # the nearest unused prediction is taken
        ([ev(10, "grasp", "o1")], [ev(6, "grasp", "o1"), ev(9.5, "grasp", "o1")], 5.0, (1, 1, 0)),
        # idle is dropped from ground truth and predictions
        ([ev(1, "idle"), ev(10, "grasp", "o1")], [ev(1, "idle"), ev(10, "grasp", "o1")], 5.0, (1, 0, 0)),
        # several persons are matched separately
        ([ev(10, "grasp", "o1", who=P)], [ev(10, "grasp", "o1", who=Q)], 5.0, (0, 1, 1)),
        (
            [ev(10, "grasp", "o1", who=P), ev(10, "grasp", "o2", who=Q)],
            [ev(11, "grasp", "o2", who=Q), ev(11, "grasp", "o1", who=P)],
            5.0,
            (2, 0, 0),
        ),
        # empty predictions and empty ground truth
        ([ev(10, "grasp", "o1")], [], 5.0, (0, 0, 1)),
        ([], [ev(10, "grasp", "o1")], 5.0, (0, 1, 0)),
        ([], [], 5.0, (0, 0, 0)),
    ],
)
def test_matching_rules(
    gt: list[TimedTriplet], pred: list[TimedTriplet], tolerance: float, expected: tuple[int, int, int]
) -> None:
    c = score_events(gt, pred, tolerance).counts
    assert (c.tp, c.fp, c.fn) == expected


def test_f1_and_per_role() -> None:
    gt = [ev(10, "grasp", "o1"), ev(20, "place_down", "o1", "o2")]
    pred = [ev(10, "grasp", "o1"), ev(20, "place_down", "o1", "o3")]
    result = score_events(gt, pred).to_json()
    assert result["f1"] == pytest.approx(0.5)
    assert result["per_role"]["action"] == pytest.approx(1.0)
    assert result["per_role"]["on"] == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("run", "tp", "fp", "fn", "f1"),
    [
        ("trigger-label-gpt-4o-0", 5, 6, 1, 0.588),
        ("gpt-5-0", 1, 12, 5, 0.105),
        ("trigger-label-full-gemini-2.5-flash-0", 5, 8, 1, 0.526),
    ],
)
def test_published_runs(scene_dir: Path, run: str, tp: int, fp: int, fn: int, f1: float) -> None:
    scene = CarmaScene.open(scene_dir)
    c = score_events(flatten_timeline(scene.timeline), scene.run(run).results).counts
    assert (c.tp, c.fp, c.fn) == (tp, fp, fn)
    assert c.f1 == pytest.approx(f1, abs=5e-4)
