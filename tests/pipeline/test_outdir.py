"""The output folder: locked while a run uses it; ``--overwrite`` removes carma's files only,
clears the run's response cache (unless ``--keep-cache``) and the run's triplets in Memory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from carma.config import Configuration, ReasonerConfig, RunConfig
from carma.memory import open_memory
from carma.pipeline import run_pipeline
from carma.runfolder import OutputFolder
from fakes.openai_server import FAKE_KEY, MODEL, FakeOpenAIServer

CFG = Configuration.TRIGGER


def replay(scene_dir: Path, out: Path, **kw: object) -> RunConfig:
    return RunConfig(
        scene=scene_dir, configuration=CFG, reasoner=f"replay:{scene_dir / 'runs' / CFG.folder}", out=out, **kw
    )  # type: ignore[arg-type]


def user_files(out: Path) -> dict[str, str]:
    """Files a user keeps in the folder, some named like carma's."""
    files = {
        "passport_id_scan.json": '{"secret": 1}',
        "prompts/notes.txt": "my notes",
        "1742756709.610000_id_someone.json": "[]",  # carma's pattern, never written by carma
        "run.json.bak": "{}",
    }
    for name, text in files.items():
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text(text)
    return files


def test_overwrite_removes_only_what_carma_wrote(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    first = run_pipeline(replay(scene_dir, out, save_prompts=True))
    written = {p.name for p in out.glob("*_id_*.json")}
    assert len(written) == len({(t.t, t.actor) for t in first.triplets}) > 0  # one file per answer
    assert len(list((out / "prompts").glob("*.jpg"))) == len(first.prompts)
    mine = user_files(out)
    # a different run into the same folder: the old run's files go, the user's stay
    # (without mosaics of its own, so that any left are the old run's)
    second = run_pipeline(replay(scene_dir, out, overwrite=True, write_rule="answer-changes", save_prompts=False))
    for name, text in mine.items():
        assert (out / name).read_text() == text, name
    assert not list((out / "prompts").glob("*.jpg")), "the old run's mosaics stay"
    now = {p.name for p in out.glob("*_id_*.json")} - set(mine)
    assert len(now) == len({(t.t, t.actor) for t in second.triplets})
    assert len((out / "prompts.jsonl").read_text().splitlines()) == len(second.prompts)


def test_overwrite_of_a_folder_without_a_file_list(scene_dir: Path, tmp_path: Path) -> None:
    """A folder written before carma kept ``.carma/files``: the journal names carma's files."""
    out = tmp_path / "run"
    run_pipeline(replay(scene_dir, out))
    old = {p.name for p in out.glob("*_id_*.json")}
    (out / ".carma" / "files").unlink()
    mine = user_files(out)
    run_pipeline(replay(scene_dir, out, overwrite=True, write_rule="answer-changes"))
    for name, text in mine.items():
        assert (out / name).read_text() == text, name
    assert old, "the first run wrote triplets"


def test_overwrite_replaces_the_runs_triplets_in_memory(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    memory = f"sqlite:///{tmp_path / 'shared.db'}"
    run_pipeline(replay(scene_dir, out, memory=memory, write_rule="answer-changes"))
    second = run_pipeline(replay(scene_dir, out, memory=memory, overwrite=True))
    with open_memory(memory) as store:
        stored = [(t.t, t.triplet.describe()) for t in store.triplets(run_id=second.run_id)]
    assert stored == [(t.t, t.triplet.describe()) for t in second.triplets]


def test_overwrite_clears_the_response_cache_unless_kept(
    scene_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", FAKE_KEY)
    out = tmp_path / "run"
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:

        def run(**kw: object) -> int:
            before = len(server.requests)
            config = RunConfig(
                scene=scene_dir,
                configuration=CFG,
                reasoner=ReasonerConfig(f"openai:{MODEL}", base_url=server.base_url),
                out=out,
                **kw,
            )  # type: ignore[arg-type]
            run_pipeline(config)
            return len(server.requests) - before

        assert run() == 32
        assert any((out / "cache").rglob("*")), "the run cached its answers"
        assert run(overwrite=True, keep_cache=True) == 0  # every answer from the kept cache
        assert run(overwrite=True) == 32  # the cache went with the run


def _carma(*args: str) -> list[str]:
    return [sys.executable, "-m", "carma", *args]


def test_a_locked_folder_is_refused_with_the_holder_named(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    run_pipeline(replay(scene_dir, out))
    with OutputFolder(out, resume=True) as held:
        held.open(CFG.value)
        cmd = _carma("run", str(scene_dir), "--config", CFG.value, "--reasoner", "local", "--out", str(out), "--resume")
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and f"pid {os.getpid()}" in lines[0] and str(out) in lines[0], proc.stderr
    with OutputFolder(out, resume=True) as again:
        assert len(again.open(CFG.value)) == 32


@pytest.mark.slow
def test_two_processes_on_one_out(scene_dir: Path, tmp_path: Path) -> None:
    """The second of two concurrent runs (and two concurrent --resume) is refused; the
    journal of the first is whole and has no duplicate line."""
    out = tmp_path / "run"
    base = ["run", str(scene_dir), "--config", CFG.value, "--reasoner", "local", "--out", str(out), "--no-eval"]
    first = subprocess.Popen(_carma(*base), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    journal = out / "prompts.jsonl"
    while (not journal.exists() or not journal.read_text()) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.poll() is None, "the first run ended before the second started"
    for extra in ([], ["--resume"], ["--overwrite"]):
        second = subprocess.run(_carma(*base, *extra), capture_output=True, text=True, timeout=120)
        assert second.returncode == 2, second.stderr
        assert f"pid {first.pid}" in second.stderr and len(second.stderr.strip().splitlines()) == 1
    _, err = first.communicate(timeout=600)
    assert first.returncode == 0, err
    entries = [json.loads(line) for line in journal.read_text().splitlines()]
    keys = [(e["t"], e["person"]) for e in entries]
    assert len(keys) == len(set(keys)) == 32
