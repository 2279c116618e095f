"""``carma run``: the pipeline over a scene, then the triplets and their score."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from carma.cli.common import console, progress
from carma.config import Configuration, RunConfig
from carma.datasets import resolve_scene


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="run CARMA over a scene: triplets to --out and Memory",
        description="Run the CARMA pipeline over a scene and write <ts>_id_<person>.json results and run.json.",
    )
    p.add_argument(
        "scene",
        metavar="SCENE_DIR",
        help="a dataset scene folder (or name under the data root), or raw input: a video, camera:N, "
        "an image folder, an RGB-D recording",
    )
    p.add_argument("--objects", type=Path, help="reference crops object_x.jpg of the known objects (raw input)")
    p.add_argument(
        "--config",
        default="trigger",
        help="sampling-prev|trigger-prev|trigger|trigger-label-prev (or 1-4); default trigger",
    )
    p.add_argument(
        "--reasoner", default="local", metavar="BACKEND", help="local | openai:MODEL | gemini:MODEL | replay:DIR"
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--memory", metavar="URL", help="sqlite:///file.db | postgresql://… | mongodb://… (default: OUT/memory.db)"
    )
    p.add_argument("--detector", default="recorded", help="action detector: recorded (dataset labels) | pose")
    p.add_argument(
        "--write-rule",
        default="grounded",
        help="what turns answers into events: grounded (Memory's world state decides; default) | "
        "answer-changes (the paper's: an answer that differs from the previous one and is not idle)",
    )
    p.add_argument(
        "--base-url", help="OpenAI-compatible server for openai: backends (vLLM, Ollama, llama.cpp, LM Studio)"
    )
    p.add_argument("--image-width", type=int, default=256, help="prompt images are downscaled to this width (256)")
    p.add_argument("--sampling-interval", type=int, default=4, help="configuration 1 asks every N-th frame (4)")
    p.add_argument(
        "--concurrency",
        type=int,
        default=4,
        help="reasoner calls in flight: persons of one frame, and later prompts where the configuration allows",
    )
    p.add_argument("--timeout", type=float, default=60.0, help="seconds per reasoner request")
    p.add_argument(
        "--save-prompts", action="store_true", help="also write each prompt as an image mosaic to OUT/prompts/"
    )
    p.add_argument("--data", type=Path, help="data root (default: $CARMA_DATA)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", help="continue the run in an existing --out folder")
    mode.add_argument("--overwrite", action="store_true", help="replace the run in an existing --out folder")
    p.add_argument("--no-eval", action="store_true", help="do not score against the scene's ground truth")
    p.add_argument("--json", action="store_true", help="print a JSON summary instead of tables")
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    from carma.pipeline import Pipeline

    scene = _scene_arg(args)
    config = RunConfig(
        scene=scene,
        configuration=Configuration.parse(args.config),
        reasoner=args.reasoner,
        out=args.out,
        memory=args.memory,
        detector=args.detector,
        sampling_interval=args.sampling_interval,
        image_width=args.image_width,
        base_url=args.base_url,
        resume=args.resume,
        overwrite=args.overwrite,
        concurrency=args.concurrency,
        timeout_s=args.timeout,
        write_rule=args.write_rule,
        extra={"save_prompts": args.save_prompts, "objects": str(args.objects) if args.objects else None},
    )
    pipeline = Pipeline(config)
    try:
        with progress() as bar:
            total = len(pipeline.scene.frames) or None
            task = bar.add_task(f"{pipeline.scene.name} [{config.configuration.value}]", total=total, status="")

            def on_frame(frame: Any, result: Any) -> None:
                bar.update(task, advance=1, status=f"prompts {len(result.prompts)}  triplets {len(result.triplets)}")

            result = pipeline.run(on_frame=on_frame)
    finally:
        pipeline.close()
    summary = _summary(config, result, evaluate=not args.no_eval)
    if args.json:
        import json
        import sys

        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
        return 0
    _print(summary, result)
    return 0


def _scene_arg(args: argparse.Namespace) -> Path:
    from carma.perception.sources import VIDEO_SUFFIXES

    text = str(args.scene)
    path = Path(text)
    if (
        text.startswith("camera:")
        or path.suffix.lower() in VIDEO_SUFFIXES
        or (path.is_dir() and not (path / "person_actions").is_dir())
    ):
        if not text.startswith("camera:") and not path.exists():
            from carma.errors import DatasetError

            raise DatasetError(f"{path}: no such file")
        return path
    return resolve_scene(args.scene, args.data)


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
    if not (Path(config.scene) / "person_actions").is_dir():
        return summary
    scene = CarmaScene.open(config.scene)
    if (scene.root / "ground_truth.json").exists():
        gt = flatten_timeline(scene.timeline)
        events = score_events(gt, result.triplets)
        summary["events"] = {k: v for k, v in events.to_json().items() if k != "matches"}
        summary["sequence_accuracy"] = sequence_accuracy(gt, result.triplets).accuracy
    gt_dir = scene.root / "ground_truth" / config.configuration.folder
    # TSR scores the answers themselves, file by file: only the paper's rule writes them as given.
    if gt_dir.is_dir() and result.triplets and config.write_rule == "answer-changes":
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
