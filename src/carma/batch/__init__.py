"""Many scenes × configurations × reasoners: a grid of ``carma run`` s, on local processes or Ray.

Example::

    from pathlib import Path
    from carma.batch import BatchConfig, grid_report, run_batch
    from carma.config import Configuration

    config = BatchConfig(
        scenes=(Path("scene_009_PsortO"),),
        configurations=tuple(Configuration),
        reasoners=("replay", "local"),
        out=Path("out/grid"),
        engine="ray",                       # or "local" (processes, the default)
    )
    result = run_batch(config)              # OUT/<scene>/<config>/<reasoner>[-k]/, as carma run writes
    print([(c.cell.name, c.status) for c in result.cells])
    at5, at1 = grid_report(result)          # the grid beside the scenes' published runs

Cells already complete are skipped (``overwrite`` re-runs them), a crashed cell is resumed
from its journal, and a failed cell is reported without stopping the others. The budget of
each VLM endpoint (``limits``: requests per minute, requests in flight; a 429's Retry-After
pauses everyone) is shared by every worker of the batch.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from carma.batch.grid import BatchConfig, Cell, finished_run, validate
from carma.batch.worker import DONE, FAILED, SKIPPED, CellResult
from carma.errors import CarmaError
from carma.files import write_private
from carma.reasoner.limits import Limits
from carma.runfolder import read_run_record

#: The batch's own record, beside the cells.
BATCH_FILE = "batch.json"


@dataclass
class BatchResult:
    """Every cell's result in grid order, the endpoints' budget use, the wall time."""

    config: BatchConfig
    cells: list[CellResult]
    seconds: float = 0.0
    budget: dict[str, Any] = field(default_factory=dict)

    def count(self, status: str) -> int:
        return sum(1 for c in self.cells if c.status == status)

    @property
    def failed(self) -> list[CellResult]:
        return [c for c in self.cells if c.status == FAILED]

    def to_json(self) -> dict[str, Any]:
        return {
            "engine": self.config.engine,
            "seconds": round(self.seconds, 3),
            "done": self.count(DONE),
            "skipped": self.count(SKIPPED),
            "failed": self.count(FAILED),
            "budget": self.budget,
            "cells": [c.to_json() for c in self.cells],
        }


def _skipped(config: BatchConfig, cell: Cell) -> CellResult:
    out = Path(config.out) / cell.folder
    try:
        record = read_run_record(out)
    except CarmaError:
        record = None
    counts = record.counts if record is not None else {}
    keep = {k: counts[k] for k in ("frames", "prompts", "triplets", "failed") if k in counts}
    return CellResult(cell, SKIPPED, out, counts=keep)


def run_batch(
    config: BatchConfig,
    on_result: Callable[[CellResult], None] | None = None,
    on_plan: Callable[[list[Cell], list[Cell]], None] | None = None,
) -> BatchResult:
    """Run the grid; see the module docstring.

    ``on_plan(cells, to_run)`` is called once the complete cells are known, ``on_result``
    with each cell's result as it arrives (skipped cells first).

    Raises:
        ConfigError: a bad scene, configuration, reasoner, option, or an unreachable cluster.
    """
    from carma.batch.engines import get_engine, import_ray

    cells = validate(config)
    if config.engine == "ray":
        import_ray()  # a missing extra is bad input, said before anything runs
    Path(config.out).mkdir(parents=True, exist_ok=True)
    todo = [c for c in cells if config.overwrite or not finished_run(Path(config.out) / c.folder, c)]
    if on_plan is not None:
        on_plan(cells, todo)
    start = time.perf_counter()
    results: dict[Cell, CellResult] = {}

    def record(result: CellResult) -> None:
        results[result.cell] = result
        if on_result is not None:
            on_result(result)

    for cell in cells:
        if cell not in todo:
            record(_skipped(config, cell))
    engine = get_engine(config)
    engine.run(config, todo, record)
    batch = BatchResult(config, [results[c] for c in cells], time.perf_counter() - start, engine.budget_stats)
    write_private(Path(config.out) / BATCH_FILE, json.dumps(batch.to_json(), indent=2))
    return batch


def grid_refs(result: BatchResult) -> list[Any]:
    """The report rows of the grid's complete cells (``<configuration>/<reasoner>``)."""
    from carma.evaluation.report import RunFolderRef, folder_timing

    refs = []
    for c in result.cells:
        if c.status in (DONE, SKIPPED):
            seconds, images = folder_timing(c.out, c.cell.family)
            refs.append(RunFolderRef(c.cell.family, c.cell.scene.name, c.out, seconds, images))
    return refs


def report_scenes(result: BatchResult) -> list[Any]:
    """The grid's scenes that have a timeline to score against (dataset scenes)."""
    from carma.datasets import CarmaScene

    return [
        CarmaScene.open(s, need_frames=False) for s in result.config.scenes if (Path(s) / "ground_truth.json").exists()
    ]


def grid_report(result: BatchResult, tolerances: Sequence[float] = (5.0, 1.0)) -> list[Any]:
    """``carma report`` of the grid: its cells beside the scenes' published runs, one
    :class:`~carma.evaluation.report.DatasetReport` per tolerance (empty without ground truth)."""
    from carma.evaluation.report import score_dataset

    scenes = report_scenes(result)
    if not scenes:
        return []
    return score_dataset(scenes, tolerances, grid_refs(result))


__all__ = [
    "BATCH_FILE",
    "DONE",
    "FAILED",
    "SKIPPED",
    "BatchConfig",
    "BatchResult",
    "Cell",
    "CellResult",
    "Limits",
    "grid_refs",
    "grid_report",
    "report_scenes",
    "run_batch",
]
