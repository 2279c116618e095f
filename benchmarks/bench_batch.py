"""Benchmark concurrent VLM calls within a run, and a grid of runs on Ray vs one after the other.

    python benchmarks/bench_batch.py [--scene DIR] [--delay 0.3] [--skip-grid]

(1) scene_009, configuration 3 (``trigger``, no previous triplet), ``openai:`` against the
loopback OpenAI-compatible fake (tests/fakes/openai_server.py) answering in ``--delay``
seconds: wall time at ``--concurrency`` 1 vs 8 (aim: >= 4x), and configuration 2 at 8
(its prompts wait for the person's previous answer; one person: no overlap to be had).
(2) an 8-cell grid, scene_009 x 4 configurations x {replay, local}: the cells as ``carma
run`` s one after the other in this process, vs ``carma batch --engine ray`` (a local Ray
started for the batch, start-up included) and ``--engine local`` (processes).
Writes benchmarks/results/batch.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console

from carma.batch import BatchConfig, Cell, run_batch
from carma.config import Configuration, ReasonerConfig, RunConfig
from carma.datasets import data_root
from carma.pipeline import run_pipeline

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from fakes.openai_server import MODEL, FakeOpenAIServer


def bench_concurrency(scene: Path, cfg: Configuration, concurrency: int, delay: float) -> tuple[float, int, int]:
    """(wall seconds, prompts, most requests in flight) of one run against the fake."""
    with FakeOpenAIServer(expected_model=MODEL, delay_s=delay) as server, tempfile.TemporaryDirectory() as tmp:
        config = RunConfig(
            scene=scene,
            configuration=cfg,
            reasoner=ReasonerConfig(f"openai:{MODEL}", base_url=server.base_url),
            out=Path(tmp) / "run",
            concurrency=concurrency,
        )
        start = time.perf_counter()
        result = run_pipeline(config)
        return time.perf_counter() - start, len(result.prompts), server.max_in_flight


def _load() -> float:
    return os.getloadavg()[0]


def _files(root: Path, cells: list[Cell]) -> dict[str, dict[str, str]]:
    return {c.name: {p.name: p.read_text() for p in sorted((root / c.folder).glob("*_id_*.json"))} for c in cells}


Row = tuple[str, float, float, float, bool]


def bench_grid(scene: Path, workers: int) -> list[Row]:
    """Per way of running the grid: (how, wall seconds, cells at once = Σ cell time / wall,
    load average over the measurement, same files as one after the other)."""
    cfgs = tuple(Configuration)
    reasoners = ("replay", "local")
    rows: list[Row] = []
    with tempfile.TemporaryDirectory() as tmp:
        grid = BatchConfig(scenes=(scene,), configurations=cfgs, reasoners=reasoners, out=Path(tmp) / "seq")
        cells = grid.cells()
        load, start = _load(), time.perf_counter()
        busy = 0.0
        for cell in cells:  # = carma run … for each cell, one after the other
            t0 = time.perf_counter()
            run_pipeline(grid.run_config(cell))
            busy += time.perf_counter() - t0
        wall = time.perf_counter() - start
        reference = _files(grid.out, cells)
        rows.append(("one after the other (carma run × 8)", wall, busy / wall, (load + _load()) / 2, True))
        # Ray runs its workers at nice 15 (to keep its own daemons responsive); on a machine
        # shared with other jobs that alone slows them, so it is measured both ways.
        for engine, niceness in (("ray", None), ("ray", "0"), ("local", None)):
            if niceness is not None:
                os.environ["RAY_worker_niceness"] = niceness  # noqa: SIM112 - Ray reads this name
            config = BatchConfig(
                scenes=(scene,),
                configurations=cfgs,
                reasoners=reasoners,
                out=Path(tmp) / f"{engine}-{niceness}",
                engine=engine,
                workers=workers,
            )
            load, start = _load(), time.perf_counter()
            result = run_batch(config)
            wall = time.perf_counter() - start
            name = f"carma batch --engine {engine} --workers {workers}"
            if engine == "ray":
                name += " (Ray's worker nice 15)" if niceness is None else f" (RAY_worker_niceness={niceness})"
            at_once = sum(c.seconds for c in result.cells) / wall
            same = _files(config.out, cells) == reference
            rows.append((name, wall, at_once, (load + _load()) / 2, same))
            os.environ.pop("RAY_worker_niceness", None)
            failed = result.failed
            if failed:
                raise SystemExit(f"{engine}: {failed[0].cell.name}: {failed[0].error}")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", type=Path, help="scene folder (default: scene_009_PsortO under the data root)")
    parser.add_argument("--delay", type=float, default=0.3, help="seconds the fake VLM takes per answer")
    parser.add_argument("--workers", type=int, default=2, help="cells at once in the grid")
    parser.add_argument("--skip-grid", action="store_true")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "batch.md")
    args = parser.parse_args()
    scene = args.scene or data_root() / "scene_009_PsortO"
    console = Console()
    lines = [
        f"Machine: {os.cpu_count()} cores (shared with other jobs; load average before the run "
        f"{os.getloadavg()[0]:.1f}), Python {sys.version.split()[0]}.",
        "",
        f"### Concurrent VLM calls within one run (scene_009, fake VLM answering in {args.delay:g} s)",
        "",
        "| configuration | --concurrency | prompts | wall time | most in flight | speed-up |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    base = None
    for cfg, concurrency in ((Configuration.TRIGGER, 1), (Configuration.TRIGGER, 8), (Configuration.TRIGGER_PREV, 8)):
        wall, prompts, in_flight = bench_concurrency(scene, cfg, concurrency, args.delay)
        if cfg is Configuration.TRIGGER and concurrency == 1:
            base = wall
        ratio = f"{base / wall:.1f}×" if base and cfg is Configuration.TRIGGER else "(waits for previous answers)"
        row = f"| {cfg.number} `{cfg.value}` | {concurrency} | {prompts} | {wall:.2f} s | {in_flight} | {ratio} |"
        lines.append(row)
        console.print(row)
    if not args.skip_grid:
        rows = bench_grid(scene, args.workers)
        lines += [
            "",
            "### An 8-cell grid: scene_009 × 4 configurations × {replay, local}",
            "",
            "| how | wall time | speed-up | cells at once (Σ cell time / wall) | load average meanwhile | same files |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        first = rows[0][1]
        for name, wall, at_once, load, same in rows:
            row = f"| {name} | {wall:.1f} s | {first / wall:.2f}× | {at_once:.2f} | {load:.1f} |"
            row += f" {'yes' if same else 'NO'} |"
            lines.append(row)
            console.print(row)
        lines += ["", "The batch's times include starting its workers (and, for Ray, a local Ray)."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    console.print(f"written {args.out}")


if __name__ == "__main__":
    main()
