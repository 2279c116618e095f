"""``carma eval prompts``: JSON keys, the table, and one-line errors with exit code 2."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import pytest

from carma.cli import cli

pytestmark = pytest.mark.dataset


def test_json_keys_and_counts(scene_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["eval", "prompts", str(scene_dir), "--config", "4", "--reasoner", "replay:runs/True-True-True", "--json"]
    assert cli(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert {"prompts", "correct", "accuracy", "runs", "rows"} <= set(data)
    # The authors' event classes by default (grasp = pick_up = hold): GPT-4o's 11 of 22.
    assert (data["prompts"], data["correct"]) == (22, 11)
    assert data["runs"]["True-True-True"] == {"answered": 22, "correct": 11}
    assert data["accuracy"] == pytest.approx(11 / 22)
    row = data["rows"][1]
    assert {"t", "person", "truth", "answer", "correct", "runs"} <= set(row)
    assert row["truth"] == [{"object": "object_2", "action": "pick_up", "robot_interaction": False}]
    assert row["runs"]["True-True-True"]["answer"]["action"] == "place_down"
    # The paper's TSR matching keeps grasp and hold apart: one fewer (1742756725.61).
    assert cli([*argv, "--match", "tsr"]) == 0
    assert json.loads(capsys.readouterr().out)["correct"] == 10


def test_table_keeps_names_whole_when_piped(scene_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        cli(["eval", "prompts", str(scene_dir), "--config", "trigger", "--reasoner", "replay:runs/False-True-False"])
        == 0
    )
    out = capsys.readouterr().out
    assert "place_down object_2 on object_5" in out
    assert "trigger-label-full-gemini-2.5-flash-0" in out
    assert "11/18 correct" in out


@pytest.mark.parametrize(
    ("breakage", "message"),
    [
        ("no-scene", "no such scene folder"),
        ("no-config-folder", "no per-prompt ground truth"),
        ("no-mosaics", "no prompt mosaics"),
        ("unreadable", "not a readable image"),
        ("few-tiles", "tiles, expected 5 objects"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], breakage: str, message: str
) -> None:
    scene = tmp_path / "scene"
    folder = scene / "ground_truth" / "True-True-True"
    if breakage != "no-scene":
        shutil.copytree(scene_dir / "object_images", scene / "object_images")
        shutil.copytree(scene_dir / "runs" / "True-True-True", scene / "runs" / "True-True-True")
    if breakage in ("no-mosaics", "unreadable", "few-tiles"):
        shutil.copytree(scene_dir / "ground_truth" / "True-True-True", folder, ignore=shutil.ignore_patterns("*.jpg"))
    first = folder / "1742756707.7442882_id_67bc6c24b50c035c485bbf56.jpg"
    if breakage == "unreadable":
        first.write_bytes(b"not a jpeg")
    if breakage == "few-tiles":
        # the first mosaic cut after its third tile
        image = cv2.imread(str(scene_dir / "ground_truth" / "True-True-True" / first.name))
        cv2.imwrite(str(first), image[:, : 3 * 132])
    assert cli(["eval", "prompts", str(scene), "--config", "4", "--reasoner", "replay:runs/True-True-True"]) == 2
    err = capsys.readouterr().err
    [line] = [ln for ln in err.splitlines() if ln.startswith("carma: error:")]
    assert message in line
    assert "Traceback" not in err
    if breakage in ("unreadable", "few-tiles"):
        assert first.name in line


def test_a_variant_changes_the_tiles_and_an_unknown_one_is_one_line(
    scene_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["eval", "prompts", str(scene_dir), "--config", "4", "--reasoner", "replay:runs/True-True-True", "--json"]
    # Replay answers from the files, whatever the tiles show: the count is the run's own.
    assert cli([*base, "--variant", "mirrored"]) == 0
    assert json.loads(capsys.readouterr().out)["correct"] == 11
    assert cli([*base, "--variant", "turned 31"]) == 2
    err = capsys.readouterr().err
    [line] = [ln for ln in err.splitlines() if ln.startswith("carma: error:")]
    assert "unknown variant 'turned 31'" in line and "'turned 30'" in line
    assert "Traceback" not in err


def test_a_dead_endpoint_is_checked_before_the_first_prompt(
    scene_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import socket

    from fakes.openai_server import MODEL

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        url = f"http://127.0.0.1:{s.getsockname()[1]}/v1"
    argv = ["eval", "prompts", str(scene_dir), "--config", "4", "--reasoner", f"openai:{MODEL}", "--base-url", url]
    assert cli(argv) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("carma: error:")]
    assert len(errors) == 1 and "cannot reach" in errors[0] and url in errors[0]
    assert "--resume" not in err and err.count("cannot reach") == 1  # no warning per prompt


def test_an_endpoint_failing_midway_stops_without_a_resume_hint(
    scene_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from fakes.openai_server import MODEL, Fail, FakeOpenAIServer

    with FakeOpenAIServer() as server:
        answer, served = server.default, []

        def two_then_down(request):
            served.append(request)
            return answer(request) if len(served) <= 2 else Fail(503, "overloaded")

        server.default = two_then_down
        argv = ["eval", "prompts", str(scene_dir), "--config", "4", "--reasoner", f"openai:{MODEL}"]
        assert cli([*argv, "--base-url", server.base_url]) == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert last.startswith("carma: error:") and "endpoint failing" in last and "eval prompts stopped" in last
    assert "--resume" not in err
