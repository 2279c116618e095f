"""TSR on the published runs, TSR edge cases, sequence accuracy and table rendering."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from carma.config import Configuration
from carma.datasets import CarmaScene
from carma.errors import DatasetError
from carma.evaluation import sequence_accuracy, task_success_rate, tsr_table
from carma.evaluation.sequence import aligned_matches
from carma.types import TimedTriplet, Triplet


@pytest.mark.parametrize(
    ("folder", "tsr"),
    [("False-False-True", 0.529), ("False-True-True", 0.556), ("False-True-False", 0.667), ("True-True-True", 0.455)],
)
def test_published_tsr(scene_dir: Path, folder: str, tsr: float) -> None:
    result = task_success_rate(scene_dir / "runs" / folder, scene_dir / "ground_truth" / folder)
    assert result.tsr == pytest.approx(tsr, abs=5e-4)


def _write(folder: Path, name: str, entries: list[dict[str, object]]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(json.dumps(entries), encoding="utf-8")


def test_tsr_counts_the_longer_list_and_missing_files(tmp_path: Path) -> None:
    a = {"object": "object_1", "action": "grasp", "robot_interaction": False}
    b = {"object": "object_2", "action": "hold", "robot_interaction": False}
    _write(tmp_path / "gt", "1.0_id_p.json", [a, b])
    _write(tmp_path / "pred", "1.0_id_p.json", [a])
    _write(tmp_path / "gt", "2.0_id_p.json", [a])  # no prediction for this prompt
    _write(
        tmp_path / "pred", "3.0_id_p.json", [{"object": "object_1", "action": "pick_up", "robot_interaction": False}]
    )
    r = task_success_rate(tmp_path / "pred", tmp_path / "gt")
    assert (r.matched, r.compared) == (1, 4)
    assert r.only_in_gt == ["2.0_id_p.json"] and r.only_in_pred == ["3.0_id_p.json"]


def test_tsr_grasp_and_hold_are_different_answers(tmp_path: Path) -> None:
    _write(tmp_path / "gt", "1.0_id_p.json", [{"object": "o", "action": "grasp", "robot_interaction": False}])
    _write(tmp_path / "pred", "1.0_id_p.json", [{"object": "o", "action": "hold", "robot_interaction": False}])
    assert task_success_rate(tmp_path / "pred", tmp_path / "gt").tsr == 0.0


def test_tsr_errors_name_the_folder(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such prediction folder"):
        task_success_rate(tmp_path / "x", tmp_path)
    (tmp_path / "gt").mkdir()
    with pytest.raises(DatasetError, match=r"no <ts>_id_<person>\.json ground-truth files"):
        task_success_rate(tmp_path, tmp_path / "gt")


def _seq(*actions: tuple[str, str]) -> list[TimedTriplet]:
    return [TimedTriplet(t=float(i), actor="p", triplet=Triplet(a, o)) for i, (a, o) in enumerate(actions)]


@pytest.mark.parametrize(
    ("a", "b", "matches"),
    [("abc", "abc", 3), ("abc", "axc", 2), ("ab", "abc", 2), ("", "abc", 0), ("abcd", "bd", 2), ("ba", "ab", 1)],
)
def test_alignment(a: str, b: str, matches: int) -> None:
    assert aligned_matches(list(a), list(b)) == matches


def test_sequence_accuracy_merges_repeats_and_ignores_idle() -> None:
    gt = _seq(("idle", ""), ("grasp", "o1"), ("place_down", "o1"), ("grasp", "o2"))
    pred = _seq(("grasp", "o1"), ("hold", "o1"), ("place_down", "o1"), ("idle", ""), ("grasp", "o3"))
    r = sequence_accuracy(gt, pred)
    assert (r.matched, r.length) == (2, 3)


def test_table_renders_markdown_and_latex(scene_dir: Path) -> None:
    table = tsr_table([CarmaScene.open(scene_dir)])
    md = table.markdown()
    assert "| 3) action trigger | 0.667 | 0.667 |" in md
    tex = table.latex()
    assert r"\begin{tabular}" in tex and "scene\\_009\\_PsortO" in tex
    assert len(table.rows) == len(Configuration)
