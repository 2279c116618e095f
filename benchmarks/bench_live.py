"""Live-loop benchmark: does perception keep the camera's rate while the reasoner answers?

By default, the offline ``local`` reasoner on scene_009's recording (its 148-frame MP4 at
the recording's own rate, ``tests/pipeline/raw_clips.scene_as_video``), in ONE run:

1. blocking ``Pipeline.run`` over the MP4 (``carma run clip.mp4``): each answer holds the
   loop; its event F1 (``--match-actors``) is the reference;
2. ``LivePipeline.step`` fed by a simulated camera at ``--camera-fps`` (15) showing the
   recording in real time (each camera frame the newest recorded image, stamped with the
   recording's clock): the loop takes the newest camera frame each time (a driver with a
   one-frame buffer); reported as frames kept, prompts dropped and late, trigger -> written
   triplet median and p95, and the event F1 of the same scoring.

``--fake-vlm-fps 4,8`` adds the older runs against a fake VLM:

The VLM is the loopback OpenAI-compatible fake (``tests/fakes/openai_server.py``, real HTTP)
answering every prompt after 0.5 s; carma talks to it through its ``openai:`` backend. The
frames are scene_009's real person crops on a 640x480 canvas, tracked with MediaPipe pose
and labelled by the ``pose`` action detector (configuration ``trigger``). Three runs:

1. blocking ``Pipeline.run`` over the frames as a video: each VLM call holds the loop;
2. ``LivePipeline.step`` over the same frames as fast as they can be perceived;
3. ``LivePipeline.step`` fed by a simulated camera at ``--camera-fps``: the loop takes the
   newest frame each time (a driver with a one-frame buffer), so frames it is too slow for
   are lost; reported as frames kept, with the latency from a trigger to its written triplet.

    CARMA_DATA=../shared/datasets/carma .venv/bin/python benchmarks/bench_live.py

Writes ``benchmarks/results/live.md``, with the load average (the machine may be shared).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "TF_NUM_INTEROP_THREADS",
             "TF_NUM_INTRAOP_THREADS"):  # fmt: skip
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import bisect  # noqa: E402
import itertools  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "pipeline"))
from raw_clips import person_frames, scene_as_video  # noqa: E402

from bench_perception import loadavg  # noqa: E402
from carma.config import Configuration, RunConfig  # noqa: E402
from carma.datasets import CarmaScene, resolve_scene  # noqa: E402
from carma.pipeline import Pipeline  # noqa: E402
from carma.pipeline.live import LIVE_TRACKER, LivePipeline  # noqa: E402
from carma.reasoner import get_reasoner  # noqa: E402
from carma.types import Frame  # noqa: E402
from fakes.openai_server import MODEL, FakeOpenAIServer, Reply, Stall  # noqa: E402

ANSWER_S = 0.5

#: What the live loop is asked: no prompt dropped, p95 trigger -> triplet, F1 near the blocking run's.
TARGET_P95_S = 1.5
TARGET_F1_GAP = 0.05


def local_config(scene: Path, objects: Path, out: Path) -> RunConfig:
    return RunConfig(scene=scene, configuration=Configuration.TRIGGER, reasoner="local", out=out, detector="pose",
                     objects=objects)  # fmt: skip


def event_f1(scene_dir: Path, triplets: list[Any]) -> float:
    """Event F1 at 5 s against the scene's annotations, tracked persons matched to annotated ones."""
    from carma.evaluation.actors import match_actors
    from carma.evaluation.events import flatten_timeline, score_events

    gt = flatten_timeline(CarmaScene.open(scene_dir).timeline)
    return float(score_events(gt, match_actors(gt, triplets, 5.0).apply(triplets), 5.0).counts.f1)


def timed_run(pipeline: Pipeline) -> tuple[Any, float]:
    """``pipeline.run()`` and its seconds; the pipeline closed after."""
    try:
        t0 = time.perf_counter()
        result = pipeline.run()
        return result, time.perf_counter() - t0
    finally:
        pipeline.close()


def run_local_blocking(video: Path, objects: Path, out: Path, scene_dir: Path) -> dict[str, Any]:
    result, seconds = timed_run(Pipeline(local_config(video, objects, out)))
    return {"frames": result.frames, "seconds": seconds, "prompts": len(result.prompts),
            "f1": event_f1(scene_dir, result.triplets)}  # fmt: skip


