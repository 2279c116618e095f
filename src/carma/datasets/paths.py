"""Where the CARMA data lives: ``--data``, then ``$CARMA_DATA``, then a user cache folder."""

from __future__ import annotations

import os
from pathlib import Path

from carma.errors import DatasetError

ENV_VAR = "CARMA_DATA"

#: The fixed names of a CARMA dataset scene folder (the dataset's README).
PERSON_ACTIONS = "person_actions"  # per frame: person crops + the detector's messages
OBJECT_IMAGES = "object_images"  # reference crops object_x.jpg
GROUND_TRUTH = "ground_truth"  # per configuration: per-prompt annotations (and mosaics)
GROUND_TRUTH_FILE = "ground_truth.json"  # the scene's timeline
RUNS = "runs"  # the published runs, per configuration


def is_dataset_scene(path: str | Path) -> bool:
    """Whether ``path`` is a dataset scene with perception inputs (its ``person_actions/``):
    what a run reads recorded crops from, rather than raw input."""
    return (Path(path) / PERSON_ACTIONS).is_dir()


def cache_dir() -> Path:
    """The user cache folder carma looks in when neither ``--data`` nor ``CARMA_DATA`` is set."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "carma"


def data_root(explicit: str | Path | None = None) -> Path:
    """The data root folder; raises a one-line :class:`DatasetError` saying how to get data."""
    if explicit:
        root = Path(explicit)
        if not root.is_dir():
            raise DatasetError(f"{root}: --data folder does not exist")
        return root
    env = os.environ.get(ENV_VAR)
    if env:
        root = Path(env)
        if not root.is_dir():
            raise DatasetError(f"{root}: {ENV_VAR} points to a folder that does not exist")
        return root
    root = cache_dir()
    if root.is_dir() and any(root.iterdir()):
        return root
    raise DatasetError(
        f"no CARMA data found: pass --data DIR or set {ENV_VAR}, or copy the scenes of the public "
        f"HRI-EU/carma dataset into {root}"
    )


def resolve_scene(scene: str | Path, data: str | Path | None = None) -> Path:
    """A scene given as a path, or as a name under the data root (``scene_009_PsortO``)."""
    path = Path(scene)
    if path.is_dir():
        return path
    if not path.is_absolute() and len(path.parts) >= 1:
        try:
            candidate = data_root(data) / path
        except DatasetError:
            candidate = None
        if candidate is not None and candidate.is_dir():
            return candidate
    raise DatasetError(f"{scene}: no such scene folder (looked here and under the data root; see --data/{ENV_VAR})")


def find_scenes(root: Path) -> list[Path]:
    """Every scene folder (one holding ``person_actions/`` or ``ground_truth.json``) at or below ``root``."""
    root = Path(root)
    marker = (PERSON_ACTIONS, GROUND_TRUTH_FILE)
    if any((root / m).exists() for m in marker):
        return [root]
    return sorted(p for p in root.iterdir() if p.is_dir() and any((p / m).exists() for m in marker))
