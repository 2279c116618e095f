"""MongoDB Memory (pymongo), the paper's choice; an optional extra: ``pip install 'carma-hri[mongo]'``.

URL: ``mongodb://[user:password@]host[:port]/[dbname]`` (database ``carma`` when none is
named). Documents have deterministic ``_id``s (observation key, triplet key), so every
write is an upsert-if-absent and re-adding stores nothing twice. A standalone MongoDB
server has no multi-document transactions: a batch interrupted by a crash may be stored in
part, and running the same batch again completes it (nothing is doubled).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from typing import Any

from carma.errors import MemoryStoreError, UnknownInstanceError
from carma.memory import MEMORY_BACKENDS, StoreOptions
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
    triplet_keys,
)
from carma.memory.worldstate import changes_state
from carma.types import TimedTriplet

logger = logging.getLogger(__name__)


def _time_range(t0: float | None, t1: float | None) -> dict[str, float]:
    """A ``t0 <= t <= t1`` filter; either bound may be open."""
    rng: dict[str, float] = {}
    if t0 is not None:
        rng["$gte"] = float(t0)
    if t1 is not None:
        rng["$lte"] = float(t1)
    return rng


DEFAULT_TIMEOUT_MS = 5000
_ORDER = [("t", 1), ("run_id", 1), ("actor", 1), ("idx", 1)]
_ORDER_DESC = [("t", -1), ("run_id", -1), ("actor", -1), ("idx", -1)]

#: (collection, keys, unique) created on first use
INDEXES: list[tuple[str, list[tuple[str, int]], bool]] = [
    ("observations", [("instance_id", 1), ("t", 1)], False),
    ("triplets", [("run_id", 1), ("actor", 1), ("t", 1), ("idx", 1)], True),
    ("triplets", [("run_id", 1), ("object_id", 1), ("state_change", 1), ("t", 1)], False),
    ("triplets", [("object_id", 1), ("state_change", 1), ("t", 1)], False),
    ("triplets", [("run_id", 1), ("t", 1)], False),
    ("triplets", [("actor", 1), ("t", 1)], False),
    ("triplets", [("on_id", 1), ("t", 1)], False),
    ("triplets", [("receiver", 1), ("t", 1)], False),
    ("instances", [("kind", 1)], False),
]


def _one_line(e: BaseException) -> str:
    text = " ".join(p.strip() for p in str(e).splitlines() if p.strip())
    return (text or type(e).__name__)[:300]


def _instance(doc: Mapping[str, Any]) -> Instance:
    return Instance(
        id=doc["_id"],
        kind=doc["kind"],
        label=doc.get("label") or "",
        first_seen=doc.get("first_seen"),
        last_seen=doc.get("last_seen"),
        meta=dict(doc.get("meta") or {}),
    )


def _run(doc: Mapping[str, Any]) -> RunRecord:
    return RunRecord(
        id=doc["_id"],
        configuration=doc["configuration"],
        backend=doc["backend"],
        started=float(doc["started"]),
        finished=doc.get("finished"),
        counts=dict(doc.get("counts") or {}),
        timings=dict(doc.get("timings") or {}),
        meta=dict(doc.get("meta") or {}),
    )


def _triplet(doc: Mapping[str, Any]) -> TimedTriplet:
    columns = {k: doc.get(k) for k in ("configuration", "reasoner", "prompt", "evidence")}
    meta = doc.get("meta")
    return make_triplet(
        t=doc["t"],
        actor=doc["actor"],
        action=doc["action"],
        object_id=doc.get("object_id", ""),
        on=doc.get("on_id", ""),
        relation=doc.get("relation", "on"),
        receiver=doc.get("receiver", ""),
        robot=doc.get("robot_interaction", False),
        run_id=doc["run_id"],
        columns=columns,
        meta_json=dumps(meta) if meta else None,
    )


class MongoStore(MemoryStore):
    """Memory in one MongoDB database."""

    backend = "mongodb"

    def __init__(self, url: str, create: bool = True) -> None:
        super().__init__(url)
        try:
            import pymongo
            from pymongo import errors as mongo_errors
        except ImportError as e:
            raise MemoryStoreError("the MongoDB memory backend needs pymongo: pip install 'carma-hri[mongo]'") from e
        self._pymongo = pymongo
        self._errors = mongo_errors
        self._closed = False
        try:
            self._client: Any = pymongo.MongoClient(
                url, serverSelectionTimeoutMS=DEFAULT_TIMEOUT_MS, connectTimeoutMS=DEFAULT_TIMEOUT_MS
            )
        except (mongo_errors.PyMongoError, ValueError) as e:
            raise MemoryStoreError(f"cannot open memory at {self.safe_url}: {_one_line(e)}") from e
        try:
            self._db: Any = self._client.get_default_database(default="carma")
            self._client.admin.command("ping")
        except (mongo_errors.PyMongoError, ValueError) as e:
            self._client.close()
            raise MemoryStoreError(f"cannot connect to memory at {self.safe_url}: {_one_line(e)}") from e
        try:
            self._guarded(self._migrate)
        except BaseException:
            self._client.close()
            raise

    # -- plumbing ----------------------------------------------------------------------------
    def _guarded(self, fn: Any, *args: Any, **kwargs: Any) -> Any:
        if self._closed:
            raise MemoryStoreError(f"{self.safe_url}: memory store is closed")
        try:
            return fn(*args, **kwargs)
        except MemoryStoreError:
            raise
        except self._errors.PyMongoError as e:
            raise MemoryStoreError(f"{self.safe_url}: {_one_line(e)}") from e

    def _col(self, name: str) -> Any:
        return self._db[name]

    def _upsert_absent(self, collection: str, docs: Sequence[Mapping[str, Any]]) -> int:
        """Insert the documents whose ``_id`` is not stored yet; returns how many were new."""
        if not docs:
            return 0
        try:
            result = self._col(collection).insert_many([dict(d) for d in docs], ordered=False)
        except self._errors.BulkWriteError as e:
            details = e.details or {}
            if any(err.get("code") != 11000 for err in details.get("writeErrors", [])):
                raise
            return int(details.get("nInserted", 0))
        return len(result.inserted_ids)

    # -- schema ------------------------------------------------------------------------------
    def _stored_version(self) -> int:
        doc = self._col("schema_version").find_one(sort=[("_id", -1)])
        return int(doc["_id"]) if doc else 0

    def _migrate(self) -> None:
        current = self._stored_version()
        if current > SCHEMA_VERSION:
            raise MemoryStoreError(
                f"{self.safe_url}: memory schema version {current} is newer than this carma supports "
                f"({SCHEMA_VERSION}); upgrade carma"
            )
        if current == SCHEMA_VERSION:
            return
        for collection, keys, unique in INDEXES:
            self._col(collection).create_index(keys, unique=unique)
        for version in range(current + 1, SCHEMA_VERSION + 1):
            self._upsert_absent("schema_version", [{"_id": version, "applied": time.time()}])
            logger.info("%s: memory schema migrated to version %d", self.safe_url, version)

    def schema_version(self) -> int:
        return int(self._guarded(self._stored_version))

    # -- instances ---------------------------------------------------------------------------
    def upsert_instance(self, instance: Instance) -> Instance:
        def run() -> Instance:
            old_doc = self._col("instances").find_one({"_id": instance.id})
            stored = merge_instance(None if old_doc is None else _instance(old_doc), instance)
            dumps(dict(stored.meta))  # refuse what JSON cannot hold, as the SQL backends do
            self._col("instances").update_one(
                {"_id": stored.id},
                {
                    "$set": {
                        "kind": stored.kind,
                        "label": stored.label,
                        "first_seen": stored.first_seen,
                        "last_seen": stored.last_seen,
                        "meta": dict(stored.meta),
                    },
                    "$setOnInsert": {"emb": None, "emb_n": 0, "pos": None, "pos_t": None},
                },
                upsert=True,
            )
            return stored

        return self._guarded(run)

    def get_instance(self, instance_id: str) -> Instance:
        doc = self._guarded(self._col("instances").find_one, {"_id": instance_id})
        if doc is None:
            raise UnknownInstanceError(f"unknown instance {instance_id!r} in {self.safe_url}")
        return _instance(doc)

    def instances(self, kind: str | None = None) -> list[Instance]:
        query = {} if kind is None else {"kind": kind}
        return [_instance(d) for d in self._guarded(lambda: list(self._col("instances").find(query).sort("_id", 1)))]

    # -- observations ------------------------------------------------------------------------
    def add_observations(self, observations: Sequence[Observation]) -> int:
        batch = observation_batch(observations)
        if not batch:
            return 0

        def run() -> int:
            ids = sorted({o.instance_id for o in batch.values()})
            known = {d["_id"]: d for d in self._col("instances").find({"_id": {"$in": ids}})}
            missing = [i for i in ids if i not in known]
            if missing:
                raise UnknownInstanceError(
                    f"unknown instance {missing[0]!r} in observations (upsert_instance first); nothing stored"
                )
            existing = {d["_id"] for d in self._col("observations").find({"_id": {"$in": list(batch)}}, {"_id": 1})}
            new = [o for k, o in batch.items() if k not in existing]
            if not new:
                return 0
            blobs = {o.crop_sha256: o.crop_jpeg for o in new if o.crop_jpeg is not None and o.crop_sha256}
            self._upsert_absent(
                "blobs", [{"_id": sha, "data": data, "size": len(data)} for sha, data in blobs.items() if data]
            )
            docs = [
                {
                    "_id": o.obs_key,
                    "instance_id": o.instance_id,
                    "t": o.t,
                    "source": o.source,
                    "box": list(o.box) if o.box else None,
                    "position": list(o.position) if o.position else None,
                    "emb": embedding_to_bytes(o.embedding),
                    "crop_sha256": o.crop_sha256,
                }
                for o in new
            ]
            self._upsert_absent("observations", docs)
            groups: dict[str, list[Observation]] = {}
            for o in new:
                groups.setdefault(o.instance_id, []).append(o)
            for inst_id, group in groups.items():
                doc = known[inst_id]
                up = observed(
                    doc.get("first_seen"),
                    doc.get("last_seen"),
                    embedding_from_bytes(doc.get("emb")),
                    int(doc.get("emb_n") or 0),
                    doc.get("pos_t"),
                    group,
                )
                update: dict[str, Any] = {
                    "first_seen": up.first_seen,
                    "last_seen": up.last_seen,
                    "emb": embedding_to_bytes(up.embedding),
                    "emb_n": up.embedding_count,
                }
                if up.position is not None:
                    update["pos"] = list(up.position)
                    update["pos_t"] = up.position_t
                self._col("instances").update_one({"_id": inst_id}, {"$set": update})
            return len(new)

        return int(self._guarded(run))

    def observations(
        self,
        instance_id: str,
        t0: float | None = None,
        t1: float | None = None,
        limit: int | None = None,
        crops: bool = True,
    ) -> list[Observation]:
        query: dict[str, Any] = {"instance_id": instance_id}
        if t0 is not None or t1 is not None:
            query["t"] = _time_range(t0, t1)

        def run() -> list[Observation]:
            if limit is not None:
                docs = list(self._col("observations").find(query).sort([("t", -1), ("_id", -1)]).limit(int(limit)))
                docs.reverse()
            else:
                docs = list(self._col("observations").find(query).sort([("t", 1), ("_id", 1)]))
            data: dict[str, bytes] = {}
            if crops:
                shas = sorted({d["crop_sha256"] for d in docs if d.get("crop_sha256")})
                if shas:
                    data = {b["_id"]: bytes(b["data"]) for b in self._col("blobs").find({"_id": {"$in": shas}})}
            return [
                Observation(
                    instance_id=d["instance_id"],
                    t=float(d["t"]),
                    source=d.get("source") or "",
                    box=tuple(d["box"]) if d.get("box") else None,
                    position=tuple(d["position"]) if d.get("position") else None,
                    embedding=embedding_from_bytes(d.get("emb")),
                    crop_jpeg=data.get(d.get("crop_sha256") or ""),
                    key=d["_id"],
                    crop_sha256=d.get("crop_sha256"),
                )
                for d in docs
            ]

        return self._guarded(run)

    def count_observations(self, instance_id: str | None = None) -> int:
        query = {} if instance_id is None else {"instance_id": instance_id}
        return int(self._guarded(self._col("observations").count_documents, query))

    def crop(self, sha256: str) -> bytes:
        doc = self._guarded(self._col("blobs").find_one, {"_id": sha256})
        if doc is None:
            raise MemoryStoreError(f"no crop {sha256!r} in {self.safe_url}")
        return bytes(doc["data"])

    def _reid_candidates(self, kind: str | None) -> list[ReidCandidate]:
        query = {} if kind is None else {"kind": kind}
        docs = self._guarded(lambda: list(self._col("instances").find(query).sort("_id", 1)))
        return [
            ReidCandidate(d["_id"], embedding_from_bytes(d.get("emb")), tuple(d["pos"]) if d.get("pos") else None)
            for d in docs
        ]

    # -- runs ----------------------------------------------------------------------------------
    def start_run(self, run: RunRecord) -> RunRecord:
        doc = {
            "_id": run.id,
            "configuration": run.configuration,
            "backend": run.backend,
            "started": float(run.started),
            "finished": run.finished,
            "counts": dict(run.counts),
            "timings": dict(run.timings),
            "meta": dict(run.meta),
        }
        dumps(doc)

        def go() -> RunRecord:
            if self._upsert_absent("runs", [doc]) == 0:
                logger.info("%s: resuming run %s", self.safe_url, run.id)
            return _run(self._col("runs").find_one({"_id": run.id}))

        return self._guarded(go)

    def delete_run(self, run_id: str) -> int:
        n = self._guarded(self._col("triplets").delete_many, {"run_id": run_id}).deleted_count
        self._guarded(self._col("runs").delete_one, {"_id": run_id})
        return int(n)

    def finish_run(self, run_id: str, counts: Mapping[str, Any], timings: Mapping[str, Any]) -> None:
        dumps([dict(counts), dict(timings)])
        result = self._guarded(
            self._col("runs").update_one,
            {"_id": run_id},
            {"$set": {"finished": time.time(), "counts": dict(counts), "timings": dict(timings)}},
        )
        if result.matched_count == 0:
            raise MemoryStoreError(f"unknown run {run_id!r} in {self.safe_url}")

    def get_run(self, run_id: str) -> RunRecord:
        doc = self._guarded(self._col("runs").find_one, {"_id": run_id})
        if doc is None:
            raise MemoryStoreError(f"unknown run {run_id!r} in {self.safe_url}")
        return _run(doc)

    def runs(self) -> list[RunRecord]:
        docs = self._guarded(lambda: list(self._col("runs").find().sort([("started", 1), ("_id", 1)])))
        return [_run(d) for d in docs]

    # -- triplets -------------------------------------------------------------------------------
    def add_triplets(self, run_id: str, triplets: Sequence[TimedTriplet]) -> int:
        triplets = list(triplets)
        if not triplets:
            return 0
        docs = []
        for tt, idx in zip(triplets, triplet_keys(triplets), strict=True):
            if not isinstance(tt, TimedTriplet):
                raise MemoryStoreError(f"add_triplets takes TimedTriplet objects, got {type(tt).__name__}")
            columns, rest = split_triplet_meta(tt.meta)
            dumps([columns, rest])
            tr = tt.triplet
            t = float(tt.t)
            docs.append(
                {
                    "_id": f"{run_id}\x1f{tt.actor}\x1f{t!r}\x1f{idx}",
                    "run_id": run_id,
                    "t": t,
                    "actor": tt.actor,
                    "idx": idx,
                    "action": tr.action,
                    "object_id": tr.object or "",
                    "on_id": tr.on or "",
                    "relation": tr.relation or "on",
                    "receiver": tr.receiver or "",
                    "robot_interaction": bool(tr.robot_interaction),
                    "state_change": int(changes_state(tr)),
                    "configuration": columns.get("configuration"),
                    "reasoner": columns.get("reasoner"),
                    "prompt": columns.get("prompt"),
                    "evidence": columns.get("evidence"),
                    "meta": rest or None,
                }
            )

        def run() -> int:
            if self._col("runs").find_one({"_id": run_id}, {"_id": 1}) is None:
                raise MemoryStoreError(f"unknown run {run_id!r} in {self.safe_url} (start_run first); nothing stored")
            return self._upsert_absent("triplets", docs)

        return int(self._guarded(run))

    def _find_triplets(
        self, query: Mapping[str, Any], sort: Any = None, limit: int | None = None
    ) -> list[TimedTriplet]:
        def run() -> list[Any]:
            cursor = self._col("triplets").find(dict(query)).sort(sort or _ORDER)
            if limit is not None:
                cursor = cursor.limit(limit)
            return list(cursor)

        return [_triplet(d) for d in self._guarded(run)]

    def count_triplets(self, run_id: str | None = None) -> int:
        query = {} if run_id is None else {"run_id": run_id}
        return int(self._guarded(self._col("triplets").count_documents, query))

    def triplets(
        self,
        run_id: str | None = None,
        actor: str | None = None,
        object_id: str | None = None,
        t0: float | None = None,
        t1: float | None = None,
    ) -> list[TimedTriplet]:
        query: dict[str, Any] = {}
        for key, value in (("run_id", run_id), ("actor", actor), ("object_id", object_id)):
            if value is not None:
                query[key] = value
        if t0 is not None or t1 is not None:
            query["t"] = _time_range(t0, t1)
        return self._find_triplets(query)

    def last_triplet(self, actor: str, run_id: str | None = None) -> TimedTriplet | None:
        query: dict[str, Any] = {"actor": actor}
        if run_id is not None:
            query["run_id"] = run_id
        found = self._find_triplets(query, _ORDER_DESC, 1)
        return found[0] if found else None

    def history(self, instance_id: str, run_id: str | None = None) -> list[TimedTriplet]:
        query: dict[str, Any] = {
            "$or": [
                {"actor": instance_id},
                {"object_id": instance_id},
                {"on_id": instance_id},
                {"receiver": instance_id},
            ]
        }
        if run_id is not None:
            query["run_id"] = run_id
        found = self._find_triplets(query)
        if not found and not self.has_instance(instance_id):
            raise UnknownInstanceError(f"unknown instance {instance_id!r} in {self.safe_url}")
        return found

    def _state_triplets(self, object_id: str, run_id: str | None) -> list[TimedTriplet]:
        query: dict[str, Any] = {"object_id": object_id}
        if run_id is not None:
            query["run_id"] = run_id
        last = self._guarded(self._col("triplets").find_one, {**query, "state_change": 1}, sort=[("t", -1)])
        if last is not None:
            query["t"] = {"$gte": float(last["t"])}
        return self._find_triplets(query)

    def _last_observation(self, instance_id: str) -> tuple[float, tuple[float, float, float] | None] | None:
        doc = self._guarded(self._col("instances").find_one, {"_id": instance_id})
        if doc is None or doc.get("last_seen") is None:
            return None
        pos = doc.get("pos")
        return float(doc["last_seen"]), (tuple(float(v) for v in pos) if pos else None)  # type: ignore[return-value]

    def object_state(self, object_id: str, run_id: str | None = None) -> ObjectState:
        state = super().object_state(object_id, run_id)
        if state.last_triplet is None and state.last_seen is None and not self.has_instance(object_id):
            raise UnknownInstanceError(f"unknown instance {object_id!r} in {self.safe_url}")
        return state

    def drop(self) -> None:
        """Delete this store's whole database (tests)."""
        self._guarded(self._client.drop_database, self._db.name)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._client.close()


@MEMORY_BACKENDS.register("mongodb", options=StoreOptions)
def _open(url: str, options: StoreOptions) -> MongoStore:
    return MongoStore(url, create=options.create)
