"""Perception benchmark: person crops per second (pose + tracking + action detector) and RGB-D objects.

Three persons per frame (scene_009's real crops side by side, 960x300, JPEG-decoded as a
camera's frames are), the same frames through, in ONE run on this machine:

* today's sequential path: one thread, ``static`` pose mode (``PersonTracker()``);
* the recorded path as it runs now: ``static`` on the stages of :mod:`carma.perception.stages`
  with 2 pose workers (bit-identical to the sequential one);
* ``video`` pose mode, 2 pose worker threads, on the stages;
* ``video`` pose mode, the graphs in 3 worker processes (:mod:`carma.perception.poseworkers`),
  on the stages, the model on every frame;
* the live path (:data:`carma.pipeline.live.LIVE_TRACKER`): the same, each person's model on
  every second frame and the landmarks carried by optical flow in between;

each as frames/s, person crops/s and the ratio to the sequential path. Then scene_009's
recording (its 148-frame MP4, ``tests/pipeline/raw_clips.scene_as_video``) static, video, and
with the live path's tracker: whether the tracks and the ``pose`` detector's triggers equal
the static path's, and whether the tracker's pose (static, and the live path's) could stand
for the pose model run on each crop by ``local`` (shoulder widths, wrists). Then
RGB-D object detection on synthetic 640x480 table scenes. Prints a table, writes
``benchmarks/results/perception.md``; the load average is printed with it (the machine may
be shared).

    CARMA_DATA=../shared/datasets/carma .venv/bin/python benchmarks/bench_perception.py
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
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import TYPE_CHECKING, Any  # noqa: E402

import numpy as np  # noqa: E402

if TYPE_CHECKING:
    from carma.perception.tracker import TrackerOptions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "pipeline"))

POSE_DETECTOR = "carma.perception.action:pose_frame_detector"

#: What the machine is asked: three persons at a camera's 15 frames/s.
TARGET_CROPS_S = 45.0


def loadavg() -> str:
    """The 1, 5 and 15 min load averages (``/proc/loadavg``)."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


def three_person_frames(crops: list[np.ndarray]) -> list[bytes]:
    """Composites of three real crops (320x300 each, the middle one mirrored) as JPEG."""
    import cv2

    out = []
    for i in range(len(crops)):
        tiles = [cv2.resize(crops[(i + k * 40) % len(crops)], (320, 300)) for k in range(3)]
        image = np.hstack([tiles[0], tiles[1][:, ::-1], tiles[2]])
        out.append(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes())
    return out


def decoded(jpegs: list[bytes]) -> Iterator[Any]:
    """The frames as a source gives them: decoded one by one, 4 per second of clock."""
    import cv2

    from carma.types import Frame

    for i, data in enumerate(jpegs):
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        yield Frame(timestamp=1000.0 + i / 4, persons=(), index=i, image=image)


def load_factory(spec: str) -> Callable[[], Any]:
    """``module:attr`` to a callable (the action detector hook)."""
    module, _, attr = spec.partition(":")
    return getattr(importlib.import_module(module), attr or "create")


def bench_pose(jpegs: list[bytes], options: TrackerOptions, stages: bool, detector_spec: str) -> dict[str, Any]:
    """The frames through PersonTracker + the action detector; per frame the ids."""
    from carma.perception.stages import perceive
    from carma.perception.tracker import PersonTracker

    detector = load_factory(detector_spec)()
    with PersonTracker(options=options) as tracker:
        tracker.update(next(decoded(jpegs[:1])))  # model load and warm-up not timed
        tracker.reset()
        persons, ids = 0, []
        t0 = time.perf_counter()
        frames = perceive(decoded(jpegs), tracker) if stages else (tracker.update(f) for f in decoded(jpegs))
        for frame in frames:
            out = detector.update(frame)
            persons += len(out.persons)
            ids.append(sorted(v.person_id for v in out.persons))
        elapsed = time.perf_counter() - t0
        calls, detections, flowed = tracker.pose.calls, tracker.pose.detections, tracker.pose.flowed
    n = len(jpegs)
    return {"frames": n, "persons": persons, "seconds": elapsed, "frames_per_s": n / elapsed,
            "persons_per_s": persons / elapsed, "calls_per_frame": calls / (n + 1),
            "detections_per_frame": detections / (n + 1), "flowed_per_frame": flowed / n, "ids": ids}  # fmt: skip


def recording_frames(scene_dir: Path) -> list[Any]:
    """scene_009's recording as its MP4 gives it (``raw_clips.scene_as_video``), decoded."""
    from raw_clips import scene_as_video

    from carma.perception.sources import open_source

    with tempfile.TemporaryDirectory() as tmp:
        video, _ = scene_as_video(scene_dir, Path(tmp) / "scene.mp4")
        with open_source(str(video)) as source:
            return list(source)


