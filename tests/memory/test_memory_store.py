"""The Memory contract, run on every backend (see conftest: sqlite always, postgresql/mongodb when set)."""

from __future__ import annotations

import hashlib
import json
import random

import numpy as np
import pytest

from carma.errors import MemoryStoreError, UnknownInstanceError
from carma.memory import (
    SCHEMA_VERSION,
    Instance,
    MemoryStore,
    Observation,
    ReidMatch,
    RunRecord,
    open_memory,
    replay_world,
)
from carma.types import TimedTriplet, Triplet

P = "person_1"


def tt(t: float, action: str, obj: str = "", on: str = "", actor: str = P, **kw: object) -> TimedTriplet:
    meta = kw.pop("meta", {})
    return TimedTriplet(t, actor, Triplet(action, obj, on, **kw), meta=meta)  # type: ignore[arg-type]


def seed(store: MemoryStore, run_id: str = "r1") -> None:
    for i in range(1, 6):
        store.upsert_instance(Instance(f"object_{i}", "object", f"object_{i}", 1.0, 1.0))
    store.upsert_instance(Instance(P, "person", "person"))
    store.upsert_instance(Instance("person_2", "person", "person"))
    store.upsert_instance(Instance("robot_hand", "robot", "robot_hand"))
    store.start_run(RunRecord(run_id, "trigger", "local", started=100.0))


# -- schema and persistence ---------------------------------------------------------------


def test_fresh_store_has_current_schema(store: MemoryStore) -> None:
    assert store.schema_version() == SCHEMA_VERSION
    assert store.instances() == []
    assert store.runs() == []


def test_data_survives_reopen(memory_url: str) -> None:
    with open_memory(memory_url) as a:
        seed(a)
        a.add_triplets("r1", [tt(5.0, "grasp", "object_2")])
    with open_memory(memory_url) as b:  # second open: no migration, same data
        assert b.schema_version() == SCHEMA_VERSION
        assert [t.triplet.object for t in b.triplets(run_id="r1")] == ["object_2"]
        assert b.get_instance("object_2").label == "object_2"


# -- instances ---------------------------------------------------------------------------


def test_upsert_merges_times_meta_and_keeps_label(store: MemoryStore) -> None:
    store.upsert_instance(Instance("object_1", "object", "apple", 10.0, 12.0, meta={"a": 1}))
    got = store.upsert_instance(Instance("object_1", "object", "", 8.0, 11.0, meta={"b": 2}))
    assert got == store.get_instance("object_1")
    assert (got.label, got.first_seen, got.last_seen) == ("apple", 8.0, 12.0)
    assert dict(got.meta) == {"a": 1, "b": 2}


def test_instances_by_kind_sorted(store: MemoryStore) -> None:
    seed(store)
    assert [i.id for i in store.instances("person")] == [P, "person_2"]
    assert [i.id for i in store.instances("robot")] == ["robot_hand"]
    assert [i.id for i in store.instances()][:2] == ["object_1", "object_2"]


def test_unknown_instance_is_a_clear_error(store: MemoryStore) -> None:
    with pytest.raises(UnknownInstanceError, match="unknown instance 'object_9'"):
        store.get_instance("object_9")
    assert issubclass(UnknownInstanceError, MemoryStoreError)
    with pytest.raises(UnknownInstanceError):
        store.object_state("object_9")
    with pytest.raises(UnknownInstanceError):
        store.history("object_9")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"id": "", "kind": "object"}, "non-empty"),  # empty id
        ({"id": "x", "kind": "table"}, "kind must be one of"),  # unknown kind
    ],
)
def test_bad_instance_is_refused(kwargs: dict[str, str], match: str) -> None:
    with pytest.raises(MemoryStoreError, match=match):
        Instance(**kwargs)


# -- observations ------------------------------------------------------------------------


