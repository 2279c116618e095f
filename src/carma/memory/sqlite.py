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
#: Longest one statement may run (its rows fetched included): a Memory file someone sent you
#: may hold an endless recursive view or trigger. Waiting for a lock is not counted.
MAX_STATEMENT_S = 10.0
#: Largest string or blob one value may be (SQLite's ``SQLITE_LIMIT_LENGTH``): a view of
#: ``zeroblob(900000000)`` is an error, not 1.7 GB of memory. Crops are tens of KB.
MAX_VALUE_BYTES = 64 * 2**20


class _BoundedCursor(sqlite3.Cursor):
    """Starts its connection's statement clock at every execute (see :class:`_BoundedConnection`)."""

    def execute(self, *args: Any, **kwargs: Any) -> Any:
        self.connection.deadline = time.monotonic() + MAX_STATEMENT_S  # type: ignore[attr-defined]
        return super().execute(*args, **kwargs)

    def executemany(self, *args: Any, **kwargs: Any) -> Any:
        self.connection.deadline = time.monotonic() + MAX_STATEMENT_S  # type: ignore[attr-defined]
        return super().executemany(*args, **kwargs)


class _BoundedConnection(sqlite3.Connection):
    """A connection whose statements are interrupted after :data:`MAX_STATEMENT_S`."""

    deadline = float("inf")

    def cursor(self, factory: Any = _BoundedCursor) -> Any:  # also what ``execute`` uses
        return super().cursor(factory)


def _over_time(conn: _BoundedConnection) -> int:
    return 1 if time.monotonic() > conn.deadline else 0  # non-zero: SQLite interrupts the statement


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
                self.path,
                timeout=BUSY_TIMEOUT_S,
                isolation_level=None,
                check_same_thread=False,
                factory=_BoundedConnection,
            )
        except sqlite3.Error as e:
            raise MemoryStoreError(f"{self.path}: cannot open memory file ({_one_line(e)})") from e
        conn = self._conn
        conn.set_progress_handler(lambda: _over_time(conn), 10_000)
        limit = getattr(sqlite3, "SQLITE_LIMIT_LENGTH", None)  # Python 3.11+
        if limit is not None:
            conn.setlimit(limit, MAX_VALUE_BYTES)  # type: ignore[attr-defined,unused-ignore]
        try:
            self._conn.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
            if self.path != ":memory:":
                mode = self._switch_to_wal()
                if mode is None or str(mode[0]).lower() != "wal":
                    logger.warning("%s: could not switch to WAL journal (got %s)", self.path, mode)
            self._conn.execute("PRAGMA synchronous = NORMAL")
            self._conn.execute("PRAGMA foreign_keys = ON")
            self._refuse_foreign_schema()
            self._migrate()
        except sqlite3.Error as e:
            self._conn.close()
            raise MemoryStoreError(f"{self.path}: not a usable memory file ({_one_line(e)})") from e
        except BaseException:
            self._conn.close()
            raise

    def _refuse_foreign_schema(self) -> None:
        """carma creates tables and indexes only: a view or trigger in the file (an endless
        recursive view, an ``AFTER INSERT`` trigger that never ends) was put there by someone
        else, and is refused before any of it runs."""
        row = self._conn.execute(
            "SELECT type, name FROM sqlite_master WHERE type IN ('view', 'trigger') ORDER BY type, name LIMIT 1"
        ).fetchone()
        if row is not None:
            name = str(row[1])[:60]
            raise MemoryStoreError(f"{self.path}: holds a {row[0]} {name!r}, which carma never creates; not carma's")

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