def tracks_and_triggers(frames: list[Any], paths: dict[str, TrackerOptions]) -> dict[str, Any]:
    """The recording's ``frames`` through each of ``paths`` (sequentially): per frame the ids,
    and the ``pose`` detector's triggers."""
    from carma.perception.action import get_detector
    from carma.perception.tracker import PersonTracker

    out: dict[str, Any] = {"frames": len(frames)}
    for name, options in paths.items():
        detector = get_detector("pose")
        ids, triggers = [], []
        with PersonTracker(options=options) as tracker:
            for i, frame in enumerate(frames):
                views = [detector.update(v) for v in tracker.update(frame).persons]
                ids.append(sorted(v.person_id for v in views))
                triggers += [(i, v.person_id) for v in views if v.trigger]
        out[name] = {"ids": ids, "triggers": triggers}
    return out


def tracker_pose_against_crop_pose(frames: list[Any], options: TrackerOptions) -> dict[str, float]:
    """Whether ``local`` could take the tracker's pose instead of running the pose model on
    each crop itself: on every view with a pose, the tracker's shoulder width over the crop
    pose's, and how far the wrists lie apart (in the crop pose's shoulder widths; the
    reasoner's hand rules work at 0.15-0.3 of one)."""
    from carma.perception.hands import pose_array
    from carma.perception.posemodel import PoseModel
    from carma.perception.tracker import PersonTracker

    crop_pose = PoseModel(min_detection_confidence=0.3)  # as local's HandDetector
    ratios, wrists = [], []
    try:
        with PersonTracker(options=options) as tracker:
            for frame in frames:
                for view in tracker.update(frame).persons:
                    tracked, own = pose_array(view.keypoints), crop_pose.landmarks(view.crop)
                    if tracked is None or own is None:
                        continue
                    width = float(np.linalg.norm(own[11, :2] - own[12, :2]))
                    ratios.append(float(np.linalg.norm(tracked[11, :2] - tracked[12, :2])) / width)
                    wrists += [float(np.linalg.norm(tracked[k, :2] - own[k, :2])) / width for k in (15, 16)]
    finally:
        crop_pose.close()
    return {"views": len(ratios), "ratio_median": float(np.median(ratios)),
            "ratio_p10": float(np.percentile(ratios, 10)), "ratio_p90": float(np.percentile(ratios, 90)),
            "wrist_median": float(np.median(wrists)), "wrist_p90": float(np.percentile(wrists, 90))}  # fmt: skip


