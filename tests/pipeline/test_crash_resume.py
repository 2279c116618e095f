"""SIGKILL a `carma run` at journal lines, then `--resume`: the triplet files, the journal
and Memory equal those of a run that was never interrupted.

* ``openai`` against the loopback fake: the fake kills the run when prompt k+1 arrives, so
  the kill lands after exactly k journal lines, at every k of scene_009 (SQLite), and at
  every 4th on PostgreSQL. Its answers are a function of the whole prompt, so a resumed
  prompt that lost its previous triplet would get another answer.
* ``local`` (stateful: its beliefs come from earlier prompts): killed once the journal has
  k lines, at five lines on SQLite (the first prompt's, three in the middle, the last) and
  at two on PostgreSQL (each case is a whole scene of MediaPipe work, about 25 s).
  ``CARMA_EXHAUSTIVE=1`` takes every line on both (about 40 minutes on 2 cores).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pytest

from carma.memory import open_memory
from fakes.openai_server import FAKE_KEY, MODEL, FakeOpenAIServer, RecordedRequest, Reply, Stall

TRIGGER_PROMPTS = 32  # scene_009, configurations with the trigger
EXHAUSTIVE = os.environ.get("CARMA_EXHAUSTIVE") == "1"
LOCAL_SQLITE = range(TRIGGER_PROMPTS) if EXHAUSTIVE else (1, 8, 16, 24, 31)
LOCAL_POSTGRES = range(TRIGGER_PROMPTS) if EXHAUSTIVE else (2, 30)
#: The thin slice the default tier keeps (the first line, one in the middle, the last, one on
#: PostgreSQL; the local cases, each two whole scenes of MediaPipe, only in the full tier);
#: the full tier (make test-all) takes every case above.
FAST = {("sqlite", "openai", 0), ("sqlite", "openai", 17), ("sqlite", "openai", 31), ("postgresql", "openai", 16)}


def cases(reasoner: str, kinds: dict[str, Iterable[int]]) -> list[Any]:
    """``(kind, k)`` parameters, all but the default tier's slice marked slow."""
    return [
        pytest.param(kind, k, marks=() if (kind, reasoner, k) in FAST else pytest.mark.slow)
        for kind, lines in kinds.items()
        for k in lines
    ]


def scripted_answer(request: RecordedRequest) -> str:
    """A deterministic answer that depends on everything the prompt says (text and images)."""
    digest = hashlib.sha256(json.dumps(request.body.get("messages"), sort_keys=True).encode()).digest()
    objects = request.object_ids
    action = ("grasp", "place_down", "hold", "idle", "grasp")[digest[0] % 5]
    obj = objects[digest[1] % len(objects)] if action != "idle" else ""
    on = objects[digest[2] % len(objects)] if action == "place_down" else ""
    relation = "on" if on else ""
    return json.dumps({"action": action, "object": obj, "on": on, "relation": relation, "robot_interaction": False})


def run_cmd(scene: Path, out: Path, reasoner: str, memory: str | None, *extra: str) -> list[str]:
    cmd = [sys.executable, "-m", "carma", "run", str(scene), "--config", "trigger-prev", "--reasoner", reasoner]
    cmd += ["--out", str(out), "--no-eval", "--json", *extra]
    return cmd + (["--memory", memory] if memory else [])


def env() -> dict[str, str]:
    return {**os.environ, "OPENAI_API_KEY": FAKE_KEY, "PYTHONUNBUFFERED": "1"}


