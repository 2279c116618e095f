"""A writer process for the crash/concurrency tests: writes one run in batches.

    python memory_writer.py URL RUN_ID N_BATCHES BATCH_SIZE [--prefix P] [--delay S]

Each batch is one ``add_observations`` and one ``add_triplets`` call; after each it prints
``batch <i>`` (flushed) so the parent knows how far it got. Deterministic: the same
arguments always write the same records, so a re-run resumes without doubling anything.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from carma.memory import Instance, Observation, RunRecord, open_memory
from carma.types import TimedTriplet, Triplet

ACTIONS = ("grasp", "hold", "pour", "place_down")


def batch_records(prefix: str, b: int, size: int) -> tuple[list[Observation], list[TimedTriplet]]:
    observations = []
    triplets = []
    for i in range(size):
        k = b * size + i
        t = 1000.0 + k * 0.25
        obj = f"{prefix}object_{k % 5}"
        emb = np.full(8, (k % 7) + 1.0, dtype=np.float32)
        crop = f"crop-{prefix}-{k % 50}".encode()
        observations.append(
            Observation(
                obj, t, source="writer", box=(0, 0, 10, 10), position=(k % 3, 0, 1), embedding=emb, crop_jpeg=crop
            )
        )
        action = ACTIONS[k % 4]
        triplets.append(
            TimedTriplet(
                t,
                f"{prefix}person_{k % 2}",
                Triplet(action, obj, f"{prefix}object_{(k + 1) % 5}" if action == "place_down" else ""),
                meta={"evidence": {"k": k}, "configuration": "trigger"},
            )
        )
    return observations, triplets


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("url")
    p.add_argument("run_id")
    p.add_argument("batches", type=int)
    p.add_argument("size", type=int)
    p.add_argument("--prefix", default="")
    p.add_argument("--delay", type=float, default=0.0)
    args = p.parse_args(argv)
    with open_memory(args.url) as store:
        for i in range(5):
            store.upsert_instance(Instance(f"{args.prefix}object_{i}", "object", f"object_{i}"))
        for i in range(2):
            store.upsert_instance(Instance(f"{args.prefix}person_{i}", "person"))
        store.start_run(RunRecord(args.run_id, "trigger", "writer", started=time.time()))
        for b in range(args.batches):
            observations, triplets = batch_records(args.prefix, b, args.size)
            store.add_observations(observations)
            store.add_triplets(args.run_id, triplets)
            print(f"batch {b}", flush=True)
            if args.delay:
                time.sleep(args.delay)
        store.finish_run(args.run_id, counts={"triplets": store.count_triplets(args.run_id)}, timings={})
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
