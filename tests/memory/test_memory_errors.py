"""Bad input to Memory: each a one-line MemoryStoreError, nothing half-written, no password shown."""

from __future__ import annotations

import logging
import sqlite3
import sys
import time
from pathlib import Path

import pytest

from carma.errors import MemoryStoreError
from carma.memory import SCHEMA_VERSION, Instance, open_memory


def one_line(e: pytest.ExceptionInfo[BaseException]) -> str:
    text = str(e.value)
    assert "\n" not in text, text
    return text


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("redis://localhost/0", "unsupported memory URL scheme 'redis'"),  # wrong scheme
        ("memory.db", "has no scheme"),  # a bare path
        ("sqlite://relative.db", "three slashes"),  # two slashes
        ("sqlite:///", "no file path"),  # nothing after the scheme
    ],
)
def test_bad_url(url: str, match: str) -> None:
    with pytest.raises(MemoryStoreError, match=match) as e:
        open_memory(url)
    one_line(e)


def test_unreachable_postgres_fails_fast_without_password(caplog: pytest.LogCaptureFixture) -> None:
    pytest.importorskip("psycopg")
    caplog.set_level(logging.DEBUG)
    start = time.monotonic()
    with pytest.raises(
        MemoryStoreError, match=r"cannot connect to memory at postgresql://carma:\*\*\*@127\.0\.0\.1:1/x"
    ) as e:
        open_memory("postgresql://carma:s3cret-pw@127.0.0.1:1/x")
    assert time.monotonic() - start < 10
    assert "s3cret-pw" not in one_line(e)
    assert "s3cret-pw" not in caplog.text


def test_unreachable_mongo_fails_fast(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("pymongo")
    from carma.memory import mongo

    monkeypatch.setattr(mongo, "DEFAULT_TIMEOUT_MS", 500)
    start = time.monotonic()
    with pytest.raises(MemoryStoreError, match=r"cannot connect to memory at mongodb://u:\*\*\*@127\.0\.0\.1:1/x") as e:
        open_memory("mongodb://u:pw123@127.0.0.1:1/x")
    assert time.monotonic() - start < 10
    assert "pw123" not in one_line(e)


def test_missing_pymongo_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pymongo", None)
    with pytest.raises(MemoryStoreError, match=r"pip install 'carma-hri\[mongo\]'") as e:
        open_memory("mongodb://127.0.0.1/x")
    one_line(e)


def test_missing_psycopg_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "psycopg", None)
    with pytest.raises(MemoryStoreError, match=r"pip install 'carma-hri\[postgres\]'"):
        open_memory("postgresql://127.0.0.1:1/x")


def _bump_version_sqlite(path: Path) -> None:
    with sqlite3.connect(path) as conn:
        conn.execute("INSERT INTO schema_version (version, applied) VALUES (?, 0)", (SCHEMA_VERSION + 1,))


def test_newer_schema_is_refused(memory_url: str) -> None:
    with open_memory(memory_url) as store:
        store.upsert_instance(Instance("object_1", "object"))
        if memory_url.startswith("sqlite"):
            _bump_version_sqlite(Path(store.path))  # type: ignore[attr-defined]
        elif memory_url.startswith("postgresql"):
            with store._write() as cur:  # type: ignore[attr-defined]
                cur.execute("INSERT INTO schema_version (version, applied) VALUES (%s, 0)", (SCHEMA_VERSION + 1,))
        else:
            store._col("schema_version").insert_one({"_id": SCHEMA_VERSION + 1, "applied": 0})  # type: ignore[attr-defined]
    with pytest.raises(MemoryStoreError, match=rf"schema version {SCHEMA_VERSION + 1} is newer") as e:
        open_memory(memory_url)
    one_line(e)


def test_newer_schema_sqlite_untouched(tmp_path: Path) -> None:
    path = tmp_path / "m.db"
    open_memory(f"sqlite:///{path}").close()
    _bump_version_sqlite(path)
    before = path.read_bytes()
    with pytest.raises(MemoryStoreError, match="upgrade carma"):
        open_memory(f"sqlite:///{path}")
    with sqlite3.connect(path) as conn:
        assert conn.execute("SELECT COUNT(*) FROM instances").fetchone() == (0,)
    assert len(path.read_bytes()) == len(before)


def test_not_a_database_file(tmp_path: Path) -> None:
    path = tmp_path / "junk.db"
    path.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(MemoryStoreError, match=r"junk\.db") as e:
        open_memory(f"sqlite:///{path}")
    one_line(e)


def test_missing_file_without_create(tmp_path: Path) -> None:
    with pytest.raises(MemoryStoreError, match="no such memory file"):
        open_memory(f"sqlite:///{tmp_path / 'nope.db'}", create=False)
    assert not (tmp_path / "nope.db").exists()


def test_non_json_meta_is_refused(memory_url: str) -> None:
    with open_memory(memory_url) as store:
        with pytest.raises(MemoryStoreError, match="JSON"):
            store.upsert_instance(Instance("object_1", "object", meta={"bad": object()}))
        assert store.instances() == []