def finish(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env(), timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr


def journal_lines(out: Path) -> int:
    path = out / "prompts.jsonl"
    return path.read_text().count("\n") if path.exists() else 0


def outcome(out: Path, memory: str | None) -> dict[str, Any]:
    """What a finished run left: result files, journal (without timings), Memory's record."""
    run = json.loads((out / "run.json").read_text())
    journal = [json.loads(line) for line in (out / "prompts.jsonl").read_text().splitlines()]
    with open_memory(memory or f"sqlite:///{out / 'memory.db'}") as store:
        triplets = [
            (t.t, t.actor, t.triplet.action, t.triplet.object, t.triplet.on, t.triplet.robot_interaction)
            for t in store.triplets(run_id=run["run_id"])
        ]
        states = {o: store.object_state(o, run["run_id"]) for o in (f"object_{i}" for i in range(1, 6))}
    return {
        "files": {p.name: p.read_text() for p in sorted(out.glob("*_id_*.json"))},
        "journal": [(e["t"], e["person"], e["outcome"], e.get("answer")) for e in journal],
        "memory": triplets,
        "states": {o: (s.holder, s.support) for o, s in states.items()},
        "counts": {k: v for k, v in run["counts"].items() if k != "frames"},
    }


def memory_for(kind: str, request: pytest.FixtureRequest) -> str | None:
    return None if kind == "sqlite" else str(request.getfixturevalue("pg_url"))


# -- openai: the kill lands after exactly k journal lines --------------------------------


@pytest.fixture(scope="module")
def fake_vlm() -> Any:
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.default = lambda req: Reply(scripted_answer(req))
        yield server


@pytest.fixture(scope="module")
def openai_clean(scene_dir: Path, fake_vlm: FakeOpenAIServer, tmp_path_factory: pytest.TempPathFactory) -> Any:
    out = tmp_path_factory.mktemp("clean-openai") / "run"
    finish(run_cmd(scene_dir, out, f"openai:{MODEL}", None, "--base-url", fake_vlm.base_url))
    result = outcome(out, None)
    assert len(result["journal"]) == TRIGGER_PROMPTS
    assert result["files"], "the scripted answers must write triplets, or the comparison says little"
    return result


def kill_at_request(server: FakeOpenAIServer, cmd: list[str], k: int) -> None:
    """Run ``cmd``; when request k+1 arrives (k prompts journaled), SIGKILL it."""
    holder: dict[str, subprocess.Popen[str]] = {}
    seen = len(server.requests)

    def answer(req: RecordedRequest) -> Reply | Stall:
        if len(server.requests) - seen == k + 1:
            holder["proc"].send_signal(signal.SIGKILL)
            return Stall(5.0)
        return Reply(scripted_answer(req))

    server.default = answer
    try:
        holder["proc"] = proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env()
        )
        proc.communicate(timeout=300)
        assert proc.returncode == -signal.SIGKILL, "the run was not killed: it ended on its own"
    finally:
        server.default = lambda req: Reply(scripted_answer(req))


@pytest.mark.parametrize(
    ("kind", "k"), cases("openai", {"sqlite": range(TRIGGER_PROMPTS), "postgresql": range(0, TRIGGER_PROMPTS, 4)})
)
def test_openai_run_killed_at_a_journal_line_resumes_to_the_clean_result(
    scene_dir: Path,
    fake_vlm: FakeOpenAIServer,
    openai_clean: dict[str, Any],
    tmp_path: Path,
    request: pytest.FixtureRequest,
    kind: str,
    k: int,
) -> None:
    memory = memory_for(kind, request)
    out = tmp_path / "run"
    cmd = run_cmd(scene_dir, out, f"openai:{MODEL}", memory, "--base-url", fake_vlm.base_url)
    kill_at_request(fake_vlm, cmd, k)
    assert journal_lines(out) == k
    finish([*cmd, "--resume"])
    assert outcome(out, memory) == openai_clean


# -- local: killed once the journal has k lines ------------------------------------------


@pytest.fixture(scope="module")
def local_clean(scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    out = tmp_path_factory.mktemp("clean-local") / "run"
    finish(run_cmd(scene_dir, out, "local", None))
    return outcome(out, None)


def kill_after_lines(cmd: list[str], out: Path, k: int) -> None:
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env())
    deadline = time.monotonic() + 300
    while journal_lines(out) < k and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL, "the run was not killed: it ended on its own"


@pytest.mark.parametrize(("kind", "k"), cases("local", {"sqlite": LOCAL_SQLITE, "postgresql": LOCAL_POSTGRES}))
def test_local_run_killed_at_a_journal_line_resumes_to_the_clean_result(
    scene_dir: Path, local_clean: dict[str, Any], tmp_path: Path, request: pytest.FixtureRequest, kind: str, k: int
) -> None:
    memory = memory_for(kind, request)
    out = tmp_path / "run"
    cmd = run_cmd(scene_dir, out, "local", memory)
    kill_after_lines(cmd, out, k)
    assert k <= journal_lines(out) < TRIGGER_PROMPTS
    finish([*cmd, "--resume"])
    assert outcome(out, memory) == local_clean
