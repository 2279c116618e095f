"""A start that fails leaves nothing in OUT that blocks the retry; a dead input is one line, early.

The four causes a new user meets: an unreachable VLM (a closed port), a camera that does not
open, a rosbridge that does not answer, a Memory URL nobody serves. Each is one line, exit 2,
before anything is made in ``--out``; the corrected command then just runs into the same OUT.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
from raw_clips import person_frames, run_argv, run_carma, run_env

from carma.cli import cli
from carma.runfolder import JOURNAL, LOCK_FILE, MANIFEST
from fakes.openai_server import MODEL, FakeOpenAIServer


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("carma: error: "), err
    return lines[0]


def test_unreachable_vlm_then_the_corrected_url(scene_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "o"
    argv = ["run", str(scene_dir), "--reasoner", f"openai:{MODEL}", "--out", str(out), "--json"]
    assert cli([*argv, "--base-url", f"http://127.0.0.1:{_closed_port()}/v1"]) == 2
    assert "cannot reach" in _one_error_line(capsys.readouterr().err)
    assert not out.exists()  # nothing made: not the folder, not its lock, not a journal
    with FakeOpenAIServer() as server:
        assert cli([*argv, "--base-url", server.base_url]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["prompts"] == 32 and (out / "run.json").is_file()


def test_missing_camera_then_the_video(clip: Path, scene_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "o"
    common = ["--objects", str(scene_dir / "object_images"), "--out", str(out), "--json"]
    assert cli(["run", "camera:97", *common]) == 2
    assert "camera:97: cannot open camera" in _one_error_line(capsys.readouterr().err)
    assert not out.exists()
    assert cli(["run", str(clip), *common]) == 0
    assert json.loads(capsys.readouterr().out)["counts"]["frames"] == 24


def test_bad_memory_url_then_the_corrected_one(scene_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "o"
    argv = ["run", str(scene_dir), "--out", str(out), "--json", "--reasoner", "test"]
    assert cli([*argv, "--memory", f"postgresql://carma@127.0.0.1:{_closed_port()}/carma"]) == 2
    assert "cannot connect to memory" in _one_error_line(capsys.readouterr().err)
    assert not out.exists()
    memory = tmp_path / "memory.db"
    assert cli([*argv, "--memory", f"sqlite:///{memory}"]) == 0
    assert json.loads(capsys.readouterr().out)["counts"]["frames"] == 124 and memory.is_file()


def test_what_an_earlier_failed_start_left_does_not_block(scene_dir: Path, tmp_path: Path, capsys) -> None:
    """A folder a failed start of an older carma left (its lock, an empty journal, the file
    list naming only the journal) holds no run: the command runs without --resume/--overwrite."""
    out = tmp_path / "o"
    (out / ".carma").mkdir(parents=True)
    (out / LOCK_FILE).write_text("carma run pid 1 on host since then")
    (out / JOURNAL).write_text("")
    (out / MANIFEST).write_text(f"{JOURNAL}\n")
    assert cli(["run", str(scene_dir), "--reasoner", "test", "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["counts"]["prompts"] == 32
    # ...while a folder whose run got an answer still needs --resume or --overwrite
    assert cli(["run", str(scene_dir), "--reasoner", "test", "--out", str(out)]) == 2
    assert "already holds a run" in capsys.readouterr().err


def test_a_start_failing_after_the_folder_was_made_removes_what_it_made(scene_dir: Path, tmp_path: Path) -> None:
    """The input fails at its first frame (the check could not see it): the folder, its lock,
    journal and Memory file go again, and nothing of the user's beside them."""
    from carma.config import Configuration, RunConfig
    from carma.errors import PerceptionError
    from carma.pipeline import run_pipeline
    from carma.testing import ScriptedReasoner

    out = tmp_path / "parent" / "o"

    def broken(frame):
        raise PerceptionError("camera:0: lost")

    config = RunConfig(scene=scene_dir, configuration=Configuration.TRIGGER, reasoner="test", out=out)
    with pytest.raises(PerceptionError):
        run_pipeline(config, reasoner=ScriptedReasoner(), transforms=[broken])
    assert not (tmp_path / "parent").exists()
    out.mkdir(parents=True)
    (out / "notes.txt").write_text("mine")  # a folder the user made and keeps things in
    with pytest.raises(PerceptionError):
        run_pipeline(config, reasoner=ScriptedReasoner(), transforms=[broken])
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_dead_rosbridge_is_one_line_within_15_s(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    port = _closed_port()
    argv = ["run", f"rosbridge://127.0.0.1:{port}", "--topic", "/x", "--objects", str(scene_dir / "object_images")]
    started = time.monotonic()
    done = run_carma(*argv, "--out", str(out), timeout=60)
    took = time.monotonic() - started
    assert done.returncode == 2 and took < 15, (took, done.stderr)
    line = _one_error_line(done.stderr)
    assert f"rosbridge://127.0.0.1:{port}: no rosbridge answers" in line
    assert not out.exists()


@pytest.mark.slow
def test_dead_rosbridge_then_the_bridge_is_up(scene_dir: Path, tmp_path: Path) -> None:
    """The same command, once the bridge runs on that port, just runs (Ctrl-C ends it)."""
    import base64

    import cv2

    from fakes.rosbridge_server import FakeRosbridge

    out = tmp_path / "o"
    port = _closed_port()
    topic = "/camera/color/image_raw/compressed"
    argv = [
        "run",
        f"rosbridge://127.0.0.1:{port}",
        "--topic",
        topic,
        "--objects",
        str(scene_dir / "object_images"),
        "--out",
        str(out),
        "--json",
    ]
    assert run_carma(*argv, timeout=60).returncode == 2 and not out.exists()
    with FakeRosbridge(port=port) as bridge:
        proc = subprocess.Popen(run_argv(*argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=run_env())  # fmt: skip
        try:
            deadline = time.monotonic() + 120
            while bridge.subscribed(topic) == 0:
                assert proc.poll() is None and time.monotonic() < deadline, proc.stderr and proc.stderr.read()
                time.sleep(0.1)
            for i, image in enumerate(person_frames(scene_dir)[:8]):
                data = base64.b64encode(cv2.imencode(".jpg", image)[1].tobytes()).decode()
                stamp = {"sec": 1742756700 + i // 4, "nanosec": (i % 4) * 250_000_000}
                bridge.send(topic, {"header": {"stamp": stamp, "frame_id": "cam"}, "format": "jpeg", "data": data})
                time.sleep(0.25)
            time.sleep(1.0)
            proc.send_signal(signal.SIGINT)
            stdout, err = proc.communicate(timeout=120)
        finally:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert json.loads(stdout)["counts"]["frames"] >= 1 and (out / "run.json").is_file()
