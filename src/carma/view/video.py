"""The run as an annotated video: every recorded frame's person crops with what carma made of them.

Per person and frame: the crop, the skeleton (MediaPipe's bundled pose model, extra
``perception``), the person id, the detector's label and trigger, the box of the object the
run's record says the person holds at that moment (found in the crop by appearance,
:mod:`carma.perception.localize`), and as a caption the person's current triplet and the
prompt asked at that frame. Boxes, labels and skeletons are drawn with supervision (extra
``view``); frames are written by :func:`carma.perception.visualize.write_video`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import CarmaError
from carma.memory.worldstate import replay_world
from carma.perception.visualize import color_for
from carma.perception.visualize import write_video as _write_frames
from carma.types import PersonView, TimedTriplet
from carma.view.run import PromptEntry, RunView

logger = logging.getLogger(__name__)

PANEL_HEIGHT = 360
PANEL_MIN_WIDTH = 520
LABEL_BAND = 26
CAPTION_HEIGHT = 58
#: The crops show the upper body and the table: MediaPipe's leg landmarks (23+) there are guesses.
UPPER_BODY = 23
MIN_VISIBILITY = 0.5
LEFT_SHOULDER, RIGHT_SHOULDER = 11, 12
#: MediaPipe's wrists and the hand points it puts on each hand.
HAND_POINTS = (15, 16, 19, 20)
#: Below this score a located object is probably not in view (``ObjectLocation.score``).
MIN_OBJECT_SCORE = 0.35


def _supervision() -> Any:
    try:
        import supervision as sv
    except ImportError as e:
        raise CarmaError(f"--video needs supervision: pip install 'carma[view]' ({e})") from e
    return sv


def write_video(view: RunView, path: str | Path, fps: float | None = None) -> Path:
    """Write the annotated video of ``view`` to ``path`` (``.mp4``/``.avi``, or a folder of PNGs).

    ``fps`` defaults to the recording's own rate, so the video lasts as long as the scene.
    """
    scene = view.scene
    if scene is None or not scene.frames:
        raise CarmaError(
            "--video needs the run's recorded frames (a dataset scene with person_actions/; pass --scene); "
            "a run on a video or camera keeps no frames"
        )
    if fps is None:
        fps = max(1.0, (len(scene.frames) - 1) / scene.duration) if scene.duration > 0 else 4.0
    return _write_frames(_frames(view), path, fps=fps)


def _frames(view: RunView) -> Iterator[np.ndarray]:
    import cv2

    sv = _supervision()
    assert view.scene is not None
    pose = _pose_model()
    localizer = _localizer(view)
    triplets = sorted((m.event for m in view.triplets), key=lambda tt: tt.t)
    prompts = {(round(p.t, 6), p.person): p for p in view.prompts}
    annotators = _Annotators(sv)
    try:
        for frame in view.scene.iter_frames():
            done = [tt for tt in triplets if tt.t <= frame.timestamp + 1e-6]
            world = replay_world(done)
            panels = []
            for person in frame.persons:
                held = world.held_by(person.person_id)
                current = next((tt for tt in reversed(done) if tt.actor == person.person_id), None)
                prompt = prompts.get((round(frame.timestamp, 6), person.person_id))
                panels.append(annotators.panel(person, pose, localizer, held, current, prompt))
            if not panels:
                continue
            height = max(p.shape[0] for p in panels)
            panels = [cv2.copyMakeBorder(p, 0, height - p.shape[0], 0, 4, cv2.BORDER_CONSTANT, value=(255,) * 3) for p in panels]
            image = np.hstack(panels)
            header = np.full((26, image.shape[1], 3), 255, np.uint8)
            t0 = view.time_range[0]
            cv2.putText(
                header,
                f"{view.name}  frame {frame.index}  t = {frame.timestamp - t0:.2f} s",
                (6, 18),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.5,
                (0, 0, 0),
                1,
                cv2.LINE_AA,
            )
            yield np.vstack([header, image])
    finally:
        if pose is not None:
            pose.close()


def _pose_model() -> Any:
    try:
        from carma.perception.pose import MediaPipePose

        return MediaPipePose(max_persons=1)
    except (ImportError, CarmaError) as e:
        logger.warning("no skeletons in the video: %s", e)
        return None


def _localizer(view: RunView) -> Any:
    from carma.perception.localize import ObjectLocalizer

    assert view.scene is not None
    references = [(o.id, o.image) for o in view.scene.objects]
    return ObjectLocalizer(references) if references else None


class _Annotators:
    def __init__(self, sv: Any) -> None:
        from carma.perception.pose import POSE_CONNECTIONS

        self.sv = sv
        self.box = sv.BoxAnnotator(thickness=2, color_lookup=sv.ColorLookup.INDEX)
        self.label = sv.LabelAnnotator(text_scale=0.45, text_padding=4, color_lookup=sv.ColorLookup.INDEX)
        # supervision numbers key points from 1
        self.edges = sv.EdgeAnnotator(thickness=2, edges=[(a + 1, b + 1) for a, b in POSE_CONNECTIONS])
        self.vertices = sv.VertexAnnotator(radius=3, color=sv.Color.WHITE)

    def panel(
        self,
        person: PersonView,
        pose: Any,
        localizer: Any,
        held: list[str],
        current: TimedTriplet | None,
        prompt: PromptEntry | None,
    ) -> np.ndarray:
        import cv2

        sv = self.sv
        crop = np.ascontiguousarray(person.crop, dtype=np.uint8)
        scale = PANEL_HEIGHT / crop.shape[0]
        image = cv2.resize(crop, (max(1, round(crop.shape[1] * scale)), PANEL_HEIGHT), interpolation=cv2.INTER_LINEAR)
        hands: list[tuple[float, float]] = []
        reach = crop.shape[1] / 4
        if pose is not None:
            kp = pose.detect(crop)
            if len(kp):
                visible = kp.visibility[:1] >= MIN_VISIBILITY
                visible[:, UPPER_BODY:] = False
                points = sv.KeyPoints(xy=kp.xy[:1] * scale, confidence=kp.visibility[:1], visible=visible)
                image = self.edges.annotate(image, points)
                image = self.vertices.annotate(image, points)
                xy = kp.xy[0]
                reach = max(8.0, 0.5 * float(np.linalg.norm(xy[LEFT_SHOULDER] - xy[RIGHT_SHOULDER])))
                hands = [tuple(map(float, xy[i])) for i in HAND_POINTS if kp.visibility[0, i] >= MIN_VISIBILITY]
        # white room above the crop for the person's label and beside it for the captions
        pad = max(0, PANEL_MIN_WIDTH - image.shape[1])
        image = cv2.copyMakeBorder(image, LABEL_BAND, 0, 0, pad, cv2.BORDER_CONSTANT, value=(255, 255, 255))
        boxes, labels, colours = [], [], []
        h, w = image.shape[:2]
        boxes.append([1, LABEL_BAND, w - pad - 2, h - 2])
        trigger = "  TRIGGER" if person.trigger else ""
        labels.append(f"{person.person_id[:8]}: {person.label}{trigger}")
        colours.append(color_for(person.person_id))
        if localizer is not None:
            for obj in held:
                loc = _near_hands(localizer, crop, obj, hands, reach)
                if loc is None:
                    continue
                x0, y0, x1, y1 = (v * scale for v in loc)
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
        lines = [f"now: {current.triplet.describe()}" if current else "now: -"]
        if prompt is not None:
            answer = prompt.answer.describe() if prompt.answer else (prompt.error or "no answer")
            lines.append(f"asked: {answer} ({prompt.outcome})")
        for i, line in enumerate(lines):
            cv2.putText(caption, line, (4, 20 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        return np.vstack([image, caption])


def _near_hands(
    localizer: Any, crop: np.ndarray, obj: str, hands: list[tuple[float, float]], reach: float
) -> tuple[float, float, float, float] | None:
    """The held object's box (crop pixels): looked for around each hand, best match kept.

    Searching the whole crop finds the same colour elsewhere (a face for an apple); a held
    object is where a hand is.
    """
    h, w = crop.shape[:2]
    windows = [
        (max(0, int(x - 1.6 * reach)), max(0, int(y - 1.6 * reach)), min(w, int(x + 1.6 * reach)), min(h, int(y + 1.6 * reach)))
        for x, y in hands
    ] or [(0, 0, w, h)]
    best: tuple[float, tuple[float, float, float, float]] | None = None
    for x0, y0, x1, y1 in windows:
        if x1 - x0 < 16 or y1 - y0 < 16:
            continue
        found = localizer.locate(np.ascontiguousarray(crop[y0:y1, x0:x1]), [obj]).get(obj)
        if found is None or found.score < MIN_OBJECT_SCORE:
            continue
        bx0, by0, bx1, by1 = found.object_box
        if best is None or found.score > best[0]:
            best = (found.score, (bx0 + x0, by0 + y0, bx1 + x0, by1 + y0))
    return best[1] if best else None
