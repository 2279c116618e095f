"""``carma view`` on a published run of a two-person scene: triplets and ground truth only."""

from __future__ import annotations

from pathlib import Path

import pytest

from carma.cli.main import cli
from carma.datasets import CarmaScene, read_result_folder
from carma.evaluation import flatten_timeline, score_events
from carma.view import load_run

pytestmark = pytest.mark.dataset

SCENE = "scene_020_sf2P"
RUN = "trigger-label-gpt-4o-0"


def test_published_two_person_run(carma_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = carma_data / SCENE / "runs" / RUN
    if not folder.is_dir():
        pytest.skip(f"{folder} missing")
    scene = CarmaScene.open(carma_data / SCENE, need_frames=False)
    expected = score_events(flatten_timeline(scene.timeline), read_result_folder(folder))
    view = load_run(folder)  # the scene is found from SCENE/runs/NAME
    assert view.scene is not None and view.scene.name == SCENE
    assert view.events is not None and view.events.counts == expected.counts
    assert len(view.persons) == 2 and view.prompts == ()
    assert any("only the triplet files are shown" in p for p in view.problems)
    html = tmp_path / "report.html"  # the dataset is read-only: the report goes elsewhere
    assert cli(["view", str(folder), "--html", str(html), "--png", str(tmp_path / "t.png")]) == 0
    text = html.read_text(encoding="utf-8")
    for person in view.persons:
        assert f'id="person-{person}"' in text
    assert text.count('class="gm"') == expected.counts.tp + expected.counts.fn
    assert text.count('class="tm"') == len(read_result_folder(folder))
    assert f"F1 {expected.counts.f1:.3f}" in capsys.readouterr().out
    # a video needs recorded frames, which this scene does not have: one line, exit 2
    assert cli(["view", str(folder), "--html", str(html), "--video", str(tmp_path / "v.mp4")]) == 2
    assert "needs the run's recorded frames" in capsys.readouterr().err
