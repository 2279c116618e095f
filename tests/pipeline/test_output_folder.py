"""One run, both truths: the answer stream (``OUT/answers/``, what TSR scores) and the grounded
events (the top-level files, ``triplets.jsonl``/``.csv`` and Memory), on real replays of
scene_009; every file carma writes checked against docs/schemas/."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
from jsonschema import Draft202012Validator

from carma.cli import cli
from carma.config import Configuration
from carma.datasets import read_result_folder
from carma.memory import open_memory

SCHEMAS = Path(__file__).resolve().parents[2] / "docs" / "schemas"
#: Table I of the paper: TSR of the four configurations on scene_009.
TABLE_I = {1: 0.529, 2: 0.556, 3: 0.667, 4: 0.455}


def _json(capsys: pytest.CaptureFixture[str], args: list[str]) -> dict:
    capsys.readouterr()
    assert cli(args) == 0
    return json.loads(capsys.readouterr().out)


def _run(scene_dir: Path, number: int, out: Path) -> None:
    folder = list(Configuration)[number - 1].folder
    args = ["run", str(scene_dir), "--reasoner", f"replay:{scene_dir / 'runs' / folder}", "--config", str(number)]
    assert cli([*args, "--out", str(out), "--memory", f"sqlite:///{out / 'memory.db'}", "--json"]) == 0


def _schema(name: str) -> Draft202012Validator:
    return Draft202012Validator(json.loads((SCHEMAS / name).read_text()))


@pytest.mark.dataset
@pytest.mark.slow
def test_every_run_keeps_both_streams(scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for number, expected_tsr in TABLE_I.items():
        out = tmp_path / f"config{number}"
        _run(scene_dir, number, out)
        gt_dir = scene_dir / "ground_truth" / list(Configuration)[number - 1].folder
        # the answer stream: the paper's TSR exactly, found without being told
        tsr = _json(capsys, ["eval", "tsr", str(out), str(gt_dir), "--json"])
        assert round(tsr["tsr"], 3) == expected_tsr and tsr["scored"] == str(out / "answers")
        # the events score at least what the answer stream scores (the paper's rule)
        events = _json(capsys, ["eval", "events", str(scene_dir), "--pred", str(out), "--json"])
        answers = _json(capsys, ["eval", "events", str(scene_dir), "--pred", str(out / "answers"), "--json"])
        assert events["f1"] >= answers["f1"], number
        if number == 3:
            assert events["f1"] >= 0.65
        # files = Memory: same count, same fields, same order
        files = read_result_folder(out)
        run_id = json.loads((out / "run.json").read_text())["run_id"]
        with open_memory(f"sqlite:///{out / 'memory.db'}") as store:
            stored = store.triplets(run_id)
        assert [(e.t, e.actor, e.triplet) for e in stored] == [(e.t, e.actor, e.triplet) for e in files]
        shown = _json(capsys, ["memory", "show", f"sqlite:///{out / 'memory.db'}", "--run", run_id, "--json"])
        table = [json.loads(line) for line in (out / "triplets.jsonl").read_text().splitlines()]
        assert len(shown["triplets"]) == len(table) == len(files)
        for row, mem in zip(table, shown["triplets"], strict=True):
            assert (row["t"], row["action"], row["object"], row["on"], row["robot"]) == (
                mem["t"],
                mem["action"],
                mem["object"],
                mem["on"],
                mem["robot_interaction"],
            )
        # no repaired grasp at the instant of its place_down
        placed = {(e.t, e.actor, e.triplet.object) for e in files if e.triplet.action == "place_down"}
        assert not [e for e in files if e.triplet.action == "grasp" and (e.t, e.actor, e.triplet.object) in placed]


@pytest.mark.dataset
def test_a_real_runs_files_match_their_schemas(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    _run(scene_dir, 3, out)
    run = json.loads((out / "run.json").read_text())
    _schema("run.schema.json").validate(run)
    prompt = _schema("prompt.schema.json")
    journal = [json.loads(line) for line in (out / "prompts.jsonl").read_text().splitlines()]
    for entry in journal + run["prompts"]:
        prompt.validate(entry)
    assert len(journal) == len(run["prompts"]) > 0
    grounding = [json.loads(line) for line in (out / "grounding.jsonl").read_text().splitlines()]
    assert {g["decision"] for g in grounding} == {"repaired", "rejected", "corrected"}
    for line in grounding:
        _schema("grounding.schema.json").validate(line)
    files = sorted(out.glob("*_id_*.json")) + sorted((out / "answers").glob("*_id_*.json"))
    assert len(files) > len(list(out.glob("*_id_*.json"))) > 0
    for path in files:
        _schema("triplet-file.schema.json").validate(json.loads(path.read_text()))
    rows = [json.loads(line) for line in (out / "triplets.jsonl").read_text().splitlines()]
    for row in rows:
        _schema("triplets.schema.json").validate(row)
    assert [r["t"] for r in rows] == sorted(r["t"] for r in rows) and len(rows) == run["counts"]["triplets"]
    # configuration 3's flicker: one placement, its support corrected, no second grasp + placement
    (fixed,) = [r for r in rows if r["grounding"] == "corrected"]
    assert (fixed["action"], fixed["object"], fixed["on"]) == ("place_down", "object_1", "object_5")
    with (out / "triplets.csv").open(newline="") as f:
        table = list(csv.DictReader(f))
    assert [(float(r["t"]), r["action"], r["object"], r["on"]) for r in table] == [
        (r["t"], r["action"], r["object"], r["on"]) for r in rows
    ]
    # a wrong file is refused: the schemas can fail
    with pytest.raises(Exception, match="is not one of"):
        prompt.validate({**journal[0], "outcome": "maybe"})


@pytest.mark.dataset
def test_an_old_run_folder_through_carma_ground_gives_a_new_run(
    scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    new = tmp_path / "new"
    _run(scene_dir, 3, new)
    # a folder of the layout before the answer stream had its own folder: journal, run.json
    # and the paper's answer files at the top level, no answers/, no triplets.jsonl
    old = tmp_path / "old"
    old.mkdir()
    for name in ("prompts.jsonl", "run.json"):
        shutil.copy(new / name, old / name)
    for path in (new / "answers").glob("*_id_*.json"):
        shutil.copy(path, old / path.name)
    grounded = tmp_path / "grounded"
    summary = _json(capsys, ["ground", str(old), "--scene", str(scene_dir), "--out", str(grounded), "--json"])
    assert summary["events"] == json.loads((new / "run.json").read_text())["counts"]["triplets"]

    def files(folder: Path) -> dict[str, str]:
        names = [*folder.glob("*_id_*.json"), *(folder / "answers").glob("*_id_*.json")]
        return {str(p.relative_to(folder)): p.read_text() for p in names}

    assert files(grounded) == files(new) and files(new)
    for name in ("triplets.jsonl", "triplets.csv", "grounding.jsonl"):
        assert (grounded / name).read_text() == (new / name).read_text(), name
