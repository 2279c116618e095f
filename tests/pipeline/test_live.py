"""The live loop: frames pushed with step() or an async iterator, reasoner calls in the background."""

from __future__ import annotations

import asyncio
import json
import os
import time
from pathlib import Path
from typing import Any

import pytest

from carma.config import Configuration, RunConfig
from carma.datasets import CarmaScene
from carma.pipeline import run_pipeline
from carma.pipeline.live import LIVE_POSE_WORKERS, LivePipeline
from carma.reasoner import get_reasoner
from fakes.openai_server import MODEL, FakeOpenAIServer, Reply, Stall, valid_answer
from fakes.rosbridge_server import FakeRosbridge


def _config(scene_dir: Path, out: Path, reasoner: str, concurrency: int = 4) -> RunConfig:
    return RunConfig(scene=scene_dir, configuration=Configuration.TRIGGER, reasoner=reasoner, out=out,
                     concurrency=concurrency)  # fmt: skip


def _replay(scene_dir: Path) -> str:
    return f"replay:{scene_dir / 'runs' / 'False-True-False'}"


def test_live_writes_what_the_blocking_run_writes(scene_dir: Path, tmp_path: Path) -> None:
    blocking = run_pipeline(_config(scene_dir, tmp_path / "blocking", _replay(scene_dir)))
    frames = list(CarmaScene.open(scene_dir).iter_frames())
    with LivePipeline(_config(scene_dir, tmp_path / "live", _replay(scene_dir))) as live:
        streamed = [t for frame in frames for t in live.step(frame)]
    result = live.result
    assert [(t.t, t.triplet) for t in result.triplets] == [(t.t, t.triplet) for t in blocking.triplets]
    assert [(t.t, t.triplet) for t in streamed] == [(t.t, t.triplet) for t in result.triplets][: len(streamed)]
    assert [(p.t, p.outcome) for p in result.prompts] == [(p.t, p.outcome) for p in blocking.prompts]
    run = json.loads((tmp_path / "live" / "run.json").read_text())
    assert run["counts"]["prompts_dropped"] == 0
    assert run["live"]["triplet_latency_n"] == sum(p.outcome == "written" for p in result.prompts)
    names = sorted(p.name for p in (tmp_path / "live").glob("*_id_*.json"))
    assert names == sorted(p.name for p in (tmp_path / "blocking").glob("*_id_*.json"))


def _slow_server() -> FakeOpenAIServer:
    server = FakeOpenAIServer()
    server.default = lambda request: Stall(0.5, Reply(valid_answer(request)))  # a VLM taking 0.5 s
    return server


def test_step_never_waits_for_the_reasoner(scene_dir: Path, tmp_path: Path) -> None:
    frames = list(CarmaScene.open(scene_dir).iter_frames())
    triggers = sum(v.trigger for f in frames for v in f.persons)
    with _slow_server() as server:
        reasoner = get_reasoner(f"openai:{MODEL}", base_url=server.base_url)
        live = LivePipeline(_config(scene_dir, tmp_path / "o", f"openai:{MODEL}"), reasoner=reasoner, max_pending=64)
        with live:
            for frame in frames:
                live.step(frame)
            answered_while_stepping = len(live.result.prompts)
        assert not server.problems
    assert answered_while_stepping < triggers  # steps returned with answers still out
    assert len(live.result.prompts) == triggers and live.result.dropped == 0  # finish() took them all in


def test_bounded_queue_drops_and_counts(scene_dir: Path, tmp_path: Path) -> None:
    frames = list(CarmaScene.open(scene_dir).iter_frames())
    triggers = sum(v.trigger for f in frames for v in f.persons)
    out = tmp_path / "o"
    with _slow_server() as server:
        reasoner = get_reasoner(f"openai:{MODEL}", base_url=server.base_url)
        with LivePipeline(_config(scene_dir, out, f"openai:{MODEL}", concurrency=1), reasoner=reasoner,
                          max_pending=2) as live:  # fmt: skip
            for frame in frames:
                live.step(frame)
        requests = len(server.requests)
    run = json.loads((out / "run.json").read_text())
    dropped = run["counts"]["prompts_dropped"]
    assert dropped > 0 and len(run["prompts"]) + dropped == triggers
    assert requests == len(run["prompts"])  # a dropped prompt was never sent
    assert run["counts"]["prompts_late"] == live.result.late
    assert len((out / "prompts.jsonl").read_text().splitlines()) == len(run["prompts"])


def test_async_iterator_of_frames(scene_dir: Path, tmp_path: Path) -> None:
    frames = list(CarmaScene.open(scene_dir).iter_frames())

    async def camera():
        for frame in frames:
            await asyncio.sleep(0)
            yield frame

    live = LivePipeline(_config(scene_dir, tmp_path / "o", _replay(scene_dir)))
    try:
        result = asyncio.run(live.run_async(camera()))
    finally:
        live.close()
    blocking = run_pipeline(_config(scene_dir, tmp_path / "b", _replay(scene_dir)))
    assert [(t.t, t.triplet) for t in result.triplets] == [(t.t, t.triplet) for t in blocking.triplets]


def test_cli_live_plays_a_recording_and_publishes(clip: Path, scene_dir: Path, tmp_path: Path, capsys) -> None:
    from carma.cli import cli

    mcap = tmp_path / "live.mcap"
    argv = ["run", str(clip), "--live", "--objects", str(scene_dir / "object_images"), "--out", str(tmp_path / "o"),
            "--publish", f"mcap://{mcap}", "--json"]  # fmt: skip
    assert cli(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["frames"] == 24 and summary["triplets"]
    assert summary["live"]["triplet_latency_n"] > 0 and summary["live"]["prompts_dropped"] == 0
    assert summary["published"][f"mcap://{mcap}"]["triplets"] == len(summary["triplets"])
    run = json.loads((tmp_path / "o" / "run.json").read_text())
    assert run["live"]["triplet_latency_n"] == summary["live"]["triplet_latency_n"]


def _send_person_frames(bridge: Any, topic: str, scene_dir: Path, t0: int = 1742756700) -> int:
    """scene_009's person as camera images on a bridge topic, stamped at 4 Hz from ``t0``; returns the count."""
    import base64

    import cv2
    from raw_clips import person_frames

    images = person_frames(scene_dir)
    for i, image in enumerate(images):
        data = base64.b64encode(cv2.imencode(".jpg", image)[1].tobytes()).decode()
        stamp = {"sec": t0 + i // 4, "nanosec": (i % 4) * 250_000_000}
        bridge.send(topic, {"header": {"stamp": stamp, "frame_id": "cam"}, "format": "jpeg", "data": data})
        time.sleep(0.25)
    return len(images)


def _start_bridge_run(bridge: Any, topic: str, scene_dir: Path, out: Path, *extra: str) -> Any:
    import subprocess

    from raw_clips import run_argv, run_env

    url = f"rosbridge://127.0.0.1:{bridge.port}"
    argv = ["run", url, "--topic", topic, *extra, "--objects", str(scene_dir / "object_images"), "--out", str(out),
            "--publish", url, "--json"]  # fmt: skip
    proc = subprocess.Popen(run_argv(*argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=run_env())
    deadline = time.monotonic() + 120
    while bridge.subscribed(topic) == 0:
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr and proc.stderr.read()
        time.sleep(0.1)
    return proc


def _finished(proc: Any, bridge: Any, timeout: float) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The run's JSON summary and what the bridge received, once the run ended cleanly."""
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err[-2000:]
    assert not bridge.problems, bridge.problems
    return json.loads(out), bridge.published()


TOPIC = "/camera/color/image_raw/compressed"


def test_robot_loop_topic_in_triplets_out_through_rosbridge(scene_dir: Path, tmp_path: Path) -> None:
    """`carma run rosbridge://…  --topic …  --publish rosbridge://…`: a camera topic in, triplets
    out, through one (fake) bridge. A recording played through the bridge: the source keeps a
    backlog (``--topic-queue``), so every frame is perceived however slow the machine, and the
    run ends by itself once the topic is quiet (``--topic-idle``)."""
    with FakeRosbridge() as bridge:
        proc = _start_bridge_run(bridge, TOPIC, scene_dir, tmp_path / "o", "--topic-queue", "64", "--topic-idle", "3")
        try:
            sent = _send_person_frames(bridge, TOPIC, scene_dir)
            summary, received = _finished(proc, bridge, timeout=300)
        finally:
            proc.kill()
    assert summary["counts"]["frames"] == sent == 24 and summary["triplets"]
    assert all(1742756700 <= t["t"] < 1742756706 for t in summary["triplets"])  # the camera's stamps
    assert [(m["t"], m["action"]) for m in received] == [(t["t"], t["action"]) for t in summary["triplets"]]


@pytest.mark.slow  # the default tier has one rosbridge loop
def test_ctrl_c_on_a_topic_run_writes_and_publishes_what_is_still_out(scene_dir: Path, tmp_path: Path) -> None:
    """The operator stops a live topic run (newest-only source): carma waits for the answers
    still out, writes and publishes them, and exits 0. Stopped once a first triplet is
    published, so the verdict does not depend on how many frames the machine kept up with."""
    import signal

    with FakeRosbridge() as bridge:
        proc = _start_bridge_run(bridge, TOPIC, scene_dir, tmp_path / "o")
        try:
            t0, deadline = 1742756700, time.monotonic() + 300
            while not bridge.published():
                assert proc.poll() is None and time.monotonic() < deadline, "no triplet published"
                t0 += _send_person_frames(bridge, TOPIC, scene_dir, t0) // 4 + 10  # the recording again, later
            proc.send_signal(signal.SIGINT)  # the operator stops carma
            summary, received = _finished(proc, bridge, timeout=120)
        finally:
            proc.kill()
    assert summary["counts"]["frames"] >= 1 and summary["triplets"]
    assert [(m["t"], m["action"]) for m in received] == [(t["t"], t["action"]) for t in summary["triplets"]]


@pytest.mark.slow
def test_local_answers_from_its_own_process_in_order_as_in_a_thread(scene_dir: Path, tmp_path: Path) -> None:
    """`local` in the live loop answers in a process of its own, one prompt after the other
    in the order they were made: the same answers as the in-thread reasoner, prompt by prompt."""
    frames = list(CarmaScene.open(scene_dir).iter_frames())[:60]
    runs = {}
    for in_process in (True, False):
        live = LivePipeline(_config(scene_dir, tmp_path / str(in_process), "local"), reasoner_process=in_process)
        with live:
            if in_process:
                assert live._worker is not None and live._worker.pid != os.getpid()
            else:
                assert live._worker is None
            for frame in frames:
                live.step(frame)
                # each answer in before the next frame: the prompts (their history) do not
                # depend on when answers came, so the two runs ask exactly the same
                live._collect(wait=True)
        runs[in_process] = live.result
    process, thread = runs[True], runs[False]
    assert len(process.prompts) >= 5 and process.dropped == 0
    assert [(p.t, p.outcome, p.answer) for p in process.prompts] == [(p.t, p.outcome, p.answer) for p in thread.prompts]
    assert [(t.t, t.triplet) for t in process.triplets] == [(t.t, t.triplet) for t in thread.triplets]


def test_reasoner_process_raises_the_backends_error(tmp_path: Path) -> None:
    from carma.config import ReasonerConfig
    from carma.errors import CarmaError
    from carma.pipeline.live import ReasonerProcess

    with pytest.raises(CarmaError, match="nowhere"):
        ReasonerProcess(ReasonerConfig(spec=f"replay:{tmp_path / 'nowhere'}"))


def test_live_loop_tracks_raw_frames_in_video_mode(clip: Path, scene_dir: Path, tmp_path: Path) -> None:
    from carma.perception.pose import STATIC, VIDEO
    from carma.perception.tracker import TrackerOptions

    config = RunConfig(scene=clip, configuration=Configuration.TRIGGER, reasoner=_replay(scene_dir),
                       out=tmp_path / "o", objects=scene_dir / "object_images")  # fmt: skip
    live = LivePipeline(config)
    # the live path's pose graphs in worker processes, one per person of a table of three
    assert live.tracker_options.mode == VIDEO and live.tracker_options.processes
    assert live.tracker_options.workers == LIVE_POSE_WORKERS >= 3
    assert live.tracker_options.model_every == 2  # the flow carries every second frame's poses
    assert not live.reasoner_process  # replay is no local reasoner
    live.close()
    live = LivePipeline(config, tracker=TrackerOptions(mode=STATIC))
    assert live.tracker_options.mode == STATIC
    live.close()


@pytest.mark.slow
def test_a_repeated_image_is_tracked_but_not_shown_to_the_detector_again(clip: Path, scene_dir: Path, tmp_path: Path):
    """A recording replayed at a camera's rate repeats each image: prompts come only from
    the first copy, as the detector sees the recording's motion, not its copies."""
    from raw_clips import person_frames

    from carma.types import Frame

    images = person_frames(scene_dir)
    with _slow_server() as server:
        reasoner = get_reasoner(f"openai:{MODEL}", base_url=server.base_url)
        config = RunConfig(scene=clip, configuration=Configuration.TRIGGER, reasoner=f"openai:{MODEL}",
                           out=tmp_path / "o", objects=scene_dir / "object_images", detector="pose")  # fmt: skip
        with LivePipeline(config, reasoner=reasoner, max_pending=64) as live:
            for i, image in enumerate(images):
                for copy in range(2):  # each image twice, the copy a camera frame later
                    live.step(Frame(timestamp=1742756700 + i / 4 + copy / 15, persons=(), index=0, image=image.copy()))
    result = live.result
    assert result.frames == 2 * len(images) and live.repeated == len(images)
    assert result.prompts and all(p.frame % 2 == 0 for p in result.prompts)  # only first copies asked about
