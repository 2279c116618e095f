"""``carma run``: the pipeline over a scene, then the triplets and their score."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from carma.cli.common import add_run_settings, console, default_of, progress, reasoner_config
from carma.config import Configuration, MemoryConfig, ReasonerConfig, RunConfig
from carma.datasets import resolve_scene
from carma.perception.sources import described_inputs
from carma.reasoner.base import REASONERS

if TYPE_CHECKING:
    from carma.perception.sources import Input


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="run CARMA over a scene: triplets to --out and Memory",
        description="Run the CARMA pipeline over a scene and write <ts>_id_<person>.json results and run.json.",
    )
    p.add_argument(
        "scene",
        metavar="SCENE_DIR",
        help=f"a dataset scene's name under the data root, or any of: {described_inputs()}",
    )
    p.add_argument("--objects", type=Path, help="reference crops object_x.jpg of the known objects (raw input)")
    p.add_argument(
        "--config",
        default="trigger",
        help="sampling-prev|trigger-prev|trigger|trigger-label-prev (or 1-4); default trigger",
    )
    p.add_argument(
        "--reasoner",
        default=default_of(ReasonerConfig, "spec"),
        metavar="BACKEND",
        help=f"{' | '.join(REASONERS.usages())} (default local)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    add_run_settings(p)
    p.add_argument(
        "--save-prompts",
        action=argparse.BooleanOptionalAction,
        default=default_of(RunConfig, "save_prompts"),
        help="write each prompt as an image mosaic to OUT/prompts/, what carma view shows (default: on, "
        "at most 256 MiB a run)",
    )
    p.add_argument(
        "--start-time",
        metavar="S",
        help="when a video's or image folder's first frame was taken: epoch seconds or ISO 8601 "
        "(default: the video's creation time or file time, the folder's timestamps.txt or first image's file time)",
    )
    p.add_argument(
        "--topic", help="a ROS 2 bag's image topic (sensor_msgs/Image or CompressedImage); needed when it has several"
    )
    p.add_argument(
        "--topic-queue",
        type=int,
        metavar="N",
        help="rosbridge: keep up to N unread messages (default 1: the newest only, as a camera driver does; "
        "more for a recording played through a bridge, where every frame counts)",
    )
    p.add_argument(
        "--topic-idle",
        type=float,
        metavar="S",
        help="rosbridge: end the run once no message came for S seconds (default: never; stop with Ctrl-C)",
    )
    p.add_argument(
        "--publish",
        action="append",
        default=[],
        metavar="URL",
        help="also send each written triplet to rosbridge://HOST:PORT (std_msgs/String JSON on /carma/triplets) "
        "or mcap://FILE (triplets and crops, for Foxglove); may be repeated",
    )
    p.add_argument(
        "--live",
        action="store_true",
        help="the live loop (always for camera:N): reasoner calls in the background while frames keep coming; "
        "a recording is played at its own speed",
    )
    p.add_argument("--max-pending", type=int, default=8, help="live loop: prompts waiting for the reasoner at most (8)")
    p.add_argument(
        "--fps", type=float, help="frame rate of an image folder without timestamps.txt (needed then: none is guessed)"
    )
    p.add_argument("--data", type=Path, help="data root (default: $CARMA_DATA)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", help="continue the run in an existing --out folder")
    mode.add_argument(
        "--overwrite", action="store_true", help="replace the run in an existing --out folder (only carma's files)"
    )
    p.add_argument("--keep-cache", action="store_true", help="with --overwrite: keep the VLM response cache")
    p.add_argument("--no-eval", action="store_true", help="do not score against the scene's ground truth")
    p.add_argument("--json", action="store_true", help="print a JSON summary instead of tables")
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    from carma.pipeline import Pipeline

    scene = scene_input(args.scene, args.data, source_options(args))
    config = RunConfig(
        scene=scene,
        configuration=Configuration.parse(args.config),
        reasoner=reasoner_config(args),
        out=args.out,
        memory=MemoryConfig(args.memory),
        detector=args.detector,
        sampling_interval=args.sampling_interval,
        image_width=args.image_width,
        resume=args.resume,
        overwrite=args.overwrite,
        keep_cache=args.keep_cache,
        concurrency=args.concurrency,
        write_rule=args.write_rule,
        objects=args.objects,
        save_prompts=args.save_prompts,
        source_options=source_options(args),
    )
    from carma.publish import open_publisher

    if args.live or config.input.live:
        return _cmd_live(args, config)
    pipeline = Pipeline(config)
    publishers: list[Any] = []
    try:
        # Refusals first, then every check (reasoner, Memory; the input is opened when the pipeline
        # is built), and only then is anything made in OUT: a start that fails leaves nothing behind.
        pipeline.check_out()
        pipeline.preflight()  # before the progress bar: an unreachable endpoint is one line
        pipeline.open_out()
        publishers = [open_publisher(spec) for spec in args.publish]
        with progress() as bar:
            total = pipeline.frame_total()
            task = bar.add_task(f"{pipeline.scene.name} [{config.configuration.value}]", total=total, status="")
            published = 0

            def on_frame(frame: Any, result: Any) -> None:
                nonlocal published
                for tt in result.triplets[published:]:
                    crop = next((p.crop for p in frame.persons if p.person_id == tt.actor), None)
                    for publisher in publishers:
                        publisher.publish(tt, crop)
                published = len(result.triplets)
                bar.update(task, advance=1, status=f"prompts {len(result.prompts)}  triplets {len(result.triplets)}")

            result = pipeline.run(on_frame=on_frame)
    finally:
        for publisher in publishers:
            publisher.close()
        pipeline.close()
    return _report(args, config, result, publishers)


def _report(args: argparse.Namespace, config: RunConfig, result: Any, publishers: list[Any], live: Any = None) -> int:
    """The run's summary: JSON on stdout with ``--json``, else tables."""
    summary = _summary(config, result, evaluate=not args.no_eval)
    if live is not None:
        summary["live"] = {"prompts_dropped": result.dropped, "prompts_late": result.late, **live.latency_summary()}
    if publishers:
        summary["published"] = {p.spec: p.stats for p in publishers}
    if args.json:
        import json
        import sys

        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
        return 0
    _print(summary, result)
    if live is not None:
        lv = summary["live"]
        console().print(
            f"live: dropped {lv['prompts_dropped']}  late {lv['prompts_late']}  trigger→triplet median "
            f"{lv['triplet_latency_median_s']} s, p95 {lv['triplet_latency_p95_s']} s"
        )
    return 0


