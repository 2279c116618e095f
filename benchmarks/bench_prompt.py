"""Benchmark the pipeline's own overhead (everything but the VLM).

    python benchmarks/bench_prompt.py [--scene DIR] [--repeat N]

Measures (1) building one Fig. 2 prompt from real scene_009 crops: encoding the new crop,
assembling the prompt, its content key and the OpenAI message payload; (2) a whole replayed
scene through ``carma run`` (config trigger-prev, replay of the published answers), which
is pipeline + Memory + file writing with a reasoner that costs ~nothing. Aims: <= 20 ms per
prompt, the 124-frame scene in < 3 s. Writes benchmarks/results/prompt.md.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from carma.config import Configuration, RunConfig
from carma.datasets import CarmaScene
from carma.pipeline import run_pipeline
from carma.reasoner import ObjectGallery, build_prompt, encode_image


def bench_prompt(scene: CarmaScene, repeat: int) -> list[float]:
    frames = [ref.load() for ref in scene.frames[:8]]
    crops = [f.persons[0].crop for f in frames]
    gallery = ObjectGallery([(o.id, o.image) for o in scene.objects])
    window = [encode_image(c, 256, "image") for c in crops[:3]]
    times = []
    for i in range(repeat):
        start = time.perf_counter()
        new = encode_image(crops[3 + i % 5], 256, "image")
        prompt = build_prompt(
            person_id="p",
            timestamp=float(i),
            configuration=Configuration.TRIGGER_LABEL_PREV,
            gallery=gallery,
            person_images=[*window, new],
            previous=None,
            label="grasp",
        )
        prompt.content_key()
        prompt.openai_messages()
        times.append(time.perf_counter() - start)
    return times


def bench_scene(scene_dir: Path, repeat: int) -> list[float]:
    times = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            cfg = Configuration.TRIGGER_PREV
            config = RunConfig(
                scene=scene_dir,
                configuration=cfg,
                reasoner=f"replay:{scene_dir / 'runs' / cfg.folder}",
                out=Path(tmp) / "o",
            )
            start = time.perf_counter()
            run_pipeline(config)
            times.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = Path(os.environ.get("CARMA_DATA", "../shared/datasets/carma")) / "scene_009_PsortO"
    parser.add_argument("--scene", type=Path, default=default)
    parser.add_argument("--repeat", type=int, default=5, help="whole-scene repetitions (prompt: 40x this)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "prompt.md")
    args = parser.parse_args()
    scene = CarmaScene.open(args.scene)
    prompt = bench_prompt(scene, 40 * args.repeat)
    whole = bench_scene(args.scene, args.repeat)
    table = Table(title="pipeline overhead (no VLM), one process")
    for col in ("measure", "median", "p95 / max", "aim"):
        table.add_column(col)
    p95 = sorted(prompt)[int(0.95 * len(prompt))]
    table.add_row(
        "prompt build (encode + assemble + key + payload)",
        f"{1000 * statistics.median(prompt):.2f} ms",
        f"{1000 * p95:.2f} ms",
        "<= 20 ms",
    )
    table.add_row(
        f"whole scene replayed ({len(scene.frames)} frames, 32 prompts)",
        f"{statistics.median(whole):.2f} s",
        f"{max(whole):.2f} s",
        "< 3 s",
    )
    Console().print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        "| measure | median | p95 / max | aim |\n| --- | --- | --- | --- |\n"
        f"| prompt build | {1000 * statistics.median(prompt):.2f} ms | {1000 * p95:.2f} ms | <= 20 ms |\n"
        f"| whole scene replayed ({len(scene.frames)} frames) | {statistics.median(whole):.2f} s "
        f"| {max(whole):.2f} s | < 3 s |\n",
        encoding="utf-8",
    )


if __name__ == "__main__":
    main()
