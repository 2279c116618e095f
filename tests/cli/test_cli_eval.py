"""The CLI contract of SPEC.md: JSON keys, values, and one-line errors with exit code 2."""

from __future__ import annotations

import json
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from carma.cli import cli


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict[str, object]:
    assert cli(argv) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize(
    ("folder", "tsr"),
    [("False-False-True", 0.529), ("False-True-True", 0.556), ("False-True-False", 0.667), ("True-True-True", 0.455)],
)
def test_eval_tsr_json(scene_dir: Path, capsys: pytest.CaptureFixture[str], folder: str, tsr: float) -> None:
    data = _json(
        capsys, ["eval", "tsr", str(scene_dir / "runs" / folder), str(scene_dir / "ground_truth" / folder), "--json"]
    )
    assert {"tsr", "action_accuracy", "object_accuracy", "robot_accuracy", "compared"} <= set(data)
    assert data["tsr"] == pytest.approx(tsr, abs=5e-4)


@pytest.mark.parametrize(
    ("run", "tp", "fp", "fn"),
    [("trigger-label-gpt-4o-0", 5, 6, 1), ("gpt-5-0", 1, 12, 5), ("trigger-label-full-gemini-2.5-flash-0", 5, 8, 1)],
)
def test_eval_events_json(
    scene_dir: Path, capsys: pytest.CaptureFixture[str], run: str, tp: int, fp: int, fn: int
) -> None:
    data = _json(capsys, ["eval", "events", str(scene_dir), "--run", run, "--json"])
    assert (data["tp"], data["fp"], data["fn"]) == (tp, fp, fn)
    assert set(data["per_role"]) == {"action", "object", "on", "robot"}  # type: ignore[arg-type]
    assert {"precision", "recall", "f1"} <= set(data)


def test_eval_events_run_prefix_aggregates_iterations(
    scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # two iterations of one run (runs/NAME-0, runs/NAME-1) are micro-aggregated
    scene = tmp_path / scene_dir.name
    shutil.copytree(scene_dir, scene, ignore=shutil.ignore_patterns("*.pkl", "*.jpg"))
    shutil.copytree(scene / "runs" / "trigger-label-gpt-4o-0", scene / "runs" / "trigger-label-gpt-4o-1")
    data = _json(capsys, ["eval", "events", str(scene), "--run", "trigger-label-gpt-4o-", "--json"])
    assert (data["tp"], data["fp"], data["fn"], data["runs"]) == (10, 12, 2, 2)


def test_eval_events_pred_folder(scene_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = _json(capsys, ["eval", "events", str(scene_dir), "--pred", str(scene_dir / "runs" / "gpt-5-0"), "--json"])
    assert (data["tp"], data["fp"], data["fn"]) == (1, 12, 5)


def test_report_prints_the_tables(scene_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli(["report", str(scene_dir), "--markdown"]) == 0
    out = capsys.readouterr().out
    assert "Table I" in out and "| 4) action trigger + action label + previous triplet | 0.455 |" in out
    assert "trigger-label-gpt-4o*" in out


def _bad_inputs(scene_dir: Path, tmp: Path) -> dict[str, tuple[list[str], str]]:
    hostile = tmp / "hostile"
    (hostile / "person_actions").mkdir(parents=True)
    (hostile / "object_images").mkdir()
    (hostile / "person_actions" / "1.0_id_x.pkl").write_bytes(pickle.dumps(__import__("os").system))
    (hostile / "ground_truth.json").write_text("{}")
    corrupt = tmp / "corrupt"
    shutil.copytree(hostile, corrupt)
    (corrupt / "person_actions" / "1.0_id_x.pkl").write_bytes(b"\x80\x04\x95broken")
    malformed = tmp / "malformed"
    shutil.copytree(hostile, malformed)
    (malformed / "ground_truth.json").write_text("{not json")
    pred = tmp / "pred"
    pred.mkdir()
    (pred / "1.0_id_x.json").write_text("[{]")
    replay = tmp / "replay"
    replay.mkdir()
    (replay / "1.0_id_x.json").write_text('[{"object": "", "action": "idle", "robot_interaction": false}]')
    return {
        "missing folder": (["eval", "tsr", str(tmp / "nope"), str(tmp)], "no such prediction folder"),
        "unknown layout": (["eval", "events", str(tmp), "--run", "x"], "unknown layout"),
        "hostile pickle": (
            ["run", str(hostile), "--reasoner", "replay:" + str(replay), "--out", str(tmp / "o1")],
            "unsafe pickle",
        ),
        "corrupt pickle": (
            ["run", str(corrupt), "--reasoner", "replay:" + str(replay), "--out", str(tmp / "o2")],
            "corrupt pickle",
        ),
        "malformed json": (
            ["eval", "events", str(malformed), "--pred", str(scene_dir / "runs" / "gpt-5-0")],
            "malformed JSON",
        ),
        "malformed result": (["eval", "events", str(scene_dir), "--pred", str(pred)], "malformed JSON"),
        "bad config": (["run", str(scene_dir), "--config", "7", "--out", str(tmp / "o3")], "unknown configuration"),
        "bad reasoner": (["run", str(scene_dir), "--reasoner", "magic", "--out", str(tmp / "o4")], "unknown reasoner"),
    }


@pytest.mark.parametrize(
    "case",
    [
        "missing folder",
        "unknown layout",
        "hostile pickle",
        "corrupt pickle",
        "malformed json",
        "malformed result",
        "bad config",
        "bad reasoner",
    ],
)
def test_bad_input_is_one_line_exit_2(scene_dir: Path, tmp_path: Path, case: str) -> None:
    argv, message = _bad_inputs(scene_dir, tmp_path)[case]
    proc = subprocess.run([sys.executable, "-m", "carma", *argv], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("carma: error:")]
    assert len(errors) == 1 and message in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr
