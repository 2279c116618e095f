"""Memory's data model and the one interface every backend implements.

The Memory keeps *instances* (persons, objects, the robot hand) under unique ids, their
*observations* (time, crop, 2D box, 3D position, appearance embedding), the *triplets*
that the reasoner stated (the episodic record) and the *runs* that produced them.

Backends (SQLite, PostgreSQL, MongoDB) are chosen by URL through
:func:`carma.memory.open_memory`; they share this module's containers and the
:class:`MemoryStore` contract, and the shared parts of the logic (world state replay,
export, re-id scoring) live here so that every backend answers the same way.
"""

from __future__ import annotations

import hashlib
import json
import math
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import TracebackType
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from carma.errors import DatasetError, MemoryStoreError
from carma.redaction import redact_url
from carma.types import TimedTriplet, Triplet


def stored_json(text: str, what: str) -> dict[str, Any]:
    """A JSON object stored in Memory (meta, evidence, counts); a corrupt or hostile value
    (malformed, nested too deep, not an object) is a one-line :class:`MemoryStoreError`."""
    from carma.untrusted import loads_json

    try:
        value = loads_json(text, f"stored {what}")
    except DatasetError as e:
        raise MemoryStoreError(f"memory: {e}") from e
    if not isinstance(value, dict):
        raise MemoryStoreError(f"memory: stored {what} is a JSON {type(value).__name__}, not an object")
    return value


#: The schema version this code writes. A store of a newer version is refused.
SCHEMA_VERSION = 2

INSTANCE_KINDS = ("person", "object", "robot")

#: Triplet meta keys that have their own column/field in every backend.
TRIPLET_META_FIELDS = ("configuration", "reasoner", "prompt", "evidence")


def _float_or_none(value: Any) -> float | None:
    return None if value is None else float(value)


@dataclass(frozen=True)
class Instance:
    """One uniquely identified thing: a person, an object or the robot hand."""

    id: str
    kind: str
    label: str = ""
    first_seen: float | None = None
    last_seen: float | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id:
            raise MemoryStoreError(f"instance id must be a non-empty string, got {self.id!r}")
        if self.kind not in INSTANCE_KINDS:
            raise MemoryStoreError(
                f"instance {self.id}: kind must be one of {', '.join(INSTANCE_KINDS)}, got {self.kind!r}"
            )

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "label": self.label,
            "first_seen": self.first_seen,
            "last_seen": self.last_seen,
            "meta": dict(self.meta),
        }


@dataclass(frozen=True)
class Observation:
    """What was seen of an instance at one time.

    ``box`` is ``(x0, y0, x1, y1)`` in image pixels, ``position`` ``(x, y, z)`` in metres,
    ``embedding`` a float32 appearance vector, ``crop_jpeg`` the JPEG bytes of the crop (stored
    once, content-addressed by :attr:`crop_sha256`). ``key`` makes re-adding a no-op; it
    defaults to ``f"{instance_id}@{t!r}/{source}"``.
    """

    instance_id: str
    t: float
    source: str = ""
    box: tuple[float, float, float, float] | None = None
    position: tuple[float, float, float] | None = None
    embedding: np.ndarray | None = field(default=None, compare=False)
    crop_jpeg: bytes | None = field(default=None, compare=False, repr=False)
    key: str | None = None
    crop_sha256: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.instance_id, str) or not self.instance_id:
            raise MemoryStoreError(f"observation instance id must be a non-empty string, got {self.instance_id!r}")
        t = float(self.t)
        if not math.isfinite(t):
            raise MemoryStoreError(f"observation of {self.instance_id}: time must be finite, got {self.t!r}")
        object.__setattr__(self, "t", t)
        if self.key is None:
            object.__setattr__(self, "key", f"{self.instance_id}@{t!r}/{self.source}")
        if self.box is not None:
            box = tuple(float(v) for v in self.box)
            if len(box) != 4:
                raise MemoryStoreError(f"observation {self.key}: box must be (x0, y0, x1, y1), got {self.box!r}")
            object.__setattr__(self, "box", box)
        if self.position is not None:
            pos = tuple(float(v) for v in self.position)
            if len(pos) != 3:
                raise MemoryStoreError(f"observation {self.key}: position must be (x, y, z), got {self.position!r}")
            object.__setattr__(self, "position", pos)
        if self.embedding is not None:
            emb = np.asarray(self.embedding, dtype=np.float32)
            if emb.ndim != 1 or emb.size == 0:
                raise MemoryStoreError(
                    f"observation {self.key}: embedding must be a non-empty 1-D vector, got shape {emb.shape}"
                )
            object.__setattr__(self, "embedding", emb)
        if self.crop_jpeg is not None:
            if not isinstance(self.crop_jpeg, (bytes, bytearray, memoryview)):
                raise MemoryStoreError(f"observation {self.key}: crop_jpeg must be bytes")
            data = bytes(self.crop_jpeg)
            object.__setattr__(self, "crop_jpeg", data)
            digest = hashlib.sha256(data).hexdigest()
            if self.crop_sha256 is not None and self.crop_sha256 != digest:
                raise MemoryStoreError(f"observation {self.key}: crop_sha256 does not match the crop's bytes")
            object.__setattr__(self, "crop_sha256", digest)

    @property
    def obs_key(self) -> str:
        """``key``, typed as always set."""
        assert self.key is not None
        return self.key

    def to_json(self) -> dict[str, Any]:
        return {
            "key": self.key,
            "instance_id": self.instance_id,
            "t": self.t,
            "source": self.source,
            "box": list(self.box) if self.box else None,
            "position": list(self.position) if self.position else None,
            "embedding": self.embedding.tolist() if self.embedding is not None else None,
            "crop_sha256": self.crop_sha256,
        }


@dataclass(frozen=True)
class RunRecord:
    """One pipeline run (or one imported published run): what ran, when, what it produced."""

    id: str
    configuration: str
    backend: str
    started: float
    finished: float | None = None
    counts: Mapping[str, Any] = field(default_factory=dict)
    timings: Mapping[str, Any] = field(default_factory=dict)
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id:
            raise MemoryStoreError(f"run id must be a non-empty string, got {self.id!r}")
        object.__setattr__(self, "configuration", str(getattr(self.configuration, "value", self.configuration)))

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "configuration": self.configuration,
            "backend": self.backend,
            "started": self.started,
            "finished": self.finished,
            "counts": dict(self.counts),
            "timings": dict(self.timings),
            "meta": dict(self.meta),
        }


@dataclass(frozen=True)
class ReidMatch:
    """Answer of :meth:`MemoryStore.nearest_instance`: ``instance_id`` ``None`` means "new"."""

    instance_id: str | None
    distance: float


@dataclass(frozen=True)
class ObjectState:
    """The current state of one object, from the record: who holds it, what it stands on."""

    object_id: str
    holder: str | None
    support: str | None
    last_seen: float | None
    position: tuple[float, float, float] | None
    last_triplet: TimedTriplet | None

    def to_json(self) -> dict[str, Any]:
        return {
            "object_id": self.object_id,
            "holder": self.holder,
            "support": self.support,
            "last_seen": self.last_seen,
            "position": list(self.position) if self.position else None,
            "last_triplet": triplet_to_json(self.last_triplet) if self.last_triplet else None,
        }


# -- triplet (de)serialisation shared by the backends ------------------------------------


def triplet_to_json(tt: TimedTriplet) -> dict[str, Any]:
    """A flat JSON object of a stored triplet (the CLI's and the export's format)."""
    tr = tt.triplet
    out: dict[str, Any] = {
        "t": tt.t,
        "actor": tt.actor,
        "action": tr.action,
        "object": tr.object,
        "on": tr.on,
        "relation": tr.relation,
        "receiver": tr.receiver,
        "robot_interaction": tr.robot_interaction,
    }
    meta = dict(tt.meta)
    if "run_id" in meta:
        out["run_id"] = meta.pop("run_id")
    for key in TRIPLET_META_FIELDS:
        if key in meta:
            out[key] = meta.pop(key)
    if meta:
        out["meta"] = meta
    return out


def split_triplet_meta(meta: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(columns, rest)``: the meta keys that have their own field, and everything else."""
    columns: dict[str, Any] = {}
    rest: dict[str, Any] = {}
    for key, value in meta.items():
        if key in TRIPLET_META_FIELDS:
            columns[key] = value
        elif key != "run_id":
            rest[key] = value
    return columns, rest


def triplet_keys(triplets: Sequence[TimedTriplet]) -> list[int]:
    """The index of each triplet among those of the same actor at the same time, in order."""
    seen: dict[tuple[str, float], int] = {}
    out: list[int] = []
    for tt in triplets:
        k = (tt.actor, float(tt.t))
        out.append(seen.get(k, 0))
        seen[k] = seen.get(k, 0) + 1
    return out


def make_triplet(
    *,
    t: float,
    actor: str,
    action: str,
    object_id: str,
    on: str,
    relation: str,
    receiver: str,
    robot: Any,
    run_id: str,
    columns: Mapping[str, Any],
    meta_json: str | None,
) -> TimedTriplet:
    """Rebuild a :class:`TimedTriplet` from a stored row (``run_id`` goes into its meta)."""
    meta: dict[str, Any] = stored_json(meta_json, "triplet meta") if meta_json else {}
    for key in TRIPLET_META_FIELDS:
        value = columns.get(key)
        if value is not None and value != "":
            meta[key] = value
    meta["run_id"] = run_id
    triplet = Triplet(
        action=action,
        object=object_id or "",
        on=on or "",
        robot_interaction=bool(robot),
        receiver=receiver or "",
        relation=relation or "on",
    )
    return TimedTriplet(t=float(t), actor=actor, triplet=triplet, meta=meta)


# -- the merge rules, once: backends only store what these decide ------------------------


def _earliest(a: float | None, b: float | None) -> float | None:
    return b if a is None else a if b is None else min(a, b)


def _latest(a: float | None, b: float | None) -> float | None:
    return b if a is None else a if b is None else max(a, b)


def merge_instance(old: Instance | None, new: Instance) -> Instance:
    """``new`` stored over ``old``: the kind is the new one, an empty label keeps the old,
    the seen-interval widens, and ``meta`` keys are merged (new wins)."""
    if old is None:
        return new
    return Instance(
        id=new.id,
        kind=new.kind,
        label=new.label or old.label,
        first_seen=_earliest(old.first_seen, new.first_seen),
        last_seen=_latest(old.last_seen, new.last_seen),
        meta={**old.meta, **new.meta},
    )


def observation_batch(observations: Sequence[Observation]) -> dict[str, Observation]:
    """The observations keyed by :attr:`Observation.obs_key`, duplicates dropped (first wins)."""
    batch: dict[str, Observation] = {}
    for obs in observations:
        if not isinstance(obs, Observation):
            raise MemoryStoreError(f"add_observations takes Observation objects, got {type(obs).__name__}")
        batch.setdefault(obs.obs_key, obs)
    return batch


@dataclass(frozen=True)
class InstanceUpdate:
    """What new observations change on their instance (:func:`observed`)."""

    first_seen: float | None
    last_seen: float | None
    embedding: np.ndarray | None
    embedding_count: int
    #: The newest position and its time, when it is newer than the stored one.
    position: tuple[float, float, float] | None = None
    position_t: float | None = None


def observed(
    first_seen: float | None,
    last_seen: float | None,
    embedding: np.ndarray | None,
    embedding_count: int,
    position_t: float | None,
    group: Sequence[Observation],
) -> InstanceUpdate:
    """An instance's stored values after new observations ``group`` of it: the seen-interval
    widens, the appearance prototype absorbs the new embeddings, and the position is the
    newest observed one unless a newer one is stored."""
    ts = [o.t for o in group]
    emb, n = merge_prototype(embedding, embedding_count, [o.embedding for o in group if o.embedding is not None])
    update = InstanceUpdate(_earliest(first_seen, min(ts)), _latest(last_seen, max(ts)), emb, n)
    placed = [o for o in group if o.position is not None]
    if placed:
        newest = max(placed, key=lambda o: o.t)
        if newest.position is not None and (position_t is None or newest.t >= float(position_t)):
            update = replace(update, position=newest.position, position_t=newest.t)
    return update


def dumps(value: Any) -> str:
    """Compact JSON for a meta/evidence/counts field; refuses what JSON cannot hold."""
    try:
        return json.dumps(value, separators=(",", ":"), sort_keys=True, default=_json_default)
    except (TypeError, ValueError) as e:
        raise MemoryStoreError(f"value is not JSON-serialisable: {e}") from e


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if hasattr(value, "value") and isinstance(value.value, (str, int)):  # enums
        return value.value
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def embedding_to_bytes(emb: np.ndarray | None) -> bytes | None:
    return None if emb is None else np.asarray(emb, dtype="<f4").tobytes()


def embedding_from_bytes(data: bytes | memoryview | None) -> np.ndarray | None:
    return None if data is None else np.frombuffer(bytes(data), dtype="<f4").copy()


def unit(vector: np.ndarray) -> np.ndarray:
    v = np.asarray(vector, dtype=np.float32)
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def merge_prototype(old: np.ndarray | None, count: int, new: Sequence[np.ndarray]) -> tuple[np.ndarray | None, int]:
    """Running mean of unit-normalised embeddings: an instance's appearance prototype."""
    vectors = [unit(v) for v in new]
    if not vectors:
        return old, count
    total = np.sum(vectors, axis=0, dtype=np.float64)
    if old is not None and count > 0 and old.shape == total.shape:
        total = total + old.astype(np.float64) * count
        n = count + len(vectors)
    else:
        n = len(vectors)
    return (total / n).astype(np.float32), n


@dataclass(frozen=True)
class ReidCandidate:
    """What re-id compares against: an instance's appearance prototype and last position."""

    instance_id: str
    embedding: np.ndarray | None
    position: tuple[float, float, float] | None


def best_match(
    candidates: Iterable[ReidCandidate],
    embedding: np.ndarray | None,
    position: Sequence[float] | None,
    max_distance: float | None,
    position_weight: float = 1.0,
) -> ReidMatch:
    """Nearest candidate by cosine distance of appearance plus weighted Euclidean distance.

    With both an embedding and a position, the distance is ``cos_dist + position_weight *
    metres``; candidates lacking a cue that was asked for are skipped. Ties go to the
    smaller id, so the answer does not depend on the backend's row order.
    """
    if embedding is None and position is None:
        raise MemoryStoreError("nearest_instance needs an embedding, a position or both")
    q_emb = unit(np.asarray(embedding, dtype=np.float32)) if embedding is not None else None
    q_pos = np.asarray(position, dtype=np.float64) if position is not None else None
    best_id: str | None = None
    best = math.inf
    for cand in candidates:
        d = 0.0
        if q_emb is not None:
            if cand.embedding is None or cand.embedding.shape != q_emb.shape:
                continue
            d += 1.0 - float(np.dot(unit(cand.embedding), q_emb))
        if q_pos is not None:
            if cand.position is None:
                continue
            d += position_weight * float(np.linalg.norm(np.asarray(cand.position, dtype=np.float64) - q_pos))
        if d < best or (d == best and best_id is not None and cand.instance_id < best_id):
            best, best_id = d, cand.instance_id
    if best_id is None or (max_distance is not None and best > max_distance):
        return ReidMatch(None, best)
    return ReidMatch(best_id, best)


# -- the interface -----------------------------------------------------------------------


class MemoryStore(ABC):
    """The Memory: one interface, a backend per URL scheme (see :func:`open_memory`).

    Every write is atomic per call (a batch is stored whole or not at all) and idempotent
    (re-adding the same observations/triplets stores nothing twice), so a crashed run can
    simply be run again.
    """

    #: the URL scheme family: ``sqlite``, ``postgresql`` or ``mongodb``
    backend: str = ""

    def __init__(self, url: str) -> None:
        self.url = url

    @property
    def safe_url(self) -> str:
        """The URL with its password hidden: the only form that may be logged."""
        return redact_url(self.url)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.safe_url!r})"

    def __enter__(self) -> MemoryStore:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- schema ------------------------------------------------------------------
    @abstractmethod
    def schema_version(self) -> int:
        """The schema version of the open store."""

    # -- instances -----------------------------------------------------------------
    @abstractmethod
    def upsert_instance(self, instance: Instance) -> Instance:
        """Insert or update an instance; first/last seen widen, meta merges. Returns the stored one."""

    @abstractmethod
    def get_instance(self, instance_id: str) -> Instance:
        """The instance; :class:`~carma.errors.UnknownInstanceError` if there is none."""

    @abstractmethod
    def instances(self, kind: str | None = None) -> list[Instance]:
        """All instances (of one kind), ordered by id."""

    def has_instance(self, instance_id: str) -> bool:
        from carma.errors import UnknownInstanceError

        try:
            self.get_instance(instance_id)
        except UnknownInstanceError:
            return False
        return True

    # -- observations ------------------------------------------------------------------
    @abstractmethod
    def add_observations(self, observations: Sequence[Observation]) -> int:
        """Store a batch atomically; returns how many were new (re-added keys are skipped).

        Every observation's instance must exist (else :class:`UnknownInstanceError`, and
        nothing of the batch is stored). Updates the instances' last seen time, appearance
        prototype (mean embedding) and last position, which re-id compares against.
        """

    @abstractmethod
    def observations(
        self,
        instance_id: str,
        t0: float | None = None,
        t1: float | None = None,
        limit: int | None = None,
        crops: bool = True,
    ) -> list[Observation]:
        """Observations of an instance with ``t0 <= t <= t1``, in time order.

        With ``limit``, the *latest* ``limit`` of them (still in time order). ``crops=False``
        leaves ``crop_jpeg`` unset (``crop_sha256`` still names the crop).
        """

    @abstractmethod
    def count_observations(self, instance_id: str | None = None) -> int:
        """How many observations are stored (of one instance)."""

    @abstractmethod
    def crop(self, sha256: str) -> bytes:
        """The JPEG bytes of a stored crop; :class:`MemoryStoreError` if unknown."""

    @abstractmethod
    def _reid_candidates(self, kind: str | None) -> list[ReidCandidate]:
        """Every instance's prototype embedding and last position (of one kind)."""

    def nearest_instance(
        self,
        embedding: np.ndarray | None = None,
        position: Sequence[float] | None = None,
        kind: str | None = None,
        max_distance: float | None = None,
        position_weight: float = 1.0,
    ) -> ReidMatch:
        """Re-identification: the known instance nearest by appearance and/or position.

        Returns ``ReidMatch(None, d)`` ("new") when nothing is within ``max_distance``.
        """
        return best_match(self._reid_candidates(kind), embedding, position, max_distance, position_weight)

    # -- runs ------------------------------------------------------------------------------
    @abstractmethod
    def start_run(self, run: RunRecord) -> RunRecord:
        """Record a run; an existing id returns the stored record unchanged (resume)."""

    @abstractmethod
    def finish_run(self, run_id: str, counts: Mapping[str, Any], timings: Mapping[str, Any]) -> None:
        """Set a run's end time, counts and timings."""

    @abstractmethod
    def delete_run(self, run_id: str) -> int:
        """Forget a run and its triplets (``carma run --overwrite``); returns how many
        triplets went. Instances and observations stay: they are the scene's, not the run's."""

    @abstractmethod
    def get_run(self, run_id: str) -> RunRecord:
        """The run; :class:`MemoryStoreError` if unknown."""

    @abstractmethod
    def runs(self) -> list[RunRecord]:
        """All runs, oldest first."""

    # -- triplets ------------------------------------------------------------------------------
    @abstractmethod
    def add_triplets(self, run_id: str, triplets: Sequence[TimedTriplet]) -> int:
        """Store a batch of a run's triplets atomically; returns how many were new.

        The unique key is ``(run_id, actor, t, index among the batch's triplets of that
        actor at that t)``: re-adding the same batch stores nothing twice.
        """

    @abstractmethod
    def count_triplets(self, run_id: str | None = None) -> int:
        """How many triplets are stored (of one run)."""

    @abstractmethod
    def triplets(
        self,
        run_id: str | None = None,
        actor: str | None = None,
        object_id: str | None = None,
        t0: float | None = None,
        t1: float | None = None,
    ) -> list[TimedTriplet]:
        """Stored triplets matching every filter given, in time order (``meta["run_id"]`` set)."""

    @abstractmethod
    def last_triplet(self, actor: str, run_id: str | None = None) -> TimedTriplet | None:
        """The latest triplet of ``actor`` (in a run), or ``None``."""

    @abstractmethod
    def history(self, instance_id: str, run_id: str | None = None) -> list[TimedTriplet]:
        """Every triplet naming the instance as actor, object, on or receiver, in time order."""

    @abstractmethod
    def _state_triplets(self, object_id: str, run_id: str | None) -> list[TimedTriplet]:
        """The object's triplets from its last state-changing one on (time order)."""

    @abstractmethod
    def _last_observation(self, instance_id: str) -> tuple[float, tuple[float, float, float] | None] | None:
        """``(t, last known position)`` of the instance's latest observation."""

    def object_state(self, object_id: str, run_id: str | None = None) -> ObjectState:
        """Who holds the object and what it stands on now, per the record (and where it was seen).

        Replays, with :func:`~carma.memory.worldstate.replay_world`, only the triplets from
        the object's last state-changing one on, so the answer costs a few index look-ups
        whatever the record's length.
        """
        from carma.memory.worldstate import replay_world

        tail = self._state_triplets(object_id, run_id)
        world = replay_world(tail)
        last = self._last_observation(object_id)
        last_t = last[0] if last else None
        if tail and (last_t is None or tail[-1].t > last_t):
            last_t = tail[-1].t
        return ObjectState(
            object_id=object_id,
            holder=world.holder(object_id),
            support=world.support(object_id),
            last_seen=last_t,
            position=last[1] if last else None,
            last_triplet=tail[-1] if tail else None,
        )

    def export_run(self, run_id: str) -> dict[str, Any]:
        """A run as JSON-serialisable data: ``{"run", "instances", "triplets"}``.

        ``instances`` are those the run's triplets name (actor, object, on, receiver) that
        Memory holds.
        """
        run = self.get_run(run_id)
        triplets = self.triplets(run_id=run_id)
        names: set[str] = set()
        for tt in triplets:
            names.update(x for x in (tt.actor, tt.triplet.object, tt.triplet.on, tt.triplet.receiver) if x)
        instances = [i.to_json() for i in self.instances() if i.id in names]
        return {
            "schema_version": self.schema_version(),
            "run": run.to_json(),
            "instances": instances,
            "triplets": [triplet_to_json(t) for t in triplets],
        }

    @abstractmethod
    def close(self) -> None:
        """Release the connection; the store is unusable afterwards."""


def parse_scheme(url: str) -> str:
    """The backend family of a Memory URL: ``sqlite``, ``postgresql`` or ``mongodb``."""
    if not isinstance(url, str) or "://" not in url:
        raise MemoryStoreError(
            f"memory URL {redact_url(str(url))!r} has no scheme; use sqlite:///path.db, postgresql://… or mongodb://…"
        )
    scheme = urlsplit(url).scheme.lower()
    base = scheme.split("+", 1)[0]
    if base == "sqlite":
        return "sqlite"
    if base in ("postgresql", "postgres"):
        return "postgresql"
    if base in ("mongodb", "mongodb+srv") or scheme == "mongodb+srv":
        return "mongodb"
    raise MemoryStoreError(
        f"unsupported memory URL scheme {scheme!r} in {redact_url(url)}; use sqlite:///path.db, postgresql://… or mongodb://…"
    )
