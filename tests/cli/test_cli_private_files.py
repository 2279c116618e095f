"""Files holding person images or run records are created 0600 (issue 15): Memory (and its
WAL files), prompt mosaics, the response cache, run.json, the journal, triplet files."""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from fakes.hostile import make_scene, run_cli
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
