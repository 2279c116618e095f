"""Shared fixtures: the real CARMA data (``CARMA_DATA``) and small helpers."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SCENE_NAME = "scene_009_PsortO"


def data_root() -> Path | None:
    value = os.environ.get("CARMA_DATA")
    return Path(value) if value and Path(value).is_dir() else None


@pytest.fixture(scope="session")
def carma_data() -> Path:
    root = data_root()
    if root is None:
        pytest.skip("CARMA_DATA is not set to the CARMA dataset folder")
    return root


@pytest.fixture(scope="session")
def scene_dir(carma_data: Path) -> Path:
    path = carma_data / SCENE_NAME
    if not path.is_dir():
        pytest.skip(f"{path} missing")
    return path
