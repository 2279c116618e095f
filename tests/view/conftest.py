"""A real run to look at: the offline ``local`` reasoner on scene_009, prompts saved."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from carma.config import Configuration, RunConfig
from carma.pipeline import run_pipeline


@pytest.fixture(scope="session")
def demo_run(scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("view") / "demo"
    run_pipeline(
        RunConfig(
            scene=scene_dir,
            configuration=Configuration.TRIGGER,
            reasoner="local",
            out=out,
            save_prompts=True,
        )
    )
    return out


@pytest.fixture
def run_copy(demo_run: Path, tmp_path: Path) -> Callable[[], Path]:
    """A private copy of the demo run, for tests that break it."""

    def make() -> Path:
        target = tmp_path / "run"
        shutil.copytree(demo_run, target)
        return target

    return make
