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
from dataclasses import dataclass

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
from carma.redaction import redact_url
from carma.registry import Registry

logger = logging.getLogger(__name__)

__all__ = [
    "MEMORY_BACKENDS",
    "SCHEMA_VERSION",
    "Instance",
    "MemoryStore",
    "ObjectState",
    "Observation",
    "ReidMatch",
    "RunRecord",
    "StoreOptions",
    "WorldState",
    "changes_state",
    "open_memory",
    "replay_world",
    "triplet_to_json",
]


@dataclass(frozen=True)
class StoreOptions:
    """``create=False`` refuses to create a new store (for read-only commands)."""

    create: bool = True


#: Memory backends by URL scheme family (:func:`~carma.memory.base.parse_scheme`); drivers
#: are imported only when their backend is chosen.
MEMORY_BACKENDS: Registry[MemoryStore] = Registry(
    "memory backend",
    builtin={"sqlite": "carma.memory.sqlite", "postgresql": "carma.memory.postgres", "mongodb": "carma.memory.mongo"},
)


def open_memory(url: str, create: bool = True) -> MemoryStore:
    """Open (and on first use create/migrate) the Memory at ``url``.

    ``create=False`` refuses to create a new SQLite file (for read-only commands).
    Raises :class:`~carma.errors.MemoryStoreError` with a one-line reason: unknown scheme,
    unreachable server, missing driver (naming the extra to install), a store of a newer
    schema version.
    """
    store = MEMORY_BACKENDS.create(parse_scheme(url), url, create=create)
    logger.debug("memory opened: %s", redact_url(url))
    return store
