"""``--match-actors``: tracked persons (person_1, person_2) mapped one-to-one to annotated ones.

The command-line cases use scene_020 (two annotated persons): a predictions folder holding
the scene's own timeline, its two persons renamed as a tracker names them and swapped.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from carma.cli import cli
from carma.datasets import CarmaScene
from carma.evaluation import flatten_timeline, score_events
from carma.evaluation.actors import assign, foreign_actors_note, match_actors
from carma.runfolder import result_name
from carma.types import TimedTriplet, Triplet

SCENE_2P = "scene_020_sf2P"


def ev(t: float, who: str, action: str, obj: str = "", on: str = "") -> TimedTriplet:
    return TimedTriplet(t=t, actor=who, triplet=Triplet(action=action, object=obj, on=on))


GT = [
    ev(10, "A", "grasp", "object_1"),
    ev(14, "A", "place_down", "object_1", "object_2"),
    ev(20, "B", "grasp", "object_3"),
    ev(25, "B", "pour", "object_3", "object_4"),
    ev(30, "B", "place_down", "object_3", "object_5"),
]


def test_two_tracked_persons_swapped_are_mapped_back() -> None:
    # person_1 did what B did, person_2 what A did: the tracker numbered them the other way round.
    pred = [ev(t.t + 1, "person_2" if t.actor == "A" else "person_1", t.triplet.action, t.triplet.object,
               t.triplet.on) for t in GT]  # fmt: skip
    assert score_events(GT, pred).counts.f1 == 0.0
    mapping = match_actors(GT, pred)
    assert mapping.mapping == {"person_1": "B", "person_2": "A"}
    assert mapping.to_json()["matched_events"] == {"person_1": 3, "person_2": 2}
    assert score_events(GT, mapping.apply(pred)).counts.f1 == 1.0
    assert mapping.describe() == "actors matched: person_1 -> B (3 events), person_2 -> A (2 events)"


def test_the_assignment_is_the_best_total_not_the_greedy_one() -> None:
    # Greedy takes p->A (3) first and leaves q->B (0): 3 in all; one-to-one best is p->B, q->A: 2 + 2.
    weights = {("p", "A"): 3, ("p", "B"): 2, ("q", "A"): 2, ("q", "B"): 0}
    mapping = assign(["p", "q"], ["A", "B"], lambda p, g: weights[(p, g)])
    assert mapping.mapping == {"p": "B", "q": "A"}


@pytest.mark.parametrize(
    ("pred", "mapped", "unmatched"),
    [
        # a third tracked person (a passer-by) matching nothing stays unmapped, keeps its name
        (
            [ev(10, "person_1", "grasp", "object_1"), ev(50, "person_3", "grasp", "object_9")],
            {"person_1": "A"},
            ("person_3",),
        ),
        # a pair that matches no event is not guessed
        ([ev(100, "person_1", "grasp", "object_1")], {}, ("person_1",)),
        # nothing predicted: nothing to map
        ([], {}, ()),
    ],
)
def test_unmatched_actors_are_left_alone(pred: list[TimedTriplet], mapped: dict, unmatched: tuple) -> None:
    mapping = match_actors(GT, pred)
    assert mapping.mapping == mapped and mapping.unmatched == unmatched
    assert [r.actor for r in mapping.apply(pred)] == [mapped.get(r.actor, r.actor) for r in pred]


@pytest.mark.parametrize(
    ("pred", "says"),
    [
        ([ev(10, "person_1", "grasp", "object_1")], True),  # none of the predicted actors is annotated
        ([ev(10, "A", "grasp", "object_1"), ev(10, "person_1", "grasp", "object_1")], False),  # one is
        ([ev(10, "person_1", "idle")], False),  # idle states no event: nothing is missed for it
    ],
)
def test_the_note_when_no_actor_is_annotated(pred: list[TimedTriplet], says: bool) -> None:
    note = foreign_actors_note(GT, pred, "out")
    assert (note is not None) == says
    if note:
        assert note.startswith("out: no predicted actor (person_1)") and "--match-actors" in note


@pytest.fixture(scope="module")
def two_persons(carma_data: Path) -> Path:
    path = carma_data / SCENE_2P
    if not path.is_dir():
        pytest.skip(f"{path} missing")
    return path


def _swapped_names(scene: CarmaScene) -> dict[str, str]:
    first, second = sorted(scene.timeline)
    return {first: "person_2", second: "person_1"}


def _swapped_run(scene_dir: Path, folder: Path) -> dict[str, str]:
    """The scene's timeline written as a run whose tracker named the persons the other way round."""
    scene = CarmaScene.open(scene_dir, need_frames=False)
    names = _swapped_names(scene)
    folder.mkdir()
    by_file: dict[str, list[dict]] = {}
    for row in flatten_timeline(scene.timeline):
        by_file.setdefault(result_name(row.t, names[row.actor], "json"), []).append(row.triplet.to_dict())
    for name, entries in by_file.items():
        (folder / name).write_text(json.dumps(entries))
    return {v: k for k, v in names.items()}


