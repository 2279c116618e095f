"""A user's own recording, first time: scene_009 as an MP4, an image folder and a ROS 2 bag,
run offline and scored against the scene's annotations.

The tracker names the person ``person_N``, the annotations ``67bc6c24…``: scored as it is, no
event can match, and ``carma eval events`` says so in one line; with ``--match-actors`` the
tracked person is mapped to the annotated one and the run scores as the dataset run does.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from raw_clips import scene_as_image_folder, scene_as_rosbag, scene_as_video

from carma.cli import cli


def _input(kind: str, scene_dir: Path, tmp_path: Path) -> list[str]:
    if kind == "mp4":
        video, _ = scene_as_video(scene_dir, tmp_path / "scene_009.mp4")  # its start in the MP4's header
        return [str(video)]
    if kind == "images":
        return [str(scene_as_image_folder(scene_dir, tmp_path / "frames"))]
    pytest.importorskip("rosbags")
    return [str(scene_as_rosbag(scene_dir, tmp_path / "bag"))]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["mp4", "images", "rosbag"])
def test_own_recording_scored_with_matched_actors(kind: str, scene_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    argv = ["run", *_input(kind, scene_dir, tmp_path), "--objects", str(scene_dir / "object_images")]
    assert cli([*argv, "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["triplets"] and {t["actor"] for t in summary["triplets"]} <= {f"person_{i}" for i in range(1, 9)}

    score = ["eval", "events", str(scene_dir), "--pred", str(out), "--json"]
    assert cli(score) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["f1"] == 0.0
    (line,) = captured.err.strip().splitlines()
    assert "no predicted actor" in line and "--match-actors" in line

    assert cli([*score, "--match-actors"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["f1"] >= 0.8, data
    (mapping,) = data["actor_mapping"]
    assert list(mapping["mapping"].values()) == ["67bc6c24b50c035c485bbf56"]


@pytest.mark.slow
def test_view_of_a_video_run_shows_the_prompts_and_reads_the_video_again(
    clip: Path, scene_dir: Path, tmp_path: Path, capsys
) -> None:
    """`carma view` on an MP4 run: every prompt with its mosaic (kept by default), and `--video`
    from the input run.json names; a moved input is one line, `--input` says where it is now."""
    import shutil

    import cv2

    video = shutil.copy(clip, tmp_path / "clip.mp4")
    out = tmp_path / "out"
    argv = ["run", str(video), "--objects", str(scene_dir / "object_images"), "--out", str(out), "--json"]
    assert cli(argv) == 0
    prompts = json.loads(capsys.readouterr().out)["counts"]["prompts"]
    assert prompts > 0 and len(list((out / "prompts").glob("*.jpg"))) == prompts

    annotated = tmp_path / "annotated.mp4"
    assert cli(["view", str(out), "--video", str(annotated)]) == 0
    said = capsys.readouterr().out
    assert "no prompt images" not in said and f"wrote {annotated}" in said
    html = (out / "report.html").read_text(encoding="utf-8")
    assert html.count('class="pm"') == prompts and "prompt image missing" not in html
    frames = cv2.VideoCapture(str(annotated))
    assert int(frames.get(cv2.CAP_PROP_FRAME_COUNT)) == 24  # every frame of the input, read again
    frames.release()

    moved = Path(shutil.move(video, tmp_path / "elsewhere.mp4"))
    assert cli(["view", str(out), "--video", str(annotated)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{video}: the run's input" in err and "--input" in err
    assert cli(["view", str(out), "--video", str(annotated), "--input", str(moved)]) == 0
    assert f"note: reading the run's input from {moved} (run.json names {video})" in capsys.readouterr().out
