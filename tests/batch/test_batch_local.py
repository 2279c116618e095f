"""``run_batch`` on local processes: each cell is exactly a ``carma run``; complete cells are
skipped, a crashed cell resumed, a failed cell reported while the others finish; one VLM
budget holds across all worker processes."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import pytest

from carma.batch import BatchConfig, grid_report, run_batch
from carma.config import Configuration, RunConfig
from carma.memory import open_memory
from carma.pipeline import run_pipeline
from fakes.grids import openai_grid, result_files
from fakes.openai_server import MODEL, Fail, FakeOpenAIServer


def _grid(scene: Path, out: Path, *cfgs: Configuration, **kw: object) -> BatchConfig:
    return BatchConfig(
        scenes=(scene,),
        configurations=cfgs,
        reasoners=("replay",),
        out=out,
        workers=2,
        run_options={"write_rule": "answer-changes"},
        **kw,  # type: ignore[arg-type]
    )


def test_cells_are_carma_runs_skipped_when_complete_and_failures_stay_local(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "grid"
    # This cell cannot run: its output folder is taken by a file.
    blocked = out / scene_dir.name / "trigger-prev" / "replay"
    blocked.parent.mkdir(parents=True)
    blocked.write_text("not a folder")
    config = _grid(scene_dir, out, Configuration.TRIGGER, Configuration.TRIGGER_PREV, Configuration.TRIGGER_LABEL_PREV)
    seen: list[str] = []
    result = run_batch(config, on_result=lambda r: seen.append(r.cell.name))
    status = {c.cell.name: c.status for c in result.cells}
    assert status == {
        f"{scene_dir.name}/trigger/replay": "done",
        f"{scene_dir.name}/trigger-prev/replay": "failed",
        f"{scene_dir.name}/trigger-label-prev/replay": "done",
    }
    (failed,) = result.failed
    assert "exists and is not a folder" in (failed.error or "")
    assert sorted(seen) == sorted(status)
    # Each done cell holds what carma run writes for it.
    for cfg in (Configuration.TRIGGER, Configuration.TRIGGER_LABEL_PREV):
        cell = out / scene_dir.name / cfg.value / "replay"
        alone = tmp_path / f"alone-{cfg.value}"
        # = carma run SCENE --config CFG --reasoner replay:SCENE/runs/FOLDER --write-rule answer-changes
        run_pipeline(
            RunConfig(
                scene=scene_dir,
                configuration=cfg,
                reasoner=f"replay:{scene_dir / 'runs' / cfg.folder}",
                out=alone,
                write_rule="answer-changes",
            )
        )
        assert result_files(cell) == result_files(alone) != {}
        assert (
            json.loads((cell / "run.json").read_text())["counts"]
            == json.loads((alone / "run.json").read_text())["counts"]
        )
    assert json.loads((out / "batch.json").read_text())["failed"] == 1

    # Again: the complete cells are skipped (not rewritten), the blocked one fails again.
    blocked.unlink()
    stamp = (out / scene_dir.name / "trigger" / "replay" / "run.json").stat().st_mtime_ns
    again = run_batch(config)
    assert [c.status for c in again.cells] == ["skipped", "done", "skipped"]
    assert (out / scene_dir.name / "trigger" / "replay" / "run.json").stat().st_mtime_ns == stamp
    assert again.cells[0].counts["prompts"] == 32  # read from the finished run.json

    # The grid's report: its cells beside the published runs of the scene.
    (at5, _at1) = grid_report(again)
    assert {"trigger/replay", "trigger-prev/replay", "trigger-label-prev/replay", "False-True-False"} <= set(
        at5.families
    )
    # replaying the published answers scores like the published run (same triplets, same frames)
    assert at5.overall["trigger/replay"].folders == 1


@pytest.mark.slow  # resume after a crash is in the default tier through test_crash_resume
def test_a_cell_that_crashed_is_resumed_not_restarted(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "grid"
    config = _grid(scene_dir, out, Configuration.TRIGGER)
    run_batch(config)
    cell = out / scene_dir.name / "trigger" / "replay"
    files = result_files(cell)
    # A crash before the end leaves the journal and results but no run.json.
    (cell / "run.json").unlink()
    journal = (cell / "prompts.jsonl").read_text()
    result = run_batch(config)
    assert [c.status for c in result.cells] == ["done"]
    assert (cell / "prompts.jsonl").read_text() == journal  # every prompt came from the journal
    assert result_files(cell) == files
    # overwrite re-runs even a complete cell
    assert [c.status for c in run_batch(_grid(scene_dir, out, Configuration.TRIGGER, overwrite=True)).cells] == ["done"]


@pytest.mark.parametrize(
    ("limit", "bounded"),
    [
        (1, True),  # one request at a time for the whole batch
        pytest.param(None, False, marks=pytest.mark.slow),  # control: without a budget the workers overlap
    ],
)
def test_one_budget_holds_across_worker_processes(tmp_path: Path, limit: int | None, bounded: bool) -> None:
    with FakeOpenAIServer(expected_model=MODEL, delay_s=0.05) as server:
        config = openai_grid(tmp_path, server.base_url, 3, concurrent=limit, workers=3, run_options={"concurrency": 8})
        result = run_batch(config)
        assert not server.problems, server.problems
        requests = len(server.requests)
        in_flight = server.max_in_flight
    assert [c.status for c in result.cells] == ["done"] * 3
    assert requests == sum(c.counts["prompts"] for c in result.cells) == 3 * (6 + 4)
    (stats,) = result.budget.values()
    assert stats["granted"] == requests
    if bounded:
        assert in_flight == 1 and stats["max_in_flight"] == 1
    else:
        assert in_flight > 1


@pytest.mark.slow  # the default tier keeps the shared budget's own test
def test_a_429_pauses_every_worker(tmp_path: Path) -> None:
    with FakeOpenAIServer(expected_model=MODEL) as server:
        server.script(Fail(429, headers={"Retry-After": "1"}))
        result = run_batch(openai_grid(tmp_path, server.base_url, 2, concurrent=1, workers=2))
        requests = list(server.requests)
    assert [c.status for c in result.cells] == ["done", "done"]
    assert [r.response for r in requests].count("Fail") == 1
    limited = next(i for i, r in enumerate(requests) if r.response == "Fail")
    later = [r.received_at - requests[limited].received_at for r in requests[limited + 1 :]]
    assert later and min(later) >= 0.95  # nobody, in either process, asked during the pause
    assert next(iter(result.budget.values()))["pauses"] == 1


@pytest.mark.postgres
def test_cells_share_one_postgresql_memory(scene_dir: Path, tmp_path: Path) -> None:
    """How a cluster runs a grid: every cell writes its run into one shared PostgreSQL Memory."""
    url = os.environ.get("CARMA_TEST_POSTGRES_URL")
    if not url:
        pytest.skip("CARMA_TEST_POSTGRES_URL is not set")
    config = _grid(scene_dir, tmp_path / "grid", Configuration.TRIGGER, Configuration.TRIGGER_PREV)
    config = replace(config, run_options={**config.run_options, "memory": url})
    result = run_batch(config)
    assert [c.status for c in result.cells] == ["done", "done"]
    with open_memory(url) as memory:
        runs = {r.id: r for r in memory.runs()}
        for c in result.cells:
            run_id = json.loads((c.out / "run.json").read_text())["run_id"]
            assert run_id in runs  # each cell is its own run in the shared Memory
            assert len(memory.triplets(run_id=run_id)) == c.counts["triplets"] > 0
