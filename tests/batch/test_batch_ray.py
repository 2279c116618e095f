"""``run_batch`` on a real local Ray (2 CPUs): the same files as local processes, and the VLM
budget held by a Ray actor for every Ray worker."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest

from carma.batch import BatchConfig, run_batch
from carma.config import Configuration
from fakes.grids import openai_grid, result_files
from fakes.openai_server import MODEL, FakeOpenAIServer


def test_ray_cells_write_what_local_cells_write(ray_local: Any, scene_dir: Path, tmp_path: Path) -> None:
    cfgs = (Configuration.SAMPLING_PREV, Configuration.TRIGGER)
    results = {}
    for engine in ("ray", "local"):
        config = BatchConfig(
            scenes=(scene_dir,),
            configurations=cfgs,
            reasoners=("replay",),
            out=tmp_path / engine,
            engine=engine,
            workers=2,
        )
        results[engine] = run_batch(config)
    ray_result = results["ray"]
    assert [c.status for c in ray_result.cells] == ["done", "done"]
    # the cells ran in Ray's worker processes, not in this one
    assert all(c.worker and not c.worker.endswith(f":{os.getpid()}") for c in ray_result.cells)
    for cfg in cfgs:
        folder = Path(scene_dir.name) / cfg.value / "replay"
        assert result_files(tmp_path / "ray" / folder) == result_files(tmp_path / "local" / folder) != {}
    assert ray_result.cells[0].counts == results["local"].cells[0].counts
    # Ray left running for the next batch (it was started by the fixture, not the engine)
    assert ray_local.is_initialized()


@pytest.mark.slow  # the default tier keeps one Ray cell
def test_ray_workers_share_one_budget(ray_local: Any, tmp_path: Path) -> None:
    with FakeOpenAIServer(expected_model=MODEL, delay_s=0.05) as server:
        config = openai_grid(tmp_path, server.base_url, 2, concurrent=1, engine="ray", run_options={"concurrency": 8})
        result = run_batch(config)
        assert not server.problems, server.problems
        requests = len(server.requests)
        in_flight = server.max_in_flight
    assert [c.status for c in result.cells] == ["done", "done"]
    assert len({c.worker for c in result.cells}) == 2  # two Ray workers at once...
    assert in_flight == 1  # ...one request at a time between them
    (stats,) = result.budget.values()
    assert stats["granted"] == requests == 2 * (6 + 4)
