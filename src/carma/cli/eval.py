"""``carma eval tsr|events|sequence`` and ``carma report``: scoring from the command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from carma.cli.common import console, print_tables, warn
from carma.datasets import CarmaScene, find_scenes, read_result_folder, resolve_scene
from carma.datasets.paths import data_root
from carma.errors import DatasetError
from carma.evaluation.events import flatten_timeline
from carma.untrusted import printable


def add_parser(sub: Any) -> None:
    ev = sub.add_parser("eval", help="score predictions (TSR, events, sequence)")
    ev_sub = ev.add_subparsers(dest="eval_command", metavar="METRIC", required=True, parser_class=type(ev))

    tsr = ev_sub.add_parser("tsr", help="Task Success Rate: predictions folder vs per-prompt ground-truth folder")
    tsr.add_argument("pred_dir", type=Path, metavar="PRED_DIR")
    tsr.add_argument("gt_dir", type=Path, metavar="GT_DIR")
    tsr.add_argument("--json", action="store_true", help="print one JSON object")
    _add_match_actors(tsr)
    tsr.set_defaults(func=cmd_tsr)

    from carma.cli.prompts import add_eval_parser  # ``eval prompts`` lives in its own module

    add_eval_parser(ev_sub)

    for name, func, helptext in (
        ("events", cmd_events, "event precision/recall/F1 against ground_truth.json"),
        ("sequence", cmd_sequence, "sequence accuracy against ground_truth.json"),
    ):
        p = ev_sub.add_parser(name, help=helptext)
        p.add_argument("scenes", nargs="+", metavar="SCENE_DIR", help="scene folders (or names under the data root)")
        which = p.add_mutually_exclusive_group(required=True)
        which.add_argument("--run", metavar="NAME", help="score every SCENE_DIR/runs/NAME* folder")
        which.add_argument("--pred", type=Path, metavar="DIR", help="score one predictions folder")
        p.add_argument("--tolerance", type=float, default=5.0, metavar="S", help="time tolerance in seconds (5)")
        p.add_argument("--data", type=Path, help="data root (default: $CARMA_DATA)")
        p.add_argument(
            "--grounded", action="store_true", help="also score the answers grounded in the world state (carma ground)"
        )
        p.add_argument("--json", action="store_true", help="print one JSON object")
        _add_match_actors(p)
        p.set_defaults(func=func)

    rep = sub.add_parser(
        "report",
        help="the authors' tables: event F1 per task group and run family, TSR, for scenes or a data root",
        description="Score every run folder (published, carma's own under SCENE/runs/, and --pred) against "
        "the timelines: event F1 per task group and over all, per role, seconds per image; TSR where a "
        "scene has the per-prompt ground truth.",
    )
    rep.add_argument(
        "targets",
        nargs="*",
        metavar="DATA_ROOT|SCENE_DIR",
        help="scene folders, data roots, or scene names (default: the data root)",
    )
    rep.add_argument("--data", type=Path, help="data root (default: $CARMA_DATA)")
    rep.add_argument(
        "--tolerance",
        type=float,
        action="append",
        metavar="S",
        help="time tolerance in seconds, repeatable (default: 5 and 1)",
    )
    rep.add_argument(
        "--pred",
        action="append",
        default=[],
        metavar="NAME=DIR",
        help="also score your own run: DIR holds one scene's results (carma run --out) or a sub-folder per scene",
    )
    fmt = rep.add_mutually_exclusive_group()
    fmt.add_argument("--markdown", action="store_true", help="Markdown instead of a console table")
    fmt.add_argument("--latex", action="store_true", help="LaTeX tables")
    fmt.add_argument("--json", action="store_true", help="JSON")
    rep.add_argument(
        "--grounded", action="store_true", help="also score each run grounded in Memory's world state (carma ground)"
    )
    _add_match_actors(rep, "--pred folders' ")
    rep.set_defaults(func=cmd_report)

    # `carma ground` lives in its own module; registered here with the other scoring commands.
    from carma.cli.ground import add_parser as add_ground

    add_ground(sub)


def _add_match_actors(p: Any, whose: str = "") -> None:
    p.add_argument(
        "--match-actors",
        action="store_true",
        help=f"map the {whose}tracked persons (person_1…) one-to-one to the annotated ones, by the assignment "
        "that matches the most events; the mapping is printed and in the JSON",
    )


def _actors(args: argparse.Namespace, gt: list[Any], pred: list[Any], where: str) -> tuple[list[Any], Any]:
    """``pred`` with its actors mapped (``--match-actors``) and the mapping; without the flag,
    ``pred`` as is, and one warning line when none of its actors is an annotated one."""
    from carma.evaluation.actors import foreign_actors_note, match_actors

    if not args.match_actors:
        note = foreign_actors_note(gt, pred, where)
        if note:
            warn(note)
        return pred, None
    mapping = match_actors(gt, pred, args.tolerance)
    return mapping.apply(pred), mapping


def _print_mappings(mappings: list[tuple[str, Any]]) -> None:
    out = console()
    for where, mapping in mappings:
        out.print(f"{where}: {mapping.describe()}")


def _mappings_json(mappings: list[tuple[str, Any]]) -> list[dict[str, Any]]:
    return [{"folder": where, **mapping.to_json()} for where, mapping in mappings]


def _print_json(data: Any) -> None:
    sys.stdout.write(json.dumps(data, indent=2) + "\n")


def cmd_tsr(args: argparse.Namespace) -> int:
    from carma.evaluation import task_success_rate
    from carma.evaluation.actors import match_tsr_actors, tsr_actors_note
    from carma.evaluation.tsr import answer_stream

    mapping = match_tsr_actors(args.pred_dir, args.gt_dir) if args.match_actors else None
    result = task_success_rate(args.pred_dir, args.gt_dir, mapping.mapping if mapping else None)
    scored = answer_stream(args.pred_dir)
    note = None if mapping else tsr_actors_note(args.pred_dir, args.gt_dir)
    if note:
        warn(note)
    if args.json:
        data = {**result.to_json(), "scored": str(scored)}
        if mapping is not None:
            data["actor_mapping"] = _mappings_json([(str(args.pred_dir), mapping)])
        _print_json(data)
        return 0
    out = console()
    if mapping is not None:
        _print_mappings([(str(args.pred_dir), mapping)])
    out.print(
        f"TSR {result.tsr:.3f}  ({result.matched}/{result.compared} entries, {result.files} files of {scored})\n"
        f"  action {result.action_accuracy:.3f}  object {result.object_accuracy:.3f}  "
        f"on {result.on_accuracy:.3f}  robot {result.robot_accuracy:.3f}"
    )
    if result.only_in_gt:
        out.print(f"  {len(result.only_in_gt)} ground-truth file(s) without a prediction")
    return 0


def _scenes(args: argparse.Namespace) -> list[CarmaScene]:
    return [CarmaScene.open(resolve_scene(s, args.data), need_frames=False) for s in args.scenes]


def _predictions(args: argparse.Namespace, scene: CarmaScene) -> list[tuple[str, list[Any]]]:
    """The prediction sets to score against ``scene``, as (folder, rows) pairs."""
    if args.pred is not None:
        return [(str(args.pred), read_result_folder(args.pred))]
    runs = scene.runs(args.run)
    if not runs:
        raise DatasetError(f"{scene.root / 'runs'}: no run folder matches {args.run}*")
    return [(str(run.path), run.results) for run in runs]


def cmd_events(args: argparse.Namespace) -> int:
    from carma.evaluation import EventResult, flatten_timeline, score_events
    from carma.memory.grounding import ground_scene

    total = EventResult(tolerance=args.tolerance)
    grounded = EventResult(tolerance=args.tolerance)
    mappings: list[tuple[str, Any]] = []
    for scene in _scenes(args):
        gt = flatten_timeline(scene.timeline)
        for where, pred in _predictions(args, scene):
            pred, mapping = _actors(args, gt, pred, where)
            if mapping is not None:
                mappings.append((where, mapping))
            total.add(score_events(gt, pred, args.tolerance))
            if args.grounded:
                grounded.add(score_events(gt, ground_scene(scene, pred), args.tolerance))
    data = total.to_json()
    if args.grounded:
        data["grounded"] = grounded.to_json()
    if args.match_actors:
        data["actor_mapping"] = _mappings_json(mappings)
    if args.json:
        _print_json(data)
        return 0
    out = console()
    _print_mappings(mappings)
    versions = [("events", data)] + ([("grounded", data["grounded"])] if args.grounded else [])
    for label, d in versions:
        out.print(
            f"{label}: precision {d['precision']:.3f}  recall {d['recall']:.3f}  F1 {d['f1']:.3f}  "
            f"(tp {d['tp']}, fp {d['fp']}, fn {d['fn']}; {total.runs} folder(s), ±{args.tolerance:g} s)"
        )
        out.print("  F1 per role: " + "  ".join(f"{k} {v:.3f}" for k, v in d["per_role"].items()))
    for m in total.matches:
        mark = f"matched at {m.pred.t:.2f} (Δ {m.dt:.2f} s)" if m.pred else "missed"
        out.print(f"  {m.gt.t:.2f} {m.gt.actor[:8]} {m.gt.triplet.describe():<32} {mark}")
    return 0


def cmd_sequence(args: argparse.Namespace) -> int:
    from carma.evaluation import flatten_timeline, sequence_accuracy

    matched = length = 0
    mappings: list[tuple[str, Any]] = []
    for scene in _scenes(args):
        gt = flatten_timeline(scene.timeline)
        for where, pred in _predictions(args, scene):
            pred, mapping = _actors(args, gt, pred, where)
            if mapping is not None:
                mappings.append((where, mapping))
            r = sequence_accuracy(gt, pred)
            matched += r.matched
            length += r.length
    acc = matched / length if length else 1.0
    if args.json:
        data: dict[str, Any] = {"accuracy": acc, "matched": matched, "length": length}
        if args.match_actors:
            data["actor_mapping"] = _mappings_json(mappings)
        _print_json(data)
    else:
        _print_mappings(mappings)
        console().print(f"sequence accuracy {acc:.3f} ({matched}/{length} steps)")
    return 0


def _report_scenes(args: argparse.Namespace) -> list[CarmaScene]:
    paths: list[Path] = []
    for target in args.targets or [None]:
        if target is None:
            root = data_root(args.data)
        else:
            root = Path(target) if Path(target).is_dir() else resolve_scene(target, args.data)
        found = find_scenes(root)
        if not found:
            raise DatasetError(
                f"{root}: no CARMA scene here (a scene folder holds person_actions/ or ground_truth.json)"
            )
        paths += [p for p in found if p not in paths]
    return [CarmaScene.open(p, need_frames=False) for p in paths]


def _pred_args(
    values: list[str], scenes: list[CarmaScene], match: bool = False, tolerance: float = 5.0
) -> tuple[list[Any], list[tuple[str, Any]]]:
    """The ``--pred NAME=DIR`` folders, with ``match`` their actors mapped (and the mappings)."""
    import dataclasses

    from carma.evaluation.actors import foreign_actors_note, match_actors
    from carma.evaluation.report import user_folders

    refs = []
    for value in values:
        name, sep, folder = value.partition("=")
        if not sep or not name or not folder:
            raise DatasetError(f"--pred {value!r}: expected NAME=DIR")
        refs += user_folders(name, Path(folder), scenes)
    by_name = {s.name: s for s in scenes}
    mappings: list[tuple[str, Any]] = []
    out = []
    for ref in refs:
        gt, rows = flatten_timeline(by_name[ref.scene].timeline), read_result_folder(ref.path)
        if match:
            mapping = match_actors(gt, rows, tolerance)
            mappings.append((str(ref.path), mapping))
            ref = dataclasses.replace(ref, actors=tuple(mapping.mapping.items()))
        elif note := foreign_actors_note(gt, rows, str(ref.path)):
            warn(note)
        out.append(ref)
    return out, mappings


def cmd_report(args: argparse.Namespace) -> int:
    scenes = _report_scenes(args)
    tolerances = args.tolerance or [5.0, 1.0]
    extra, mappings = _pred_args(args.pred, scenes, args.match_actors, tolerances[0])
    fmt = "json" if args.json else "latex" if args.latex else "markdown" if args.markdown else "console"
    if fmt == "console":
        _print_mappings(mappings)
    print_report(scenes, extra, tolerances, grounded=args.grounded, fmt=fmt, mappings=_mappings_json(mappings) or None)
    return 0


def print_report(
    scenes: list[CarmaScene],
    extra: list[Any],
    tolerances: list[float],
    *,
    grounded: bool = False,
    fmt: str = "console",
    mappings: list[dict[str, Any]] | None = None,
) -> None:
    """``carma report``'s output for ``scenes`` and the ``extra`` run folders (also ``carma batch``'s end)."""
    from carma.evaluation import roles_table, tsr_results, tsr_table
    from carma.evaluation.report import score_dataset

    tsr = {scene.name: tsr_results(scene) for scene in scenes}
    tsr_scenes = [s for s in scenes if tsr[s.name]]
    variants = None
    if grounded:
        from carma.memory.grounding import ground_scene

        variants = {"grounded": ground_scene}
    reports = score_dataset(scenes, tolerances, extra, variants)
    if fmt == "json":
        first = reports[0].to_json()
        _print_json(
            {
                **first,
                "by_tolerance": {f"{r.tolerance:g}": r.to_json() for r in reports},
                "tsr": {
                    name: {cfg.value: r.to_json() for cfg, r in results.items()}
                    for name, results in tsr.items()
                    if results
                },
                **({"actor_mapping": mappings} if mappings is not None else {}),
            }
        )
        return
    tables = []
    if tsr_scenes:
        tables += [tsr_table(tsr_scenes, tsr), roles_table(tsr_scenes, tsr)]
    for report in reports:
        tables += [report.f1_table(), report.counts_table()]
    if fmt == "latex":
        sys.stdout.write(printable("\n\n".join(t.latex() for t in tables)) + "\n")
    elif fmt == "markdown":
        sys.stdout.write(printable("\n\n".join(t.markdown() for t in tables)) + "\n")
    else:
        print_tables(tables)
