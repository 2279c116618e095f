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
