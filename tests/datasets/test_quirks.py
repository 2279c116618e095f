"""The real annotations' quirks are read as meant, one warning per file; other errors still fail.

The quirks are those the dataset README lists (seen in scene_021, 0290, 033, 034, 041,
043, 044): whitespace-padded actions, ``robot_interaction`` as the string ``"True"``, an
empty action meaning idle. Every case writes its own small file.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import pytest

from carma.datasets import read_result_folder, read_timeline, read_triplet_file
from carma.errors import DatasetError
from carma.types import Triplet


def _write(path: Path, data: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


def _entry(**fields: Any) -> dict[str, Any]:
    return {"object": "object_1", "action": "grasp", "robot_interaction": False, "on": "", **fields}


def _warnings(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


@pytest.mark.parametrize(
    ("entry", "expected", "said"),
    [
        # a tab before the action (scene_0290 at 1742837872.84)
        (_entry(action="\tgrasp"), Triplet("grasp", "object_1"), r"'\tgrasp' read as 'grasp'"),
        # two tabs (scene_041 at 1742846356.15)
        (_entry(action="\t\tgrasp"), Triplet("grasp", "object_1"), "read as 'grasp'"),
        # 24 spaces (scene_021 at 1742834138.50)
        (
            _entry(action=" " * 24 + "place_down", on="object_4"),
            Triplet("place_down", "object_1", "object_4"),
            "read as 'place_down'",
        ),
        # robot_interaction as a string (scene_033, 034, 043, 044)
        (_entry(robot_interaction="True"), Triplet("grasp", "object_1", robot_interaction=True), "'True' read as true"),
        (_entry(robot_interaction="False"), Triplet("grasp", "object_1"), "'False' read as false"),
        # an empty action with no object states no event (scene_041 at 1742846356.15)
        (_entry(action="", object=""), Triplet("idle"), "empty action read as idle"),
        # a relation spelt "into" (gemini runs of scene_032, 033) is "in"
        (
            _entry(action="pour", into="object_3"),
            Triplet("pour", "object_1", "object_3", relation="in"),
            "'into' read as 'in'",
        ),
    ],
)
def test_quirk_read_as_meant_with_one_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, entry: dict[str, Any], expected: Triplet, said: str
) -> None:
    path = _write(tmp_path / "1.5_id_p.json", [entry])
    with caplog.at_level(logging.WARNING, logger="carma"):
        (triplet,) = read_triplet_file(path)
    assert triplet == expected
    (warning,) = _warnings(caplog)
    assert str(path) in warning and said in warning


def test_clean_file_gives_no_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    path = _write(tmp_path / "1.5_id_p.json", [_entry()])
    with caplog.at_level(logging.WARNING, logger="carma"):
        assert read_triplet_file(path) == [Triplet("grasp", "object_1")]
    assert _warnings(caplog) == []


def test_timeline_with_several_quirks_warns_once(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    # the shape of scene_041's ground_truth.json: a padded grasp of one person, an empty
    # action of the other at the same time, plus a "True" string
    path = _write(
        tmp_path / "ground_truth.json",
        {
            "a": {"1.0": [_entry(action="\t\tgrasp")], "2.0": [_entry(action="hold", robot_interaction="True")]},
            "b": {"1.0": [_entry(action="", object="")], "3.0": [_entry(action="place_down")]},
        },
    )
    with caplog.at_level(logging.WARNING, logger="carma"):
        timeline = read_timeline(path)
    assert [r.triplet.action for r in timeline["a"]] == ["grasp", "hold"]
    assert timeline["a"][1].triplet.robot_interaction is True
    assert [r.triplet.is_idle for r in timeline["b"]] == [True, False]
    (warning,) = _warnings(caplog)
    assert "grasp" in warning and "idle" in warning and "'True'" in warning


def test_baseline_entries_nested_by_person_are_corrected_too(tmp_path: Path) -> None:
    path = _write(tmp_path / "1.0_id_image_0.json", [{"p1": _entry(action=" hold", robot_interaction="True")}])
    (row,) = read_result_folder(tmp_path)
    assert row.actor == "p1" and row.triplet == Triplet("hold", "object_1", robot_interaction=True)
    assert path.exists()


def test_folder_names_the_first_corrected_files_then_counts_the_rest(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    for i in range(5):
        _write(tmp_path / f"{i}.0_id_p.json", [_entry(robot_interaction="True")])
    _write(tmp_path / "9.0_id_p.json", [_entry()])
    with caplog.at_level(logging.WARNING, logger="carma"):
        rows = read_result_folder(tmp_path)
    assert len(rows) == 6 and sum(r.triplet.robot_interaction for r in rows) == 5
    warnings = _warnings(caplog)
    assert len(warnings) == 4  # one per file for three files, then one line for the other two
    assert "2 more file(s)" in warnings[-1]


@pytest.mark.parametrize(
    ("entries", "message"),
    [
        # an empty action that names an object is not idle: nobody can tell what it meant
        ([_entry(action="")], "entry 0: a triplet needs a non-empty 'action' string"),
        # whitespace only, with an object: same
        ([_entry(), _entry(action="  ")], "entry 1: a triplet needs a non-empty 'action' string"),
        # a robot flag that is neither a boolean nor "True"/"False"
        ([_entry(robot_interaction="yes")], "entry 0: 'robot_interaction' must be true or false, got 'yes'"),
        ([_entry(robot_interaction=1)], "entry 0: 'robot_interaction' must be true or false"),
        # wrong types
        ([_entry(action=3)], "entry 0: a triplet needs a non-empty 'action' string"),
        ([_entry(object=["object_1"])], "entry 0: 'object' must be a string"),
        (["grasp"], "entry 0: a triplet must be a JSON object"),
    ],
)
def test_other_malformed_entries_fail_naming_file_and_entry(tmp_path: Path, entries: list[Any], message: str) -> None:
    path = _write(tmp_path / "1.5_id_p.json", entries)
    with pytest.raises(DatasetError) as info:
        read_triplet_file(path)
    text = str(info.value)
    assert text.startswith(str(path)) and message in text and "\n" not in text


def test_malformed_timeline_entry_names_person_and_time(tmp_path: Path) -> None:
    path = _write(tmp_path / "ground_truth.json", {"a": {"1.25": [_entry(robot_interaction="maybe")]}})
    with pytest.raises(DatasetError, match=r"ground_truth\.json: a at 1\.25: 'robot_interaction' must be"):
        read_timeline(path)
