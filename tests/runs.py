"""Whole runs that several test modules need, made once per session by fixtures in conftest.py."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from carma.types import TimedTriplet


@dataclass(frozen=True)
class LocalRun:
    """The offline ``local`` reasoner's run of scene_009 (configuration trigger, prompts saved)."""

    out: Path
    triplets: tuple[TimedTriplet, ...]


def local_run(scene_dir: Path, out: Path) -> LocalRun:
    from carma.config import Configuration, RunConfig
    from carma.pipeline import run_pipeline

    config = RunConfig(
        scene=scene_dir,
        configuration=Configuration.TRIGGER,
        reasoner="local",
        out=out,
        save_prompts=True,
        concurrency=1,
    )
    return LocalRun(out=out, triplets=tuple(run_pipeline(config).triplets))
