"""Fixtures of the pipeline tests: raw input made from scene_009's real person crops."""

from __future__ import annotations

from pathlib import Path

import pytest
from raw_clips import CLIP_CREATED, person_frames, set_mp4_creation_time, write_video


@pytest.fixture(scope="session")
def clip(scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An mp4 of 24 frames at 4 fps in which the person grasps (the pose detector triggers)."""
    clip = write_video(tmp_path_factory.mktemp("clip") / "clip.mp4", person_frames(scene_dir))
    return set_mp4_creation_time(clip, CLIP_CREATED)
