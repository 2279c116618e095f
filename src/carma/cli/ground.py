"""``carma ground``: Memory's world-state grounding applied to an existing run folder.

Example::

    carma ground scene_021_sf2P/runs/trigger-label-gpt-4o-0 --scene scene_021_sf2P --out out/grounded
    carma eval events scene_021_sf2P --pred out/grounded
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from carma.cli.common import console


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "ground",
        help="check a run's answers against the world state: a run folder's layout, events + answer stream",
        description="Fold a run folder's answers (a carma run's journal, else its triplet files) into the "
        "scene's world state (who holds what, what stands on what) and write what a new run writes: the "
        "events as triplet files and triplets.jsonl, the answer stream in answers/, and grounding.jsonl: "
        "every answer rejected, repaired or corrected, and why.",
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a folder of <ts>_id_<person>.json answers")
    p.add_argument("--scene", required=True, metavar="SCENE_DIR", help="its scene (folder or name under the data root)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="where the grounded run goes")
    p.add_argument("--overwrite", action="store_true", help="replace the triplet files already in --out")
    p.add_argument("--data", type=Path, help="data root (default: $CARMA_DATA)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=cmd_ground)


def cmd_ground(args: argparse.Namespace) -> int:
    import json
    import sys

    from carma.datasets import CarmaScene, resolve_scene
    from carma.errors import DatasetError
    from carma.memory.grounding import ground_run_folder

    if not args.run_dir.is_dir():
        raise DatasetError(f"{args.run_dir}: no such run folder")
    scene = CarmaScene.open(resolve_scene(args.scene, args.data), need_frames=False)
    result = ground_run_folder(args.run_dir, scene, args.out, overwrite=args.overwrite)
    counts: dict[str, int] = {}
    for d in result.decisions:
        counts[d.decision] = counts.get(d.decision, 0) + 1
    summary = {"answers": len(result.decisions), **counts, "events": len(result.events), "out": str(args.out)}
    if args.json:
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
        return 0
    out = console()
    out.print(
        f"{summary['answers']} answers: {counts.get('accepted', 0)} accepted, {counts.get('repaired', 0)} repaired, "
        f"{counts.get('corrected', 0)} corrected, {counts.get('rejected', 0)} rejected → {summary['events']} events "
        f"in {args.out}, the answer stream in {args.out / 'answers'} (reasons: grounding.jsonl)"
    )
    return 0
