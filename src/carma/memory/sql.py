"""The SQL side of Memory, shared by the SQLite and PostgreSQL backends.

Both speak the same schema and statements (``INSERT … ON CONFLICT``, ``?`` placeholders that
the PostgreSQL backend rewrites to ``%s``); a backend supplies the connection, the column
types and its transaction start. Every write method runs in one transaction: a batch is
stored whole or not at all, so a process killed mid-run leaves a consistent store.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from abc import abstractmethod
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from carma.errors import MemoryStoreError, UnknownInstanceError
from carma.memory.base import (
    SCHEMA_VERSION,
    Instance,
    MemoryStore,
    ObjectState,
    Observation,
    ReidCandidate,
    RunRecord,
    dumps,
    embedding_from_bytes,
    embedding_to_bytes,
    make_triplet,
    merge_instance,
    observation_batch,
    observed,
    split_triplet_meta,
    stored_json,
    triplet_keys,
)
from carma.memory.worldstate import changes_state
from carma.types import TimedTriplet

logger = logging.getLogger(__name__)

#: rows per ``IN (…)`` look-up (well under every backend's parameter limit)
CHUNK = 500


@dataclass(frozen=True)
class Dialect:
    """Column types of one SQL backend."""

    name: str
    float: str
    blob: str
    serial: str


def migrations(d: Dialect) -> list[tuple[int, list[str]]]:
    """Versioned schema steps: ``(version, statements)``, applied in order, each once."""
    return [
        (
            1,
            [
                f"""CREATE TABLE instances (
                    id TEXT PRIMARY KEY,
                    kind TEXT NOT NULL,
                    label TEXT NOT NULL DEFAULT '',
                    first_seen {d.float},
                    last_seen {d.float},
                    meta TEXT NOT NULL DEFAULT '{{}}',
                    emb {d.blob},
                    emb_n INTEGER NOT NULL DEFAULT 0,
                    pos_x {d.float}, pos_y {d.float}, pos_z {d.float}, pos_t {d.float}
                )""",
                f"""CREATE TABLE blobs (
                    sha256 TEXT PRIMARY KEY,
                    data {d.blob} NOT NULL,
                    size INTEGER NOT NULL
                )""",
                f"""CREATE TABLE observations (
                    id {d.serial},
                    obs_key TEXT NOT NULL UNIQUE,
                    instance_id TEXT NOT NULL REFERENCES instances(id),
                    t {d.float} NOT NULL,
                    source TEXT NOT NULL DEFAULT '',
                    x0 {d.float}, y0 {d.float}, x1 {d.float}, y1 {d.float},
                    px {d.float}, py {d.float}, pz {d.float},
                    emb {d.blob},
                    crop_sha256 TEXT REFERENCES blobs(sha256)
                )""",
                f"""CREATE TABLE runs (
                    id TEXT PRIMARY KEY,
                    configuration TEXT NOT NULL,
                    backend TEXT NOT NULL,
                    started {d.float} NOT NULL,
                    finished {d.float},
                    counts TEXT NOT NULL DEFAULT '{{}}',
                    timings TEXT NOT NULL DEFAULT '{{}}',
                    meta TEXT NOT NULL DEFAULT '{{}}'
                )""",
                f"""CREATE TABLE triplets (
                    id {d.serial},
                    run_id TEXT NOT NULL REFERENCES runs(id),
                    t {d.float} NOT NULL,
                    actor TEXT NOT NULL,
                    idx INTEGER NOT NULL,
                    action TEXT NOT NULL,
                    object_id TEXT NOT NULL DEFAULT '',
                    on_id TEXT NOT NULL DEFAULT '',
                    relation TEXT NOT NULL DEFAULT 'on',
                    receiver TEXT NOT NULL DEFAULT '',
                    robot_interaction INTEGER NOT NULL DEFAULT 0,
                    state_change INTEGER NOT NULL DEFAULT 0,
                    configuration TEXT,
                    reasoner TEXT,
                    prompt TEXT,
                    evidence TEXT,
                    meta TEXT,
                    UNIQUE (run_id, actor, t, idx)
                )""",
            ],
        ),
        (
            2,
            [
                "CREATE INDEX IF NOT EXISTS obs_instance_t ON observations (instance_id, t)",
                "CREATE INDEX IF NOT EXISTS obs_crop ON observations (crop_sha256)",
                "CREATE INDEX IF NOT EXISTS tri_run_t ON triplets (run_id, t)",
                "CREATE INDEX IF NOT EXISTS tri_run_object_t ON triplets (run_id, object_id, t)",
                "CREATE INDEX IF NOT EXISTS tri_run_object_state ON triplets (run_id, object_id, state_change, t)",
                "CREATE INDEX IF NOT EXISTS tri_object_t ON triplets (object_id, t)",
                "CREATE INDEX IF NOT EXISTS tri_object_state ON triplets (object_id, state_change, t)",
                "CREATE INDEX IF NOT EXISTS tri_actor_t ON triplets (actor, t)",
                "CREATE INDEX IF NOT EXISTS tri_on ON triplets (on_id, t)",
                "CREATE INDEX IF NOT EXISTS tri_receiver ON triplets (receiver, t)",
                "CREATE INDEX IF NOT EXISTS inst_kind ON instances (kind, id)",
            ],
        ),
    ]


_TRIPLET_COLS = (
    "t, actor, action, object_id, on_id, relation, receiver, robot_interaction, run_id, "
    "configuration, reasoner, prompt, evidence, meta"
)
_TRIPLET_ORDER = "t, run_id, actor, idx"
_TRIPLET_ORDER_DESC = "t DESC, run_id DESC, actor DESC, idx DESC"
_OBS_COLS = "o.obs_key, o.instance_id, o.t, o.source, o.x0, o.y0, o.x1, o.y1, o.px, o.py, o.pz, o.emb, o.crop_sha256"


_TEXT, _TEXT_OR_NULL, _NUMBER_OR_NULL = (str,), (str, None), (float, None)
#: The scalar columns of each table as rows must hold them (SQLite stores any type in any
#: column: a Memory file someone sent you may hold ``t = 'x'`` or a blob as an actor).
_ROW_TYPES: dict[str, dict[str, tuple[type | None, ...]]] = {
    "triplets": {
        "t": (float,),
        "actor": _TEXT,
        "action": _TEXT,
        **dict.fromkeys(("object_id", "on_id", "relation", "receiver"), _TEXT_OR_NULL),
        "robot_interaction": (bool, int, None),  # in the order of _TRIPLET_COLS
        **dict.fromkeys(("run_id", "configuration", "reasoner", "prompt"), _TEXT_OR_NULL),
    },
    "instances": {
        "id": _TEXT,
        "kind": _TEXT,
        "label": _TEXT_OR_NULL,
        "first_seen": _NUMBER_OR_NULL,
        "last_seen": _NUMBER_OR_NULL,
    },
    "runs": {
        "id": _TEXT,
        "configuration": _TEXT_OR_NULL,
        "backend": _TEXT_OR_NULL,
        "started": (float,),
        "finished": _NUMBER_OR_NULL,
    },
}


def _typed(row: Sequence[Any], table: str) -> None:
    """Refuse a stored row whose scalar columns are not of their type (one line, the row's key)."""
    from carma.errors import DatasetError
    from carma.untrusted import check_record

    fields = _ROW_TYPES[table]
    try:
        check_record(dict(zip(fields, row, strict=False)), fields, set(), f"stored {table} row")
    except DatasetError as e:
        raise MemoryStoreError(f"memory: {e}") from e


def _stored_number(value: Any, what: str) -> float:
    """A number read back from a store (finite); anything else is a one-line :class:`MemoryStoreError`."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MemoryStoreError(f"memory: stored {what} must be a finite number, got {str(value)[:40]!r}")
    return float(value)


def _row_triplet(row: Sequence[Any]) -> TimedTriplet:
    _typed(row, "triplets")
    (t, actor, action, obj, on, relation, receiver, robot, run_id, configuration, reasoner, prompt, evidence, meta) = (
        row
    )
    columns: dict[str, Any] = {"configuration": configuration, "reasoner": reasoner, "prompt": prompt}
    if evidence:
        columns["evidence"] = stored_json(evidence, "triplet evidence")
    return make_triplet(
        t=t,
        actor=actor,
        action=action,
        object_id=obj,
        on=on,
        relation=relation,
        receiver=receiver,
        robot=robot,
        run_id=run_id,
        columns=columns,
        meta_json=meta,
    )


def _row_instance(row: Sequence[Any]) -> Instance:
    _typed(row, "instances")
    id_, kind, label, first_seen, last_seen, meta = row
    return Instance(
        id=id_,
        kind=kind,
        label=label or "",
        first_seen=None if first_seen is None else float(first_seen),
        last_seen=None if last_seen is None else float(last_seen),
        meta=stored_json(meta, "instance meta") if meta else {},
    )


def _row_run(row: Sequence[Any]) -> RunRecord:
    _typed(row, "runs")
    id_, configuration, backend, started, finished, counts, timings, meta = row
    return RunRecord(
        id=id_,
        configuration=configuration,
        backend=backend,
        started=float(started),
        finished=None if finished is None else float(finished),
        counts=stored_json(counts, "run counts") if counts else {},
        timings=stored_json(timings, "run timings") if timings else {},
        meta=stored_json(meta, "run meta") if meta else {},
    )


def _chunks(items: Sequence[Any], n: int = CHUNK) -> Iterator[Sequence[Any]]:
    for i in range(0, len(items), n):
        yield items[i : i + n]


def _one_line(e: BaseException) -> str:
    text = " ".join(part.strip() for part in str(e).splitlines() if part.strip())
    return text or type(e).__name__


class SqlStore(MemoryStore):
    """Memory over a DB-API connection; subclasses open it and say how to start a write."""

    dialect: Dialect
    #: exception class(es) of the driver, turned into :class:`MemoryStoreError`
    driver_errors: tuple[type[BaseException], ...] = ()

    def __init__(self, url: str) -> None:
        super().__init__(url)
        self._lock = threading.RLock()
        self._closed = False
        self._sql_cache: dict[str, str] = {}

    # -- hooks for the backends -----------------------------------------------------------
    @abstractmethod
    def _cursor(self) -> Any:
        """A cursor on the open connection (autocommit mode outside :meth:`_transaction`)."""

    @abstractmethod
    @contextmanager
    def _transaction(self) -> Iterator[Any]:
        """A write transaction holding the backend's write lock; yields a cursor."""

    def _placeholders(self, sql: str) -> str:
        return sql

    # -- plumbing --------------------------------------------------------------------------
    def _q(self, sql: str) -> str:
        out = self._sql_cache.get(sql)
        if out is None:
            out = self._sql_cache[sql] = self._placeholders(sql)
        return out

    def _check_open(self) -> None:
        if self._closed:
            raise MemoryStoreError(f"{self.safe_url}: memory store is closed")

    @contextmanager
    def _guard(self) -> Iterator[None]:
        """Turn driver errors into one-line :class:`MemoryStoreError` (URL without password)."""
        try:
            yield
        except MemoryStoreError:
            raise
        except self.driver_errors as e:
            raise MemoryStoreError(f"{self.safe_url}: {_one_line(e)}") from e

    @contextmanager
    def _write(self) -> Iterator[Any]:
        with self._lock:
            self._check_open()
            with self._guard(), self._transaction() as cur:
                yield cur

    def _read(self, sql: str, params: Sequence[Any] = ()) -> list[Any]:
        with self._lock:
            self._check_open()
            with self._guard():
                cur = self._cursor()
                try:
                    cur.execute(self._q(sql), tuple(params))
                    return list(cur.fetchall())
                finally:
                    cur.close()

    def _exec(self, cur: Any, sql: str, params: Sequence[Any] = ()) -> Any:
        cur.execute(self._q(sql), tuple(params))
        return cur

    def _execmany(self, cur: Any, sql: str, rows: Sequence[Sequence[Any]]) -> int:
        if not rows:
            return 0
        cur.executemany(self._q(sql), rows)
        return int(cur.rowcount) if cur.rowcount is not None and cur.rowcount >= 0 else len(rows)

    # -- schema ----------------------------------------------------------------------------
    def _read_version(self) -> int | None:
        """The stored schema version, ``None`` before the first migration."""
        try:
            rows = self._read("SELECT MAX(version) FROM schema_version")
        except MemoryStoreError:
            return None
        return int(rows[0][0]) if rows and rows[0][0] is not None else 0

    def _refuse_newer(self, version: int) -> None:
        if version > SCHEMA_VERSION:
            raise MemoryStoreError(
                f"{self.safe_url}: memory schema version {version} is newer than this carma supports "
                f"({SCHEMA_VERSION}); upgrade carma"
            )

    def _migrate(self) -> None:
        """Create the schema or bring it up to :data:`SCHEMA_VERSION`; refuse a newer one."""
        current = self._read_version()
        if current is not None:
            self._refuse_newer(current)
            if current == SCHEMA_VERSION:
                return
        with self._migration_guard():
            self._apply_migrations()

    def _migration_guard(self) -> contextlib.AbstractContextManager[Any]:
        """Held while migrating; a server backend serialises first use between processes."""
        return contextlib.nullcontext()

    def _apply_migrations(self) -> None:
        with self._write() as cur:
            self._exec(
                cur,
                "CREATE TABLE IF NOT EXISTS schema_version "
                f"(version INTEGER PRIMARY KEY, applied {self.dialect.float} NOT NULL)",
            )
            row = self._exec(cur, "SELECT MAX(version) FROM schema_version").fetchone()
            current = int(row[0]) if row and row[0] is not None else 0
            self._refuse_newer(current)
            for version, statements in migrations(self.dialect):
                if version <= current:
                    continue
                for stmt in statements:
                    self._exec(cur, stmt)
                self._exec(cur, "INSERT INTO schema_version (version, applied) VALUES (?, ?)", (version, time.time()))
                logger.info("%s: memory schema migrated to version %d", self.safe_url, version)

    def schema_version(self) -> int:
        return self._read_version() or 0

    # -- instances ---------------------------------------------------------------------------
    def upsert_instance(self, instance: Instance) -> Instance:
        with self._write() as cur:
            row = self._exec(
                cur, "SELECT id, kind, label, first_seen, last_seen, meta FROM instances WHERE id = ?", (instance.id,)
            ).fetchone()
            stored = merge_instance(None if row is None else _row_instance(row), instance)
            self._exec(
                cur,
                "INSERT INTO instances (id, kind, label, first_seen, last_seen, meta) VALUES (?, ?, ?, ?, ?, ?) "
                "ON CONFLICT (id) DO UPDATE SET kind = excluded.kind, label = excluded.label, "
                "first_seen = excluded.first_seen, last_seen = excluded.last_seen, meta = excluded.meta",
                (stored.id, stored.kind, stored.label, stored.first_seen, stored.last_seen, dumps(dict(stored.meta))),
            )
        return stored

    def get_instance(self, instance_id: str) -> Instance:
        rows = self._read(
            "SELECT id, kind, label, first_seen, last_seen, meta FROM instances WHERE id = ?", (instance_id,)
        )
        if not rows:
            raise UnknownInstanceError(f"unknown instance {instance_id!r} in {self.safe_url}")
        return _row_instance(rows[0])

    def instances(self, kind: str | None = None) -> list[Instance]:
        cols = "id, kind, label, first_seen, last_seen, meta"
        if kind is None:
            rows = self._read(f"SELECT {cols} FROM instances ORDER BY id")
        else:
            rows = self._read(f"SELECT {cols} FROM instances WHERE kind = ? ORDER BY id", (kind,))
        return [_row_instance(r) for r in rows]

    # -- observations ------------------------------------------------------------------------
    def add_observations(self, observations: Sequence[Observation]) -> int:
        batch = observation_batch(observations)
        if not batch:
            return 0
        with self._write() as cur:
            ids = sorted({o.instance_id for o in batch.values()})
            known: dict[str, tuple[Any, ...]] = {}
            for chunk in _chunks(ids):
                marks = ", ".join("?" * len(chunk))
                for row in self._exec(
                    cur,
                    f"SELECT id, first_seen, last_seen, emb, emb_n, pos_t FROM instances WHERE id IN ({marks})",
                    chunk,
                ).fetchall():
                    known[row[0]] = tuple(row)
            missing = [i for i in ids if i not in known]
            if missing:
                raise UnknownInstanceError(
                    f"unknown instance {missing[0]!r} in observations (upsert_instance first); nothing stored"
                )
            keys = list(batch)
            existing: set[str] = set()
            for chunk in _chunks(keys):
                marks = ", ".join("?" * len(chunk))
                existing.update(
                    r[0]
                    for r in self._exec(
                        cur, f"SELECT obs_key FROM observations WHERE obs_key IN ({marks})", chunk
                    ).fetchall()
                )
            new = [o for k, o in batch.items() if k not in existing]
            if not new:
                return 0
            blobs = {o.crop_sha256: o.crop_jpeg for o in new if o.crop_jpeg is not None and o.crop_sha256}
            self._execmany(
                cur,
                "INSERT INTO blobs (sha256, data, size) VALUES (?, ?, ?) ON CONFLICT (sha256) DO NOTHING",
                [(sha, data, len(data)) for sha, data in blobs.items() if data is not None],
            )
            rows = []
            for o in new:
                box = o.box or (None, None, None, None)
                pos = o.position or (None, None, None)
                rows.append(
                    (
                        o.obs_key,
                        o.instance_id,
                        o.t,
                        o.source,
                        *box,
                        *pos,
                        embedding_to_bytes(o.embedding),
                        o.crop_sha256,
                    )
                )
            self._execmany(
                cur,
                "INSERT INTO observations "
                "(obs_key, instance_id, t, source, x0, y0, x1, y1, px, py, pz, emb, crop_sha256) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT (obs_key) DO NOTHING",
                rows,
            )
            by_instance: dict[str, list[Observation]] = {}
            for o in new:
                by_instance.setdefault(o.instance_id, []).append(o)
            seen_rows = []
            pos_rows = []
            for inst_id, group in by_instance.items():
                _id, first_seen, last_seen, emb, emb_n, pos_t = known[inst_id]
                up = observed(first_seen, last_seen, embedding_from_bytes(emb), int(emb_n or 0), pos_t, group)
                seen_rows.append(
                    (up.first_seen, up.last_seen, embedding_to_bytes(up.embedding), up.embedding_count, inst_id)
                )
                if up.position is not None:
                    pos_rows.append((*up.position, up.position_t, inst_id))
            self._execmany(
                cur, "UPDATE instances SET first_seen = ?, last_seen = ?, emb = ?, emb_n = ? WHERE id = ?", seen_rows
            )
            self._execmany(
                cur, "UPDATE instances SET pos_x = ?, pos_y = ?, pos_z = ?, pos_t = ? WHERE id = ?", pos_rows
            )
        return len(new)

    def observations(
        self,
        instance_id: str,
        t0: float | None = None,
        t1: float | None = None,
        limit: int | None = None,
        crops: bool = True,
    ) -> list[Observation]:
        where = ["o.instance_id = ?"]
        params: list[Any] = [instance_id]
        if t0 is not None:
            where.append("o.t >= ?")
            params.append(float(t0))
        if t1 is not None:
            where.append("o.t <= ?")
            params.append(float(t1))
        cols = _OBS_COLS + (", b.data" if crops else ", NULL")
        join = " LEFT JOIN blobs b ON b.sha256 = o.crop_sha256" if crops else ""
        sql = f"SELECT {cols} FROM observations o{join} WHERE {' AND '.join(where)}"
        if limit is not None:
            sql += " ORDER BY o.t DESC, o.id DESC LIMIT ?"
            params.append(int(limit))
            rows = list(reversed(self._read(sql, params)))
        else:
            rows = self._read(sql + " ORDER BY o.t, o.id", params)
        out = []
        for r in rows:
            key, inst, t, source, x0, y0, x1, y1, px, py, pz, emb, sha, data = r
            out.append(
                Observation(
                    instance_id=inst,
                    t=_stored_number(t, "observation time"),
                    source=source or "",
                    box=None if x0 is None else (x0, y0, x1, y1),
                    position=None if px is None else (px, py, pz),
                    embedding=embedding_from_bytes(emb),
                    crop_jpeg=bytes(data) if data is not None else None,
                    key=key,
                    crop_sha256=sha,
                )
            )
        return out

    def count_observations(self, instance_id: str | None = None) -> int:
        if instance_id is None:
            rows = self._read("SELECT COUNT(*) FROM observations")
        else:
            rows = self._read("SELECT COUNT(*) FROM observations WHERE instance_id = ?", (instance_id,))
        return int(rows[0][0])

    def crop(self, sha256: str) -> bytes:
        rows = self._read("SELECT data FROM blobs WHERE sha256 = ?", (sha256,))
        if not rows:
            raise MemoryStoreError(f"no crop {sha256!r} in {self.safe_url}")
        return bytes(rows[0][0])

    def _reid_candidates(self, kind: str | None) -> list[ReidCandidate]:
        sql = "SELECT id, emb, pos_x, pos_y, pos_z FROM instances"
        rows = self._read(sql + " WHERE kind = ? ORDER BY id", (kind,)) if kind else self._read(sql + " ORDER BY id")
        return [
            ReidCandidate(r[0], embedding_from_bytes(r[1]), None if r[2] is None else (r[2], r[3], r[4])) for r in rows
        ]

    # -- runs ------------------------------------------------------------------------------------
    _RUN_COLS = "id, configuration, backend, started, finished, counts, timings, meta"

    def start_run(self, run: RunRecord) -> RunRecord:
        with self._write() as cur:
            row = self._exec(cur, f"SELECT {self._RUN_COLS} FROM runs WHERE id = ?", (run.id,)).fetchone()
            if row is not None:
                logger.info("%s: resuming run %s", self.safe_url, run.id)
                return _row_run(row)
            self._exec(
                cur,
                f"INSERT INTO runs ({self._RUN_COLS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    run.id,
                    run.configuration,
                    run.backend,
                    float(run.started),
                    run.finished,
                    dumps(dict(run.counts)),
                    dumps(dict(run.timings)),
                    dumps(dict(run.meta)),
                ),
            )
        return run

    def delete_run(self, run_id: str) -> int:
        with self._write() as cur:
            n = int(self._exec(cur, "DELETE FROM triplets WHERE run_id = ?", (run_id,)).rowcount)
            self._exec(cur, "DELETE FROM runs WHERE id = ?", (run_id,))
        return n

    def finish_run(self, run_id: str, counts: Mapping[str, Any], timings: Mapping[str, Any]) -> None:
        with self._write() as cur:
            n = self._exec(
                cur,
                "UPDATE runs SET finished = ?, counts = ?, timings = ? WHERE id = ?",
                (time.time(), dumps(dict(counts)), dumps(dict(timings)), run_id),
            ).rowcount
            if n == 0:
                raise MemoryStoreError(f"unknown run {run_id!r} in {self.safe_url}")

    def get_run(self, run_id: str) -> RunRecord:
        rows = self._read(f"SELECT {self._RUN_COLS} FROM runs WHERE id = ?", (run_id,))
        if not rows:
            raise MemoryStoreError(f"unknown run {run_id!r} in {self.safe_url}")
        return _row_run(rows[0])

    def runs(self) -> list[RunRecord]:
        return [_row_run(r) for r in self._read(f"SELECT {self._RUN_COLS} FROM runs ORDER BY started, id")]

    # -- triplets ------------------------------------------------------------------------------------
    def add_triplets(self, run_id: str, triplets: Sequence[TimedTriplet]) -> int:
        triplets = list(triplets)
        if not triplets:
            return 0
        rows = []
        for tt, idx in zip(triplets, triplet_keys(triplets), strict=True):
            if not isinstance(tt, TimedTriplet):
                raise MemoryStoreError(f"add_triplets takes TimedTriplet objects, got {type(tt).__name__}")
            columns, rest = split_triplet_meta(tt.meta)
            tr = tt.triplet
            evidence = columns.get("evidence")
            rows.append(
                (
                    run_id,
                    float(tt.t),
                    tt.actor,
                    idx,
                    tr.action,
                    tr.object or "",
                    tr.on or "",
                    tr.relation or "on",
                    tr.receiver or "",
                    int(bool(tr.robot_interaction)),
                    int(changes_state(tr)),
                    _opt_str(columns.get("configuration")),
                    _opt_str(columns.get("reasoner")),
                    _opt_str(columns.get("prompt")),
                    None if evidence is None else dumps(evidence),
                    dumps(rest) if rest else None,
                )
            )
        with self._write() as cur:
            if self._exec(cur, "SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone() is None:
                raise MemoryStoreError(f"unknown run {run_id!r} in {self.safe_url} (start_run first); nothing stored")
            return self._execmany(
                cur,
                "INSERT INTO triplets (run_id, t, actor, idx, action, object_id, on_id, relation, receiver, "
                "robot_interaction, state_change, configuration, reasoner, prompt, evidence, meta) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) "
                "ON CONFLICT (run_id, actor, t, idx) DO NOTHING",
                rows,
            )

    def count_triplets(self, run_id: str | None = None) -> int:
        if run_id is None:
            return int(self._read("SELECT COUNT(*) FROM triplets")[0][0])
        return int(self._read("SELECT COUNT(*) FROM triplets WHERE run_id = ?", (run_id,))[0][0])

    def triplets(
        self,
        run_id: str | None = None,
        actor: str | None = None,
        object_id: str | None = None,
        t0: float | None = None,
        t1: float | None = None,
    ) -> list[TimedTriplet]:
        where: list[str] = []
        params: list[Any] = []
        for col, value in (("run_id", run_id), ("actor", actor), ("object_id", object_id)):
            if value is not None:
                where.append(f"{col} = ?")
                params.append(value)
        if t0 is not None:
            where.append("t >= ?")
            params.append(float(t0))
        if t1 is not None:
            where.append("t <= ?")
            params.append(float(t1))
        clause = f" WHERE {' AND '.join(where)}" if where else ""
        rows = self._read(f"SELECT {_TRIPLET_COLS} FROM triplets{clause} ORDER BY {_TRIPLET_ORDER}", params)
        return [_row_triplet(r) for r in rows]

    def last_triplet(self, actor: str, run_id: str | None = None) -> TimedTriplet | None:
        if run_id is None:
            rows = self._read(
                f"SELECT {_TRIPLET_COLS} FROM triplets WHERE actor = ? ORDER BY {_TRIPLET_ORDER_DESC} LIMIT 1", (actor,)
            )
        else:
            rows = self._read(
                f"SELECT {_TRIPLET_COLS} FROM triplets WHERE run_id = ? AND actor = ? ORDER BY {_TRIPLET_ORDER_DESC} "
                "LIMIT 1",
                (run_id, actor),
            )
        return _row_triplet(rows[0]) if rows else None

    def history(self, instance_id: str, run_id: str | None = None) -> list[TimedTriplet]:
        cond = "(actor = ? OR object_id = ? OR on_id = ? OR receiver = ?)"
        params: list[Any] = [instance_id] * 4
        if run_id is not None:
            cond += " AND run_id = ?"
            params.append(run_id)
        rows = self._read(f"SELECT {_TRIPLET_COLS} FROM triplets WHERE {cond} ORDER BY {_TRIPLET_ORDER}", params)
        if not rows and not self.has_instance(instance_id):
            raise UnknownInstanceError(f"unknown instance {instance_id!r} in {self.safe_url}")
        return [_row_triplet(r) for r in rows]

    def _state_triplets(self, object_id: str, run_id: str | None) -> list[TimedTriplet]:
        run_cond = " AND run_id = ?" if run_id is not None else ""
        run_param: tuple[Any, ...] = (run_id,) if run_id is not None else ()
        last = self._read(
            f"SELECT t FROM triplets WHERE object_id = ?{run_cond} AND state_change = 1 ORDER BY t DESC LIMIT 1",
            (object_id, *run_param),
        )
        since = _stored_number(last[0][0], "triplet time") if last else None
        sql = f"SELECT {_TRIPLET_COLS} FROM triplets WHERE object_id = ?{run_cond}"
        params: list[Any] = [object_id, *run_param]
        if since is not None:
            sql += " AND t >= ?"
            params.append(since)
        rows = self._read(sql + f" ORDER BY {_TRIPLET_ORDER}", params)
        return [_row_triplet(r) for r in rows]

    def _last_observation(self, instance_id: str) -> tuple[float, tuple[float, float, float] | None] | None:
        rows = self._read("SELECT last_seen, pos_x, pos_y, pos_z FROM instances WHERE id = ?", (instance_id,))
        if not rows:
            return None
        last_seen, x, y, z = rows[0]
        if last_seen is None:
            return None
        where = "instance position"
        position = None if x is None else (_stored_number(x, where), _stored_number(y, where), _stored_number(z, where))
        return _stored_number(last_seen, "instance last_seen"), position

    def object_state(self, object_id: str, run_id: str | None = None) -> ObjectState:
        state = super().object_state(object_id, run_id)
        if state.last_triplet is None and state.last_seen is None and not self.has_instance(object_id):
            raise UnknownInstanceError(f"unknown instance {object_id!r} in {self.safe_url}")
        return state

    # -- lifecycle --------------------------------------------------------------------------------------
    @abstractmethod
    def _close_connection(self) -> None:
        """Close the driver connection."""

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._close_connection()
            except self.driver_errors as e:  # closing a broken connection: nothing left to save
                logger.debug("%s: error on close: %s", self.safe_url, _one_line(e))


def _opt_str(value: Any) -> str | None:
    if value is None:
        return None
    return value if isinstance(value, str) else dumps(value)
