"""``carma memory show|state|history|runs|import|export``: look into a Memory from the shell.

Examples::

    carma memory import sqlite:///out/memory.db scene_009_PsortO --run False-True-False
    carma memory runs sqlite:///out/memory.db
    carma memory show sqlite:///out/memory.db --run scene_009_PsortO/False-True-False --json
    carma memory state sqlite:///out/memory.db object_2
    carma memory history sqlite:///out/memory.db object_4
    carma memory export sqlite:///out/memory.db scene_009_PsortO/False-True-False -o run.json
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from carma.cli.common import console
from carma.errors import CarmaError
from carma.files import write_private
from carma.memory import open_memory, triplet_to_json
from carma.types import TimedTriplet


def add_parser(sub: Any) -> None:
    mem = sub.add_parser("memory", help="inspect, import into and export from a Memory (sqlite/postgresql/mongodb URL)")
    mem_sub = mem.add_subparsers(dest="memory_command", metavar="ACTION", required=True, parser_class=type(mem))

    def url_arg(p: argparse.ArgumentParser) -> None:
        p.add_argument("url", metavar="URL", help="sqlite:///file.db | postgresql://… | mongodb://…")

    show = mem_sub.add_parser("show", help="instances and triplets")
    url_arg(show)
    show.add_argument("--run", metavar="ID", help="only this run's triplets")
    show.add_argument("--json", action="store_true", help="print one JSON object")
    show.set_defaults(func=cmd_show)

    state = mem_sub.add_parser("state", help="who holds an object and what it stands on, now")
    url_arg(state)
    state.add_argument("object_id", metavar="OBJECT")
    state.add_argument("--run", metavar="ID", help="as one run recorded it")
    state.add_argument("--json", action="store_true", help="print one JSON object")
    state.set_defaults(func=cmd_state)

    hist = mem_sub.add_parser("history", help="every triplet naming an instance, in time order")
    url_arg(hist)
    hist.add_argument("instance_id", metavar="ID")
    hist.add_argument("--run", metavar="ID", help="only this run")
    hist.add_argument("--json", action="store_true", help="print one JSON object")
    hist.set_defaults(func=cmd_history)

    runs = mem_sub.add_parser("runs", help="the runs Memory holds")
    url_arg(runs)
    runs.add_argument("--json", action="store_true", help="print one JSON object")
    runs.set_defaults(func=cmd_runs)

    imp = mem_sub.add_parser("import", help="put a dataset scene (and published runs) into Memory")
    url_arg(imp)
    imp.add_argument("scene", metavar="SCENE_DIR", help="a scene folder (or a name under the data root)")
    imp.add_argument("--run", metavar="NAME", action="append", default=[], help="also import runs/NAME (repeatable)")
    imp.add_argument("--data", type=Path, help="data root (default: $CARMA_DATA)")
    imp.set_defaults(func=cmd_import)

    exp = mem_sub.add_parser("export", help="a run as JSON (run, instances, triplets)")
    url_arg(exp)
    exp.add_argument("run_id", metavar="RUN_ID")
    exp.add_argument("-o", "--output", type=Path, metavar="FILE", help="write to FILE instead of stdout")
    exp.set_defaults(func=cmd_export)


def _print_json(data: Any) -> None:
    sys.stdout.write(json.dumps(data, indent=2) + "\n")


def _when(t: float | None) -> str:
    if t is None:
        return "-"
    try:
        return datetime.fromtimestamp(t, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
    except (OverflowError, OSError, ValueError):  # a hostile or corrupt Memory: t = 1e300, nan
        return f"{t!r} (not a date)"


def _triplet_table(title: str, triplets: list[TimedTriplet]) -> Any:
    from rich.table import Table

    table = Table(title=title)
    for col in ("t (UTC)", "actor", "action", "object", "on/in", "receiver", "robot", "run"):
        table.add_column(col)
    for tt in triplets:
        tr = tt.triplet
        on = f"{tr.relation} {tr.on}" if tr.on else ""
        table.add_row(
            _when(tt.t),
            tt.actor,
            tr.action,
            tr.object,
            on,
            tr.receiver,
            "yes" if tr.robot_interaction else "",
            str(tt.meta.get("run_id", "")),
        )
    return table


def cmd_show(args: argparse.Namespace) -> int:
    with open_memory(args.url, create=False) as store:
        if args.run is not None:
            store.get_run(args.run)
        instances = store.instances()
        triplets = store.triplets(run_id=args.run)
    if args.json:
        _print_json({"instances": [i.to_json() for i in instances], "triplets": [triplet_to_json(t) for t in triplets]})
        return 0
    from rich.table import Table

    out = console()
    table = Table(title=f"{len(instances)} instances")
    table.add_column("id", no_wrap=True, min_width=max([len(i.id) for i in instances] + [2]))
    for col in ("kind", "label", "first seen (UTC)", "last seen (UTC)"):
        table.add_column(col)
    for inst in instances:
        table.add_row(inst.id, inst.kind, inst.label, _when(inst.first_seen), _when(inst.last_seen))
    out.print(table)
    out.print(_triplet_table(f"{len(triplets)} triplets" + (f" of run {args.run}" if args.run else ""), triplets))
    return 0


def cmd_state(args: argparse.Namespace) -> int:
    with open_memory(args.url, create=False) as store:
        if args.run is not None:
            store.get_run(args.run)
        state = store.object_state(args.object_id, run_id=args.run)
    if args.json:
        _print_json(state.to_json())
        return 0
    out = console()
    out.print(state.object_id, style="bold")
    out.print(f"  held by   {state.holder or '-'}")
    out.print(f"  on/in     {state.support or '-'}")
    out.print(f"  last seen {_when(state.last_seen)}")
    if state.position is not None:
        out.print("  position  " + ", ".join(f"{v:.3f}" for v in state.position))
    if state.last_triplet is not None:
        tt = state.last_triplet
        out.print(f"  because   {tt.actor}: {tt.triplet.describe()} at {_when(tt.t)}")
    return 0


def cmd_history(args: argparse.Namespace) -> int:
    with open_memory(args.url, create=False) as store:
        if args.run is not None:
            store.get_run(args.run)
        triplets = store.history(args.instance_id, run_id=args.run)
    if args.json:
        _print_json({"instance_id": args.instance_id, "triplets": [triplet_to_json(t) for t in triplets]})
        return 0
    console().print(_triplet_table(f"history of {args.instance_id} ({len(triplets)} triplets)", triplets))
    return 0


def cmd_runs(args: argparse.Namespace) -> int:
    with open_memory(args.url, create=False) as store:
        runs = store.runs()
        counts = {r.id: store.count_triplets(r.id) for r in runs}
    if args.json:
        _print_json({"runs": [{**r.to_json(), "stored_triplets": counts.get(r.id)} for r in runs]})
        return 0
    from rich.table import Table

    table = Table(title=f"{len(runs)} runs")
    table.add_column("id", no_wrap=True, min_width=max([len(r.id) for r in runs] + [2]))
    for col in ("configuration", "backend", "started (UTC)", "finished (UTC)", "triplets"):
        table.add_column(col)
    for r in runs:
        table.add_row(r.id, r.configuration, r.backend, _when(r.started), _when(r.finished), str(counts.get(r.id, "")))
    console().print(table)
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from carma.datasets import CarmaScene, resolve_scene
    from carma.memory.importer import import_run, import_scene

    scene = CarmaScene.open(resolve_scene(args.scene, args.data))
    out = console()
    with open_memory(args.url) as store:
        n = import_scene(store, scene)
        out.print(f"{scene.name}: {n} instances in memory")
        for name in args.run:
            run_id = import_run(store, scene, name)
            out.print(f"run {run_id}: {len(store.triplets(run_id=run_id))} triplets")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    with open_memory(args.url, create=False) as store:
        data = store.export_run(args.run_id)
    text = json.dumps(data, indent=2) + "\n"
    if args.output is None:
        sys.stdout.write(text)
        return 0
    try:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        write_private(args.output, text)  # a run's triplets and who did what: 0600
    except OSError as e:
        raise CarmaError(f"{args.output}: cannot write ({e.strerror or e})") from e
    console().print(f"run {args.run_id}: {len(data['triplets'])} triplets written to {args.output}")
    return 0
