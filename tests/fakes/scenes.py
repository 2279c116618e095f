"""Small synthetic dataset scenes (real files in the dataset's layout) for pipeline and batch tests."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

T0 = 1742756710.0


def two_person_scene(root: Path, frames: int = 24, name: str = "two") -> Path:
    """Two persons at one table, three objects; p1 triggers every 2nd frame, p2 every 3rd."""
    import cv2

    scene = root / name
    (scene / "person_actions").mkdir(parents=True)
    (scene / "object_images").mkdir()
    for i in range(frames):
        t = T0 + 0.25 * i
        data = {}
        for n, (person, every) in enumerate((("p1", 2), ("p2", 3))):
            image = np.random.default_rng(100 * i + n).integers(0, 255, (120, 90, 3), dtype=np.uint8)
            data[f"id_{person}"] = [{"action": "idle", "image": image, "timestamp": t, "trigger": i % every == 0}]
        (scene / "person_actions" / f"{t!r}_id_p1.pkl").write_bytes(pickle.dumps(data, protocol=4))
    rng = np.random.default_rng(0)
    for k in (1, 2, 3):
        cv2.imwrite(str(scene / "object_images" / f"object_{k}.png"), rng.integers(0, 255, (40, 40, 3), np.uint8))
    return scene