def trigger_match(a: list[tuple[int, str]], b: list[tuple[int, str]], slack: int = 1) -> int:
    """Triggers of ``a`` with one of ``b`` for the same person within ``slack`` frames (one-to-one)."""
    left = list(b)
    hits = 0
    for i, pid in a:
        near = [t for t in left if t[1] == pid and abs(t[0] - i) <= slack]
        if near:
            left.remove(min(near, key=lambda t: abs(t[0] - i)))
            hits += 1
    return hits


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
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="pose workers of the new paths")
    parser.add_argument("--object-frames", type=int, default=20)
    parser.add_argument(
        "--action-detector",
        default=POSE_DETECTOR,
        help="module:factory of the action detector timed with pose: a callable returning an object with "
        f"update(frame) -> frame (default {POSE_DETECTOR})",
    )
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "perception.md"))
    args = parser.parse_args(argv)

    import cv2

    cv2.setNumThreads(1)
    from carma.datasets import CarmaScene, resolve_scene
    from carma.perception.tracker import TrackerOptions
    from carma.pipeline.live import LIVE_POSE_WORKERS, LIVE_TRACKER

    scene_dir = resolve_scene(args.scene, args.data)
    scene = CarmaScene.open(scene_dir)
    load_before = loadavg()
    jpegs = three_person_frames([ref.load().persons[0].crop for ref in scene.frames])
    w = args.workers
    static, video = "static", "video"
    runs = [
        ("today's sequential path (static, 1 thread)", TrackerOptions(mode=static)),
        (f"recorded path: static, stages, {w} pose workers", TrackerOptions(mode=static, workers=w)),
        (f"video, stages, {w} pose worker threads", TrackerOptions(mode=video, workers=w)),
        (
            f"video, stages, {LIVE_POSE_WORKERS} pose worker processes, the model on every frame",
            replace(LIVE_TRACKER, model_every=1),
        ),
        (
            f"live path: video, stages, {LIVE_POSE_WORKERS} pose worker processes, "
            f"the model on 1 frame in {LIVE_TRACKER.model_every} per person",
            LIVE_TRACKER,
        ),
    ]
    results = [(name, bench_pose(jpegs, options, name != runs[0][0], args.action_detector)) for name, options in runs]
    base = results[0][1]
    # threads or processes give the same poses (tests/perception/test_tracker_modes.py): one thread here
    compared = {
        "video": TrackerOptions(mode=video),
        "live": replace(LIVE_TRACKER, workers=1, processes=False),
    }
    recording = recording_frames(scene_dir)
    modes = tracks_and_triggers(recording, {"static": TrackerOptions(mode=static), **compared})
    agreement = {
        "static": tracker_pose_against_crop_pose(recording, TrackerOptions(mode=static)),
        "live": tracker_pose_against_crop_pose(recording, compared["live"]),
    }
    objects = bench_objects(list(range(args.object_frames)))
    load_after = loadavg()

    rows = []
    for name, r in results:
        same = "same ids as sequential" if r["ids"] == base["ids"] else "ids differ from sequential"
        rows.append((f"3 persons/frame: {name}", f"{r['persons_per_s']:.1f} person crops/s",
                     f"{r['frames_per_s']:.1f} frames/s, ×{r['persons_per_s'] / base['persons_per_s']:.2f} "
                     f"vs sequential, {r['calls_per_frame']:.2f} pose calls/frame "
                     f"({r['detections_per_frame']:.2f} with person detection), "
                     f"{r['flowed_per_frame']:.2f} poses/frame by flow, {same}",
                     f">= {TARGET_CROPS_S:g}/s" if "live" in name else ""))  # fmt: skip
    st = modes["static"]
    for key, label in (("video", "video, the model on every frame"), ("live", "the live path's tracker")):
        vi = modes[key]
        same_ids = sum(a == b for a, b in zip(st["ids"], vi["ids"], strict=True))
        exact = len(set(st["triggers"]) & set(vi["triggers"]))
        near = trigger_match(st["triggers"], vi["triggers"])
        rows.append((f"{scene.name} recording ({modes['frames']} frames): tracks, {label} vs static",
                     f"{same_ids}/{modes['frames']} frames same ids",
                     f"ids {sorted({i for f in st['ids'] for i in f})} (static) / "
                     f"{sorted({i for f in vi['ids'] for i in f})} ({key})", "all"))  # fmt: skip
        rows.append((f"{scene.name} recording: `pose` triggers, {label} vs static",
                     f"{len(vi['triggers'])} vs {len(st['triggers'])}",
                     f"{exact} at the same frame, {near} within ±1 frame; static-only frames "
                     f"{[i for i, _ in st['triggers'] if (i, _) not in set(vi['triggers'])]}, {key}-only "
                     f"{[i for i, _ in vi['triggers'] if (i, _) not in set(st['triggers'])]}", ""))  # fmt: skip
    for key, ag in agreement.items():
        rows.append((f"{scene.name} recording: the {key} tracker's pose against the pose model on the crop",
                     f"shoulder width ×{ag['ratio_median']:.2f} (median)",
                     f"p10 ×{ag['ratio_p10']:.2f}, p90 ×{ag['ratio_p90']:.2f} over {ag['views']} views; "
                     f"wrists {ag['wrist_median']:.2f} shoulder widths apart (median), "
                     f"p90 {ag['wrist_p90']:.2f}", ""))  # fmt: skip
    rows.append(("object detection, 640x480 RGB-D", f"{objects['median_ms']:.0f} ms/frame (median)",
                 f"p95 {objects['p95_ms']:.0f} ms, max {objects['max_ms']:.0f} ms, "
                 f"{objects['objects_per_frame']:.1f} objects/frame, {objects['frames']} frames",
                 "<= 200 ms"))  # fmt: skip
    header = "| benchmark | result | details | target |\n| --- | --- | --- | --- |\n"
    table = header + "".join(f"| {a} | {b} | {c} | {d} |\n" for a, b, c, d in rows)
    machine = (
        f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, {os.cpu_count()} cores"
    )
    note = (f"load average {load_before} before, {load_after} after (1, 5, 15 min; "
            f"a shared machine is slower)")  # fmt: skip
    text = (
        "# Perception benchmark\n\n"
        f"`benchmarks/bench_perception.py` on {machine}; scene {scene.name} ({len(jpegs)} composite frames "
        f"of three persons, 960x300 JPEG); {note}.\n\n" + table
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    sys.stdout.write(table)
    sys.stdout.write(f"\n{note}\nwritten to {out}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
