"""Memory test fixtures: one store URL per backend, each test on a fresh store.

* ``sqlite``: always, a file in the test's tmp folder;
* ``postgresql``: the ``pg_url`` fixture of ``tests/conftest.py`` (a fresh schema per test);
* ``mongodb``: when ``CARMA_TEST_MONGO_URL`` is set, a fresh database per test;
* ``mongomock``: the MongoDB backend's code on mongomock's in-process fake of pymongo
  (when mongomock is installed), so the Mongo code path runs without a server.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

import pytest

from carma.memory import MemoryStore, open_memory

MONGO_ENV = "CARMA_TEST_MONGO_URL"


def mongo_base() -> str | None:
    return os.environ.get(MONGO_ENV) or None


def _mongo_db_url(base: str, name: str) -> str:
    parts = urlsplit(base)
    return urlunsplit((parts.scheme, parts.netloc, f"/{name}", parts.query, parts.fragment))


@pytest.fixture
def mongomock_patch(monkeypatch: pytest.MonkeyPatch) -> None:
    mongomock = pytest.importorskip("mongomock", reason="mongomock not installed (pip install mongomock)")
    import functools

    import pymongo
    from mongomock.store import ServerStore

    # One fake server per test, shared by every client the test opens (so reopening works).
    monkeypatch.setattr(pymongo, "MongoClient", functools.partial(mongomock.MongoClient, _store=ServerStore()))


BACKENDS = ["sqlite", "postgresql", "mongodb", "mongomock"]


@pytest.fixture(params=BACKENDS)
def memory_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A fresh, empty Memory URL for each backend that can run here."""
    backend = request.param
    if backend == "sqlite":
        yield f"sqlite:///{(tmp_path / 'memory.db').as_posix()}"
    elif backend == "postgresql":
        yield request.getfixturevalue("pg_url")
    elif backend == "mongodb":
        base = mongo_base()
        if base is None:
            pytest.skip(f"{MONGO_ENV} not set (no MongoDB server on this machine)")
        url = _mongo_db_url(base, f"carma_t_{uuid.uuid4().hex[:12]}")
        yield url
        with open_memory(url) as store:
            store.drop()  # type: ignore[attr-defined]
    else:
        request.getfixturevalue("mongomock_patch")
        yield f"mongodb://localhost/carma_t_{uuid.uuid4().hex[:12]}"


@pytest.fixture
def store(memory_url: str) -> Iterator[MemoryStore]:
    with open_memory(memory_url) as s:
        yield s
