"""The scene reader on the real scene_009 and on broken copies of it."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

from carma.config import Configuration
from carma.datasets import CarmaScene, read_timeline, resolve_scene
from carma.errors import DatasetError
from carma.runfolder import parse_result_name

PERSON = "67bc6c24b50c035c485bbf56"


def test_scene_lists_frames_objects_and_runs_without_decoding(scene_dir: Path) -> None:
    scene = CarmaScene.open(scene_dir)
    assert len(scene.frames) == 124
    assert [o.id for o in scene.objects] == [f"object_{i}" for i in range(1, 6)]
    assert {r.name for r in scene.runs()} >= {"False-True-True", "gpt-5-0", "trigger-label-gpt-4o-0"}
    assert scene.run("gpt-5-0").processing_time == {"processing_time": pytest.approx(3569.15, abs=0.01), "images": 646}
    # lazy: nothing decoded yet
    assert "image" not in scene.objects[0].__dict__


def test_frames_carry_crops_labels_triggers_and_count_the_gap(
    scene_dir: Path, caplog: pytest.LogCaptureFixture
) -> None:
    scene = CarmaScene.open(scene_dir)
    with caplog.at_level(logging.WARNING):
        frames = list(scene.iter_frames())
    view = frames[25].persons[0]
    assert view.person_id == PERSON
    assert view.crop.dtype == np.uint8 and view.crop.ndim == 3
    assert view.label == "place_down" and view.trigger
    assert sum(f.persons[0].trigger for f in frames) == 32  # the recorded detector's triggers
    # the 7 missing files are counted in the frame index, the recorder's pause at the start is not
    assert [f.index for f in frames[17:21]] == [17, 18, 26, 27]
    assert scene.missing_frames == 7
    gap_lines = [r for r in caplog.records if "missing" in r.getMessage()]
    assert len(gap_lines) == 1


def test_ground_truth_views(scene_dir: Path) -> None:
    scene = CarmaScene.open(scene_dir)
    events = scene.timeline[PERSON]
    assert len(events) == 10 and sum(not e.triplet.is_idle for e in events) == 6
    assert len(scene.dense_annotations) == 646
    gt = scene.prompt_ground_truth(Configuration.TRIGGER)
    assert gt.name == "False-True-False"
    results = scene.run("False-True-True").results
    assert len(results) == 18 and results[0].actor == PERSON


def test_baseline_runs_nest_entries_by_person(scene_dir: Path) -> None:
    rows = CarmaScene.open(scene_dir).run("gemini-2.5-flash-0").results
    assert {r.actor for r in rows} == {PERSON}


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("1742756710.405972_id_abc.json", (1742756710.405972, "abc")),
        ("12_id_image_0.json", (12.0, "image_0")),
    ],
)
def test_result_names(name: str, expected: tuple[float, str]) -> None:
    assert parse_result_name(name) == expected


def _copy_scene(scene_dir: Path, tmp_path: Path, frames: int = 6) -> Path:
    dst = tmp_path / "scene"
    (dst / "person_actions").mkdir(parents=True)
    shutil.copytree(scene_dir / "object_images", dst / "object_images")
    for p in sorted((scene_dir / "person_actions").iterdir())[:frames]:
        shutil.copy(p, dst / "person_actions" / p.name)
    shutil.copy(scene_dir / "ground_truth.json", dst / "ground_truth.json")
    return dst


@pytest.mark.parametrize(
    ("breakage", "message"),
    [
        ("missing", "no such scene folder"),
        ("no_layout", "unknown layout"),
        ("empty", "empty scene"),
        ("corrupt_pickle", "corrupt pickle"),
        ("bad_json", "malformed JSON"),
    ],
)
def test_bad_scenes_fail_with_one_line(scene_dir: Path, tmp_path: Path, breakage: str, message: str) -> None:
    root = _copy_scene(scene_dir, tmp_path)
    if breakage == "missing":
        root = tmp_path / "nope"
    elif breakage == "no_layout":
        shutil.rmtree(root / "person_actions")
    elif breakage == "empty":
        for p in (root / "person_actions").iterdir():
            p.unlink()
    elif breakage == "corrupt_pickle":
        first = sorted((root / "person_actions").iterdir())[0]
        first.write_bytes(first.read_bytes()[:1000])
    elif breakage == "bad_json":
        (root / "ground_truth.json").write_text('{"x": [', encoding="utf-8")
    with pytest.raises(DatasetError, match=message) as info:
        scene = CarmaScene.open(root)
        list(scene.iter_frames())
        read_timeline(root / "ground_truth.json")
    assert "\n" not in str(info.value)


def test_scene_resolves_by_name_under_the_data_root(
    carma_data: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("CARMA_DATA", str(carma_data))
    assert resolve_scene("scene_009_PsortO") == carma_data / "scene_009_PsortO"
    monkeypatch.delenv("CARMA_DATA")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    with pytest.raises(DatasetError, match="no such scene folder"):
        resolve_scene("scene_009_PsortO")
