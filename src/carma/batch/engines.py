"""Where a batch's cells run: local processes, or the workers of a Ray cluster.

Both engines run :func:`carma.batch.worker.run_cell` once per cell and hand each result to
``on_result`` as it arrives. The VLM budget (:mod:`carma.reasoner.limits`) lives in one
place per batch: a ``multiprocessing`` manager process (local) or a Ray actor (ray), and
every worker's backends ask it before each request.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import socket
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.managers import BaseManager
from typing import Any

from carma.batch.grid import BatchConfig, Cell
from carma.batch.worker import FAILED, CellResult, init_worker, run_cell
from carma.errors import ConfigError
from carma.reasoner.limits import BudgetBook

logger = logging.getLogger(__name__)

OnResult = Callable[[CellResult], None]


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def _log_level() -> int:
    return logging.getLogger("carma").getEffectiveLevel()


# -- local processes ----------------------------------------------------------------


class _BookManager(BaseManager):
    """Serves one :class:`BudgetBook` to the batch's worker processes."""


_BookManager.register("BudgetBook", BudgetBook)


@contextlib.contextmanager
def served_book(config: BatchConfig) -> Iterator[Any]:
    """A proxy of the batch's budget book in a manager process (``None`` when no cell needs one)."""
    if not config.uses_remote_backend:
        yield None
        return
    # spawn, not fork: the driver may already run threads (progress bar, Ray).
    manager = _BookManager(ctx=multiprocessing.get_context("spawn"))
    manager.start()
    try:
        yield manager.BudgetBook(config.limits)  # type: ignore[attr-defined]
    finally:
        manager.shutdown()


#: Thread pools of the numeric libraries, one thread each in a worker: the batch runs one
#: cell per core, so more threads per cell only fight over the same cores (Ray does the same).
_ONE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Spawned children inherit this environment (set before their numpy is imported)."""
    saved = {name: os.environ.get(name) for name in _ONE_THREAD}
    for name in _ONE_THREAD:
        os.environ.setdefault(name, "1")
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


class LocalEngine:
    """Cells in ``workers`` processes of this machine (spawned: a clean interpreter each)."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or default_workers()
        self.budget_stats: dict[str, Any] = {}

    def run(self, config: BatchConfig, cells: Sequence[Cell], on_result: OnResult) -> list[CellResult]:
        if not cells:
            return []
        results: list[CellResult] = []
        with served_book(config) as book:
            pool = ProcessPoolExecutor(
                max_workers=min(self.workers, len(cells)),
                mp_context=multiprocessing.get_context("spawn"),
                initializer=init_worker,
                initargs=(book, _log_level()),
            )
            try:
                with _single_threaded_children():  # the pool spawns its processes as work is submitted
                    pending: dict[Future[CellResult], Cell] = {pool.submit(run_cell, config, c): c for c in cells}
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in finished:
                        cell = pending.pop(future)
                        result = _outcome(future, cell, config)
                        results.append(result)
                        on_result(result)
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
            if book is not None:
                self.budget_stats = dict(book.stats())
        return results


def _outcome(future: Future[CellResult], cell: Cell, config: BatchConfig) -> CellResult:
    try:
        return future.result()
    except BrokenProcessPool:
        return CellResult(cell, FAILED, config.out / cell.folder, "its worker process died")
    except Exception as e:  # unpicklable result, a worker killed: the cell failed, the others go on
        return CellResult(cell, FAILED, config.out / cell.folder, f"{type(e).__name__}: {e}")


# -- Ray -----------------------------------------------------------------------------


class RayBook:
    """:class:`BudgetBook`'s methods, called on a Ray actor holding it."""

    def __init__(self, actor: Any) -> None:
        self.actor = actor

    def try_acquire(self, endpoint: str) -> tuple[str | None, float]:
        import ray

        lease, wait_s = ray.get(self.actor.try_acquire.remote(endpoint))
        return lease, wait_s

    def release(self, endpoint: str, lease: str) -> None:
        import ray

        ray.get(self.actor.release.remote(endpoint, lease))

    def pause(self, endpoint: str, seconds: float) -> None:
        import ray

        ray.get(self.actor.pause.remote(endpoint, seconds))


def _ray_cell(config: BatchConfig, cell: Cell, book: Any, log_level: int) -> CellResult:
    """A Ray task: one cell, with the batch's budget (installed once per worker process)."""
    init_worker(RayBook(book) if book is not None else None, log_level)
    return run_cell(config, cell)


def import_ray() -> Any:
    try:
        import ray
    except ImportError as e:
        raise ConfigError("--engine ray needs Ray: pip install 'carma-hri[ray]'") from e
    return ray


def check_address(address: str) -> None:
    """Fail at once, in one line, when a ``host:port`` address has nobody listening
    (``ray.init`` would otherwise retry for minutes)."""
    target = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit():
        if address in ("auto", "local"):
            return
        raise ConfigError(f"--address {address!r}: expected HOST:PORT (a Ray cluster's GCS) or ray://HOST:PORT")
    try:
        with socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)), timeout=5):
            pass
    except OSError as e:
        raise ConfigError(f"--address {address}: no Ray cluster reachable ({e.strerror or e})") from None


class RayEngine:
    """Cells as Ray tasks (one CPU each) on the cluster at ``address``, or on a local Ray
    started for the batch with ``workers`` CPUs. A Ray already initialised in this process
    (a notebook, a test fixture) is used as it is and left running."""

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        self.address = address
        self.workers = workers
        self.budget_stats: dict[str, Any] = {}

    def _connect(self, ray: Any) -> None:
        if self.address is not None:
            check_address(self.address)
        try:
            ray.init(
                address=self.address,
                num_cpus=(self.workers or default_workers()) if self.address is None else None,
                include_dashboard=False,
                logging_level=logging.WARNING,
                log_to_driver=False,
            )
        except Exception as e:  # Ray's errors are many and long: one line, as any bad input
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            where = f"--address {self.address}" if self.address else "a local Ray"
            raise ConfigError(f"{where}: cannot start or connect Ray ({first})") from None

    def run(self, config: BatchConfig, cells: Sequence[Cell], on_result: OnResult) -> list[CellResult]:
        if not cells:
            return []
        ray = import_ray()
        owned = not ray.is_initialized()
        if owned:
            self._connect(ray)
        results: list[CellResult] = []
        try:
            book = ray.remote(num_cpus=0)(BudgetBook).remote(config.limits) if config.uses_remote_backend else None
            task = ray.remote(num_cpus=1, max_retries=0)(_ray_cell)
            pending = {task.remote(config, cell, book, _log_level()): cell for cell in cells}
            while pending:
                finished, _ = ray.wait(list(pending), num_returns=1)
                for ref in finished:
                    cell = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except Exception as e:  # a worker crashed or was killed: that cell failed
                        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                        result = CellResult(cell, FAILED, config.out / cell.folder, f"Ray: {first}")
                    results.append(result)
                    on_result(result)
            if book is not None:
                self.budget_stats = dict(ray.get(book.stats.remote()))
        finally:
            if owned:
                ray.shutdown()
        return results


def get_engine(config: BatchConfig) -> LocalEngine | RayEngine:
    if config.engine == "ray":
        return RayEngine(config.address, config.workers)
    return LocalEngine(config.workers)


__all__ = ["LocalEngine", "RayBook", "RayEngine", "check_address", "get_engine", "import_ray", "served_book"]