def run_local_camera(
    video: Path,
    objects: Path,
    out: Path,
    scene_dir: Path,
    fps: float,
    pose_workers: int | None = None,
    pose_threads: bool = False,
    model_every: int | None = None,
) -> dict[str, Any]:
    """The recording shown by a camera at ``fps`` in real time; the loop takes the newest frame."""
    from carma.perception.sources import open_source

    with open_source(str(video)) as source:
        recorded = [(f.timestamp, f.image) for f in source]
    times = [t for t, _ in recorded]
    duration = times[-1] - times[0] + float(np.median(np.diff(times)))
    tracker = replace(
        LIVE_TRACKER,
        workers=pose_workers or LIVE_TRACKER.workers,
        processes=not pose_threads,
        model_every=model_every or LIVE_TRACKER.model_every,
    )
    live = LivePipeline(local_config(video, objects, out), max_pending=8, tracker=tracker)  # frames from step()
    try:
        live.start()  # the reasoner's process is up and ready before the camera starts
        t0 = time.perf_counter()
        last, kept = -1, 0
        while (now := time.perf_counter() - t0) < duration:
            k = int(now * fps)
            if k == last:
                time.sleep(max(0.0, (k + 1) / fps - now))
                continue
            last = k
            t = times[0] + k / fps
            image = recorded[bisect.bisect_right(times, t) - 1][1]
            live.step(Frame(timestamp=t, persons=(), index=k, image=image))
            kept += 1
        stepping = time.perf_counter() - t0
        result = live.finish()
        drain = time.perf_counter() - t0 - stepping
    finally:
        live.close()
    offered = int(duration * fps)
    where = "processes" if tracker.processes else "threads"
    pose = f"{tracker.workers} pose graphs in {where}, each person's model on 1 frame in {tracker.model_every}"
    return {"tracker": pose, "offered": offered, "kept": kept, "fps_kept": kept / duration,
            "prompts": len(result.prompts),
            "dropped": result.dropped, "late": result.late, "drain_s": drain, "repeated": live.repeated,
            "f1": event_f1(scene_dir, result.triplets), **live.latency_summary()}  # fmt: skip


def slow_vlm() -> FakeOpenAIServer:
    """Answers after ANSWER_S, cycling through a grasp / place sequence so answers change."""
    server = FakeOpenAIServer()
    answers = itertools.cycle(
        [("grasp", "object_2", ""), ("place_down", "object_2", "object_5"), ("grasp", "object_4", ""),
         ("place_down", "object_4", "object_3")]
    )  # fmt: skip
    lock = threading.Lock()

    def reply(request: Any) -> Any:
        with lock:
            action, obj, on = next(answers)
        body = {"action": action, "object": obj, "on": on, "relation": "on" if on else "", "robot_interaction": False}
        return Stall(ANSWER_S, Reply(json.dumps(body)))

    server.default = reply
    return server


def config(scene: Path, objects: Path, out: Path) -> RunConfig:
    return RunConfig(scene=scene, configuration=Configuration.TRIGGER, reasoner=f"openai:{MODEL}", out=out,
                     detector="pose", write_rule="answer-changes", objects=objects)  # fmt: skip


def run_blocking(video: Path, objects: Path, out: Path, base_url: str) -> dict[str, float]:
    reasoner = get_reasoner(f"openai:{MODEL}", base_url=base_url)
    result, seconds = timed_run(Pipeline(config(video, objects, out), reasoner=reasoner))
    return {"frames": result.frames, "seconds": seconds, "prompts": len(result.prompts)}


def run_unpaced(
    frames: list[np.ndarray], scene: Path, objects: Path, out: Path, base_url: str, start: float
) -> dict[str, Any]:
    reasoner = get_reasoner(f"openai:{MODEL}", base_url=base_url)
    live = LivePipeline(config(scene, objects, out), reasoner=reasoner, max_pending=64)
    try:
        live.start()
        t0 = time.perf_counter()
        for i, image in enumerate(frames):
            live.step(Frame(timestamp=start + i / 4, persons=(), index=i, image=image))
        stepping = time.perf_counter() - t0
        result = live.finish()
        total = time.perf_counter() - t0
    finally:
        live.close()
    return {"frames": result.frames, "seconds": stepping, "drain_s": total - stepping,
            "prompts": len(result.prompts), **live.latency_summary()}  # fmt: skip


