"""Files holding person images or run records are created 0600 (issue 15): Memory (and its
WAL files), prompt mosaics, the response cache, run.json, the journal, triplet files."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from fakes.hostile import SRC, make_scene, run_cli
from fakes.openai_server import FAKE_KEY, MODEL, FakeOpenAIServer, Reply


@pytest.fixture
def usual_umask() -> Iterator[None]:
    old = os.umask(0o022)  # the subprocess inherits it: files would be 0644 by default
    try:
        yield
    finally:
        os.umask(old)


def _readable_by_others(root: Path) -> list[str]:
    return [
        f"{p} {stat.filemode(p.stat().st_mode)}" for p in root.rglob("*") if p.is_file() and p.stat().st_mode & 0o077
    ]


def test_a_local_run_writes_private_files(tmp_path: Path, usual_umask: None) -> None:
    scene = make_scene(tmp_path)
    out = tmp_path / "out"
    proc = run_cli(scene, out, "--no-eval", "--save-prompts")
    assert proc.returncode == 0, proc.stderr[-2000:]
    names = {p.name for p in out.rglob("*") if p.is_file()}
    assert {"memory.db", "run.json", "prompts.jsonl"} <= names
    assert any(n.endswith(".jpg") for n in names)  # the prompt mosaic
    assert _readable_by_others(out) == []


def test_an_openai_run_writes_private_files(tmp_path: Path, usual_umask: None) -> None:
    scene = make_scene(tmp_path)
    out = tmp_path / "out"
    answer = json.dumps({"action": "grasp", "object": "object_1"})
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.default = lambda req: Reply(answer)
        args = ("--reasoner", f"openai:{MODEL}", "--base-url", server.base_url, "--no-eval")
        proc = run_cli(scene, out, *args, env={"OPENAI_API_KEY": FAKE_KEY})
    assert proc.returncode == 0, proc.stderr[-2000:]
    files = [p for p in out.rglob("*") if p.is_file()]
    assert any("cache" in p.parts for p in files)  # the response cache
    assert any(p.name.endswith("_id_p1.json") for p in files)  # the triplet file
    assert _readable_by_others(out) == []


def _private_dirs(root: Path) -> list[str]:
    return [
        f"{p} {stat.filemode(p.stat().st_mode)}"
        for p in [root, *root.rglob("*")]
        if p.is_dir() and p.stat().st_mode & 0o077
    ]


@pytest.mark.slow
def test_mcap_export_png_and_folders_are_private(tmp_path: Path, usual_umask: None) -> None:
    # issue 26: the MCAP (person crops), `memory export -o`, the --png timeline, and the
    # folders carma creates (OUT, .carma, prompts, cache) whatever the umask
    scene = make_scene(tmp_path)
    out = tmp_path / "out"
    extra = tmp_path / "elsewhere"
    extra.mkdir()
    answer = json.dumps({"action": "grasp", "object": "object_1"})
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.default = lambda req: Reply(answer)
        args = ("--reasoner", f"openai:{MODEL}", "--base-url", server.base_url, "--no-eval", "--save-prompts")
        proc = run_cli(scene, out, *args, "--publish", f"mcap://{extra / 'run.mcap'}", env={"OPENAI_API_KEY": FAKE_KEY})
    assert proc.returncode == 0, proc.stderr[-2000:]
    run_id = json.loads((out / "run.json").read_text())["run_id"]
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    for argv in (
        ["memory", "export", f"sqlite:///{out / 'memory.db'}", run_id, "-o", str(extra / "export.json")],
        ["view", str(out), "--png", str(extra / "timeline.png"), "--html", str(extra / "report.html")],
    ):
        done = subprocess.run(
            [sys.executable, "-m", "carma", *argv], capture_output=True, text=True, timeout=120, env=env
        )
        assert done.returncode == 0, done.stderr[-2000:]
    assert sorted(p.name for p in extra.iterdir()) == ["export.json", "report.html", "run.mcap", "timeline.png"]
    assert _readable_by_others(extra) == [] and _readable_by_others(out) == []
    assert {p.name for p in out.rglob("*") if p.is_dir()} >= {".carma", "prompts", "cache"}
    assert _private_dirs(out) == []
