"""A hostile or corrupt ``memory.db`` (issue 15): ``carma memory show|state|history|runs``
answer one line and exit code 2 (or show what can be shown), never a traceback."""

from __future__ import annotations

import os
import re
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from carma.memory import Instance, RunRecord, open_memory
from carma.types import TimedTriplet, Triplet

SRC = Path(__file__).resolve().parents[2] / "src"
T0 = 1742756710.0


def _memory(tmp_path: Path) -> Path:
    path = tmp_path / "memory.db"
    store = open_memory(f"sqlite:///{path}")
    try:
        store.start_run(RunRecord(id="r1", configuration="trigger", backend="local", started=T0, meta={"a": 1}))
        store.upsert_instance(Instance("p1", "person", "p1", meta={"scene": "s"}))
        store.upsert_instance(Instance("object_1", "object", "object_1"))
        triplet = Triplet(action="grasp", object="object_1")
        store.add_triplets("r1", [TimedTriplet(t=T0, actor="p1", triplet=triplet, meta={"evidence": {"x": 1}})])
    finally:
        store.close()
    return path


def _carma(*argv: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    return subprocess.run([sys.executable, "-m", "carma", *argv], capture_output=True, text=True, timeout=60, env=env)


@pytest.mark.parametrize(
    ("sql", "message"),
    [
        ("UPDATE triplets SET meta = '{not json'", "malformed JSON"),
        ("UPDATE triplets SET evidence = '[1, 2'", "malformed JSON"),
        ("UPDATE triplets SET meta = '" + "[" * 100_000 + "]" * 100_000 + "'", "nested deeper than 100"),
        ("UPDATE instances SET meta = '[1]'", "not an object"),
        ("UPDATE runs SET meta = '" + '{"a": ' * 50_000 + "1" + "}" * 50_000 + "'", "nested deeper than 100"),
        ('UPDATE runs SET counts = \'{"n": ' + "9" * 5000 + "}'", "malformed JSON"),  # > 4300 digits
    ],
    ids=["meta", "evidence", "deep-meta", "instance-meta-list", "deep-run-meta", "huge-int"],
)
def test_corrupt_stored_json_is_one_line_exit_2(tmp_path: Path, sql: str, message: str) -> None:
    path = _memory(tmp_path)
    with sqlite3.connect(path) as conn:
        conn.execute(sql)
    for argv in (["show"], ["history", "object_1"], ["runs"]):
        proc = _carma("memory", argv[0], f"sqlite:///{path}", *argv[1:])
        if proc.returncode == 0:
            continue  # this command does not read the corrupted column
        assert proc.returncode == 2, proc.stderr[-2000:]
        errors = [line for line in proc.stderr.splitlines() if line.startswith("carma: error:")]
        assert len(errors) == 1 and message in errors[0], proc.stderr[-2000:]
        assert "Traceback" not in proc.stderr
        break
    else:
        pytest.fail("no command read the corrupted value")


def test_an_implausible_time_is_shown_not_a_traceback(tmp_path: Path) -> None:
    path = _memory(tmp_path)
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE triplets SET t = 1e300")
    for argv in (["show"], ["history", "object_1"], ["state", "object_1"]):
        proc = _carma("memory", argv[0], f"sqlite:///{path}", *argv[1:])
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "Traceback" not in proc.stderr


# -- issue 26: what SQLite lets a file hold that carma never writes ------------------------
_ENDLESS = "WITH RECURSIVE c(n) AS (SELECT 1 UNION ALL SELECT n + 1 FROM c)"


@pytest.mark.parametrize(
    ("sql", "message"),
    [
        (  # `memory show` used to run for ever
            "ALTER TABLE instances RENAME TO inst_real; CREATE VIEW instances AS "
            f"{_ENDLESS} SELECT * FROM inst_real WHERE (SELECT count(*) FROM c) > 0",
            "holds a view 'instances', which carma never creates",
        ),
        (  # every write of a run used to run for ever
            "CREATE TRIGGER t_endless AFTER INSERT ON triplets BEGIN "
            f"SELECT count(*) FROM ({_ENDLESS} SELECT n FROM c); END",
            "holds a trigger 't_endless'",
        ),
        (  # 900 MB from a 150 KB file
            "ALTER TABLE blobs RENAME TO blobs_real; CREATE VIEW blobs AS SELECT sha256, zeroblob(900000000) AS data "
            "FROM blobs_real",
            "holds a view 'blobs'",
        ),
        ("UPDATE triplets SET t = 'x'", r"stored triplet(s row: t| time) must be a (finite )?number, got 'x'"),
        ("UPDATE triplets SET actor = x'1b5b324a'", r"actor must be a string, got b'\\x1b\[2J'"),  # shown, not sent
        ("UPDATE instances SET first_seen = 'x'", "first_seen must be a number/null, got 'x'"),
        ("UPDATE runs SET started = 'soon'", "started must be a number, got 'soon'"),
    ],
    ids=["endless-view", "endless-trigger", "zeroblob-view", "t-text", "actor-blob", "first-seen-text", "started"],
)
def test_foreign_schema_and_mistyped_rows_are_one_line(tmp_path: Path, sql: str, message: str) -> None:
    path = _memory(tmp_path)
    with sqlite3.connect(path) as conn:
        conn.executescript(sql)
    failed = 0
    for argv in (["show"], ["history", "object_1"], ["runs"], ["state", "object_1"]):
        proc = _carma("memory", argv[0], f"sqlite:///{path}", *argv[1:])
        assert "Traceback" not in proc.stderr and proc.returncode in (0, 2), proc.stderr[-2000:]
        if proc.returncode == 2:
            failed += 1
            errors = proc.stderr.strip().splitlines()
            assert len(errors) == 1 and re.search(message, errors[0]), errors
            assert "\x1b" not in proc.stderr
    assert failed  # at least the commands that read the planted part refuse it


def test_a_statement_has_a_deadline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import time

    from carma.errors import MemoryStoreError
    from carma.memory import sqlite as sqlite_store

    monkeypatch.setattr(sqlite_store, "MAX_STATEMENT_S", 0.5)
    store = open_memory(f"sqlite:///{_memory(tmp_path)}")
    start = time.monotonic()
    try:
        with pytest.raises(MemoryStoreError, match="interrupted"):
            store._read(f"{_ENDLESS} SELECT count(*) FROM c")
    finally:
        store.close()
    assert time.monotonic() - start < 5


@pytest.mark.parametrize(
    "hostile", ["[/bold]", "[link=file:///etc/passwd]x[/link]", "\x1b]0;pwned\x07", "\x1b[2J\x1b[H"]
)
def test_ids_are_printed_as_text(tmp_path: Path, hostile: str) -> None:
    # rich markup in an id was a traceback; escape sequences were written raw to the terminal
    path = _memory(tmp_path)
    store = open_memory(f"sqlite:///{path}")
    try:
        store.upsert_instance(Instance(f"obj{hostile}", "object", f"label{hostile}"))
    finally:
        store.close()
    for argv in (["show"], ["state", f"obj{hostile}"], ["history", f"obj{hostile}"]):
        proc = _carma("memory", argv[0], f"sqlite:///{path}", *argv[1:])
        assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
        assert "\x1b" not in proc.stdout and "\x07" not in proc.stdout
        shown = hostile.encode("unicode_escape").decode() if "\x1b" in hostile else hostile
        assert f"obj{shown}" in proc.stdout.replace("\n", "")
