"""A real run to look at: the offline ``local`` reasoner on scene_009, prompts saved."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from runs import LocalRun


@pytest.fixture(scope="session")
def demo_run(local_demo_run: LocalRun) -> Path:
    return local_demo_run.out


@pytest.fixture
def run_copy(demo_run: Path, tmp_path: Path) -> Callable[[], Path]:
    """A private copy of the demo run, for tests that break it."""

    def make() -> Path:
        target = tmp_path / "run"
        shutil.copytree(demo_run, target)
        return target

    return make
