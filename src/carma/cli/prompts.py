"""``carma eval prompts``: a backend on the recorded prompts of the paper's runs.

Example::

    carma eval prompts scene_009_PsortO --config 4 --reasoner local
    carma eval prompts scene_009_PsortO --config trigger-prev --reasoner openai:gpt-4o --json

The layout read and the scoring rules: :mod:`carma.evaluation.prompts`.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

from carma.cli.common import add_reasoner_settings, console, progress, reasoner_config
from carma.datasets import resolve_scene
from carma.errors import ConfigError
from carma.reasoner.base import REASONERS


def add_eval_parser(ev_sub: Any) -> None:
    """Register ``prompts`` under ``carma eval`` (called from :mod:`carma.cli.eval`)."""
    p = ev_sub.add_parser(
        "prompts",
        help="ask a reasoner the prompts of a published run (ground_truth/<cfg>/*.jpg) and score it",
        description="Slice each recorded prompt mosaic of SCENE_DIR/ground_truth/<cfg folder>/ into its tiles, ask "
        "BACKEND in time order, and score the answers against the annotation beside each image, side by side "
        "with the published runs.",
    )
    p.add_argument("scene", metavar="SCENE_DIR", help="a dataset scene folder (or a name under the data root)")
    p.add_argument(
        "--config",
        required=True,
        metavar="CFG",
        help="sampling-prev|trigger-prev|trigger|trigger-label-prev, 1-4, or a folder name (True-True-True)",
    )
    p.add_argument(
        "--reasoner",
        default="local",
        metavar="BACKEND",
        help=f"{' | '.join(REASONERS.usages())} (default local)",
    )
    p.add_argument(
        "--match",
        choices=("events", "tsr"),
        default="events",
        help="action equality: events (the authors' event classes: grasp/pick_up/hold all count as hold; "
        "default) or tsr (the paper's TSR: pick_up=grasp, place=place_down, hold apart)",
    )
    add_reasoner_settings(p)
    p.add_argument("--cache", type=Path, metavar="DIR", help="response cache folder for model backends")
    p.add_argument("--image-width", type=int, default=256, help="prompt images are downscaled to this width (256)")
    p.add_argument(
        "--variant",
        metavar="NAME",
        help="change the tiles as another camera or room would show them: a name of "
        "carma.testing.variants.VARIANTS (e.g. 'turned 30', 'jacket like object 1 over a black shirt')",
    )
    p.add_argument("--data", type=Path, help="data root (default: $CARMA_DATA)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_prompts)


def cmd_prompts(args: argparse.Namespace) -> int:
    from carma.evaluation.prompts import PromptRow, score_prompts

    scene = resolve_scene(args.scene, args.data)
    score_fn: Any = score_prompts
    if args.variant is not None:
        from carma.testing.variants import VARIANTS, variant_prompts

        if args.variant not in VARIANTS:
            raise ConfigError(f"unknown variant {args.variant!r}; one of: {', '.join(map(repr, VARIANTS))}")
        score_fn = partial(variant_prompts, variant=VARIANTS[args.variant])
    reasoner = reasoner_config(args)
    if args.cache:  # no --out here, so no default cache folder
        reasoner = replace(reasoner, options={"cache_dir": args.cache, **reasoner.options})
    with progress(transient=True) as bar:
        task = bar.add_task("prompts", total=None, status="")

        def start(total: int) -> None:
            bar.update(task, total=total)

        def advance(row: PromptRow) -> None:
            bar.update(task, advance=1, status=f"{row.t:.2f} {'ok' if row.correct else 'miss'}")

        score = score_fn(
            scene,
            args.config,
            reasoner,
            match=args.match,
            image_width=args.image_width,
            on_prompt=advance,
            on_start=start,
        )
    if args.json:
        sys.stdout.write(json.dumps(score.to_json(), indent=2) + "\n")
        return 0
    _print_table(score)
    return 0


def _print_table(score: Any) -> None:
    from rich.table import Table

    out = console()
    if not out.is_terminal:
        # Piped: a pipe has no width; rich's default 80 columns would squeeze the triplets.
        out.width = 200
    names = list(score.runs)
    # Runs get one-letter columns and a legend: run names are long (up to ~40 characters),
    # and seven of them side by side would be cut on an 80-column terminal or pipe.
    letters = {name: chr(ord("A") + i) if i < 26 else str(i) for i, name in enumerate(names)}
    table = Table(title=f"{score.scene} {score.configuration.folder}: {score.reasoner} on {score.prompts} prompts")
    for col in ("t", "person", "truth", "answer", "ok"):
        # fold, not ellipsis: an id cut to "objec…" would say nothing.
        table.add_column(col, no_wrap=col in ("t", "person", "ok"), overflow="fold")
    for name in names:
        table.add_column(letters[name], no_wrap=True)
    for row in score.rows:
        answer = row.answer.describe() if row.answer is not None else row.outcome
        if row.outcome == "no-change":
            answer += " (unchanged)"
        cells = [
            f"{row.t:.2f}",
            row.person[:8],
            " | ".join(e.describe() for e in row.truth) or "idle",
            answer,
            "✓" if row.correct else "✗",
        ]
        for name in names:
            run = row.runs.get(name)
            cells.append("" if run is None else ("✓" if run.correct else "✗"))
        table.add_row(*cells)
    out.print(table)
    out.print(
        f"{score.reasoner}: {score.correct}/{score.prompts} correct (accuracy {score.accuracy:.3f}; "
        f"action match {score.match}{f'; {score.failed} failed' if score.failed else ''})"
    )
    legend = Table(title="published runs on the same prompts")
    for col in ("", "run", "answered", "correct"):
        legend.add_column(col, no_wrap=True)
    for name in names:
        run = score.runs[name]
        legend.add_row(letters[name], name, str(run.answered), str(run.correct))
    if names:
        out.print(legend)