def test_observations_batched_idempotent_and_ordered(store: MemoryStore) -> None:
    seed(store)
    crop = b"\xff\xd8fake-jpeg"
    batch = [
        Observation(
            "object_1",
            3.0,
            source="cam",
            box=(1, 2, 3, 4),
            position=(0.1, 0.2, 0.3),
            embedding=np.arange(4, dtype=np.float32),
            crop_jpeg=crop,
        ),
        Observation("object_1", 1.0, source="cam", crop_jpeg=crop),
        Observation("object_1", 2.0, source="cam"),
        Observation("object_1", 2.0, source="cam"),  # same key twice in one batch: stored once
    ]
    assert store.add_observations(batch) == 3
    assert store.add_observations(batch) == 0  # re-adding is a no-op
    got = store.observations("object_1")
    assert [o.t for o in got] == [1.0, 2.0, 3.0]
    assert got[0].key == "object_1@1.0/cam"
    last = got[-1]
    assert last.box == (1.0, 2.0, 3.0, 4.0) and last.position == (0.1, 0.2, 0.3)
    assert last.embedding is not None and last.embedding.dtype == np.float32
    np.testing.assert_array_equal(last.embedding, np.arange(4, dtype=np.float32))
    assert last.crop_jpeg == crop and last.crop_sha256 == hashlib.sha256(crop).hexdigest()
    assert store.crop(hashlib.sha256(crop).hexdigest()) == crop
    assert [o.t for o in store.observations("object_1", t0=1.5)] == [2.0, 3.0]
    assert [o.t for o in store.observations("object_1", t1=2.0)] == [1.0, 2.0]
    assert [o.t for o in store.observations("object_1", limit=2)] == [2.0, 3.0]  # the latest two
    assert all(o.crop_jpeg is None for o in store.observations("object_1", crops=False))
    assert store.count_observations("object_1") == 3
    inst = store.get_instance("object_1")
    assert (inst.first_seen, inst.last_seen) == (1.0, 3.0)


def test_observation_of_unknown_instance_stores_nothing(store: MemoryStore) -> None:
    seed(store)
    with pytest.raises(UnknownInstanceError, match="object_77"):
        store.add_observations([Observation("object_1", 1.0), Observation("object_77", 1.0)])
    assert store.count_observations() == 0


def test_unknown_crop(store: MemoryStore) -> None:
    with pytest.raises(MemoryStoreError, match="no crop"):
        store.crop("0" * 64)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"box": (1, 2, 3)}, "box must be"),  # three numbers for a box
        ({"position": (1, 2)}, "position must be"),  # 2-D position
        ({"embedding": np.zeros((2, 2))}, "1-D"),  # a matrix as embedding
        ({"t": float("nan")}, "finite"),  # NaN time
    ],
)
def test_bad_observation_is_refused(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"instance_id": "object_1", "t": 1.0, **kwargs}
    with pytest.raises(MemoryStoreError, match=match):
        Observation(**args)  # type: ignore[arg-type]


# -- re-identification ---------------------------------------------------------------------


def test_reid_by_appearance_position_and_kind(store: MemoryStore) -> None:
    seed(store)
    red, blue = np.array([1, 0, 0, 0], np.float32), np.array([0, 1, 0, 0], np.float32)
    store.add_observations(
        [
            Observation("object_1", 1.0, embedding=red, position=(0, 0, 0)),
            Observation("object_2", 1.0, embedding=blue, position=(1, 0, 0)),
            Observation(P, 1.0, embedding=red * 2, position=(5, 5, 0)),
        ]
    )
    assert store.nearest_instance(embedding=np.array([0.9, 0.1, 0, 0]), kind="object").instance_id == "object_1"
    assert store.nearest_instance(embedding=np.array([0.1, 0.9, 0, 0])).instance_id == "object_2"
    assert store.nearest_instance(embedding=red, kind="person").instance_id == P
    assert store.nearest_instance(position=(0.9, 0.1, 0)).instance_id == "object_2"
    both = store.nearest_instance(embedding=red, position=(1, 0, 0), kind="object")
    assert both.instance_id == "object_1" and both.distance == pytest.approx(1.0, abs=1e-6)
    far = store.nearest_instance(embedding=np.array([0, 0, 1, 0]), max_distance=0.5)
    assert far == ReidMatch(None, pytest.approx(1.0, abs=1e-6))  # nothing close: "new"
    with pytest.raises(MemoryStoreError, match="needs an embedding"):
        store.nearest_instance()


