"""Memory benchmark: batched observation inserts per second and "state of object" latency.

For each backend and size N it builds a fresh store with 100 objects and 10 persons, writes
N observations (box, 3D position, 32-d float32 embedding; a small crop on 1 in 100) in
batches, plus N/100 triplets of one run, then times ``object_state`` (the current holder and
support of a random object), ``observations(id, limit=4)`` (a prompt's crop window) and
``nearest_instance`` (re-id). Prints a Markdown table and writes it to ``--out``.

    .venv/bin/python benchmarks/bench_memory.py                        # SQLite, 10^3, 10^5, 10^6
    eval "$(bash .ci/postgres.sh)"                                   # then PostgreSQL as well:
    .venv/bin/python benchmarks/bench_memory.py --postgres "$CARMA_TEST_POSTGRES_URL"
    .venv/bin/python benchmarks/bench_memory.py --sizes 1000,100000    # quicker
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import random
import sqlite3
import statistics
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from carma.memory import Instance, MemoryStore, Observation, RunRecord, open_memory
from carma.redaction import redact_url
from carma.types import TimedTriplet, Triplet

logger = logging.getLogger("bench_memory")

N_OBJECTS, N_PERSONS, DIM = 100, 10, 32
ACTIONS = ("grasp", "hold", "pour", "place_down", "handover")


@dataclass
class Row:
    backend: str
    size: int
    obs_per_s: float
    triplets_per_s: float
    state_p50_ms: float
    state_p95_ms: float
    window_p50_ms: float
    reid_p50_ms: float


@contextmanager
def fresh_store(backend: str, pg_base: str | None) -> Iterator[MemoryStore]:
    if backend == "sqlite":
        with (
            tempfile.TemporaryDirectory(prefix="bench_memory_") as tmp,
            open_memory(f"sqlite:///{Path(tmp) / 'memory.db'}") as store,
        ):
            yield store
        return
    assert pg_base is not None
    import psycopg

    schema = f"bench_{uuid.uuid4().hex[:10]}"
    sep = "&" if "?" in pg_base else "?"
    try:
        with open_memory(f"{pg_base}{sep}schema={schema}") as store:
            yield store
    finally:
        with psycopg.connect(pg_base, autocommit=True) as conn:
            conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')


def timed(fn: Callable[[], object], repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1000.0)
    return out


def p(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def bench(store: MemoryStore, backend: str, size: int, batch: int, queries: int, *, seed: int = 0) -> Row:
    rng = np.random.default_rng(seed)
    objects = [f"object_{i}" for i in range(N_OBJECTS)]
    persons = [f"person_{i}" for i in range(N_PERSONS)]
    for oid in objects:
        store.upsert_instance(Instance(oid, "object", oid))
    for pid in persons:
        store.upsert_instance(Instance(pid, "person", pid))
    ids = objects + persons
    protos = rng.normal(size=(len(ids), DIM)).astype(np.float32)
    store.start_run(RunRecord("bench", "trigger", "bench", started=time.time()))

    t0 = 1_700_000_000.0
    insert_s = 0.0
    for start in range(0, size, batch):
        n = min(batch, size - start)
        k = np.arange(start, start + n)
        which = k % len(ids)
        emb = protos[which] + rng.normal(scale=0.1, size=(n, DIM)).astype(np.float32)
        pos = rng.uniform(-1, 1, size=(n, 3))
        obs = [
            Observation(
                ids[int(w)],
                t0 + float(j) * 0.01,
                source="bench",
                box=(10.0, 20.0, 110.0, 220.0),
                position=(float(pos[i, 0]), float(pos[i, 1]), float(pos[i, 2])),
                embedding=emb[i],
                crop_jpeg=(b"\xff\xd8crop-%d" % (j // 100)) if j % 100 == 0 else None,
            )
            for i, (j, w) in enumerate(zip(k.tolist(), which.tolist(), strict=True))
        ]
        t = time.perf_counter()
        store.add_observations(obs)
        insert_s += time.perf_counter() - t

    n_triplets = max(size // 100, 10)
    pyrng = random.Random(seed)
    triplets = []
    for j in range(n_triplets):
        action = pyrng.choice(ACTIONS)
        triplets.append(
            TimedTriplet(
                t0 + j * 1.0,
                pyrng.choice(persons),
                Triplet(
                    action,
                    pyrng.choice(objects),
                    pyrng.choice(objects) if action == "place_down" else "",
                    receiver=pyrng.choice(persons) if action == "handover" else "",
                ),
                meta={"configuration": "trigger", "reasoner": "bench"},
            )
        )
    t = time.perf_counter()
    for start in range(0, len(triplets), batch):
        store.add_triplets("bench", triplets[start : start + batch])
    triplet_s = time.perf_counter() - t

    store.object_state(objects[0], run_id="bench")  # warm caches once
    state = timed(lambda: store.object_state(pyrng.choice(objects), run_id="bench"), queries)
    window = timed(lambda: store.observations(pyrng.choice(ids), limit=4), queries)
    reid = timed(lambda: store.nearest_instance(embedding=protos[pyrng.randrange(len(ids))], kind="person"), queries)
    return Row(
        backend=backend,
        size=size,
        obs_per_s=size / insert_s,
        triplets_per_s=len(triplets) / triplet_s,
        state_p50_ms=statistics.median(state),
        state_p95_ms=p(state, 95),
        window_p50_ms=statistics.median(window),
        reid_p50_ms=statistics.median(reid),
    )


def markdown(rows: list[Row], header: str) -> str:
    lines = [
        header,
        "",
        "| backend | stored observations | obs inserts/s (batched) | triplet inserts/s | object_state p50 ms | "
        "object_state p95 ms | last-4 observations p50 ms | re-id p50 ms |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r.backend} | {r.size:,} | {r.obs_per_s:,.0f} | {r.triplets_per_s:,.0f} | {r.state_p50_ms:.3f} | "
            f"{r.state_p95_ms:.3f} | {r.window_p50_ms:.3f} | {r.reid_p50_ms:.3f} |"
        )
    return "\n".join(lines) + "\n"


def machine_line(pg_base: str | None) -> str:
    parts = [
        f"{platform.processor() or platform.machine()}",
        f"{os.cpu_count()} cores",
        f"Python {platform.python_version()}",
        f"SQLite {sqlite3.sqlite_version}",
    ]
    if pg_base:
        try:
            import psycopg

            with psycopg.connect(pg_base, autocommit=True, connect_timeout=5) as conn:
                row = conn.execute("SHOW server_version").fetchone()
                parts.append(f"PostgreSQL {row[0] if row else '?'} (local, psycopg {psycopg.__version__})")
        except Exception as e:  # the run itself will report the problem
            parts.append(f"PostgreSQL unavailable ({type(e).__name__})")
    return ", ".join(parts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1000,100000,1000000", help="stored observations per run (comma-separated)")
    ap.add_argument(
        "--postgres",
        metavar="URL",
        default=os.environ.get("CARMA_TEST_POSTGRES_URL"),
        help="also PostgreSQL (default: $CARMA_TEST_POSTGRES_URL)",
    )
    ap.add_argument("--no-sqlite", action="store_true", help="skip SQLite")
    ap.add_argument("--batch", type=int, default=1000, help="observations per add_observations call")
    ap.add_argument("--queries", type=int, default=1000, help="timed queries of each kind")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "memory.md")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    sizes = [int(float(s)) for s in args.sizes.split(",") if s.strip()]
    backends = ([] if args.no_sqlite else ["sqlite"]) + (["postgresql"] if args.postgres else [])
    rows = []
    for backend in backends:
        for size in sizes:
            where = redact_url(args.postgres) if backend == "postgresql" else "temp file"
            logger.info("%s (%s): %d observations…", backend, where, size)
            with fresh_store(backend, args.postgres) as store:
                row = bench(store, backend, size, args.batch, args.queries)
            logger.info("  %.0f obs/s, object_state p50 %.3f ms", row.obs_per_s, row.state_p50_ms)
            rows.append(row)
    header = (
        "# Memory benchmark (benchmarks/bench_memory.py)\n\n"
        f"{machine_line(args.postgres)}; batches of {args.batch} observations (32-d embedding, box, position, "
        f"a crop on 1 in 100), N/100 triplets in one run, {args.queries} timed queries each, 100 objects + 10 persons."
    )
    text = markdown(rows, header)
    sys.stdout.write(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
