"""``carma batch``: a grid of ``carma run`` s (scenes × configurations × reasoners), then the report.

Example::

    carma batch scene_009_PsortO --config all --reasoner replay local --out out/grid
    carma batch scene_009_PsortO --config 3 --reasoner openai:gpt-4o --repeat 3 --rpm 500 --out out/gpt
    carma batch scene_009_PsortO --config all --reasoner local --engine ray --address 10.0.0.5:6379 --out /shared/grid
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from carma.cli.common import add_run_settings, progress
from carma.config import Configuration
from carma.reasoner.base import REASONERS
from carma.registry import parse_option_pairs
from carma.untrusted import printable


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "batch",
        help="run a grid of scenes × configurations × reasoners (local processes or Ray), then report",
        description="Run every cell of SCENE × --config × --reasoner [× --repeat] as a carma run into "
        "OUT/<scene>/<config>/<reasoner>[-k]/; complete cells are skipped, failed cells reported; then "
        "carma report over the grid beside the scenes' published runs.",
    )
    p.add_argument("scenes", nargs="+", metavar="SCENE", help="scene folders or names under the data root")
    p.add_argument(
        "--config",
        nargs="+",
        required=True,
        metavar="CFG",
        help="configurations: sampling-prev trigger-prev trigger trigger-label-prev (or 1-4), or all",
    )
    p.add_argument(
        "--reasoner",
        nargs="+",
        required=True,
        metavar="SPEC",
        help=f"{' | '.join(REASONERS.usages())}; plain replay: each configuration's published run",
    )
    p.add_argument("--repeat", type=int, default=1, metavar="N", help="run each cell N times (folders <reasoner>-k)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output root of the grid")
    p.add_argument("--engine", default="local", choices=("local", "ray"), help="local processes (default) or Ray")
    p.add_argument("--address", metavar="A", help="a running Ray cluster (HOST:PORT); default: a local Ray")
    p.add_argument("--workers", type=int, metavar="N", help="cells at once (default: the CPUs of this machine)")
    p.add_argument("--rpm", type=float, metavar="N", help="requests per minute per VLM endpoint, for the whole batch")
    p.add_argument(
        "--max-in-flight", type=int, metavar="N", help="concurrent requests per VLM endpoint, for the whole batch"
    )
    p.add_argument("--overwrite", action="store_true", help="re-run complete cells too")
    run = p.add_argument_group("options of every cell's carma run")
    add_run_settings(run)
    p.add_argument("--data", type=Path, help="data root (default: $CARMA_DATA)")
    p.add_argument("--no-report", action="store_true", help="do not print carma report at the end")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--markdown", action="store_true", help="the report as Markdown")
    fmt.add_argument("--json", action="store_true", help="one JSON object: the cells and the report")
    p.set_defaults(func=cmd_batch)


def _configurations(values: list[str]) -> tuple[Configuration, ...]:
    out: list[Configuration] = []
    for value in values:
        for part in value.split(","):
            found = list(Configuration) if part.strip() == "all" else [Configuration.parse(part)]
            out += [c for c in found if c not in out]
    return tuple(out)


def build_config(args: argparse.Namespace) -> Any:
    from carma.batch import BatchConfig
    from carma.cli.run import scene_input
    from carma.reasoner.limits import Limits

    scenes = tuple(Path(str(scene_input(s, args.data))).resolve() for s in args.scenes)
    return BatchConfig(
        scenes=scenes,
        configurations=_configurations(args.config),
        reasoners=tuple(dict.fromkeys(args.reasoner)),
        out=args.out.resolve(),
        repeat=args.repeat,
        engine=args.engine,
        address=args.address,
        workers=args.workers,
        overwrite=args.overwrite,
        limits=Limits(rpm=args.rpm, concurrent=args.max_in_flight),
        run_options={
            "memory": args.memory,
            "detector": args.detector,
            "write_rule": args.write_rule,
            "base_url": args.base_url,
            "timeout_s": args.timeout,
            "options": parse_option_pairs(args.reasoner_option, "--reasoner-option"),
            "concurrency": args.concurrency,
            "image_width": args.image_width,
            "sampling_interval": args.sampling_interval,
        },
    )


def cmd_batch(args: argparse.Namespace) -> int:
    from rich.text import Text

    from carma.batch import FAILED, grid_refs, grid_report, report_scenes, run_batch

    config = build_config(args)
    with progress() as bar:
        task = bar.add_task(f"batch [{config.engine}]", total=None, status="")
        tally = {"done": 0, "skipped": 0, "failed": 0}

        def on_plan(cells: list[Any], todo: list[Any]) -> None:
            bar.update(task, total=len(cells), status=f"{len(cells) - len(todo)} complete already")

        def on_result(result: Any) -> None:
            tally[result.status] += 1
            if result.status == FAILED:
                # The cell's error may quote a server: text, not markup or control.
                bar.console.print(
                    Text.assemble(("failed", "red"), " ", printable(f"{result.cell.name}: {result.error}"))
                )
            bar.update(task, advance=1, status="  ".join(f"{k} {v}" for k, v in tally.items()))

        result = run_batch(config, on_result=on_result, on_plan=on_plan)
    scenes = report_scenes(result) if not args.no_report else []
    if args.json:
        data: dict[str, Any] = {"batch": result.to_json()}
        if scenes:
            data["report"] = grid_report(result, (5.0,))[0].to_json()
        sys.stdout.write(json.dumps(data, indent=2) + "\n")
        return 1 if result.failed else 0
    _print_cells(result, args.markdown)
    if scenes:
        from carma.cli.eval import print_report

        print_report(scenes, grid_refs(result), [5.0, 1.0], fmt="markdown" if args.markdown else "console")
    return 1 if result.failed else 0


def _print_cells(result: Any, markdown: bool) -> None:
    from carma.cli.eval import print_tables
    from carma.evaluation.tables import Table

    rows = [
        [
            c.cell.name,
            c.status,
            c.counts.get("prompts"),
            c.counts.get("triplets"),
            c.counts.get("failed"),
            f"{c.seconds:.1f}" if c.seconds else None,
            c.error or c.worker,
        ]
        for c in result.cells
    ]
    header = ["cell", "status", "prompts", "triplets", "failed", "s", "worker / error"]
    table = Table(f"{len(result.cells)} cells in {result.seconds:.1f} s ({result.config.engine})", header, rows)
    for endpoint, stats in result.budget.items():
        table.notes.append(
            f"VLM endpoint {endpoint}: {stats['granted']} requests, at most {stats['max_in_flight']} in flight, "
            f"{stats['pauses']} pause(s) for 429"
        )
    table.notes.append(
        f"done {result.count('done')}  skipped {result.count('skipped')}  failed {result.count('failed')}  "
        f"results in {result.config.out}"
    )
    if markdown:
        sys.stdout.write(printable(table.markdown()) + "\n\n")
    else:
        print_tables([table])