def test_reid_prototype_is_mean_of_observations(store: MemoryStore) -> None:
    seed(store)
    store.add_observations(
        [
            Observation(
                "object_3", float(t), embedding=np.array([1, 0], np.float32) if t % 2 else np.array([0, 1], np.float32)
            )
            for t in range(4)
        ]
    )
    match = store.nearest_instance(embedding=np.array([1, 1], np.float32))
    assert match.instance_id == "object_3" and match.distance == pytest.approx(0.0, abs=1e-6)


def test_reid_on_empty_memory_says_new(store: MemoryStore) -> None:
    assert store.nearest_instance(embedding=np.ones(3)).instance_id is None


# -- runs --------------------------------------------------------------------------------


def test_runs_resume_and_finish(store: MemoryStore) -> None:
    first = store.start_run(RunRecord("r1", "trigger", "local", started=100.0, meta={"a": 1}))
    again = store.start_run(RunRecord("r1", "sampling-prev", "other", started=200.0))
    assert again == first and again.started == 100.0  # resume: the stored record
    store.start_run(RunRecord("r0", "trigger-prev", "local", started=50.0))
    store.finish_run("r1", counts={"triplets": 3}, timings={"total_s": 1.5})
    got = store.get_run("r1")
    assert got.finished is not None and dict(got.counts) == {"triplets": 3} and dict(got.timings) == {"total_s": 1.5}
    assert [r.id for r in store.runs()] == ["r0", "r1"]
    with pytest.raises(MemoryStoreError, match="unknown run 'nope'"):
        store.get_run("nope")
    with pytest.raises(MemoryStoreError, match="unknown run"):
        store.finish_run("nope", {}, {})


# -- triplets ----------------------------------------------------------------------------


def test_triplets_idempotent_with_same_time_index(store: MemoryStore) -> None:
    seed(store)
    batch = [
        tt(2.0, "grasp", "object_1"),
        tt(2.0, "pour", "object_1", "object_3"),  # same actor, same t: index 1
        tt(1.0, "hold", "object_2", actor="person_2"),
    ]
    assert store.add_triplets("r1", batch) == 3
    assert store.add_triplets("r1", batch) == 0
    got = store.triplets(run_id="r1")
    assert [(t.t, t.actor, t.triplet.action) for t in got] == [
        (1.0, "person_2", "hold"),
        (2.0, P, "grasp"),
        (2.0, P, "pour"),
    ]
    assert got[2].triplet.on == "object_3"
    assert store.count_triplets("r1") == 3


def test_triplet_fields_and_meta_round_trip(store: MemoryStore) -> None:
    seed(store)
    meta = {
        "configuration": "trigger",
        "reasoner": "openai:gpt-4o",
        "prompt": "cache/ab12.json",
        "evidence": {"latency_s": 1.25, "tokens": [1, 2]},
        "file": "1.0_id_p.json",
    }
    store.add_triplets(
        "r1",
        [
            tt(1.0, "handover", "object_2", receiver="person_2", robot_interaction=True, meta=meta),
            tt(2.0, "place_down", "object_4", "object_3", relation="in"),
        ],
    )
    a, b = store.triplets(run_id="r1")
    assert a.triplet == Triplet("handover", "object_2", "", True, "person_2")
    assert {k: a.meta[k] for k in meta} == meta and a.meta["run_id"] == "r1"
    assert b.triplet.relation == "in" and b.triplet.on == "object_3" and b.triplet.object == "object_4"


def test_triplets_of_unknown_run_store_nothing(store: MemoryStore) -> None:
    seed(store)
    with pytest.raises(MemoryStoreError, match="unknown run 'r9'"):
        store.add_triplets("r9", [tt(1.0, "grasp", "object_1")])
    assert store.triplets() == []