def _cmd_live(args: argparse.Namespace, config: RunConfig) -> int:
    """The live loop over a camera (at its rate) or a recording (played at its own clock)."""
    import time

    from carma.cli.interrupt import FrameEdgeInterrupt
    from carma.pipeline.live import LivePipeline
    from carma.publish import open_publisher

    live = LivePipeline(config, max_pending=args.max_pending)
    publishers: list[Any] = []
    camera = live.pipeline.input.live  # frames come at their own rate
    try:
        live.start()
        publishers = [open_publisher(spec) for spec in args.publish]
        source = live.pipeline.input.open()
        with progress() as bar:
            total = None if camera else live.pipeline.frame_total()
            task = bar.add_task(f"{live.pipeline.scene.name} [live]", total=total, status="")
            wall0, first = 0.0, None
            try:
                with FrameEdgeInterrupt() as stop:  # Ctrl-C ends the run at a frame's edge
                    for frame in stop.frames(source):
                        if not camera:  # a recording plays at its own clock, as the camera did
                            now = time.monotonic()
                            if first is None:
                                wall0, first = now, frame.timestamp
                            time.sleep(max(0.0, (frame.timestamp - first) - (now - wall0)))
                        for tt in live.step(frame):
                            for publisher in publishers:
                                publisher.publish(tt, live.crop_of(tt.actor))
                        r = live.result
                        bar.update(task, advance=1, status=f"prompts {len(r.prompts)}  triplets {len(r.triplets)}  "
                                   f"dropped {r.dropped}")  # fmt: skip
            except KeyboardInterrupt:  # stopping a camera: the answers still out are waited for
                pass
            finally:
                source.close()
        before = len(live.result.triplets)
        result = live.finish()
        for tt in result.triplets[before:]:
            for publisher in publishers:
                publisher.publish(tt, live.crop_of(tt.actor))
    finally:
        for publisher in publishers:
            publisher.close()
        live.close()
    return _report(args, config, result, publishers, live)


