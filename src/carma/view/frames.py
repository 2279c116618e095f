"""What each recorded frame of a run shows, per person: the video and the rerun recording
draw the same :class:`PersonLook`.

For every frame of the run's scene and every person in it: the crop, the pose (MediaPipe's
bundled model, extra ``perception``; none without it), the detector's label and trigger, the
objects the run's record says the person holds at that moment with their boxes (looked for
by appearance around the hands, :mod:`carma.perception.localize`), the person's current
triplet and the prompt asked at that frame.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from carma.errors import CarmaError
from carma.memory.worldstate import replay_world
from carma.runfolder import PromptRecord
from carma.types import Frame, PersonView, TimedTriplet
from carma.view.run import RunView

logger = logging.getLogger(__name__)

#: Below this score a located object is probably not in view (``ObjectLocation.score``).
MIN_OBJECT_SCORE = 0.35
MIN_VISIBILITY = 0.5
#: The crops show the upper body and the table: MediaPipe's leg landmarks (23+) there are guesses.
UPPER_BODY = 23
LEFT_SHOULDER, RIGHT_SHOULDER = 11, 12
#: MediaPipe's wrists and index-finger points, where a held object is.
HAND_POINTS = (15, 16, 19, 20)


@dataclass(frozen=True)
class PersonLook:
    """One person in one frame, as the video and the recording show it (crop pixels)."""

    view: PersonView
    keypoints: np.ndarray | None  # (33, 2) or None when no pose was found
    visible: np.ndarray | None  # (33,) bool
    held: dict[str, tuple[float, float, float, float] | None]  # object -> box in the crop, if found
    current: TimedTriplet | None
    prompt: PromptRecord | None


@dataclass(frozen=True)
class FrameLook:
    frame: Frame
    persons: tuple[PersonLook, ...]


def need_frames(view: RunView, what: str) -> None:
    if view.scene is None or not view.scene.frames:
        raise CarmaError(
            f"{what} needs the run's recorded frames: a dataset scene with person_actions/ (pass --scene), or "
            "the video, image folder or bag the run read (read again); a camera or a ROS topic keeps none"
        )


def looks(view: RunView, progress: Callable[[int, int], None] | None = None) -> Iterator[FrameLook]:
    """Every frame of the run's scene with what carma made of it (see the module docstring).

    ``progress(done, total)`` is called after each frame.
    """
    need_frames(view, "this view")
    assert view.scene is not None
    pose = _pose_model()
    localizer = _localizer(view)
    triplets = sorted((m.event for m in view.triplets), key=lambda tt: tt.t)
    prompts = {(round(p.t, 6), p.person): p for p in view.prompts}
    try:
        total = len(view.scene.frames)
        for done_frames, frame in enumerate(view.scene.iter_frames(), 1):
            done = [tt for tt in triplets if tt.t <= frame.timestamp + 1e-6]
            world = replay_world(done)
            persons = []
            for person in frame.persons:
                keypoints = visible = None
                hands: list[tuple[float, float]] = []
                reach = person.crop.shape[1] / 4
                if pose is not None:
                    kp = pose.detect(person.crop)
                    if len(kp):
                        keypoints = kp.xy[0]
                        visible = kp.visibility[0] >= MIN_VISIBILITY
                        visible[UPPER_BODY:] = False
                        shoulders = float(np.linalg.norm(keypoints[LEFT_SHOULDER] - keypoints[RIGHT_SHOULDER]))
                        reach = max(8.0, 0.5 * shoulders)
                        hands = [(float(keypoints[i][0]), float(keypoints[i][1])) for i in HAND_POINTS if visible[i]]
                held = {
                    obj: _near_hands(localizer, person.crop, obj, hands, reach) if localizer else None
                    for obj in world.held_by(person.person_id)
                }
                persons.append(
                    PersonLook(
                        view=person,
                        keypoints=keypoints,
                        visible=visible,
                        held=held,
                        current=next((tt for tt in reversed(done) if tt.actor == person.person_id), None),
                        prompt=prompts.get((round(frame.timestamp, 6), person.person_id)),
                    )
                )
            yield FrameLook(frame, tuple(persons))
            if progress is not None:
                progress(done_frames, total)
    finally:
        if pose is not None:
            pose.close()


def _pose_model() -> Any:
    try:
        from carma.perception.pose import MediaPipePose

        return MediaPipePose(max_persons=1)
    except (ImportError, CarmaError) as e:
        logger.warning("no skeletons: %s", e)
        return None


def _localizer(view: RunView) -> Any:
    from carma.perception.localize import ObjectLocalizer

    assert view.scene is not None
    references = [(o.id, o.image) for o in view.scene.objects]
    return ObjectLocalizer(references) if references else None


def _near_hands(
    localizer: Any, crop: np.ndarray, obj: str, hands: list[tuple[float, float]], reach: float
) -> tuple[float, float, float, float] | None:
    """The held object's box (crop pixels): looked for around each hand, best match kept.

    Searching the whole crop finds the same colour elsewhere (a face for an apple); a held
    object is where a hand is.
    """
    if obj not in localizer.object_ids:
        return None
    h, w = crop.shape[:2]
    r = 1.6 * reach
    windows = [(max(0, int(x - r)), max(0, int(y - r)), min(w, int(x + r)), min(h, int(y + r))) for x, y in hands]
    best: tuple[float, tuple[float, float, float, float]] | None = None
    for x0, y0, x1, y1 in windows or [(0, 0, w, h)]:
        if x1 - x0 < 16 or y1 - y0 < 16:
            continue
        found = localizer.locate(np.ascontiguousarray(crop[y0:y1, x0:x1]), [obj]).get(obj)
        if found is None or found.score < MIN_OBJECT_SCORE:
            continue
        bx0, by0, bx1, by1 = found.object_box
        if best is None or found.score > best[0]:
            best = (found.score, (bx0 + x0, by0 + y0, bx1 + x0, by1 + y0))
    return best[1] if best else None
