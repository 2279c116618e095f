"""Benchmark the offline ``local`` reasoner (and the ``pose`` detector) on scene_009.

    python benchmarks/bench_local.py [--scene DIR] [--variants all|base] [--out FILE]

Runs ``carma run SCENE --config trigger --reasoner local --detector recorded|pose`` through
the library pipeline (Memory in a temporary folder) and scores the written triplets
against ``ground_truth.json``: event F1 (5 s tolerance) for the whole scene and for each
half (split at 1742756716: thresholds were chosen on the first half), sequence accuracy,
and the real-time factor (wall time of the run / the scene's duration; < 1 is faster than
real time). Robustness variants transform every person crop (and, for the mirror, the
reference crops too): horizontal mirror, gamma 0.6 / 1.6, brightness -35 / +35, and a
camera 1/0.7 times farther away (crops scaled 0.7 and padded back to their size with the
edge colours). For the pose detector it also reports trigger recall: the share of
non-idle ground-truth events with a trigger within +-1.0 s, and the trigger count.
Writes benchmarks/results/local.md. Run on one core: ``taskset -c 0 python ...``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
from rich.console import Console
from rich.table import Table

from carma.config import Configuration, RunConfig
from carma.datasets import CarmaScene
from carma.evaluation import flatten_timeline, score_events, sequence_accuracy
from carma.pipeline.variants import VARIANTS, VariantPipeline
from carma.types import TimedTriplet

SPLIT_T = 1742756716.0
def run_variant(scene_dir: Path, detector: str, variant: str) -> tuple[list[TimedTriplet], list[float], float]:
    """One run: written triplets, trigger times (prompt times) and wall seconds."""
    with tempfile.TemporaryDirectory() as tmp:
        config = RunConfig(scene=scene_dir, configuration=Configuration.TRIGGER, reasoner="local",
                           out=Path(tmp) / "run", detector=detector, concurrency=1)
        start = time.perf_counter()
        pipeline = VariantPipeline(config, VARIANTS[variant])
        try:
            result = pipeline.run()
        finally:
            pipeline.close()
        elapsed = time.perf_counter() - start
    return list(result.triplets), [p.t for p in result.prompts], elapsed


def trigger_recall(gt: list[TimedTriplet], triggers: list[float], tolerance: float = 1.0) -> float:
    events = [r for r in gt if not r.triplet.is_idle]
    hit = sum(1 for r in events if any(abs(t - r.t) <= tolerance for t in triggers))
    return hit / len(events) if events else 1.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    default_scene = Path(os.environ.get("CARMA_DATA", "../shared/datasets/carma")) / "scene_009_PsortO"
    parser.add_argument("--scene", type=Path, default=default_scene)
    parser.add_argument("--variants", default="all", help="all, base, or names from VARIANTS separated by ';'")
    parser.add_argument("--detectors", default="recorded,pose")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "local.md")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    scene = CarmaScene.open(args.scene)
    gt = flatten_timeline(scene.timeline)
    duration = scene.duration
    variants = {"all": list(VARIANTS), "base": ["original"]}.get(args.variants) or args.variants.split(";")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        parser.error(f"unknown variant(s) {unknown}; known: {list(VARIANTS)}")
    table = Table(title=f"local reasoner on {scene.name}, config trigger (scene {duration:.1f} s)")
    for col in ("detector", "variant", "F1", "F1 1st half", "F1 2nd half", "P", "R", "seq acc", "written",
                "prompts", "trigger recall +-1s", "wall s", "RTF"):
        table.add_column(col)
    rows: list[list[str]] = []
    for detector in args.detectors.split(","):
        for variant in variants:
            pred, prompts, wall = run_variant(args.scene, detector, variant)
            full = score_events(gt, pred)
            first = score_events([r for r in gt if r.t < SPLIT_T], [r for r in pred if r.t < SPLIT_T])
            second = score_events([r for r in gt if r.t >= SPLIT_T], [r for r in pred if r.t >= SPLIT_T])
            seq = sequence_accuracy(gt, pred)
            recall = f"{trigger_recall(gt, prompts):.2f}" if detector != "recorded" else "-"
            row = [detector, variant, f"{full.counts.f1:.3f}", f"{first.counts.f1:.3f}", f"{second.counts.f1:.3f}",
                   f"{full.counts.precision:.3f}", f"{full.counts.recall:.3f}", f"{seq.accuracy:.3f}", str(len(pred)),
                   str(len(prompts)), recall, f"{wall:.1f}", f"{wall / duration:.2f}"]
            rows.append(row)
            table.add_row(*row)
    Console().print(table)
    header = ("| detector | variant | F1 | F1 1st half | F1 2nd half | P | R | seq acc | written | prompts | "
              "trigger recall ±1 s | wall s | RTF |")
    lines = [
        f"# local reasoner on {scene.name} (config trigger)",
        "",
        f"Scene duration {duration:.1f} s; RTF = wall time of the whole run (pipeline, Memory, detector, "
        "reasoner) / scene duration. Halves split at 1742756716 (parameters chosen on the first).",
        "",
        header,
        "|" + "---|" * (header.count("|") - 1),
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
