"""Perception benchmark: person crops per second (pose + tracking) and RGB-D object detection.

Runs on ONE core (CPU affinity, OpenCV/OpenMP/TFLite threads 1), on the real scene_009 crops
and on synthetic 640x480 RGB-D table scenes. Prints a table and writes
``benchmarks/results/perception.md``.

    CARMA_DATA=../shared/datasets/carma .venv/bin/python benchmarks/bench_perception.py

The pose benchmark takes ``--action-detector module:factory``: a callable returning an object
with ``update(frame) -> frame`` (the pipeline component shape); it then runs on every tracked
frame and its time is included, so the action detector can be measured in the same loop.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "TF_NUM_INTEROP_THREADS",
             "TF_NUM_INTRAOP_THREADS"):  # fmt: skip
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402


def one_core() -> str:
    import cv2

    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        first = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {first})
        return f"core {first}"
    return "all cores (no affinity on this OS)"


def load_factory(spec: str | None) -> Callable[[], Any] | None:
    """``module:attr`` to a callable (the action detector hook)."""
    if not spec:
        return None
    module, _, attr = spec.partition(":")
    return getattr(importlib.import_module(module), attr or "create")


def bench_pose(
    crops: list[np.ndarray], repeat: int = 1, action_detector: Any = None, multi: bool = False
) -> dict[str, float]:
    """Person crops through PersonTracker (pose + tracking), optionally + an action detector.

    ``multi`` composes three crops side by side per frame (three people) instead.
    """
    from carma.perception.tracker import PersonTracker
    from carma.types import Frame

    frames = []
    for r in range(repeat):
        for i, crop in enumerate(crops):
            image = crop
            if multi:
                import cv2

                tiles = [cv2.resize(crops[(i + k * 40) % len(crops)], (320, 300)) for k in range(3)]
                image = np.hstack([tiles[0], tiles[1][:, ::-1], tiles[2]])
            frames.append(Frame(timestamp=r * 1000.0 + i / 4, persons=(), index=len(frames), image=image))
    with PersonTracker() as tracker:
        tracker.update(frames[0])  # model load and warm-up not timed
        tracker.reset()
        persons = 0
        t0 = time.perf_counter()
        for frame in frames:
            out = tracker.update(frame)
            if action_detector is not None:
                out = action_detector.update(out)
            persons += len(out.persons)
        elapsed = time.perf_counter() - t0
        calls = tracker.pose.calls
    return {
        "frames": len(frames),
        "persons": persons,
        "seconds": elapsed,
        "frames_per_s": len(frames) / elapsed,
        "persons_per_s": persons / elapsed,
        "model_calls_per_frame": calls / (len(frames) + 1),
    }


def bench_objects(seeds: list[int]) -> dict[str, float]:
    from carma.perception.objects3d import ObjectDetector
    from carma.testing.synthetic import TableScene
    from carma.types import Frame

    rendered = [TableScene.random(s).render(s) for s in seeds]
    detector = ObjectDetector(intrinsics=rendered[0].intrinsics)
    detector.detect(rendered[0].image, rendered[0].depth)  # imports, warm-up
    times, counts = [], []
    for r in rendered:
        detector.reset()
        t0 = time.perf_counter()
        det = detector.update(Frame(0.0, (), image=r.image, depth=r.depth))
        times.append(time.perf_counter() - t0)
        counts.append(len(det))
    return {
        "frames": len(times),
        "median_ms": 1000 * statistics.median(times),
        "p95_ms": 1000 * float(np.percentile(times, 95)),
        "max_ms": 1000 * max(times),
        "objects_per_frame": float(np.mean(counts)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", help="CARMA data root (default: $CARMA_DATA)")
    parser.add_argument("--scene", default="scene_009_PsortO")
    parser.add_argument("--repeat", type=int, default=1, help="passes over the scene's crops")
    parser.add_argument("--object-frames", type=int, default=20)
    parser.add_argument("--action-detector", help="module:factory of an action detector to time with pose")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "perception.md"))
    args = parser.parse_args(argv)

    where = one_core()
    from carma.datasets import CarmaScene, resolve_scene

    scene = CarmaScene.open(resolve_scene(args.scene, args.data))
    crops = [ref.load().persons[0].crop for ref in scene.frames]
    factory = load_factory(args.action_detector)
    detector = factory() if factory else None

    single = bench_pose(crops, args.repeat, detector)
    multi = bench_pose(crops, 1, detector, multi=True)
    objects = bench_objects(list(range(args.object_frames)))

    label = f" + {args.action_detector}" if args.action_detector else ""
    rows = [
        ("pose + tracking" + label + ", 1 person/frame (real crops)",
         f"{single['persons_per_s']:.1f} person crops/s",
         f"{single['frames']} frames, {1000 * single['seconds'] / single['frames']:.1f} ms/frame, "
         f"{single['model_calls_per_frame']:.2f} pose calls/frame", ">= 15/s"),
        ("pose + tracking" + label + ", 3 persons/frame (composites)",
         f"{multi['persons_per_s']:.1f} person crops/s",
         f"{multi['frames_per_s']:.1f} frames/s, {multi['model_calls_per_frame']:.2f} pose calls/frame", ""),
        ("object detection, 640x480 RGB-D",
         f"{objects['median_ms']:.0f} ms/frame (median)",
         f"p95 {objects['p95_ms']:.0f} ms, max {objects['max_ms']:.0f} ms, "
         f"{objects['objects_per_frame']:.1f} objects/frame, {objects['frames']} frames", "<= 200 ms"),
    ]  # fmt: skip
    header = "| benchmark | result | details | target |\n| --- | --- | --- | --- |\n"
    table = header + "".join(f"| {a} | {b} | {c} | {d} |\n" for a, b, c, d in rows)
    machine = f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, {where}"
    text = (
        "# Perception benchmark\n\n"
        f"`benchmarks/bench_perception.py` on {machine}; scene {scene.name} ({len(crops)} crops).\n\n" + table
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    sys.stdout.write(table)
    sys.stdout.write(f"\nwritten to {out}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
