"""The whole public dataset scored as its authors do: every file reads, the published figures,
the task groups, processing time per image, and ``carma report`` in every format.

Expected values come from outside the code: the dataset README (events per scene, runs per
scene, the groups, the timing definition) and issue 10/16's figures for the published runs
("trigger-label-gpt-4o-0: 57 true, 54 false events"; F1 0.579, 0.556, 0.459, 0.433).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from carma.cli import cli
from carma.datasets import CarmaScene, find_scenes, read_result_folder
from carma.evaluation.report import TASK_GROUPS, scene_number, score_dataset, task_groups

pytestmark = pytest.mark.dataset

#: Non-idle events per scene, from the dataset README's table.
README_EVENTS = {
    "009": 6, "020": 8, "021": 8, "022": 8, "026": 6, "027": 6, "029": 6, "0290": 6,
    "030": 6, "032": 6, "033": 5, "034": 4, "041": 3, "042": 4, "043": 2, "044": 2,
}  # fmt: skip


@pytest.fixture(scope="module")
def scenes(carma_data: Path) -> list[CarmaScene]:
    found = [CarmaScene.open(p, need_frames=False) for p in find_scenes(carma_data)]
    if len(found) < 16:
        pytest.skip(f"{carma_data} holds {len(found)} scenes, not the 16 public ones")
    return found


@pytest.fixture(scope="module")
def reports(scenes: list[CarmaScene]) -> dict[float, object]:
    at5, at1 = score_dataset(scenes, (5.0, 1.0))
    return {5.0: at5, 1.0: at1}


def test_every_file_of_every_scene_reads(scenes: list[CarmaScene]) -> None:
    for scene in scenes:
        events = sum(not r.triplet.is_idle for rows in scene.timeline.values() for r in rows)
        assert events == README_EVENTS[scene_number(scene.name) or ""], scene.name
        assert scene.dense_annotations, scene.name
        for sub in (scene.root / "ground_truth").iterdir():
            if sub.is_dir():
                read_result_folder(sub)
        runs = [r for r in scene.runs() if not r.name.startswith(("True-", "False-"))]
        assert len(runs) == (8 if scene.name.startswith("scene_044") else 9), scene.name
        for run in runs:
            run.results  # noqa: B018 - reading is the test
            run.processing_time  # noqa: B018


@pytest.mark.parametrize(
    ("family", "tp", "fp", "f1"),
    [
        ("trigger-label-gpt-4o*", 57, 54, 0.579),
        ("trigger-label-gpt-5*", None, None, 0.556),
        ("trigger-label-gemini-2.5-flash*", None, None, 0.459),
        ("trigger-label-full-gpt-4o*", None, None, 0.433),
    ],
)
def test_published_figures_over_the_16_scenes(
    reports: dict[float, object], family: str, tp: int | None, fp: int | None, f1: float
) -> None:
    score = reports[5.0].overall[family]  # type: ignore[attr-defined]
    c = score.result.counts
    assert c.tp + c.fn == sum(README_EVENTS.values())  # every ground-truth event is counted once
    if tp is not None:
        assert (c.tp, c.fp) == (tp, fp)
    assert c.f1 == pytest.approx(f1, abs=5e-4)


def test_groups_are_the_authors_and_sum_to_the_overall(scenes: list[CarmaScene], reports: dict) -> None:
    groups = task_groups(scenes)
    assert [tuple(scene_number(s.name) for s in g) for g in groups] == list(TASK_GROUPS)
    for report in reports.values():
        for family, total in report.overall.items():
            c = total.result.counts
            parts = [g.runs[family].result.counts for g in report.groups if family in g.runs]
            assert (c.tp, c.fp, c.fn) == tuple(sum(getattr(p, k) for p in parts) for k in ("tp", "fp", "fn"))
            # a role alone is easier to get right than all four together
            assert all(total.result.per_role[r].tp >= c.tp for r in total.result.per_role)


def test_a_tighter_tolerance_never_finds_more(reports: dict) -> None:
    for family, score in reports[1.0].overall.items():
        assert score.result.counts.tp <= reports[5.0].overall[family].result.counts.tp


def test_seconds_per_image_is_the_authors_definition(carma_data: Path, reports: dict) -> None:
    # README: processing_time / images from processing_time.json, + 0.2 s per image for trigger* runs
    seconds = images = 0.0
    for path in carma_data.glob("scene_*/runs/trigger-label-gpt-4o-0/processing_time.json"):
        data = json.loads(path.read_text())
        seconds += data["processing_time"]
        images += data["images"]
    assert images > 0
    expected = seconds / images + 0.2
    assert reports[5.0].overall["trigger-label-gpt-4o*"].seconds_per_image == pytest.approx(expected)
    seconds = images = 0.0
    for path in carma_data.glob("scene_*/runs/gpt-5-0/processing_time.json"):
        data = json.loads(path.read_text())
        seconds += data["processing_time"]
        images += data["images"]
    assert reports[5.0].overall["gpt-5*"].seconds_per_image == pytest.approx(seconds / images)  # no detector


def test_report_json(carma_data: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["report", str(carma_data), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    run = data["overall"]["trigger-label-gpt-4o*"]
    assert {"tp", "fp", "fn", "precision", "recall", "f1", "seconds_per_image"} <= set(run)
    assert set(run["per_role"]) == {"action", "object", "on", "robot"}
    assert [len(g["scenes"]) for g in data["groups"]] == [len(g) for g in TASK_GROUPS]
    assert set(data["by_tolerance"]) == {"5", "1"}
    assert data["by_tolerance"]["5"]["overall"] == data["overall"]
    assert data["tsr"]["scene_009_PsortO"]["trigger"]["tsr"] == pytest.approx(0.667, abs=5e-4)


def test_report_piped_keeps_whole_names(carma_data: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "carma", "report", str(carma_data)],
        capture_output=True,
        text=True,
        timeout=120,
        env={"PATH": "/usr/bin:/bin", "COLUMNS": "80", "PYTHONPATH": str(Path(__file__).parents[2] / "src")},
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    # the longest family name appears whole on the F1 table's row, with all 8 groups + all + s/image
    rows = [line for line in lines if line.startswith("trigger-label-full-gemini-2.5-flash* ")]
    assert len(rows) == 4  # F1 and counts tables at 5 s and at 1 s
    assert len(rows[0].split()) == 1 + 8 + 2
    assert "…" not in proc.stdout


@pytest.mark.parametrize(
    ("flag", "marker"), [("--markdown", "| run | 009 | 020,021,022 |"), ("--latex", r"\begin{tabular}")]
)
def test_report_markdown_and_latex(
    carma_data: Path, capsys: pytest.CaptureFixture[str], flag: str, marker: str
) -> None:
    assert cli(["report", str(carma_data), "--tolerance", "5", flag]) == 0
    out = capsys.readouterr().out
    assert marker in out and "trigger-label-gpt-4o" in out


def test_own_runs_next_to_published_ones(scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # the same answers as a published run, given as the user's own run: the same scores
    out = tmp_path / "mine"
    argv = ["run", str(scene_dir), "--config", "trigger-label-prev", "--reasoner"]
    argv += [f"replay:{scene_dir / 'runs' / 'trigger-label-gpt-4o-0'}", "--out", str(out), "--no-eval", "--json"]
    argv += ["--write-rule", "answer-changes"]  # write the answers as the published run did
    assert cli(argv) == 0
    capsys.readouterr()
    assert cli(["report", str(scene_dir), "--pred", f"mine={out}", "--tolerance", "5", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)["overall"]
    mine, published = data["mine"], data["trigger-label-gpt-4o*"]
    assert (mine["tp"], mine["fp"], mine["fn"]) == (published["tp"], published["fp"], published["fn"])
    assert mine["seconds_per_image"] is not None  # from run.json: carma's measured time


def test_pred_needs_name_and_folder(scene_dir: Path, tmp_path: Path) -> None:
    for value, message in ((str(tmp_path), "expected NAME=DIR"), (f"x={tmp_path / 'nope'}", "no such folder")):
        proc = subprocess.run(
            [sys.executable, "-m", "carma", "report", str(scene_dir), "--pred", value],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2 and proc.stderr.count("carma: error:") == 1 and message in proc.stderr


@pytest.mark.parametrize("scene", ["scene_033_po1P1R", "scene_034_po1P1R", "scene_041_ha2P", "scene_043_ha1P1R"])
def test_eval_events_scores_the_scenes_it_used_to_refuse(
    carma_data: Path, capsys: pytest.CaptureFixture[str], scene: str
) -> None:
    assert cli(["eval", "events", str(carma_data / scene), "--run", "trigger-label-gpt-4o-0", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["tp"] + data["fn"] == README_EVENTS[scene_number(scene) or ""]
    assert set(data["per_role"]) == {"action", "object", "on", "robot"}
