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

from carma.cli.common import console, print_tables
from carma.errors import CarmaError, UnknownInstanceError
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
    from carma.evaluation.tables import Table

    rows = []
    for tt in triplets:
        tr = tt.triplet
        on = f"{tr.relation} {tr.on}" if tr.on else ""
        robot = "yes" if tr.robot_interaction else ""
        rows.append(
            [_when(tt.t), tt.actor, tr.action, tr.object, on, tr.receiver, robot, str(tt.meta.get("run_id", ""))]
        )
    header = ["t (UTC)", "actor", "action", "object", "on/in", "receiver", "robot", "run"]
    return Table(title, header, rows)


def unique_id(given: str, known: list[str], what: str) -> str:
    """``given`` itself, or the one ``known`` id it is a prefix of (as git takes a commit's
    first characters); a prefix of several is a one-line error naming them. An id matching
    none is returned as is, for the store to say it does not hold it."""
    if given in known:
        return given
    matches = sorted(k for k in known if k.startswith(given))
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        shown = ", ".join(matches[:8]) + (f" and {len(matches) - 8} more" if len(matches) > 8 else "")
        raise UnknownInstanceError(f"{what} {given!r} is ambiguous: {shown} begin with it (give more of the id)")
    return given


def _run_id(store: Any, given: str | None) -> str | None:
    if given is None:
        return None
    run_id = unique_id(given, [r.id for r in store.runs()], "run")
    store.get_run(run_id)
    return run_id


def _instance_id(store: Any, given: str) -> str:
    return unique_id(given, [i.id for i in store.instances()], "instance")


def cmd_show(args: argparse.Namespace) -> int:
    with open_memory(args.url, create=False) as store:
        run_id = _run_id(store, args.run)
        instances = store.instances()
        triplets = store.triplets(run_id=run_id)
        # An object's "last seen" is what `carma memory state` says: its latest observation or
        # the latest triplet about it, whichever is later.
        last_seen = {
            i.id: store.object_state(i.id, run_id=run_id).last_seen if i.kind == "object" else i.last_seen
            for i in instances
        }
    if args.json:
        _print_json({"instances": [i.to_json() for i in instances], "triplets": [triplet_to_json(t) for t in triplets]})
        return 0
    from carma.evaluation.tables import Table

    rows = [[i.id, i.kind, i.label, _when(i.first_seen), _when(last_seen[i.id])] for i in instances]
    header = ["id", "kind", "label", "first seen (UTC)", "last seen (UTC)"]
    title = f"{len(triplets)} triplets" + (f" of run {run_id}" if run_id else "")
    print_tables([Table(f"{len(instances)} instances", header, rows), _triplet_table(title, triplets)])
    return 0


def cmd_state(args: argparse.Namespace) -> int:
    with open_memory(args.url, create=False) as store:
        run_id = _run_id(store, args.run)
        state = store.object_state(_instance_id(store, args.object_id), run_id=run_id)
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
        run_id = _run_id(store, args.run)
        instance_id = _instance_id(store, args.instance_id)
        triplets = store.history(instance_id, run_id=run_id)
    if args.json:
        _print_json({"instance_id": instance_id, "triplets": [triplet_to_json(t) for t in triplets]})
        return 0
    print_tables([_triplet_table(f"history of {instance_id} ({len(triplets)} triplets)", triplets)])
    return 0


def cmd_runs(args: argparse.Namespace) -> int:
    with open_memory(args.url, create=False) as store:
        runs = store.runs()
        counts = {r.id: store.count_triplets(r.id) for r in runs}
    if args.json:
        _print_json({"runs": [{**r.to_json(), "stored_triplets": counts.get(r.id)} for r in runs]})
        return 0
    from carma.evaluation.tables import Table

    header = ["id", "configuration", "backend", "started (UTC)", "finished (UTC)", "triplets"]
    rows = [[r.id, r.configuration, r.backend, _when(r.started), _when(r.finished), counts.get(r.id)] for r in runs]
    print_tables([Table(f"{len(runs)} runs", header, rows)])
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
        run_id = _run_id(store, args.run_id) or args.run_id
        data = store.export_run(run_id)
    text = json.dumps(data, indent=2) + "\n"
    if args.output is None:
        sys.stdout.write(text)
        return 0
    try:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        write_private(args.output, text)  # a run's triplets and who did what: 0600
    except OSError as e:
        raise CarmaError(f"{args.output}: cannot write ({e.strerror or e})") from e
    console().print(f"run {run_id}: {len(data['triplets'])} triplets written to {args.output}")
    return 0