def test_eval_events_and_sequence_map_the_actors(two_persons: Path, tmp_path: Path, capsys) -> None:
    pred = tmp_path / "run"
    expected = _swapped_run(two_persons, pred)
    base = ["eval", "events", str(two_persons), "--pred", str(pred), "--json"]
    assert cli(base) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["f1"] == 0.0
    lines = captured.err.splitlines()
    assert len(lines) == 1 and "no predicted actor (person_1, person_2)" in lines[0] and "--match-actors" in lines[0]
    assert cli([*base, "--match-actors"]) == 0
    captured = capsys.readouterr()
    data = json.loads(captured.out)
    assert data["f1"] == 1.0 and captured.err == ""
    timeline = CarmaScene.open(two_persons, need_frames=False).timeline
    events = {p: sum(not r.triplet.is_idle for r in timeline[a]) for p, a in expected.items()}
    assert data["actor_mapping"] == [
        {"folder": str(pred), "mapping": expected, "matched_events": events, "unmatched": []}
    ]
    assert cli(["eval", "events", str(two_persons), "--pred", str(pred), "--match-actors"]) == 0
    text = capsys.readouterr().out
    assert f"{pred}: actors matched: person_1 -> {expected['person_1'][:8]} ({events['person_1']} events)" in text
    assert "F1 1.000" in text
    assert cli(["eval", "sequence", str(two_persons), "--pred", str(pred), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["accuracy"] == 0.0
    assert cli(["eval", "sequence", str(two_persons), "--pred", str(pred), "--json", "--match-actors"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["accuracy"] == 1.0 and data["actor_mapping"][0]["mapping"] == expected


def test_report_pred_maps_the_actors(two_persons: Path, tmp_path: Path, capsys) -> None:
    pred = tmp_path / "run"
    expected = _swapped_run(two_persons, pred)
    argv = ["report", str(two_persons), "--pred", f"mine={pred}", "--json", "--tolerance", "5"]
    assert cli(argv) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["overall"]["mine"]["f1"] == 0.0 and "--match-actors" in captured.err
    assert cli([*argv, "--match-actors"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["overall"]["mine"]["f1"] == 1.0 and data["overall"]["mine"]["sequence_accuracy"] == 1.0
    assert data["actor_mapping"][0]["mapping"] == expected
    # the published runs are scored as they are: their actors are the annotated ones
    assert data["overall"]["trigger-label-gpt-4o*"]["f1"] == pytest.approx(
        json.loads(_report_without_pred(two_persons, capsys))["overall"]["trigger-label-gpt-4o*"]["f1"]
    )


def _report_without_pred(scene: Path, capsys) -> str:
    assert cli(["report", str(scene), "--json", "--tolerance", "5"]) == 0
    return capsys.readouterr().out


def test_eval_tsr_maps_the_persons_of_the_file_names(two_persons: Path, tmp_path: Path, capsys) -> None:
    gt = two_persons / "ground_truth"
    names = _swapped_names(CarmaScene.open(two_persons, need_frames=False))
    pred = tmp_path / "pred"
    pred.mkdir()
    for path in gt.glob("*_id_*.json"):
        ts, _, person = path.stem.partition("_id_")
        shutil.copy(path, pred / f"{ts}_id_{names[person]}.json")
    assert cli(["eval", "tsr", str(pred), str(gt), "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["tsr"] == 0.0 and "no predicted actor (person_1, person_2)" in captured.err
    assert cli(["eval", "tsr", str(pred), str(gt), "--json", "--match-actors"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["tsr"] == 1.0 and data["only_in_pred"] == [] and data["only_in_gt"] == []
    assert data["actor_mapping"][0]["mapping"] == {v: k for k, v in names.items()}
