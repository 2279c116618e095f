"""SQLite Memory: one file, WAL journal (one writer and any number of readers at once).

URL forms: ``sqlite:///relative/path.db``, ``sqlite:////absolute/path.db``,
``sqlite:///:memory:`` (a private in-process store, for tests).
"""

from __future__ import annotations

import logging
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from carma.errors import MemoryStoreError
from carma.files import create_private
from carma.memory import MEMORY_BACKENDS, StoreOptions
from carma.memory.sql import Dialect, SqlStore, _one_line

logger = logging.getLogger(__name__)

SQLITE = Dialect(name="sqlite", float="REAL", blob="BLOB", serial="INTEGER PRIMARY KEY AUTOINCREMENT")

#: how long a writer waits for another process's write transaction before giving up
BUSY_TIMEOUT_S = 60.0


def sqlite_path(url: str) -> str:
    """The file path of a ``sqlite:///…`` URL (``:memory:`` kept as is)."""
    if not url.lower().startswith("sqlite:///"):
        raise MemoryStoreError(f"{url}: a SQLite memory URL is sqlite:///path.db (three slashes)")
    path = url[len("sqlite:///") :].split("?", 1)[0]
    if not path:
        raise MemoryStoreError(f"{url}: no file path after sqlite:///")
    return path


class SqliteStore(SqlStore):
    """Memory in one SQLite file."""

    backend = "sqlite"
    dialect = SQLITE
    driver_errors = (sqlite3.Error,)

    def __init__(self, url: str, create: bool = True) -> None:
        super().__init__(url)
        self.path = sqlite_path(url)
        if self.path != ":memory:":
            file = Path(self.path)
            if not file.exists():
                if not create:
                    raise MemoryStoreError(f"{self.path}: no such memory file")
                file.parent.mkdir(parents=True, exist_ok=True)
                create_private(file)  # person crops: mode 0600, and so its -wal/-shm files
            elif file.is_dir():
                raise MemoryStoreError(f"{self.path}: is a folder, not a memory file")
        try:
            self._conn = sqlite3.connect(
                self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False
            )
        except sqlite3.Error as e:
            raise MemoryStoreError(f"{self.path}: cannot open memory file ({_one_line(e)})") from e
        try:
            self._conn.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
            if self.path != ":memory:":
                mode = self._switch_to_wal()
                if mode is None or str(mode[0]).lower() != "wal":
                    logger.warning("%s: could not switch to WAL journal (got %s)", self.path, mode)
            self._conn.execute("PRAGMA synchronous = NORMAL")
            self._conn.execute("PRAGMA foreign_keys = ON")
            self._migrate()
        except sqlite3.Error as e:
            self._conn.close()
            raise MemoryStoreError(f"{self.path}: not a usable memory file ({_one_line(e)})") from e
        except BaseException:
            self._conn.close()
            raise

    def _switch_to_wal(self) -> Any:
        """``PRAGMA journal_mode = WAL``, retried while another process holds the file.

        Switching the journal mode needs an exclusive lock and SQLite answers "database is
        locked" at once, without its busy handler, when two processes open a new file
        together; so wait here, up to the busy timeout.
        """
        deadline = time.monotonic() + BUSY_TIMEOUT_S
        delay = 0.005
        while True:
            try:
                return self._conn.execute("PRAGMA journal_mode = WAL").fetchone()
            except sqlite3.OperationalError as e:
                if "locked" not in str(e) or time.monotonic() > deadline:
                    raise
                time.sleep(delay)
                delay = min(delay * 2, 0.2)

    def _cursor(self) -> Any:
        return self._conn.cursor()

    @contextmanager
    def _transaction(self) -> Iterator[Any]:
        cur = self._conn.cursor()
        cur.execute("BEGIN IMMEDIATE")
        try:
            yield cur
        except BaseException:
            if self._conn.in_transaction:
                self._conn.rollback()
            raise
        else:
            cur.execute("COMMIT")
        finally:
            cur.close()

    def integrity_check(self) -> str:
        """SQLite's own check of the file: ``"ok"`` when sound."""
        rows = self._read("PRAGMA integrity_check")
        return "; ".join(str(r[0]) for r in rows)

    def _close_connection(self) -> None:
        self._conn.close()


@MEMORY_BACKENDS.register("sqlite", options=StoreOptions)
def _open(url: str, options: StoreOptions) -> SqliteStore:
    return SqliteStore(url, create=options.create)