def run_camera(
    frames: list[np.ndarray], scene: Path, objects: Path, out: Path, base_url: str, fps: float
) -> dict[str, Any]:
    """A camera delivering ``frames`` at ``fps`` for their length; the loop takes the newest."""
    reasoner = get_reasoner(f"openai:{MODEL}", base_url=base_url)
    live = LivePipeline(config(scene, objects, out), reasoner=reasoner, max_pending=8)
    try:
        live.start()
        live.step(Frame(timestamp=time.time(), persons=(), index=0, image=frames[0]))  # model warm-up
        live.pipeline.detector.reset()
        t0 = time.perf_counter()
        duration = len(frames) / fps
        last = -1
        kept = 0
        while True:
            now = time.perf_counter() - t0
            if now >= duration:
                break
            newest = int(now * fps)
            if newest == last:
                time.sleep(max(0.0, (newest + 1) / fps - now))
                continue
            last = newest
            live.step(Frame(timestamp=time.time(), persons=(), index=newest, image=frames[newest]))
            kept += 1
        result = live.finish()
    finally:
        live.close()
    return {"offered": len(frames), "kept": kept, "fps_kept": kept / duration, "prompts": len(result.prompts),
            "dropped": result.dropped, "late": result.late, **live.latency_summary()}  # fmt: skip


def ms(value: float | None) -> str:
    return "-" if value is None else f"{1000 * value:.0f} ms"


