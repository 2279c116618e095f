"""Nothing lost, nothing doubled: a writer killed mid-run, resumed; concurrent writers; readers during writes."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from carma.memory import MemoryStore, open_memory

WRITER = Path(__file__).with_name("memory_writer.py")
BATCHES, SIZE = 12, 400

pytestmark = pytest.mark.slow


def writer(url: str, run_id: str, *extra: str, batches: int = BATCHES, size: int = SIZE) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, str(WRITER), url, run_id, str(batches), str(size), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def finish(proc: subprocess.Popen[str], timeout: float = 300) -> None:
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    assert out.strip().endswith("done"), out
    assert "Traceback" not in err, err


def lines(proc: subprocess.Popen[str]) -> Iterator[str]:
    assert proc.stdout is not None
    for line in proc.stdout:
        yield line.strip()


def kill_after(proc: subprocess.Popen[str], batches_seen: int) -> None:
    for line in lines(proc):
        if line == f"batch {batches_seen - 1}":
            break
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)  # reap it and close its pipes
    assert proc.returncode == -signal.SIGKILL


def snapshot(store: MemoryStore, run_id: str) -> list[tuple[float, str, str, str, str]]:
    return [(t.t, t.actor, t.triplet.action, t.triplet.object, t.triplet.on) for t in store.triplets(run_id=run_id)]


@pytest.fixture(params=["sqlite", "postgresql"])
def durable_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'memory.db'}"
    return str(request.getfixturevalue("pg_url"))


def test_killed_writer_resumes_without_loss_or_duplicates(durable_url: str, tmp_path: Path) -> None:
    proc = writer(durable_url, "run-a")
    kill_after(proc, 3)
    with open_memory(durable_url) as store:  # opens after the kill: consistent
        if durable_url.startswith("sqlite"):
            assert store.integrity_check() == "ok"  # type: ignore[attr-defined]
        n_tri, n_obs = store.count_triplets("run-a"), store.count_observations()
        assert n_tri >= 3 * SIZE and n_tri % SIZE == 0, n_tri  # whole batches only
        assert n_obs >= 3 * SIZE and n_obs % SIZE == 0, n_obs
        assert n_tri < BATCHES * SIZE  # it really was interrupted
        assert store.get_run("run-a").finished is None
    finish(writer(durable_url, "run-a"))  # the same run again: resumes
    reference_url = f"sqlite:///{tmp_path / 'reference.db'}"
    finish(writer(reference_url, "run-a"))  # an uninterrupted run
    with open_memory(durable_url) as store, open_memory(reference_url) as ref:
        assert store.count_triplets("run-a") == ref.count_triplets("run-a") == BATCHES * SIZE
        assert store.count_observations() == ref.count_observations() == BATCHES * SIZE
        assert snapshot(store, "run-a") == snapshot(ref, "run-a")
        assert store.get_run("run-a").finished is not None
        for obj in (f"object_{i}" for i in range(5)):
            a, b = store.object_state(obj, "run-a"), ref.object_state(obj, "run-a")
            assert (a.holder, a.support, a.last_seen) == (b.holder, b.support, b.last_seen)


def test_sqlite_file_is_sound_after_kill(tmp_path: Path) -> None:
    path = tmp_path / "memory.db"
    proc = writer(f"sqlite:///{path}", "run-a", batches=200, size=200)
    kill_after(proc, 2)
    with sqlite3.connect(path) as conn:  # any SQLite client can read it
        assert conn.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        assert conn.execute("SELECT COUNT(*) % 200 FROM triplets").fetchone() == (0,)


def test_two_writers_at_once(durable_url: str) -> None:
    """Two processes, different runs and instances, one store (fresh: they also race to create it)."""
    procs = [writer(durable_url, f"run-{p}", "--prefix", f"{p}_", batches=8, size=300) for p in "xy"]
    for proc in procs:
        finish(proc)
    with open_memory(durable_url) as store:
        for p in "xy":
            assert store.count_triplets(f"run-{p}") == 8 * 300
            assert len(store.instances()) == 14
        assert store.count_observations() == 2 * 8 * 300


def test_sqlite_readers_during_writes(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'memory.db'}"
    open_memory(url).close()
    proc = writer(url, "run-r", "--delay", "0.02", batches=30, size=200)
    seen: list[int] = []
    with open_memory(url) as reader:
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            n = reader.count_triplets("run-r") if reader.runs() else 0
            seen.append(n)
            if n:
                reader.object_state("object_1", run_id="run-r")
                reader.observations("object_2", limit=5)
                reader.triplets(run_id="run-r", actor="person_0", t0=1000.0)
    finish(proc)
    assert seen == sorted(seen), "a reader saw the record shrink"
    assert all(n % 200 == 0 for n in seen), "a reader saw a partial batch"
    assert len({n for n in seen if n}) > 2, "reads did not overlap the writes"
    with open_memory(url) as store:
        assert store.count_triplets("run-r") == 30 * 200


def test_processes_opening_a_new_sqlite_file_together(tmp_path: Path) -> None:
    """Switching a new file to WAL needs an exclusive lock; the losers must wait, not fail."""
    code = "import sys; from carma.memory import open_memory; open_memory(sys.argv[1]).close(); print('done')"
    for round_no in range(5):
        url = f"sqlite:///{tmp_path / f'race{round_no}.db'}"
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", code, url], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
            for _ in range(4)
        ]
        for proc in procs:
            finish(proc)