def source_options(args: argparse.Namespace) -> dict[str, Any]:
    """The frame source's options as the command line gives them (``None``: not given)."""
    return {
        "start_time": args.start_time,
        "fps": args.fps,
        "topic": args.topic,
        "queue": args.topic_queue,
        "idle_s": args.topic_idle,
    }


def scene_input(scene: str, data: str | None, options: dict[str, Any] | None = None) -> Path | Input:
    """The input: what a registered source recognises (a video, a camera, a URL, a bag, a
    folder), else a dataset scene's name under the data root."""
    from carma.perception.sources import recognise, resolve_input

    if recognise(scene) is not None:
        return resolve_input(scene, **(options or {}))
    return resolve_scene(scene, data)


def _summary(config: RunConfig, result: Any, evaluate: bool) -> dict[str, Any]:
    from carma.datasets import CarmaScene
    from carma.evaluation import flatten_timeline, score_events, sequence_accuracy, task_success_rate

    summary: dict[str, Any] = {
        "out": str(config.out),
        "run_id": result.run_id,
        "counts": result.counts,
        "timings": result.timings,
        "triplets": [{"t": t.t, "actor": t.actor, **t.triplet.to_dict()} for t in result.triplets],
    }
    if not evaluate:
        return summary
    if config.input.raw:
        return summary
    scene = CarmaScene.open(config.input.path)
    if (scene.root / "ground_truth.json").exists():
        gt = flatten_timeline(scene.timeline)
        events = score_events(gt, result.triplets)
        summary["events"] = {k: v for k, v in events.to_json().items() if k != "matches"}
        summary["sequence_accuracy"] = sequence_accuracy(gt, result.triplets).accuracy
    gt_dir = scene.root / "ground_truth" / config.configuration.folder
    # TSR scores the answer stream (OUT/answers/), file by file, whatever the events are.
    if gt_dir.is_dir() and any((Path(config.out) / "answers").glob("*_id_*.json")):
        # TSR compares files by name with the published run's per-prompt annotation: it only
        # means something when this run wrote at (mostly) the same frames, as a replay does.
        tsr = task_success_rate(Path(config.out), gt_dir).to_json()
        only_pred, only_gt = tsr.pop("only_in_pred"), tsr.pop("only_in_gt")
        if len(only_pred) <= tsr["files"] / 2 and len(only_gt) <= tsr["files"] / 2:
            summary["tsr"] = tsr
    return summary


def _print(summary: dict[str, Any], result: Any) -> None:
    from rich.table import Table

    out = console()
    table = Table(title=f"triplets ({len(result.triplets)} written, {len(result.prompts)} prompts)")
    for col in ("t", "actor", "action", "object", "on", "robot"):
        table.add_column(col)
    for t in result.triplets:
        table.add_row(
            f"{t.t:.2f}",
            t.actor[:8],
            t.triplet.action,
            t.triplet.object,
            t.triplet.on,
            str(t.triplet.robot_interaction).lower(),
        )
    out.print(table)
    c, tm = summary["counts"], summary["timings"]
    out.print(
        f"frames {c['frames']} (missing {c['missing_frames']})  prompts {c['prompts']}  failed {c['failed']}  "
        f"time {tm['total_s']:.2f} s (reasoner {tm['reasoner_s']:.2f} s)  results in {summary['out']}"
    )
    if "events" in summary:
        e = summary["events"]
        out.print(
            f"events vs ground_truth.json (±5 s): precision {e['precision']:.3f}  recall {e['recall']:.3f}  "
            f"F1 {e['f1']:.3f}  (tp {e['tp']}, fp {e['fp']}, fn {e['fn']});  sequence accuracy "
            f"{summary['sequence_accuracy']:.3f}"
        )
    if "tsr" in summary:
        r = summary["tsr"]
        out.print(f"TSR vs per-prompt ground truth: {r['tsr']:.3f} ({r['matched']}/{r['compared']})")
