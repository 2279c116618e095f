"""``carma batch`` on the command line: bad input is one line and exit 2 before anything runs;
a grid on a Ray the batch starts itself; the report at the end."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from carma.cli import cli

SRC = Path(__file__).resolve().parents[2] / "src"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["no_such_scene", "--config", "3", "--reasoner", "local"], "no_such_scene: no such scene folder"),
        (["scene_009_PsortO", "--config", "5", "--reasoner", "local"], "unknown configuration '5'"),
        (["scene_009_PsortO", "--config", "3", "--reasoner", "llama"], "unknown reasoner 'llama'"),
        (["scene_009_PsortO", "--config", "3", "--reasoner", "openai:"], "needs a model name"),
        (["scene_009_PsortO", "--config", "3", "--reasoner", "replay:"], "needs a folder"),
        (["scene_020_sf2P", "--config", "3", "--reasoner", "local"], "can be scored, not run"),
        (["scene_009_PsortO", "--config", "3", "--reasoner", "local", "--repeat", "0"], "--repeat must be >= 1"),
        (["scene_009_PsortO", "--config", "3", "--reasoner", "local", "--write-rule", "x"], "write rule"),
        (["scene_009_PsortO", "--config", "3", "--reasoner", "local", "--max-in-flight", "0"], "must be >= 1"),
        (["scene_009_PsortO", "--config", "3", "--reasoner", "local", "--address", "h:1"], "for --engine ray"),
        # nobody listens on port 1: said at once, not after Ray's minutes of retries
        (
            ["scene_009_PsortO", "--config", "3", "--reasoner", "local", "--engine", "ray", "--address", "127.0.0.1:1"],
            "--address 127.0.0.1:1: no Ray cluster reachable",
        ),
        (
            ["scene_009_PsortO", "--config", "3", "--reasoner", "local", "--engine", "ray", "--address", "nonsense"],
            "expected HOST:PORT",
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    carma_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    start = time.monotonic()
    code = cli(["batch", *argv, "--out", str(tmp_path / "grid")])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip() and "━" not in line]
    assert code == 2, err
    assert message in err
    assert "Traceback" not in err
    assert [line for line in lines if line.startswith("carma: error:")] == lines[-1:]
    assert time.monotonic() - start < 30
    assert not any((tmp_path / "grid").rglob("run.json"))  # nothing ran


@pytest.mark.slow  # the default tier's Ray cell is test_batch_ray's
def test_grid_on_a_ray_the_batch_starts_itself(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "grid"
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    argv = [sys.executable, "-m", "carma", "batch", str(scene_dir), "--config", "1", "2", "--reasoner", "replay"]
    argv += ["--engine", "ray", "--workers", "2", "--out", str(out), "--json"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads(proc.stdout)
    assert data["batch"]["engine"] == "ray"
    assert [c["status"] for c in data["batch"]["cells"]] == ["done", "done"]
    assert {"sampling-prev/replay", "trigger-prev/replay", "False-False-True"} <= set(data["report"]["overall"])
    # the published run and its replay through carma score alike: the same answers at the same frames
    published, replayed = (
        data["report"]["overall"]["False-False-True"],
        data["report"]["overall"]["sampling-prev/replay"],
    )
    assert published["tp"] >= 1 and replayed["tp"] >= 1
    # run again in the console form: both cells complete, skipped; the report is printed
    proc = subprocess.run(argv[:-1], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "skipped 2" in proc.stdout and "Event F1 per task group" in proc.stdout
    assert "sampling-prev/replay" in proc.stdout


def test_a_failed_cell_makes_exit_1_and_is_named(
    scene_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "grid"
    blocked = out / scene_dir.name / "trigger" / "replay"
    blocked.parent.mkdir(parents=True)
    blocked.write_text("")
    code = cli(
        ["batch", str(scene_dir), "--config", "trigger", "trigger-prev", "--reasoner", "replay", "--out", str(out)]
    )
    captured = capsys.readouterr()
    assert code == 1
    assert f"{scene_dir.name}/trigger/replay" in captured.err and "not a folder" in captured.err
    assert "done 1  skipped 0  failed 1" in captured.out
