"""What perception sees, drawn: pose skeletons, person ids and crops, object boxes and ids,
trigger markers. For checking a recording by eye and for figures, not for the pipeline.

``annotate(frame, ...)`` returns a new BGR image; :func:`write_video` writes annotated frames
to a video file (``.mp4``/``.avi``) or, for any other path, a folder of numbered PNGs (no
codec needed, which headless machines often lack).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import PerceptionError
from carma.perception.pose import POSE_CONNECTIONS, KeyPoints
from carma.types import Frame

logger = logging.getLogger(__name__)

VIDEO_CODECS = {".mp4": "mp4v", ".avi": "MJPG", ".mov": "mp4v", ".mkv": "mp4v"}

_PALETTE = [(230, 159, 0), (86, 180, 233), (0, 158, 115), (240, 228, 66), (0, 114, 178), (213, 94, 0), (204, 121, 167)]


def color_for(key: str) -> tuple[int, int, int]:
    """A stable BGR colour per id, so one person keeps one colour across frames."""
    digits = "".join(ch for ch in key if ch.isdigit())
    index = int(digits[-6:]) if digits else sum(map(ord, key))
    r, g, b = _PALETTE[index % len(_PALETTE)]
    return (b, g, r)


def draw_pose(
    image: np.ndarray,
    xy: np.ndarray,
    visibility: np.ndarray,
    color: tuple[int, int, int] = (0, 255, 0),
    min_visibility: float = 0.3,
) -> np.ndarray:
    """Draw one skeleton (33 MediaPipe landmarks) in place; returns ``image``."""
    import cv2

    pts = np.asarray(xy, np.float32)
    vis = np.asarray(visibility, np.float32)
    for a, b in POSE_CONNECTIONS:
        if a < len(pts) and b < len(pts) and vis[a] >= min_visibility and vis[b] >= min_visibility:
            cv2.line(image, _pt(pts[a]), _pt(pts[b]), color, 2, cv2.LINE_AA)
    for i, p in enumerate(pts):
        if vis[i] >= min_visibility:
            cv2.circle(image, _pt(p), 3, (255, 255, 255), -1, cv2.LINE_AA)
    return image


def _pt(p: np.ndarray) -> tuple[int, int]:
    return (round(float(p[0])), round(float(p[1])))


def _label(image: np.ndarray, text: str, org: tuple[int, int], color: tuple[int, int, int]) -> None:
    import cv2

    font, scale, thick = cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    x, y = max(0, org[0]), max(th + base, org[1])
    cv2.rectangle(image, (x, y - th - base), (x + tw + 4, y + 2), color, -1)
    cv2.putText(image, text, (x + 2, y - base + 1), font, scale, (0, 0, 0), thick, cv2.LINE_AA)


def annotate(
    frame: Frame,
    poses: KeyPoints | None = None,
    objects: Any = None,
    image: np.ndarray | None = None,
    show_time: bool = True,
) -> np.ndarray:
    """An annotated copy of what perception saw in ``frame``.

    Persons come from ``frame.persons`` (box, id, action label; a red dot and ``TRIGGER``
    when the detector triggered; the skeleton from each view's ``keypoints``, which are in
    crop pixels and are shifted by the view's box). ``poses`` (frame pixels) draws raw poses
    not yet tracked. ``objects`` is an :class:`carma.perception.objects3d.ObjectDetections`
    (boxes and ids). ``image`` overrides the frame's image; a frame without one shows its
    first person's crop.
    """
    import cv2

    base = image if image is not None else frame.image
    if base is None:
        if not frame.persons:
            raise PerceptionError(f"frame {frame.index}: nothing to draw (no image, no persons)")
        base = frame.persons[0].crop
    canvas: np.ndarray = np.ascontiguousarray(base, dtype=np.uint8).copy()
    if canvas.ndim == 2:
        canvas = cv2.cvtColor(canvas, cv2.COLOR_GRAY2BGR)
    if poses is not None:
        for i in range(len(poses)):
            draw_pose(canvas, poses.xy[i], poses.visibility[i], (200, 200, 200))
    if objects is not None:
        for i in range(len(objects)):
            x0, y0, x1, y1 = (round(float(v)) for v in objects.boxes[i])
            oid = str(objects.ids[i])
            color = color_for(oid)
            cv2.rectangle(canvas, (x0, y0), (x1, y1), color, 2)
            text = oid
            centroids = getattr(objects, "centroids", None)
            if centroids is not None and len(centroids) > i:
                text += f" z={float(centroids[i][2]):.2f}m"
            _label(canvas, text, (x0, y0 - 2), color)
    for view in frame.persons:
        color = color_for(view.person_id)
        dx = dy = 0.0
        if view.box is not None:
            bx0, by0, bx1, by1 = (float(v) for v in view.box)
            dx, dy = bx0, by0
            cv2.rectangle(canvas, (round(bx0), round(by0)), (round(bx1), round(by1)), color, 2)
        kp = view.keypoints
        if isinstance(kp, KeyPoints) and len(kp):
            draw_pose(canvas, kp.xy[0] + np.array([dx, dy], np.float32), kp.visibility[0], color)
        text = f"{view.person_id}: {view.label}"
        org = (round(dx), round(dy) - 2)
        _label(canvas, text, org, color)
        if view.trigger:
            cv2.circle(canvas, (round(dx) + 8, round(dy) + 22), 7, (0, 0, 255), -1, cv2.LINE_AA)
            _label(canvas, "TRIGGER", (round(dx) + 18, round(dy) + 30), (0, 0, 255))
    if show_time:
        _label(canvas, f"#{frame.index} t={frame.timestamp:.2f}", (4, canvas.shape[0] - 4), (255, 255, 255))
    return canvas


def write_video(frames: Iterable[np.ndarray], path: str | Path, fps: float = 15.0) -> Path:
    """Write BGR images (e.g. from :func:`annotate`) to a video or an image folder.

    A path ending in a video suffix (``.mp4``, ``.avi``, ...) is a video file (all images are
    resized to the first one's size); any other path is a folder of ``000000.png``....
    Returns the path written.
    """
    import cv2

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_CODECS:
        path.mkdir(parents=True, exist_ok=True)
        count = 0
        for i, img in enumerate(frames):
            if not cv2.imwrite(str(path / f"{i:06d}.png"), img):
                raise PerceptionError(f"{path}: cannot write image {i:06d}.png")
            count += 1
        logger.info("wrote %d annotated images to %s", count, path)
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    writer: Any = None
    size: tuple[int, int] | None = None
    count = 0
    try:
        for img in frames:
            if writer is None:
                size = (img.shape[1], img.shape[0])
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*VIDEO_CODECS[suffix]), fps, size)
                if not writer.isOpened():
                    raise PerceptionError(f"{path}: cannot open a video writer (codec {VIDEO_CODECS[suffix]})")
            if size is not None and (img.shape[1], img.shape[0]) != size:
                img = cv2.resize(img, size)
            writer.write(np.ascontiguousarray(img))
            count += 1
    finally:
        if writer is not None:
            writer.release()
    if count == 0:
        raise PerceptionError(f"{path}: no frames to write")
    logger.info("wrote %d annotated frames to %s", count, path)
    return path
