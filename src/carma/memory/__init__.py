"""carma's Memory: instances, observations, triplets and runs, kept across restarts.

One interface (:class:`MemoryStore`), the backend chosen by URL::

    from carma.memory import open_memory

    with open_memory("sqlite:///out/memory.db") as store:
        print(store.object_state("object_2"))

``sqlite:///path.db`` (embedded default), ``postgresql://user:pw@host/db[?schema=NAME]``
(extra ``postgres``), ``mongodb://host/db`` (extra ``mongo``). Drivers are imported only
when their backend is chosen.
"""

from __future__ import annotations

import logging

from carma.config import redact_url
from carma.memory.base import (
    SCHEMA_VERSION,
    Instance,
    MemoryStore,
    ObjectState,
    Observation,
    ReidMatch,
    RunRecord,
    parse_scheme,
    triplet_to_json,
)
from carma.memory.worldstate import WorldState, changes_state, replay_world

logger = logging.getLogger(__name__)

__all__ = [
    "SCHEMA_VERSION",
    "Instance",
    "MemoryStore",
    "ObjectState",
    "Observation",
    "ReidMatch",
    "RunRecord",
    "WorldState",
    "changes_state",
    "open_memory",
    "replay_world",
    "triplet_to_json",
]


def open_memory(url: str, create: bool = True) -> MemoryStore:
    """Open (and on first use create/migrate) the Memory at ``url``.

    ``create=False`` refuses to create a new SQLite file (for read-only commands).
    Raises :class:`~carma.errors.MemoryStoreError` with a one-line reason: unknown scheme,
    unreachable server, missing driver (naming the extra to install), a store of a newer
    schema version.
    """
    scheme = parse_scheme(url)
    store: MemoryStore
    if scheme == "sqlite":
        from carma.memory.sqlite import SqliteStore

        store = SqliteStore(url, create=create)
    elif scheme == "postgresql":
        from carma.memory.postgres import PostgresStore

        store = PostgresStore(url, create=create)
    else:
        from carma.memory.mongo import MongoStore

        store = MongoStore(url, create=create)
    logger.debug("memory opened: %s", redact_url(url))
    return store
