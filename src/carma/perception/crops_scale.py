"""How large each known object is in a scene, relative to the person: learnt from the crops.

Scenes differ in zoom and camera distance, and reference crops need not share the scene's
resolution, so :class:`SceneScale` learns, per object, its scale relative to its reference
crop and its silhouette area in shoulder widths squared, from confident localisations on
the table (below the shoulders, off the person's segmented body, :data:`MIN_OBJECT_SW` to
:data:`MAX_OBJECT_SW` shoulder widths across), two crops agreeing. Coloured objects set the
scene's scale, plain ones are looked for near it; one never seen clearly is assumed at the
scene's typical scale (one camera, one set of reference crops).

Assumed: reference crops from the same camera, cut alike (scales within
:data:`SCALE_SPREAD`). When no object is ever localised confidently, nothing is calibrated
and sizes stay unknown (``None``): callers then fall back to fixed sizes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np

from carma.perception.crops_types import REST_BELOW_SHOULDERS, body_frame
from carma.perception.hands import HandObservation
from carma.perception.localize import WIDE_SCALES, ObjectLocalizer, PreparedImage
from carma.types import ROBOT_HAND

logger = logging.getLogger(__name__)

#: Two localisations this good that agree on the scale calibrate an object's size in the
#: scene (its scale).
CALIBRATION_SCORE = 0.60

#: ... agree: their scales are within this factor (about one step of the localiser's scale
#: grid, 1.16, plus the pose's jitter on the shoulder width).
CALIBRATION_AGREE = 1.25

#: Crops an object is looked for before the scene's typical scale is assumed for it.
CALIBRATION_ATTEMPTS = 12

#: How far (factor) one object's scale may be from the scene's typical one: reference
#: crops from one camera, cut a little differently.
SCALE_SPREAD = 1.4

#: A localisation whose silhouette box is at least this share the person (their clothes,
#: arms, hands) is not an object lying on the table: a sleeve or a shirt of a fruit's colour.
ON_BODY_SHARE = 0.5

#: Sizes (longer side, shoulder widths) of the things people handle at a table.
MIN_OBJECT_SW = 0.1
MAX_OBJECT_SW = 1.2

#: An object at a known scale is looked for one step of the localiser's scale grid
#: (:data:`~carma.perception.localize.WIDE_SCALES`) either side: a calibration is off by up
#: to a step, and an object nearer or farther on the table by about as much.
SCALE_STEP = 1.16


def probe_scales(known: float) -> tuple[float, float, float]:
    """The scales at which an object of scale ``known`` is looked for."""
    return (known / SCALE_STEP, known, known * SCALE_STEP)


class SceneScale:
    """Per object of one reference set, its learnt scale and area (see the module docstring)."""

    def __init__(self, refs_keep_size: bool = True) -> None:
        #: Per object: (silhouette area in shoulder widths squared, scale vs reference,
        #: shoulder width in pixels when calibrated).
        self.calibration: dict[str, tuple[float, float, float]] = {}
        self.attempts: dict[str, int] = {}
        #: Per object, the scales of confident localisations not yet confirmed by another.
        self.candidates: dict[str, list[float]] = {}
        #: Whether the reference crops keep the objects' relative sizes (not all one shape).
        self.refs_keep_size = refs_keep_size

    def given_up(self, obj: str) -> bool:
        """Whether ``obj`` is calibrated or its calibration attempts are used up (then it is
        looked for at the scene's typical scale)."""
        return obj in self.calibration or self.attempts.get(obj, 0) >= CALIBRATION_ATTEMPTS

    def typical(self) -> float:
        """The median scale of the calibrated objects (call only when some are)."""
        return float(np.median([c[1] for c in self.calibration.values()]))

    def expected_area(self, obj: str, obs: HandObservation, localizer: ObjectLocalizer | None) -> float | None:
        """The object's silhouette area in pixels of a crop with person scale ``obs.scale``."""
        cal = self.calibration.get(obj)
        if cal is not None:
            return cal[0] * obs.scale**2  # area in shoulder widths squared -> pixels
        if not self.calibration or localizer is None:
            return None
        # Not seen clearly yet: assume the scene's typical scale (one camera, one set of
        # reference crops) and this object's own reference silhouette.
        ref = next((t for t in localizer.templates if t.object_id == obj), None)
        if ref is None:
            return None
        scale_px = float(np.median([c[2] for c in self.calibration.values()]))
        ref_scale = self.typical()
        return float(ref.mask.sum()) * ref_scale**2 * (obs.scale / scale_px) ** 2

    def object_scale(self, obj: str) -> float | None:
        """The object's scale relative to its reference crop in this scene (or the typical one)."""
        cal = self.calibration.get(obj)
        if cal is not None:
            return cal[1]
        if not self.calibration:
            return None
        return self.typical()

    @staticmethod
    def plausible_scales(template: Any, obs: HandObservation) -> list[float]:
        """Reference scales at which ``template``'s object would measure 0.1-1.2 shoulder
        widths across: the size of things handled at a table, relative to the person."""
        fx0, fy0, fx1, fy1 = template.fg_box
        side = float(max(fx1 - fx0, fy1 - fy0, 1))
        lo, hi = MIN_OBJECT_SW * obs.scale / side, MAX_OBJECT_SW * obs.scale / side
        return [sc for sc in WIDE_SCALES if lo <= sc <= hi] or [min(WIDE_SCALES, key=lambda v: abs(v - lo))]

    def calibrate(
        self,
        crop: PreparedImage,
        obs: HandObservation,
        localizer: ObjectLocalizer,
        roll: float = 0.0,
        body: Callable[[], np.ndarray] | None = None,
    ) -> None:
        """Learn each object's size relative to the person (scenes differ in zoom and
        distance) from confident localisations on the table, below the shoulders, at a
        physically plausible size, and not on the person (``body`` gives the crop's person
        mask, :meth:`~carma.perception.crops_bodies.BodyMap.person`, asked only for a
        confident localisation); two crops must agree on it, so one chance match (a dark
        chair leg for a black bowl, a shirt of an orange's colour) does not decide. ``crop``
        is prepared by ``localizer`` with the face suppressed (skin has the colours of
        fruit)."""
        todo = [
            t
            for t in localizer.templates
            if t.object_id not in self.calibration
            and t.object_id != ROBOT_HAND
            and self.attempts.get(t.object_id, 0) < CALIBRATION_ATTEMPTS
        ]
        if not any(t.chromatic for t in localizer.templates if t.object_id in self.calibration):
            # Colour and shape together are the surer match: coloured objects set the scene's
            # scale, plain ones (matched by shape alone) are then looked for near it.
            todo = [t for t in todo if t.chromatic] or todo
        if not todo or not obs.found or obs.shoulders is None:
            return
        for t in todo:
            obj = t.object_id
            self.attempts[obj] = self.attempts.get(obj, 0) + 1
            scales = self.plausible_scales(t, obs)
            if self.calibration:
                # Same camera, same reference crops: the others are near the known scales.
                typical = self.typical()
                near = [sc for sc in scales if abs(np.log(sc / typical)) <= np.log(SCALE_SPREAD)]
                scales = near or scales
            loc = localizer.locate(crop, object_ids=[obj], scales=scales).get(obj)
            if loc is None or loc.score < CALIBRATION_SCORE:
                continue
            dx, dy = loc.centre[0] - obs.shoulders[0], loc.centre[1] - obs.shoulders[1]
            if body_frame(dx, dy, roll)[1] / obs.scale < REST_BELOW_SHOULDERS:
                continue  # not on the table
            if body is not None and on_body(body(), loc.object_box):
                continue  # clothes or an arm of the object's colour
            seen = self.candidates.setdefault(obj, [])
            agree = [v for v in seen if abs(np.log(v / loc.scale)) <= np.log(CALIBRATION_AGREE)]
            seen.append(loc.scale)
            if not agree:
                continue
            scale = float(np.exp(np.mean(np.log([*agree, loc.scale]))))
            area = float(t.mask.sum()) * scale**2
            self.calibration[obj] = (area / obs.scale**2, scale, obs.scale)
            logger.debug("calibrated %s: scale %.3f, area %.4f sw^2", obj, scale, area / obs.scale**2)


def on_body(body: np.ndarray, box: tuple[float, float, float, float]) -> bool:
    """Whether at least :data:`ON_BODY_SHARE` of ``box`` (x0, y0, x1, y1 pixels) is body."""
    h, w = body.shape[:2]
    x0, y0 = max(0, int(box[0])), max(0, int(box[1]))
    x1, y1 = min(w, int(np.ceil(box[2]))), min(h, int(np.ceil(box[3])))
    if x1 <= x0 or y1 <= y0:
        return False
    return float(body[y0:y1, x0:x1].mean()) >= ON_BODY_SHARE


__all__ = ["ON_BODY_SHARE", "SceneScale", "on_body", "probe_scales"]
