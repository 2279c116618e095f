"""A real run to look at: the offline ``local`` reasoner on scene_009, prompts saved."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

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
        # as `carma run` left it: other tests' `carma view` of the shared run write report.html there
        shutil.copytree(demo_run, target, ignore=shutil.ignore_patterns("report.html"))
        return target

    return make


@pytest.fixture
def chromium() -> Callable[..., Any]:
    """Headless Chromium, network cut off (:func:`browser.offline_chromium`); using this
    fixture marks a test ``browser``, so tests that drive the browser never overlap."""
    from browser import offline_chromium

    return offline_chromium
