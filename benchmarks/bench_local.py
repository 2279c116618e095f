"""Benchmark the offline ``local`` reasoner (and the ``pose`` detector) on scene_009.

    python benchmarks/bench_local.py [--scene DIR] [--variants all|base|NAME;NAME] [--detectors recorded,pose]
                                     [--jobs N] [--out FILE]

Runs ``carma run SCENE --config trigger --reasoner local --detector recorded|pose`` through
the library pipeline (Memory in a temporary folder, the default write rule) and scores the
written triplets against ``ground_truth.json``: event F1 (5 s tolerance), its difference to
the unchanged scene's (the robustness criterion: within 0.1), sequence accuracy, and the
real-time factor (wall time of the run / the scene's duration; < 1 is faster than real
time; only meaningful with ``--jobs 1``). The variants are
:data:`carma.testing.variants.VARIANTS`: the same recording as another camera or room would
give it (resolution, distance, white balance, gamma, brightness, JPEG, noise, blur, mirror),
what changes in the picture (clothing in each object's colour, the crop turned or shifted,
another person's arm composed in, 128 px tiles), and combinations. For the pose detector it
also reports trigger recall: the share of non-idle ground-truth events with a trigger
within +-1.0 s, and the trigger count.
Writes benchmarks/results/local.md. Run on one core per job: ``taskset -c 0 python ...``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from multiprocessing import Pool
from pathlib import Path

import cv2
from rich.console import Console
from rich.table import Table

from carma.config import Configuration, RunConfig
from carma.datasets import CarmaScene
from carma.evaluation import flatten_timeline, score_events, sequence_accuracy
from carma.testing.variants import VARIANTS, variant_pipeline
from carma.types import TimedTriplet


def run_variant(scene_dir: Path, detector: str, variant: str) -> tuple[list[TimedTriplet], list[float], float]:
    """One run: written triplets, trigger times (prompt times) and wall seconds."""
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        config = RunConfig(
            scene=scene_dir,
            configuration=Configuration.TRIGGER,
            reasoner="local",
            out=Path(tmp) / "run",
            detector=detector,
            concurrency=1,
        )
        start = time.perf_counter()
        pipeline = variant_pipeline(config, VARIANTS[variant])
        try:
            result = pipeline.run()
        finally:
            pipeline.close()
        elapsed = time.perf_counter() - start
    return list(result.triplets), [p.t for p in result.prompts], elapsed


def _job(args: tuple[Path, str, str]) -> tuple[str, str, list[TimedTriplet], list[float], float]:
    scene_dir, detector, variant = args
    return (detector, variant, *run_variant(scene_dir, detector, variant))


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
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel (RTF is only meaningful at 1)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "local.md")
    args = parser.parse_args(argv)
    variants = {"all": list(VARIANTS), "base": ["original"]}.get(args.variants) or args.variants.split(";")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        parser.error(f"unknown variant(s) {unknown}; known: {list(VARIANTS)}")
    if "original" not in variants:
        variants.insert(0, "original")
    scene = CarmaScene.open(args.scene)
    gt = flatten_timeline(scene.timeline)
    duration = scene.duration
    jobs = [(args.scene, d, v) for d in args.detectors.split(",") for v in variants]
    if args.jobs > 1:
        with Pool(args.jobs) as pool:
            results = pool.map(_job, jobs)
    else:
        results = [_job(j) for j in jobs]
    base = {d: score_events(gt, p).counts.f1 for d, v, p, _, _ in results if v == "original"}
    table = Table(title=f"local reasoner on {scene.name}, config trigger (scene {duration:.1f} s)")
    cols = (
        "detector",
        "variant",
        "F1",
        "ΔF1",
        "within 0.1",
        "P",
        "R",
        "tp/fp/fn",
        "seq acc",
        "written",
        "prompts",
        "trigger recall ±1 s",
        "wall s",
        "RTF",
    )
    for col in cols:
        table.add_column(col)
    rows: list[list[str]] = []
    for detector, variant, pred, prompts, wall in results:
        c = score_events(gt, pred).counts
        seq = sequence_accuracy(gt, pred)
        delta = c.f1 - base[detector]
        recall = f"{trigger_recall(gt, prompts):.2f}" if detector != "recorded" else "-"
        row = [
            detector,
            variant,
            f"{c.f1:.3f}",
            f"{delta:+.3f}",
            "yes" if delta >= -0.1 - 1e-9 else "**no**",
            f"{c.precision:.3f}",
            f"{c.recall:.3f}",
            f"{c.tp}/{c.fp}/{c.fn}",
            f"{seq.accuracy:.3f}",
            str(len(pred)),
            str(len(prompts)),
            recall,
            f"{wall:.1f}",
            f"{wall / duration:.2f}",
        ]
        rows.append(row)
        table.add_row(*row)
    Console(width=200).print(table)
    header = "| " + " | ".join(cols) + " |"
    lines = [
        f"# local reasoner on {scene.name} (config trigger)",
        "",
        f"Scene duration {duration:.1f} s; `python benchmarks/bench_local.py --jobs {args.jobs}`. ΔF1 is against the "
        "unchanged scene with the same detector; RTF = wall time of the whole run (pipeline, Memory, detector, "
        f"reasoner) / scene duration{' (measured with parallel jobs: inflated)' if args.jobs > 1 else ''}.",
        "",
        header,
        "|" + "---|" * len(cols),
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