def fake_vlm_rows(scene_dir: Path, objects: Path, rates: list[float], tmp: Path) -> list[tuple[str, str, str]]:
    """The runs against the fake VLM answering in ANSWER_S (``--fake-vlm-fps``)."""
    import cv2

    frames = person_frames(scene_dir, 0, len(CarmaScene.open(scene_dir).frames))  # scene_009's crops on 640x480
    with slow_vlm() as server:
        video = tmp / "crops.mp4"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"mp4v"), 4.0, (640, 480))
        for image in frames:
            writer.write(image)
        writer.release()
        blocking = run_blocking(video, objects, tmp / "blocking", server.base_url)
        unpaced = run_unpaced(frames, video, objects, tmp / "unpaced", server.base_url, time.time())
        cameras = [run_camera(frames, video, objects, tmp / f"camera{r:g}", server.base_url, r) for r in rates]
        assert not server.problems, server.problems
    rows = [
        ("fake VLM: blocking `Pipeline.run` (video)", f"{blocking['frames'] / blocking['seconds']:.1f} frames/s",
         f"{blocking['frames']} frames in {blocking['seconds']:.1f} s, {blocking['prompts']} prompts, "
         "each holding the loop"),
        ("fake VLM: `LivePipeline.step`, frames as fast as perceived",
         f"{unpaced['frames'] / unpaced['seconds']:.1f} frames/s",
         f"{unpaced['frames']} frames in {unpaced['seconds']:.1f} s, {unpaced['prompts']} prompts, answers drained "
         f"{unpaced['drain_s']:.1f} s after the last frame"),
    ]  # fmt: skip
    for rate, camera in zip(rates, cameras, strict=True):
        rows += [
            (f"fake VLM: `LivePipeline.step`, camera at {rate:g} fps", f"{camera['fps_kept']:.1f} frames/s kept",
             f"{camera['kept']}/{camera['offered']} frames kept (all tracked; {camera['repeated']} repeated the image "
         f"before, not shown to the detector again), {camera['prompts']} prompts, "
             f"{camera['dropped']} dropped, {camera['late']} late"),
            (f"fake VLM: trigger → written triplet, camera at {rate:g} fps",
             f"median {ms(camera['triplet_latency_median_s'])}",
             f"p95 {ms(camera['triplet_latency_p95_s'])}, {camera['triplet_latency_n']} triplets "
             f"(VLM answer alone: {1000 * ANSWER_S:.0f} ms)"),
        ]  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="scene_009_PsortO")
    parser.add_argument("--data", type=Path)
    parser.add_argument("--camera-fps", type=float, default=15.0, help="the simulated camera's rate with local (15)")
    parser.add_argument("--pose-workers", type=int, help="the live tracker's pose workers (default: LivePipeline's)")
    parser.add_argument(
        "--pose-threads",
        action="store_true",
        help="the live tracker's pose graphs on threads of the loop's process, not in worker processes",
    )
    parser.add_argument(
        "--model-every",
        type=int,
        help=f"each person's pose model on one frame in N, optical flow between (default {LIVE_TRACKER.model_every})",
    )
    parser.add_argument("--fake-vlm-fps", default="", help="also the fake-VLM runs at these camera rates (4,8)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "live.md"))
    args = parser.parse_args(argv)
    import cv2

    cv2.setNumThreads(1)
    scene_dir = resolve_scene(args.scene, args.data)
    objects = scene_dir / "object_images"
    load_before = loadavg()
    with tempfile.TemporaryDirectory() as tmp:
        video, _ = scene_as_video(scene_dir, Path(tmp) / "clip.mp4")
        blocking = run_local_blocking(video, objects, Path(tmp) / "blocking", scene_dir)
        camera = run_local_camera(
            video,
            objects,
            Path(tmp) / "camera",
            scene_dir,
            args.camera_fps,
            args.pose_workers,
            args.pose_threads,
            args.model_every,
        )
        rates = [float(r) for r in args.fake_vlm_fps.split(",") if r]
        extra = fake_vlm_rows(scene_dir, objects, rates, Path(tmp)) if rates else []
    load_after = loadavg()
    fps = args.camera_fps
    p95 = camera["triplet_latency_p95_s"]
    gap = camera["f1"] - blocking["f1"]
    ok = lambda good: "yes" if good else "NO"  # noqa: E731
    rows = [
        ("`local`, blocking `Pipeline.run` (the MP4)", f"event F1 {blocking['f1']:.3f}",
         f"{blocking['frames']} frames in {blocking['seconds']:.1f} s "
         f"({blocking['frames'] / blocking['seconds']:.1f} frames/s), {blocking['prompts']} prompts"),
        (f"`local`, `LivePipeline.step`, camera at {fps:g} fps", f"{camera['fps_kept']:.1f} frames/s kept",
         f"{camera['kept']}/{camera['offered']} frames kept (all tracked; {camera['repeated']} repeated the image "
         f"before, not shown to the detector again), {camera['prompts']} prompts, "
         f"{camera['dropped']} dropped (no prompt dropped: {ok(camera['dropped'] == 0)}), {camera['late']} late, "
         f"answers drained {camera['drain_s']:.1f} s after the last frame"),
        (f"`local`, trigger → written triplet, camera at {fps:g} fps",
         f"median {ms(camera['triplet_latency_median_s'])}",
         f"p95 {ms(p95)} (p95 <= {1000 * TARGET_P95_S:.0f} ms: {ok(p95 is not None and p95 <= TARGET_P95_S)}), "
         f"{camera['triplet_latency_n']} triplets"),
        (f"`local`, event F1, camera at {fps:g} fps", f"event F1 {camera['f1']:.3f}",
         f"{gap:+.3f} vs blocking (within {TARGET_F1_GAP:g}: {ok(abs(gap) <= TARGET_F1_GAP)})"),
        *extra,
    ]  # fmt: skip
    header = "| run | result | details |\n| --- | --- | --- |\n"
    table = header + "".join(f"| {a} | {b} | {c} |\n" for a, b, c in rows)
    machine = (
        f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, {os.cpu_count()} cores"
    )
    note = f"load average {load_before} before, {load_after} after (1, 5, 15 min; a shared machine is slower)"
    text = (
        "# Live-loop benchmark\n\n"
        f"`benchmarks/bench_live.py` on {machine}; scene {scene_dir.name}'s recording as an MP4 (148 frames, "
        f"its own rate), MediaPipe pose (`static` blocking, `video` live) + tracker + `pose` detector, configuration "
        f"`trigger`, the `local` reasoner (live: in its own process; {camera['tracker']}); {note}.\n\n" + table
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    sys.stdout.write(table)
    sys.stdout.write(f"\n{note}\nwritten to {out}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
