"""``carma view`` on what is not a (whole) run: one error line and exit 2, or a report that
says what is missing; never a traceback."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from carma.cli.main import cli

pytestmark = pytest.mark.dataset


def _not_a_run(run: Path) -> Path:
    folder = run.parent / "photos"
    folder.mkdir()
    (folder / "holiday.jpg").write_bytes(b"\xff\xd8not really")
    return folder


def _no_records(run: Path) -> Path:
    for path in run.glob("*.json*"):
        path.unlink()
    return run


def _corrupt_run_json(run: Path) -> Path:
    (run / "run.json").write_text('{"prompts": [', encoding="utf-8")
    return run


def _run_json_a_list(run: Path) -> Path:
    (run / "run.json").write_text("[1, 2, 3]", encoding="utf-8")
    return run


def _a_file(run: Path) -> Path:
    return run / "run.json"


def _missing(run: Path) -> Path:
    return run.parent / "no-such-run"


@pytest.mark.parametrize(
    ("breakage", "message"),
    [
        (_not_a_run, "not a carma run folder (no run.json, no prompts.jsonl, no triplet files)"),  # any folder
        (_no_records, "not a carma run folder"),  # a run folder emptied of its records
        (_corrupt_run_json, "run.json"),  # cut short while written by something else
        (_run_json_a_list, "not a carma run.json"),  # valid JSON of another shape
        (_a_file, "not a folder"),  # the run's file instead of its folder
        (_missing, "no such run folder"),  # a typo
    ],
)
def test_not_a_run_is_one_line_and_exit_2(
    run_copy: Callable[[], Path], breakage: Callable[[Path], Path], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    target = breakage(run_copy())
    assert cli(["view", str(target)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("carma: error: ") and message in err
    assert not (target / "report.html").exists()


def test_wrong_scene_is_one_line(run_copy: Callable[[], Path], capsys: pytest.CaptureFixture[str]) -> None:
    run = run_copy()
    assert cli(["view", str(run), "--scene", str(run.parent / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nowhere" in err


def _no_run_json(run: Path) -> None:
    (run / "run.json").unlink()  # as after a crash: the journal and Memory know the run


def _no_prompt_images(run: Path) -> None:
    shutil.rmtree(run / "prompts")


def _some_prompt_images(run: Path) -> None:
    for path in sorted((run / "prompts").glob("*.jpg"))[:3]:
        path.unlink()


def _no_memory(run: Path) -> None:
    for path in run.glob("memory.db*"):
        path.unlink()


def _scene_moved(run: Path) -> None:
    text = (run / "run.json").read_text(encoding="utf-8")
    (run / "run.json").write_text(text.replace("scene_009_PsortO", "scene_999_gone"), encoding="utf-8")


def _raw_input(run: Path) -> None:
    import json

    clip = run.parent / "clip.mp4"
    clip.write_bytes(b"")  # a run on a video: its frames are not kept
    info = json.loads((run / "run.json").read_text(encoding="utf-8"))
    info["scene"], info["config"]["scene"] = "clip", str(clip)
    (run / "run.json").write_text(json.dumps(info), encoding="utf-8")


@pytest.mark.parametrize(
    ("breakage", "says"),
    [
        (_no_run_json, "run.json missing: the run did not finish; prompts are read from its journal"),
        (_no_prompt_images, "no prompt images"),
        (_some_prompt_images, "3 of 32 prompt images missing"),
        (_no_memory, "Memory not readable"),
        (_scene_moved, "scene_999_gone not found (pass --scene)"),
        (_raw_input, "clip.mp4 is not a dataset scene: no ground truth shown (score it with carma eval events"),
    ],
)
def test_missing_parts_are_named_in_the_report(
    run_copy: Callable[[], Path], breakage: Callable[[Path], None], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    run = run_copy()
    breakage(run)
    assert cli(["view", str(run)]) == 0
    out = capsys.readouterr().out
    assert "note: " in out and says in out
    text = (run / "report.html").read_text(encoding="utf-8")
    problems = text.split('<ul class="problems" id="problems">', 1)[1].split("</ul>", 1)[0]
    assert says in problems.replace("&#x27;", "'")
    # the prompts are still all there
    assert text.count('class="pm"') == 32


def test_odd_values_in_run_json_still_make_a_report(
    run_copy: Callable[[], Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    run = run_copy()
    info = json.loads((run / "run.json").read_text(encoding="utf-8"))
    info["prompts"][0].update(t="soon", latency_s=None, answer="grasp", evidence=[1, 2], captions="image_0")
    info["prompts"][1]["person"] = "../../etc"  # would name a file outside prompts/
    info["config"] = "trigger"
    (run / "run.json").write_text(json.dumps(info), encoding="utf-8")
    html = tmp_path / "elsewhere" / "view.html"
    html.parent.mkdir()
    assert cli(["view", str(run), "--html", str(html)]) == 0
    assert "wrote" in capsys.readouterr().out
    text = html.read_text(encoding="utf-8")
    assert text.count('class="pm"') == 32
    assert "person ../../etc" in text  # shown as it is, without an image looked up outside prompts/
    assert not (run / "report.html").exists()
