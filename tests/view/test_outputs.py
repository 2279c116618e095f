"""``carma view --png / --video / --rerun`` on the real demo run."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from carma.cli.main import cli
from carma.view import load_run

pytestmark = [pytest.mark.dataset, pytest.mark.slow]


@pytest.fixture
def usual_umask() -> Iterator[None]:
    old = os.umask(0o022)  # files would be 0644 by default
    try:
        yield
    finally:
        os.umask(old)


def _private(path: Path) -> bool:
    return not path.stat().st_mode & 0o077


def test_timeline_png(demo_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import cv2

    png = tmp_path / "timeline.png"
    assert cli(["view", str(demo_run), "--png", str(png)]) == 0
    assert f"wrote {png}" in capsys.readouterr().out
    image = cv2.imread(str(png))
    assert image is not None and image.shape[1] > 1000
    # the status colours are drawn: matched green and the one false red (BGR)
    colours = {tuple(int(v) for v in c) for c in image.reshape(-1, 3)}
    assert (59, 127, 27) in colours and (37, 48, 217) in colours


def test_video_has_every_recorded_frame_annotated(demo_run: Path, tmp_path: Path, usual_umask: None) -> None:
    import cv2

    view = load_run(demo_run)
    assert view.scene is not None
    video = tmp_path / "run.mp4"
    html = tmp_path / "report.html"
    assert cli(["view", str(demo_run), "--html", str(html), "--video", str(video)]) == 0
    assert _private(video) and _private(html)  # person images, as every such file carma writes
    cap = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, image = cap.read()
        if not ok:
            break
        frames.append(image)
    fps = cap.get(cv2.CAP_PROP_FPS)
    cap.release()
    assert len(frames) == len(view.scene.frames)  # 124: the 7 missing frames are not invented
    # real time: the video lasts as long as the recording
    assert abs(len(frames) / fps - view.scene.duration) < 1.0
    # the caption under the crop carries the current triplet: dark text pixels there
    caption = frames[-1][-50:, :300]
    assert (caption.mean(axis=2) < 100).sum() > 100


def test_held_object_is_boxed_at_the_hand(demo_run: Path) -> None:
    from carma.view.frames import looks

    view = load_run(demo_run)
    grasp = next(m.event for m in view.triplets if m.event.triplet.action == "grasp")
    obj = grasp.triplet.object
    boxed = 0
    for look in looks(view):
        if not grasp.t <= look.frame.timestamp <= grasp.t + 0.6:
            continue
        person = look.persons[0]
        assert obj in person.held  # the record says it is held from the grasp on
        box = person.held[obj]
        if box is None or person.keypoints is None:
            continue
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        hand = min(np.hypot(*(person.keypoints[i] - (cx, cy))) for i in (15, 16, 19, 20))
        assert hand < person.view.crop.shape[1] / 4  # near a hand, not at the face
        boxed += 1
    assert boxed >= 1


def test_rerun_recording_reads_back_with_the_triplets(demo_run: Path, tmp_path: Path, usual_umask: None) -> None:
    rdf = pytest.importorskip("rerun.dataframe")
    view = load_run(demo_run)
    rrd = tmp_path / "run.rrd"
    assert cli(["view", str(demo_run), "--rerun", str(rrd)]) == 0
    assert _private(rrd)
    recording = rdf.load_recording(rrd)
    person = view.persons[0]

    def texts(entity: str) -> list[str]:
        # log_tick: one row per log call, so two events at one time both come back
        table = recording.view(index="log_tick", contents=f"/persons/{person}/{entity}").select().read_all()
        column = next(c for c in table.column_names if c.endswith(":Text"))
        return [t for t in table.column(column).to_pylist() if t]

    triplets = [t[0] for t in texts("triplets")]
    assert triplets == [f"{m.event.triplet.describe()} ({m.status})" for m in view.triplets]
    assert len(texts("prompts")) == len(view.prompts)
    assert sorted(t[0] for t in texts("ground_truth")) == sorted(
        f"{g.event.triplet.describe()} ({g.status})" for g in view.ground_truth
    )
    crops = recording.view(index="frame", contents=f"/persons/{person}/crop").select().read_all()
    assert crops.num_rows == len(view.scene.frames)
