"""What a batch worker does with one cell: the cell's ``carma run``, its failure kept as a result.

Runs in a worker process (a local process or a Ray worker), so everything here is picklable
and nothing is shared with the driver but the budget book (installed once per process).
"""

from __future__ import annotations

import logging
import os
import socket
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from carma.batch.grid import ERROR_FILE, BatchConfig, Cell, started_run
from carma.errors import CarmaError
from carma.files import write_private

logger = logging.getLogger(__name__)

DONE, SKIPPED, FAILED = "done", "skipped", "failed"


@dataclass
class CellResult:
    """How one cell went: ``done``, ``skipped`` (complete already) or ``failed`` (``error``)."""

    cell: Cell
    status: str
    out: Path
    error: str | None = None
    seconds: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)
    worker: str = ""

    def to_json(self) -> dict[str, Any]:
        return {
            "cell": self.cell.name,
            "scene": self.cell.scene.name,
            "configuration": self.cell.configuration.value,
            "reasoner": self.cell.reasoner,
            "repeat": self.cell.repeat,
            "status": self.status,
            "out": str(self.out),
            "error": self.error,
            "seconds": round(self.seconds, 3),
            "counts": self.counts,
            "worker": self.worker,
        }


def run_cell(config: BatchConfig, cell: Cell) -> CellResult:
    """Run one cell; never raises for the cell's own failure (the others must go on)."""
    from carma.pipeline import run_pipeline

    out = Path(config.out) / cell.folder
    worker = f"{socket.gethostname()}:{os.getpid()}"
    start = time.perf_counter()
    try:
        # A folder a crashed or killed cell left is continued from its journal.
        run_config = config.run_config(cell, resume=not config.overwrite and started_run(out))
        result = run_pipeline(run_config)
    except CarmaError as e:
        message = str(e).splitlines()[0] if str(e) else type(e).__name__
        return CellResult(cell, FAILED, out, message, time.perf_counter() - start, worker=worker)
    except Exception as e:  # a bug must not take the other cells down; the traceback is kept
        message = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}".rstrip(": ")
        if out.is_dir():
            write_private(out / ERROR_FILE, traceback.format_exc())
        logger.error("cell %s failed: %s", cell.name, message)
        return CellResult(cell, FAILED, out, message, time.perf_counter() - start, worker=worker)
    (out / ERROR_FILE).unlink(missing_ok=True)
    counts = {k: result.counts[k] for k in ("frames", "prompts", "triplets", "failed")}
    return CellResult(cell, DONE, out, None, time.perf_counter() - start, counts, worker)


def init_worker(book: Any, log_level: int) -> None:
    """Start-up of a local worker process: the batch's budget, the driver's log level."""
    import cv2

    from carma.reasoner.limits import Budget, install_budget

    cv2.setNumThreads(1)  # one cell per core (see carma.batch.engines)
    logging.basicConfig(level=log_level, format="%(processName)s %(name)s: %(message)s")
    logging.getLogger("carma").setLevel(log_level)
    install_budget(Budget(book) if book is not None else None)


__all__ = ["DONE", "FAILED", "SKIPPED", "CellResult", "init_worker", "run_cell"]
