"""PostgreSQL Memory (psycopg 3): a shared server for several processes or robots.

URL: ``postgresql://user:password@host:port/dbname`` plus, optionally, ``?schema=NAME`` to
keep carma's tables in their own schema (created when missing) and any libpq parameter
(``connect_timeout`` defaults to 5 s). Needs the extra: ``pip install 'carma-hri[postgres]'``.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

from carma.errors import MemoryStoreError
from carma.memory import MEMORY_BACKENDS, StoreOptions
from carma.memory.sql import Dialect, SqlStore, _one_line

logger = logging.getLogger(__name__)

POSTGRES = Dialect(name="postgresql", float="DOUBLE PRECISION", blob="BYTEA", serial="BIGSERIAL PRIMARY KEY")
DEFAULT_CONNECT_TIMEOUT_S = 5
_SCHEMA_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,62}$")


def split_url(url: str) -> tuple[str, str | None, dict[str, Any]]:
    """``(libpq URL without carma's own parameters, schema, connect kwargs)``."""
    parts = urlsplit(url)
    query = parse_qsl(parts.query, keep_blank_values=True)
    schema = None
    kept = []
    for key, value in query:
        if key == "schema":
            schema = value
        else:
            kept.append((key, value))
    if schema is not None and not _SCHEMA_NAME.match(schema):
        raise MemoryStoreError(f"schema {schema!r} in the memory URL is not a plain SQL name")
    kwargs: dict[str, Any] = {}
    if not any(k == "connect_timeout" for k, _ in kept):
        kwargs["connect_timeout"] = DEFAULT_CONNECT_TIMEOUT_S
    scheme = "postgresql"
    return urlunsplit((scheme, parts.netloc, parts.path, urlencode(kept), parts.fragment)), schema, kwargs


class PostgresStore(SqlStore):
    """Memory in a PostgreSQL database (optionally one schema of it)."""

    backend = "postgresql"
    dialect = POSTGRES

    def __init__(self, url: str, create: bool = True) -> None:
        super().__init__(url)
        try:
            import psycopg
        except ImportError as e:
            raise MemoryStoreError(
                "the PostgreSQL memory backend needs psycopg: pip install 'carma-hri[postgres]'"
            ) from e
        self._psycopg = psycopg
        self.driver_errors = (psycopg.Error,)
        conninfo, self.schema, kwargs = split_url(url)
        try:
            self._conn = psycopg.connect(conninfo, autocommit=True, **kwargs)
        except psycopg.Error as e:
            raise MemoryStoreError(f"cannot connect to memory at {self.safe_url}: {_one_line(e)}") from e
        try:
            if self.schema:
                if create:
                    self._create_schema()
                self._conn.execute(f'SET search_path TO "{self.schema}"')
            self._migrate()
        except psycopg.Error as e:
            self._conn.close()
            raise MemoryStoreError(f"{self.safe_url}: {_one_line(e)}") from e
        except BaseException:
            self._conn.close()
            raise

    def _create_schema(self) -> None:
        # CREATE SCHEMA IF NOT EXISTS is not safe against a concurrent twin: serialise it.
        with self._conn.transaction():
            self._conn.execute("SELECT pg_advisory_xact_lock(hashtext(%s))", (f"carma-schema:{self.schema}",))
            self._conn.execute(f'CREATE SCHEMA IF NOT EXISTS "{self.schema}"')

    def _placeholders(self, sql: str) -> str:
        return sql.replace("%", "%%").replace("?", "%s")

    def _cursor(self) -> Any:
        return self._conn.cursor()

    @contextmanager
    def _transaction(self) -> Iterator[Any]:
        with self._conn.transaction(), self._conn.cursor() as cur:
            yield cur

    @contextmanager
    def _migration_guard(self) -> Iterator[None]:
        # Serialise first-use schema creation between processes opening a fresh database.
        with self._lock, self._guard(), self._conn.transaction():
            self._conn.execute("SELECT pg_advisory_xact_lock(hashtext(%s))", (f"carma-memory:{self.schema or ''}",))
            yield

    def _close_connection(self) -> None:
        self._conn.close()


@MEMORY_BACKENDS.register("postgresql", options=StoreOptions)
def _open(url: str, options: StoreOptions) -> PostgresStore:
    return PostgresStore(url, create=options.create)
