"""``carma view``: a run as a self-contained HTML report (and a timeline picture, a video,
a rerun recording).

Example::

    carma view out/demo                                  # writes out/demo/report.html
    carma view out/demo --png timeline.png --video demo.mp4 --rerun demo.rrd
"""

from __future__ import annotations

import argparse
import importlib
import time
from functools import partial
from pathlib import Path
from typing import Any

from carma.cli.common import console, progress


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "view",
        help="see a run: OUT/report.html (timeline, prompts, Memory), optionally a video, a rerun recording, a PNG",
        description="Write OUT/report.html, one self-contained page about the run in OUT.",
    )
    p.add_argument("out", type=Path, metavar="OUT", help="the --out folder of a carma run")
    p.add_argument("--scene", metavar="SCENE_DIR", help="the scene (default: the one run.json names)")
    p.add_argument("--data", type=Path, help="data root (default: $CARMA_DATA)")
    p.add_argument("--html", type=Path, metavar="FILE", help="write the report here (default: OUT/report.html)")
    p.add_argument("--video", type=Path, metavar="FILE", help="also an annotated video (.mp4, .avi)")
    p.add_argument("--rerun", type=Path, metavar="FILE", help="also a rerun recording (.rrd; extra carma-hri[rerun])")
    p.add_argument("--png", type=Path, metavar="FILE", help="also the timeline against ground truth as a PNG")
    p.add_argument(
        "--input",
        type=Path,
        metavar="PATH",
        help="where the run's video, image folder or bag is now, if it moved (default: the one run.json names)",
    )
    p.add_argument(
        "--memory",
        metavar="URL",
        help="the run's Memory (default: OUT/memory.db; the URL run.json names is never opened)",
    )
    p.set_defaults(func=cmd_view)


def cmd_view(args: argparse.Namespace) -> int:
    from carma.view import load_run, write_report

    out = console()
    started = time.perf_counter()
    view = load_run(args.out, args.scene, args.data, memory=args.memory)
    for problem in view.problems:
        out.print(f"note: {problem}")
    report = write_report(view, args.html or args.out / "report.html")
    written = [(report, time.perf_counter() - started)]
    if args.png:
        from carma.view.timeline import timeline_png

        t = time.perf_counter()
        written.append((timeline_png(view, args.png), time.perf_counter() - t))
    if args.video or args.rerun:
        from carma.view.inputs import run_input, with_input_frames

        named = run_input(view)
        if args.input is not None and named is not None and Path(named).resolve() != args.input.resolve():
            out.print(f"note: reading the run's input from {args.input} (run.json names {named})")
        view = with_input_frames(view, args.input)  # a run on a video: its frames, read again
    for wanted, module, function in (
        (args.video, "carma.view.video", "write_video"),
        (args.rerun, "carma.view.recording", "write_rerun"),
    ):
        if not wanted:
            continue
        write = getattr(importlib.import_module(module), function)
        t = time.perf_counter()
        with progress(transient=True) as bar:
            task = bar.add_task(f"{wanted.name}", total=None, status="")
            path = write(view, wanted, progress=partial(_advance, bar, task))
        written.append((path, time.perf_counter() - t))
    if view.events is not None:
        c = view.events.counts
        out.print(
            f"{view.name}: {len(view.prompts)} prompts, {len(view.triplets)} triplets; events vs ground truth "
            f"(±{view.events.tolerance:g} s): F1 {c.f1:.3f} (tp {c.tp}, fp {c.fp}, fn {c.fn})"
        )
    else:
        out.print(f"{view.name}: {len(view.prompts)} prompts, {len(view.triplets)} triplets; not scored")
    for path, seconds in written:
        out.print(f"wrote {path} ({_size(path)}, {seconds:.2f} s)")
    return 0


def _advance(bar: Any, task: Any, done: int, total: int) -> None:
    bar.update(task, completed=done, total=total)


def _size(path: Path) -> str:
    size = path.stat().st_size if path.is_file() else sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return f"{size / 2**20:.1f} MiB" if size >= 2**20 else f"{size / 2**10:.0f} KiB"
