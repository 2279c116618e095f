"""The run as an annotated video: every recorded frame's person crops with what carma made of them.

Per person and frame (:mod:`carma.view.frames`): the crop, the skeleton, the person id, the
detector's label and trigger, the box of the object the record says the person holds, and
as a caption the person's current triplet and the prompt asked at that frame. Boxes, labels
and skeletons are drawn with supervision (extra ``view``); frames are written by
:func:`carma.perception.visualize.write_video`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import CarmaError
from carma.files import PRIVATE_MODE, create_private
from carma.perception.visualize import VIDEO_CODECS, color_for
from carma.perception.visualize import write_video as _write_frames
from carma.view.frames import PersonLook, looks, need_frames
from carma.view.run import RunView

PANEL_HEIGHT = 360
PANEL_MIN_WIDTH = 520
LABEL_BAND = 26
CAPTION_HEIGHT = 58
WHITE = (255, 255, 255)


def _supervision() -> Any:
    try:
        import supervision as sv
    except ImportError as e:
        raise CarmaError(f"--video needs supervision: pip install 'carma-hri[view]' ({e})") from e
    return sv


def write_video(
    view: RunView,
    path: str | Path,
    fps: float | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Write the annotated video of ``view`` to ``path`` (``.mp4``/``.avi``, or a folder of PNGs).

    ``fps`` defaults to the recording's own rate, so the video lasts as long as the scene;
    ``progress(done, total)`` is called after each frame.
    """
    need_frames(view, "--video")
    scene = view.scene
    assert scene is not None
    if fps is None:
        fps = max(1.0, (len(scene.frames) - 1) / scene.duration) if scene.duration > 0 else 4.0
    path = Path(path)
    if path.suffix.lower() in VIDEO_CODECS:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            create_private(path)  # person images: 0600 as every such file carma writes
        except OSError as e:
            raise CarmaError(f"{path}: cannot write ({e.strerror or e})") from e
    written = _write_frames(_frames(view, progress), path, fps=fps)
    for file in [written] if written.is_file() else sorted(written.iterdir()):
        os.chmod(file, PRIVATE_MODE)
    return written


def _frames(view: RunView, progress: Callable[[int, int], None] | None) -> Iterator[np.ndarray]:
    import cv2

    draw = _Painter(_supervision())
    t0 = view.time_range[0]
    for look in looks(view, progress):
        panels = [draw.panel(p) for p in look.persons]
        if not panels:
            continue
        height = max(p.shape[0] for p in panels)
        panels = [cv2.copyMakeBorder(p, 0, height - p.shape[0], 0, 4, cv2.BORDER_CONSTANT, value=WHITE) for p in panels]
        image = np.hstack(panels)
        header = np.full((26, image.shape[1], 3), 255, np.uint8)
        text = f"{view.name}  frame {look.frame.index}  t = {look.frame.timestamp - t0:.2f} s"
        cv2.putText(header, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        yield np.vstack([header, image])


class _Painter:
    def __init__(self, sv: Any) -> None:
        from carma.perception.pose import POSE_CONNECTIONS

        self.sv = sv
        self.box = sv.BoxAnnotator(thickness=2, color_lookup=sv.ColorLookup.INDEX)
        self.label = sv.LabelAnnotator(text_scale=0.45, text_padding=4, color_lookup=sv.ColorLookup.INDEX)
        # supervision numbers key points from 1
        self.edges = sv.EdgeAnnotator(thickness=2, edges=[(a + 1, b + 1) for a, b in POSE_CONNECTIONS])
        self.vertices = sv.VertexAnnotator(radius=3, color=sv.Color.WHITE)

    def panel(self, look: PersonLook) -> np.ndarray:
        import cv2

        sv = self.sv
        person = look.view
        crop = np.ascontiguousarray(person.crop, dtype=np.uint8)
        scale = PANEL_HEIGHT / crop.shape[0]
        image = cv2.resize(crop, (max(1, round(crop.shape[1] * scale)), PANEL_HEIGHT), interpolation=cv2.INTER_LINEAR)
        if look.keypoints is not None and look.visible is not None:
            points = sv.KeyPoints(xy=look.keypoints[None] * scale, visible=look.visible[None])
            image = self.edges.annotate(image, points)
            image = self.vertices.annotate(image, points)
        # white room above the crop for the person's label and beside it for the captions
        pad = max(0, PANEL_MIN_WIDTH - image.shape[1])
        image = cv2.copyMakeBorder(image, LABEL_BAND, 0, 0, pad, cv2.BORDER_CONSTANT, value=WHITE)
        h, w = image.shape[:2]
        boxes = [[1.0, float(LABEL_BAND), float(w - pad - 2), float(h - 2)]]
        trigger = "  TRIGGER" if person.trigger else ""
        labels = [f"{person.person_id[:8]}: {person.label}{trigger}"]
        colours = [color_for(person.person_id)]
        for obj, box in look.held.items():
            if box is None:
                continue
            x0, y0, x1, y1 = (v * scale for v in box)
            boxes.append([x0, y0 + LABEL_BAND, x1, y1 + LABEL_BAND])
            labels.append(f"{obj} held")
            colours.append(color_for(obj))
        detections = sv.Detections(xyxy=np.array(boxes, dtype=np.float32), class_id=np.arange(len(boxes)))
        palette = sv.ColorPalette([sv.Color(r=c[2], g=c[1], b=c[0]) for c in colours])
        self.box.color = palette
        self.label.color = palette
        image = self.box.annotate(image, detections)
        image = self.label.annotate(image, detections, labels=labels)
        caption = np.full((CAPTION_HEIGHT, image.shape[1], 3), 255, np.uint8)
        lines = [f"now: {look.current.triplet.describe()}" if look.current else "now: -"]
        if look.prompt is not None:
            p = look.prompt
            answer = p.answer.describe() if p.answer else (p.error or "no answer")
            lines.append(f"asked: {answer} ({p.outcome})")
        for i, line in enumerate(lines):
            cv2.putText(caption, line, (4, 20 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        return np.vstack([image, caption])
