"""World-state grounding: sequences of answers and the events they must yield, and properties.

Each case is a small story told by answers, with the events a person watching the table
would record (the rules are in carma.memory.grounding's docstring).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carma.cli import cli
from carma.config import Configuration, RunConfig
from carma.datasets import CarmaScene
from carma.errors import ConfigError
from carma.evaluation import flatten_timeline, score_events
from carma.memory.grounding import GroundingRules, ground_answers, parse_write_rule
from carma.pipeline import run_pipeline
from carma.types import TimedTriplet, Triplet

A, B = "person_a", "person_b"
OBJECTS = ["object_1", "object_2", "object_3"]


def ans(
    t: float, who: str, action: str, obj: str = "", on: str = "", robot: bool = False, to: str = ""
) -> TimedTriplet:
    return TimedTriplet(t, who, Triplet(action, obj, on, robot_interaction=robot, receiver=to))


def story(events: list[TimedTriplet]) -> list[tuple[str, str, str, str, bool]]:
    return [(e.actor, e.triplet.action, e.triplet.object, e.triplet.on, e.triplet.robot_interaction) for e in events]


@pytest.mark.parametrize(
    ("answers", "expected"),
    [
        # flicker through idle: hold, idle, hold again is one holding, then the placement
        (
            [
                ans(1, A, "hold", "object_1"),
                ans(2, A, "idle"),
                ans(3, A, "hold", "object_1"),
                ans(5, A, "place_down", "object_1", "object_2"),
            ],
            [(A, "hold", "object_1", "", False), (A, "place_down", "object_1", "object_2", False)],
        ),
        # the release seen again: a hold right after the place, and the place repeated, are no events
        (
            [
                ans(1, A, "grasp", "object_1"),
                ans(3, A, "place_down", "object_1", "object_2"),
                ans(4, A, "hold", "object_1"),
                ans(6, A, "place_down", "object_1", "object_2"),
            ],
            [(A, "grasp", "object_1", "", False), (A, "place_down", "object_1", "object_2", False)],
        ),
        # a real re-grasp much later is an event
        (
            [
                ans(1, A, "grasp", "object_1"),
                ans(3, A, "place_down", "object_1", "object_2"),
                ans(20, A, "grasp", "object_1"),
            ],
            [
                (A, "grasp", "object_1", "", False),
                (A, "place_down", "object_1", "object_2", False),
                (A, "grasp", "object_1", "", False),
            ],
        ),
        # missed grasp before a place: the place implies it
        (
            [ans(2, A, "place_down", "object_1", "object_2")],
            [(A, "grasp", "object_1", "", False), (A, "place_down", "object_1", "object_2", False)],
        ),
        # a place_down of one object while holding another is a misnamed object: dropped
        (
            [ans(1, A, "hold", "object_1"), ans(2, A, "place_down", "object_3", "object_2")],
            [(A, "hold", "object_1", "", False)],
        ),
        # two people and a handover: B's hold is the receiving side; B then places it
        (
            [
                ans(1, A, "grasp", "object_1"),
                ans(2, B, "grasp", "object_2"),
                ans(3, A, "handover", "object_1", to=B),
                ans(3.5, B, "hold", "object_1"),
                ans(5, B, "place_down", "object_1", "object_3"),
            ],
            [
                (A, "grasp", "object_1", "", False),
                (B, "grasp", "object_2", "", False),
                (A, "handover", "object_1", "", False),
                (B, "hold", "object_1", "", False),
                (B, "place_down", "object_1", "object_3", False),
            ],
        ),
        # someone cannot put down what another holds
        (
            [ans(1, A, "grasp", "object_1"), ans(2, B, "place_down", "object_1", "object_2")],
            [(A, "grasp", "object_1", "", False)],
        ),
        # the robot takes an object: a handover with the robot puts it in the robot hand, so the
        # person's later place_down of it is impossible; taking it back from the robot is possible
        (
            [
                ans(1, A, "grasp", "object_1"),
                ans(2, A, "handover", "object_1", robot=True),
                ans(3, A, "place_down", "object_1", "object_2"),
                ans(9, A, "hold", "object_1"),
            ],
            [
                (A, "grasp", "object_1", "", False),
                (A, "handover", "object_1", "", True),
                (A, "hold", "object_1", "", False),
            ],
        ),
        # the robot joins a holding (e.g. pours into the held cup): an event; the same again is not
        (
            [
                ans(1, A, "hold", "object_1"),
                ans(4, A, "hold", "object_1", robot=True),
                ans(5, A, "hold", "object_1", robot=True),
            ],
            [(A, "hold", "object_1", "", False), (A, "hold", "object_1", "", True)],
        ),
        # a pour needs a held container: from the held jug it is an event; of a jug another holds it is not
        (
            [
                ans(1, A, "grasp", "object_1"),
                ans(3, A, "pour", "object_1", "object_2"),
                ans(4, B, "pour", "object_1", "object_3"),
            ],
            [(A, "grasp", "object_1", "", False), (A, "pour", "object_1", "object_2", False)],
        ),
        # ... and a pour from a jug lying free implies its missed grasp
        (
            [ans(3, A, "pour", "object_1", "object_2")],
            [(A, "grasp", "object_1", "", False), (A, "pour", "object_1", "object_2", False)],
        ),
        # an object the scene does not know is never recorded
        ([ans(1, A, "grasp", "object_9")], []),
    ],
)
def test_answers_yield_events(answers: list[TimedTriplet], expected: list[tuple[str, str, str, str, bool]]) -> None:
    result = ground_answers(answers, objects=OBJECTS)
    assert story(result.events) == expected
    assert len(result.decisions) == len(answers) and all(d.reason for d in result.decisions)


def test_a_repaired_grasp_is_dated_before_its_place_down_and_reasons_are_recorded() -> None:
    # nothing known before: the grasp is dated one carry (GroundingRules.carry_s) earlier
    result = ground_answers([ans(5, A, "place_down", "object_1")], objects=OBJECTS)
    grasp, place = result.events
    assert (grasp.triplet.action, place.triplet.action) == ("grasp", "place_down")
    assert grasp.t == 5 - GroundingRules().carry_s and place.t == 5
    (decision,) = result.changed
    assert decision.decision == "repaired" and "missed" in decision.reason
    data = json.loads(json.dumps(decision.to_json()))
    assert [(e["action"], e["t"]) for e in data["events"]] == [("grasp", grasp.t), ("place_down", 5)]
    # the person's last event 0.4 s before: the grasp lies between it and the place_down, never at either
    result = ground_answers(
        [
            ans(1, A, "grasp", "object_2"),
            ans(4.6, A, "place_down", "object_2", "object_3"),
            ans(5, A, "place_down", "object_1"),
        ],
        objects=OBJECTS,
    )
    times = {(e.triplet.action, e.triplet.object): e.t for e in result.events}
    assert 4.6 < times[("grasp", "object_1")] < 5 and times[("grasp", "object_1")] == pytest.approx(4.8)


def test_support_flicker_is_one_placement_corrected() -> None:
    # configuration 3's answers of scene_009 at 725.61-726.15 and 730.42, as hand-built answers:
    # object_1 put on object_5, "then" object_2, "then" object_5 within 0.54 s; later object_2,
    # which lies on object_5 since 710.41, is said to be put down on object_5 again
    answers = [
        ans(709.61, A, "hold", "object_2"),
        ans(710.41, A, "place_down", "object_2", "object_5"),
        ans(724.28, A, "hold", "object_1"),
        ans(725.61, A, "place_down", "object_1", "object_5"),
        ans(725.88, A, "place_down", "object_1", "object_2"),
        ans(726.15, A, "place_down", "object_1", "object_5"),
        ans(730.42, A, "place_down", "object_2", "object_5"),
    ]
    result = ground_answers(answers, objects=[*OBJECTS, "object_4", "object_5"])
    assert story(result.events) == [
        (A, "hold", "object_2", "", False),
        (A, "place_down", "object_2", "object_5", False),
        (A, "hold", "object_1", "", False),
        (A, "place_down", "object_1", "object_5", False),
    ]
    assert [e.t for e in result.events] == [709.61, 710.41, 724.28, 725.61]
    kinds = [d.decision for d in result.decisions]
    assert kinds == ["accepted", "accepted", "accepted", "accepted", "corrected", "corrected", "rejected"]
    second = result.decisions[4].to_json()
    assert second["corrects"] == {**Triplet("place_down", "object_1", "object_2").to_dict(), "t": 725.61}
    assert "already lies on object_5" in result.decisions[6].reason
    # the corrected support is what is recorded, when the last report differs from the first
    result = ground_answers(answers[2:5], objects=[*OBJECTS, "object_4", "object_5"])
    assert story(result.events)[-1] == (A, "place_down", "object_1", "object_2", False)
    assert result.events[-1].meta["corrected_at"] == 725.88 and result.events[-1].meta["grounding"] == "corrected"
    # past the correction time, a placement on another support is a new one (a missed grasp)
    late = ground_answers(
        [*answers[2:4], ans(729.0, A, "place_down", "object_1", "object_2")], objects=[*OBJECTS, "object_5"]
    )
    assert [e.triplet.action for e in late.events] == ["hold", "place_down", "grasp", "place_down"]


# -- properties -------------------------------------------------------------------------

ACTIONS = ["idle", "grasp", "hold", "place_down", "pour", "handover", "pick_up"]
answer_st = st.builds(
    ans,
    t=st.floats(0, 60, allow_nan=False),
    who=st.sampled_from([A, B]),
    action=st.sampled_from(ACTIONS),
    obj=st.sampled_from(["", *OBJECTS]),
    on=st.sampled_from(["", *OBJECTS]),
    robot=st.booleans(),
)


@settings(deadline=None)
@given(st.lists(answer_st, max_size=25))
def test_grounding_is_idempotent_and_invents_no_id(answers: list[TimedTriplet]) -> None:
    once = ground_answers(answers, objects=OBJECTS).events
    twice = ground_answers(once, objects=OBJECTS).events
    assert story(twice) == story(once)
    named = {x for a in answers for x in (a.triplet.object, a.triplet.on) if x}
    assert {x for e in once for x in (e.triplet.object, e.triplet.on) if x} <= named


def _possible(draw: st.DrawFn) -> list[TimedTriplet]:
    """A physically consistent story: each person grasps a free object, maybe pours from it,
    and puts it down somewhere later; no repeats, no flicker."""
    out: list[TimedTriplet] = []
    t = 0.0
    free = list(OBJECTS)
    for _ in range(draw(st.integers(0, 4))):
        who = draw(st.sampled_from([A, B]))
        obj = draw(st.sampled_from(free))
        t += draw(st.floats(0.5, 3))
        out.append(ans(t, who, "grasp", obj))
        if draw(st.booleans()):
            t += draw(st.floats(0.5, 3))
            out.append(ans(t, who, "pour", obj, draw(st.sampled_from([o for o in OBJECTS if o != obj]))))
        t += draw(st.floats(0.5, 3))
        out.append(ans(t, who, "place_down", obj, draw(st.sampled_from(["", *[o for o in OBJECTS if o != obj]]))))
        t += 10.0  # well past any release
    return out


@settings(deadline=None)
@given(st.composite(_possible)())
def test_with_no_impossible_answer_nothing_changes(answers: list[TimedTriplet]) -> None:
    result = ground_answers(answers, objects=OBJECTS)
    assert result.changed == []
    assert story(result.events) == story(answers)


def test_write_rule_is_a_named_value(scene_dir: Path, tmp_path: Path) -> None:
    assert parse_write_rule("grounded") == "grounded"
    with pytest.raises(ConfigError, match="unknown write rule 'magic'"):
        RunConfig(scene=scene_dir, configuration=Configuration.TRIGGER, write_rule="magic")


@pytest.mark.dataset
def test_both_write_rules_through_carma_run(scene_dir: Path, tmp_path: Path) -> None:
    # replaying the published gpt-4o answers: the paper's rule writes what the published run
    # wrote (the published scores), grounding only drops answers and is scored at least as well
    folder = scene_dir / "runs" / "trigger-label-gpt-4o-0"
    gt = flatten_timeline(CarmaScene.open(scene_dir).timeline)
    published = score_events(gt, CarmaScene.open(scene_dir).run("trigger-label-gpt-4o-0").results).counts
    scores = {}
    for rule in ("answer-changes", "grounded"):
        out = tmp_path / rule
        config = RunConfig(
            scene=scene_dir,
            configuration=Configuration.TRIGGER_LABEL_PREV,
            reasoner=f"replay:{folder}",
            out=out,
            write_rule=rule,
        )
        result = run_pipeline(config)
        scores[rule] = score_events(gt, result.triplets).counts
    assert (scores["answer-changes"].tp, scores["answer-changes"].fp) == (published.tp, published.fp)
    assert scores["grounded"].fp < scores["answer-changes"].fp and scores["grounded"].f1 > published.f1
    records = [json.loads(line) for line in (tmp_path / "grounded" / "grounding.jsonl").read_text().splitlines()]
    assert records and all(r["decision"] in ("rejected", "repaired") and r["reason"] for r in records)


@pytest.mark.dataset
def test_carma_ground_and_grounded_scores(scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = scene_dir / "runs" / "trigger-label-gpt-4o-0"
    out = tmp_path / "g"
    assert cli(["ground", str(run), "--scene", str(scene_dir), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["answers"] == 11 and summary["events"] < 11
    assert len(list(out.glob("*_id_*.json"))) > 0 and (out / "grounding.jsonl").exists()
    assert cli(["eval", "events", str(scene_dir), "--pred", str(out), "--json"]) == 0
    from_files = json.loads(capsys.readouterr().out)
    assert cli(["eval", "events", str(scene_dir), "--run", "trigger-label-gpt-4o-0", "--grounded", "--json"]) == 0
    both = json.loads(capsys.readouterr().out)
    assert (both["tp"], both["fp"]) == (5, 6)  # raw, as published
    assert (both["grounded"]["tp"], both["grounded"]["fp"]) == (from_files["tp"], from_files["fp"])
    # the folder is never overwritten silently
    assert cli(["ground", str(run), "--scene", str(scene_dir), "--out", str(out)]) == 2


#: Event F1 of every published family grounded before placements could be corrected and
#: missed grasps were dated (3 decimals, rounded down): grounding must not fall below them.
GROUNDED_BEFORE = {
    5.0: {
        "trigger-label-gpt-4o*": 0.686,
        "trigger-label-gpt-5*": 0.671,
        "trigger-label-gemini-2.5-flash*": 0.520,
        "trigger-label-full-gpt-4o*": 0.502,
        "trigger-label-full-gpt-5*": 0.517,
        "trigger-label-full-gemini-2.5-flash*": 0.453,
        "gpt-4o*": 0.325,
        "gpt-5*": 0.387,
        "gemini-2.5-flash*": 0.266,
    },
    1.0: {
        "trigger-label-gpt-4o*": 0.465,
        "trigger-label-gpt-5*": 0.503,
        "trigger-label-gemini-2.5-flash*": 0.355,
        "trigger-label-full-gpt-4o*": 0.357,
        "trigger-label-full-gpt-5*": 0.359,
        "trigger-label-full-gemini-2.5-flash*": 0.342,
        "gpt-4o*": 0.236,
        "gpt-5*": 0.278,
        "gemini-2.5-flash*": 0.203,
    },
}


@pytest.mark.dataset
def test_every_published_family_scores_higher_grounded(carma_data: Path) -> None:
    # over the 16 scenes, at ±5 s and ±1 s: above the raw answers, and not below the figures before
    from carma.datasets import find_scenes
    from carma.evaluation.report import score_dataset
    from carma.memory.grounding import ground_scene

    scenes = [CarmaScene.open(p, need_frames=False) for p in find_scenes(carma_data)]
    if len(scenes) < 16:
        pytest.skip("needs the 16 public scenes")
    for report in score_dataset(scenes, (5.0, 1.0), variants={"grounded": ground_scene}):
        families = [f for f in report.families if not f.endswith(" grounded") and f.endswith("*")]
        assert set(families) == set(GROUNDED_BEFORE[report.tolerance])
        for family in families:
            raw = report.overall[family].result.counts.f1
            grounded = report.overall[f"{family} grounded"].result.counts.f1
            assert grounded > raw, (report.tolerance, family)
            assert grounded >= GROUNDED_BEFORE[report.tolerance][family], (report.tolerance, family, grounded)