def test_triplet_queries(store: MemoryStore) -> None:
    seed(store)
    store.start_run(RunRecord("r2", "trigger", "local", started=101.0))
    store.add_triplets(
        "r1",
        [
            tt(1.0, "grasp", "object_1"),
            tt(3.0, "place_down", "object_1", "object_5"),
            tt(2.0, "grasp", "object_2", actor="person_2"),
            tt(4.0, "handover", "object_2", actor="person_2", receiver=P),
        ],
    )
    store.add_triplets("r2", [tt(10.0, "grasp", "object_3")])
    assert [t.t for t in store.triplets()] == [1.0, 2.0, 3.0, 4.0, 10.0]
    assert [t.t for t in store.triplets(run_id="r1", actor=P)] == [1.0, 3.0]
    assert [t.t for t in store.triplets(object_id="object_2")] == [2.0, 4.0]
    assert [t.t for t in store.triplets(t0=2.0, t1=3.0)] == [2.0, 3.0]
    last = store.last_triplet(P)
    assert last is not None and last.t == 10.0
    last_r1 = store.last_triplet(P, run_id="r1")
    assert last_r1 is not None and last_r1.triplet.action == "place_down"
    assert store.last_triplet("nobody") is None
    assert [t.t for t in store.history("object_5")] == [3.0]  # as "on"
    assert [t.t for t in store.history(P, run_id="r1")] == [1.0, 3.0, 4.0]  # actor and receiver
    assert store.history("robot_hand") == []  # known, never mentioned


def test_object_state(store: MemoryStore) -> None:
    seed(store)
    store.add_observations([Observation("object_2", 7.0, position=(0.5, 0.1, 0.9))])
    store.add_triplets(
        "r1",
        [
            tt(1.0, "pick_up", "object_2"),
            tt(2.0, "pour", "object_2", "object_3"),  # keeps the holder
            tt(3.0, "place_down", "object_4", "object_3"),
        ],
    )
    s2 = store.object_state("object_2", run_id="r1")
    assert (s2.holder, s2.support, s2.last_seen, s2.position) == (P, None, 7.0, (0.5, 0.1, 0.9))
    assert s2.last_triplet is not None and s2.last_triplet.triplet.action == "pour"
    s4 = store.object_state("object_4")
    assert (s4.holder, s4.support) == (None, "object_3")
    store.add_triplets("r1", [tt(8.0, "handover", "object_2", receiver="person_2")])
    assert store.object_state("object_2").holder == "person_2"
    untouched = store.object_state("object_5")
    assert (untouched.holder, untouched.support, untouched.last_triplet) == (None, None, None)
    assert untouched.last_seen == 1.0


def test_object_state_equals_full_replay(store: MemoryStore) -> None:
    """The indexed state query answers what replaying the whole record says, on a random record."""
    seed(store)
    rng = random.Random(7)
    actions = ["grasp", "hold", "pour", "place_down", "handover", "idle", "pick_up", "place", "fill"]
    objects = [f"object_{i}" for i in range(1, 6)]
    record = []
    for _ in range(300):
        action = rng.choice(actions)
        record.append(
            tt(
                float(rng.randint(0, 150)),
                action,
                rng.choice(objects),
                rng.choice([*objects, ""]),
                actor=rng.choice([P, "person_2"]),
                receiver=rng.choice(["", "person_2", P]),
            )
        )
    for i in range(0, len(record), 50):
        store.add_triplets("r1", record[i : i + 50])
    world = replay_world(store.triplets(run_id="r1"))
    for obj in objects:
        state = store.object_state(obj, run_id="r1")
        assert (state.holder, state.support) == (world.holder(obj), world.support(obj)), obj


def test_export_run_shape(store: MemoryStore) -> None:
    seed(store)
    store.add_triplets(
        "r1", [tt(1.0, "grasp", "object_1", meta={"evidence": {"x": 1}}), tt(2.0, "place_down", "object_1", "object_5")]
    )
    data = store.export_run("r1")
    json.dumps(data)  # JSON-serialisable
    assert set(data) >= {"run", "instances", "triplets"}
    assert data["run"]["id"] == "r1" and data["run"]["configuration"] == "trigger"
    assert sorted(i["id"] for i in data["instances"]) == ["object_1", "object_5", P]
    first = data["triplets"][0]
    assert {k: first[k] for k in ("t", "actor", "action", "object", "on", "robot_interaction")} == {
        "t": 1.0,
        "actor": P,
        "action": "grasp",
        "object": "object_1",
        "on": "",
        "robot_interaction": False,
    }
    assert first["evidence"] == {"x": 1} and first["run_id"] == "r1"
    with pytest.raises(MemoryStoreError, match="unknown run"):
        store.export_run("nope")


def test_closed_store_refuses(memory_url: str) -> None:
    store = open_memory(memory_url)
    store.close()
    store.close()  # twice is fine
    with pytest.raises(MemoryStoreError, match="closed"):
        store.instances()
