"""Perception from raw images, offline: frame sources, person tracking, RGB-D objects, drawing.

Everything heavy (OpenCV, MediaPipe, scikit-learn) is imported when first used, so
``import carma.perception`` stays light; names are resolved lazily on attribute access.

Example::

    from carma.perception import open_source, PersonTracker, annotate, write_video

    with open_source("clip.mp4") as source, PersonTracker() as tracker:
        frames = [tracker.update(frame) for frame in source]
    write_video((annotate(f) for f in frames), "out/annotated.mp4")
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    # sources
    "FrameSource": "sources",
    "VideoSource": "sources",
    "ImageFolderSource": "sources",
    "RGBDSource": "sources",
    "DatasetSource": "sources",
    "Intrinsics": "sources",
    "open_source": "sources",
    "write_rgbd_recording": "sources",
    # pose + tracking
    "KeyPoints": "pose",
    "MediaPipePose": "pose",
    "LANDMARK": "pose",
    "LANDMARK_NAMES": "pose",
    "POSE_CONNECTIONS": "pose",
    "workspace_box": "pose",
    "PoseTracker": "tracker",
    "PersonTracker": "tracker",
    "TrackedPersons": "tracker",
    "torso_embedding": "tracker",
    "hsv_embedding": "appearance",
    # objects
    "ObjectDetector": "objects3d",
    "ObjectDetections": "objects3d",
    "backproject": "objects3d",
    "fit_plane_ransac": "objects3d",
    # drawing
    "annotate": "visualize",
    "draw_pose": "visualize",
    "write_video": "visualize",
}

__all__ = [*_EXPORTS]  # noqa: PLE0604


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'carma.perception' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"carma.perception.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
