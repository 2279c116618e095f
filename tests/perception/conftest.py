"""Fixtures of the perception tests: real scene_009 person crops, a Memory store."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mediapipe", reason="perception extra not installed: pip install 'carma-hri[perception]'")
pytest.importorskip("sklearn", reason="perception extra not installed: pip install 'carma-hri[perception]'")


@pytest.fixture(scope="session")
def scene_crops(scene_dir: Path) -> list[np.ndarray]:
    """The current crop of every frame of the real recording, in time order."""
    from carma.datasets import CarmaScene

    scene = CarmaScene.open(scene_dir)
    return [ref.load().persons[0].crop for ref in scene.frames]


@pytest.fixture(scope="session")
def pose_model():
    from carma.perception.pose import MediaPipePose

    with MediaPipePose(max_persons=4, discover_every=5) as model:
        yield model


@pytest.fixture
def memory(tmp_path: Path):
    from carma.memory import open_memory

    store = open_memory(f"sqlite:///{tmp_path / 'memory.db'}")
    yield store
    close = getattr(store, "close", None)
    if callable(close):
        close()
