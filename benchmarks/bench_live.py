"""Live-loop benchmark: does perception keep the camera's rate while a slow VLM answers?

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

Writes ``benchmarks/results/live.md``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "TF_NUM_INTEROP_THREADS",
             "TF_NUM_INTRAOP_THREADS"):  # fmt: skip
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import itertools  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "pipeline"))
from raw_clips import person_frames  # noqa: E402

from carma.config import Configuration, RunConfig  # noqa: E402
from carma.datasets import CarmaScene, resolve_scene  # noqa: E402
from carma.pipeline import Pipeline  # noqa: E402
from carma.pipeline.live import LivePipeline  # noqa: E402
from carma.reasoner import get_reasoner  # noqa: E402
from carma.types import Frame  # noqa: E402
from fakes.openai_server import MODEL, FakeOpenAIServer, Reply, Stall  # noqa: E402

ANSWER_S = 0.5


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
    pipeline = Pipeline(config(video, objects, out), reasoner=reasoner)
    try:
        t0 = time.perf_counter()
        result = pipeline.run()
        seconds = time.perf_counter() - t0
    finally:
        pipeline.close()
    return {"frames": result.frames, "seconds": seconds, "prompts": len(result.prompts)}


def run_unpaced(frames: list[np.ndarray], objects: Path, out: Path, base_url: str, start: float) -> dict[str, Any]:
    reasoner = get_reasoner(f"openai:{MODEL}", base_url=base_url)
    live = LivePipeline(config(Path("camera:0"), objects, out), reasoner=reasoner, max_pending=64)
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


def run_camera(frames: list[np.ndarray], objects: Path, out: Path, base_url: str, fps: float) -> dict[str, Any]:
    """A camera delivering ``frames`` at ``fps`` for their length; the loop takes the newest."""
    reasoner = get_reasoner(f"openai:{MODEL}", base_url=base_url)
    live = LivePipeline(config(Path("camera:0"), objects, out), reasoner=reasoner, max_pending=8)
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="scene_009_PsortO")
    parser.add_argument("--data", type=Path)
    parser.add_argument("--camera-fps", default="4,8", help="simulated camera rates, comma-separated (4,8)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "live.md"))
    args = parser.parse_args(argv)
    import cv2

    cv2.setNumThreads(1)
    scene_dir = resolve_scene(args.scene, args.data)
    objects = scene_dir / "object_images"
    frames = person_frames(scene_dir, 0, len(CarmaScene.open(scene_dir).frames))  # scene_009's crops on 640x480
    with tempfile.TemporaryDirectory() as tmp, slow_vlm() as server:
        video = Path(tmp) / "clip.mp4"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"mp4v"), 4.0, (640, 480))
        for image in frames:
            writer.write(image)
        writer.release()
        blocking = run_blocking(video, objects, Path(tmp) / "blocking", server.base_url)
        unpaced = run_unpaced(frames, objects, Path(tmp) / "unpaced", server.base_url, time.time())
        rates = [float(r) for r in args.camera_fps.split(",")]
        cameras = [run_camera(frames, objects, Path(tmp) / f"camera{r:g}", server.base_url, r) for r in rates]
        assert not server.problems, server.problems

    def ms(value: float | None) -> str:
        return "-" if value is None else f"{1000 * value:.0f} ms"

    rows = [
        ("blocking `Pipeline.run` (video)", f"{blocking['frames'] / blocking['seconds']:.1f} frames/s",
         f"{blocking['frames']} frames in {blocking['seconds']:.1f} s, {blocking['prompts']} prompts, "
         "each holding the loop"),
        ("`LivePipeline.step`, frames as fast as perceived", f"{unpaced['frames'] / unpaced['seconds']:.1f} frames/s",
         f"{unpaced['frames']} frames in {unpaced['seconds']:.1f} s, {unpaced['prompts']} prompts, answers drained "
         f"{unpaced['drain_s']:.1f} s after the last frame"),
    ]  # fmt: skip
    for rate, camera in zip(rates, cameras, strict=True):
        rows += [
            (f"`LivePipeline.step`, camera at {rate:g} fps", f"{camera['fps_kept']:.1f} frames/s kept",
             f"{camera['kept']}/{camera['offered']} frames kept, {camera['prompts']} prompts, "
             f"{camera['dropped']} dropped, {camera['late']} late"),
            (f"trigger → written triplet, camera at {rate:g} fps",
             f"median {ms(camera['triplet_latency_median_s'])}",
             f"p95 {ms(camera['triplet_latency_p95_s'])}, {camera['triplet_latency_n']} triplets "
             f"(VLM answer alone: {1000 * ANSWER_S:.0f} ms)"),
        ]  # fmt: skip
    header = "| run | result | details |\n| --- | --- | --- |\n"
    table = header + "".join(f"| {a} | {b} | {c} |\n" for a, b, c in rows)
    machine = (
        f"{platform.processor() or platform.machine()}, Python {platform.python_version()}, {os.cpu_count()} cores"
    )
    text = (
        "# Live-loop benchmark\n\n"
        f"`benchmarks/bench_live.py` on {machine} (shared); scene {scene_dir.name}, {len(frames)} frames of 640x480, "
        f"MediaPipe pose + tracker + `pose` detector, configuration `trigger`, fake VLM answering in "
        f"{ANSWER_S:g} s over HTTP.\n\n" + table
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    sys.stdout.write(table)
    sys.stdout.write(f"\nwritten to {out}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
