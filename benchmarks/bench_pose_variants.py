"""Benchmark the pose the ``local`` reasoner measures on under scene_009's variants.

    python benchmarks/bench_pose_variants.py [--scene DIR] [--variants all|NAME;NAME] [--jobs N] [--out FILE]

The ``local`` reasoner's hands, scale and "down" come from MediaPipe's pose on each person
crop (:class:`carma.perception.hands.HandDetector`); when a variant of
:data:`carma.testing.variants.VARIANTS` fails, this tells whether the pose failed
(perception) or the rules did. Per variant, over every person crop of the scene: the share
of crops with a pose, of those the share with a pose on the unchanged crop too, and the
shoulder width relative to the crop's diagonal against the unchanged crop's (``size
ratio``: 1 for a change that keeps the person's size in the crop, 0.5 for "2x farther";
far off it, the pose found another, smaller or larger, body). Writes
benchmarks/results/pose_variants.md.
"""

from __future__ import annotations

import argparse
import os
from multiprocessing import Pool
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console

from carma.datasets import CarmaScene
from carma.evaluation.tables import Table
from carma.perception.hands import HandDetector
from carma.testing.variants import VARIANTS

#: A pose whose size ratio is within this factor of the variant's median is the same body.
SAME_BODY = 1.25


def _size(obs, crop: np.ndarray) -> float:
    return float(obs.scale / np.hypot(*crop.shape[:2]))


def measure(scene_dir: Path, variant: str) -> dict[str, float | int | str]:
    """Pose found shares and size ratios of one variant's crops (see the module docstring)."""
    cv2.setNumThreads(1)
    scene = CarmaScene.open(scene_dir)
    change = VARIANTS[variant].for_scene(scene.root).crops
    detector = HandDetector()
    found = both = crops = 0
    ratios: list[float] = []
    try:
        for frame in scene.iter_frames():
            for person in frame.persons:
                crop = person.crop
                moved = change(crop) if change is not None else crop
                crops += 1
                a, b = detector.detect(crop), detector.detect(moved)
                found += b.found
                if a.found and b.found:
                    both += 1
                    ratios.append(_size(b, moved) / _size(a, crop))
    finally:
        detector.close()
    r = np.array(ratios) if ratios else np.array([np.nan])
    median = float(np.median(r))
    same = float(np.mean(np.abs(np.log(r / median)) <= np.log(SAME_BODY))) if ratios else 0.0
    near_one = float(np.mean(np.abs(np.log(r)) <= np.log(SAME_BODY))) if ratios else 0.0
    return {
        "variant": variant,
        "crops": crops,
        "found": found / crops if crops else 0.0,
        "both": both,
        "median": median,
        "p10": float(np.percentile(r, 10)),
        "p90": float(np.percentile(r, 90)),
        "same": same,
        "near_one": near_one,
    }


def _job(args: tuple[Path, str]) -> dict[str, float | int | str]:
    return measure(*args)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    default_scene = Path(os.environ.get("CARMA_DATA", "../shared/datasets/carma")) / "scene_009_PsortO"
    parser.add_argument("--scene", type=Path, default=default_scene)
    parser.add_argument("--variants", default="all", help="all, or names from VARIANTS separated by ';'")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "pose_variants.md")
    args = parser.parse_args(argv)
    variants = list(VARIANTS) if args.variants == "all" else args.variants.split(";")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        parser.error(f"unknown variant(s) {unknown}; known: {list(VARIANTS)}")
    jobs = [(args.scene, v) for v in variants]
    if args.jobs > 1:
        with Pool(args.jobs) as pool:
            results = pool.map(_job, jobs)
    else:
        results = [_job(j) for j in jobs]
    header = [
        "variant",
        "crops",
        "pose found",
        "size ratio median",
        "p10-p90",
        f"within x{SAME_BODY} of median",
        f"within x{SAME_BODY} of 1",
    ]
    rows: list[list[object]] = [
        [
            r["variant"],
            r["crops"],
            f"{r['found']:.2f}",
            f"{r['median']:.2f}",
            f"{r['p10']:.2f}-{r['p90']:.2f}",
            f"{r['same']:.2f}",
            f"{r['near_one']:.2f}",
        ]
        for r in results
    ]
    table = Table(f"The pose on {args.scene.name}'s person crops under variants", header, rows)
    Console(width=200).print(table.rich())
    lines = [
        f"# The pose under variants ({args.scene.name})",
        "",
        "`python benchmarks/bench_pose_variants.py` (see its docstring). `pose found`: share of the variant's person "
        "crops with a pose; `size ratio`: the variant pose's shoulder width over the crop's diagonal, against the "
        "unchanged crop's, over crops with a pose in both (1: the same body at the same size; a variant that moves "
        "the person farther has its own ratio, so read the median's agreement).",
        "",
        table.markdown(),
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
