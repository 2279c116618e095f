"""`carma run` on raw input: an image folder of full frames, tracked and reasoned offline."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from carma.cli import cli
from carma.datasets import CarmaScene


def test_image_folder_runs_through_tracker_detector_and_local_reasoner(
    scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import cv2

    frames = tmp_path / "frames"
    frames.mkdir()
    scene = CarmaScene.open(scene_dir)
    for i, ref in enumerate(scene.frames[20:44]):
        crop = ref.load().persons[0].crop
        canvas = np.full((480, 640, 3), 235, np.uint8)
        h, w = crop.shape[:2]
        canvas[90 : 90 + h, 170 : 170 + w] = crop
        cv2.imwrite(str(frames / f"{i:04d}.png"), canvas)
    out = tmp_path / "out"
    argv = [
        "run",
        str(frames),
        "--objects",
        str(scene_dir / "object_images"),
        "--detector",
        "pose",
        "--out",
        str(out),
        "--json",
    ]
    assert cli(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["frames"] == 24
    run = json.loads((out / "run.json").read_text())
    persons = {p["person"] for p in run["prompts"]}
    assert len(persons) <= 1  # one person, one id
    assert all(t["object"] in {"", *(f"object_{i}" for i in range(1, 6))} for t in summary["triplets"])
    assert cli(["memory", "show", f"sqlite:///{out / 'memory.db'}", "--json"]) == 0
    memory = json.loads(capsys.readouterr().out)
    assert sum(1 for i in memory["instances"] if i["kind"] == "person") == 1
    assert {i["id"] for i in memory["instances"] if i["kind"] == "object"} == {f"object_{i}" for i in range(1, 6)}


def test_raw_input_without_object_crops_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "frames"
    folder.mkdir()
    assert cli(["run", str(folder), "--out", str(tmp_path / "o")]) == 2
    assert "needs reference crops" in capsys.readouterr().err


def test_rgbd_recording_without_crops_detects_the_objects(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """No reference crops: the Object Detector finds the objects at start and they go to Memory."""
    from carma.perception.sources import write_rgbd_recording
    from carma.perception.synthetic import TableScene

    table = TableScene.random(3)
    views = [table.render(seed) for seed in range(3)]
    recording = write_rgbd_recording(tmp_path / "rec", [(v.image, v.depth) for v in views], views[0].intrinsics)
    out = tmp_path / "out"
    assert cli(["run", str(recording), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["frames"] == 3 and summary["counts"]["prompts"] == 0  # nobody at this table
    assert cli(["memory", "show", f"sqlite:///{out / 'memory.db'}", "--json"]) == 0
    objects = [i for i in json.loads(capsys.readouterr().out)["instances"] if i["kind"] == "object"]
    assert len(objects) == len(table.shapes)
