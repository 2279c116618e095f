"""Where someone's body is in a person crop, and what colour a small place shows.

:class:`BodyMap` answers "is this place covered by a body?" (:meth:`BodyMap.covered`): the
person segmentation (:class:`~carma.perception.segmentation.PersonSegmenter`), darker than
the table, and every hand the hand landmarker (:class:`~carma.perception.handmarks.HandLandmarker`)
finds, with its forearm, whoever it belongs to: the segmentation misses an arm whose body
is outside the crop, the hand model does not. :func:`colour_at` gives the share of a disc
in an object's colour. Both tell an emptied place from a hidden one.

Assumed: the table is brighter than clothes and skin (:data:`BODY_BELOW_WHITE`). The
segmentation spills onto the table next to a person, so a dark object lying right there
may count as covered too (then it is taken as hidden, not emptied: no grasp is inferred).
The two models run only when asked, once per crop (cached).
"""

from __future__ import annotations

import numpy as np

from carma.perception.colour import HIGHLIGHT_SHARE
from carma.perception.crops_types import CropMeasurement
from carma.perception.handmarks import HandLandmarker
from carma.perception.imagecache import ImageCache
from carma.perception.localize import ObjectLocalizer
from carma.perception.segmentation import PersonSegmenter

#: Segmented person pixels darker than this share of the white patch's level are a body
#: (clothes, skin); brighter ones are the white table the segmentation spills onto next to
#: a person (the lit table is the brightest surface; cloth or skin in the same light
#: reflects at most ~0.7 of it).
BODY_BELOW_WHITE = 0.75
#: A hand's landmarks are its joints; the skin and the sleeve's cuff reach beyond them by
#: about this share of the hand's span on every side.
HAND_MARGIN = 0.15
#: A forearm is about this many hand spans long (wrist to elbow ~1.4 hand lengths) ...
FOREARM_HANDS = 1.4
#: ... and about this share of a hand span wide.
FOREARM_WIDTH = 0.8
#: Landmark indices (MediaPipe's hand model) of the wrist and the middle finger's knuckle:
#: the forearm continues the line from the knuckle through the wrist.
WRIST_POINT, MIDDLE_KNUCKLE_POINT = 0, 9


def disc(
    analysis: CropMeasurement, point: tuple[float, float], radius_sw: float
) -> tuple[slice, slice, np.ndarray] | None:
    """Rows, columns and the disc mask (in that box) of a disc ``radius_sw`` shoulder
    widths about ``point`` (shoulder widths from the shoulders); ``None`` when no pixel of
    it is in the crop."""
    x, y = analysis.pixel(point)
    r = max(1.0, radius_sw * analysis.hands.scale)
    h, w = analysis.hsv.shape[:2]
    x0, x1, y0, y1 = max(0, int(x - r)), min(w, int(x + r) + 1), max(0, int(y - r)), min(h, int(y + r) + 1)
    if x1 <= x0 or y1 <= y0:
        return None
    yy, xx = np.mgrid[y0:y1, x0:x1]
    inside = (xx - x) ** 2 + (yy - y) ** 2 <= r * r
    # A centre off the crop can leave a box with no pixel of the disc in it.
    return (slice(y0, y1), slice(x0, x1), inside) if inside.any() else None


def colour_at(
    localizer: ObjectLocalizer | None, analysis: CropMeasurement, obj: str, point: tuple[float, float], radius_sw: float
) -> float | None:
    """The share of a disc about ``point`` in ``obj``'s colour (``None`` for an object
    without a hue to look for, or off the crop): an object that lies there still shows
    its colour even when a neighbour's arm spoils its whole appearance."""
    ref = next((t for t in localizer.templates if t.object_id == obj), None) if localizer else None
    where = disc(analysis, point, radius_sw)
    if localizer is None or ref is None or not ref.chromatic or where is None:
        return None
    rows, cols, inside = where
    colour = localizer.backproject(analysis.hsv[rows, cols], obj) > 0.5
    return float(colour[inside].mean())


class BodyMap:
    """Someone's body in a crop, measured on demand (see the module docstring)."""

    def __init__(self, segmenter: PersonSegmenter | None = None) -> None:
        self.segmenter = segmenter or PersonSegmenter()
        self.landmarker = HandLandmarker()
        self._bodies: ImageCache[np.ndarray] = ImageCache(16)

    def close(self) -> None:
        self.segmenter.close()
        self.landmarker.close()

    def covered(self, analysis: CropMeasurement, point: tuple[float, float], radius_sw: float) -> float:
        """The share of a disc (``radius_sw`` shoulder widths) about ``point`` (shoulder
        widths from the shoulders, as :meth:`CropMeasurement.rel` gives) that someone's
        body covers: this person's or another's arm, hand or clothes. 0 without the
        crop's image or off the crop."""
        if analysis.image is None:
            return 0.0
        where = disc(analysis, point, radius_sw)
        if where is None:
            return 0.0
        rows, cols, inside = where
        return float(self._bodies.get(analysis.image, self.body)[rows, cols][inside].mean())

    def body(self, crop: np.ndarray) -> np.ndarray:
        """Someone's body in ``crop``: segmented person pixels darker than the table
        (:data:`BODY_BELOW_WHITE`), and every hand the hand landmarker finds (its points'
        hull, widened by :data:`HAND_MARGIN`, and its forearm)."""
        import cv2

        person = self.segmenter.mask(crop)
        lum = crop.mean(axis=2)
        white = float(np.quantile(lum, 1.0 - HIGHLIGHT_SHARE))
        body = (person & (lum < BODY_BELOW_WHITE * white)).astype(np.uint8)
        for pts in self.landmarker.hands(crop):
            hull = cv2.convexHull(pts.astype(np.int32))
            cv2.fillConvexPoly(body, hull, (1,))
            span = float(np.ptp(pts, axis=0).max())
            cv2.polylines(body, [hull], True, (1,), max(1, int(HAND_MARGIN * span)))
            # A hand hangs on a forearm: from the wrist away from the middle finger's
            # knuckle, as wide as the hand.
            wrist, knuckle = pts[WRIST_POINT], pts[MIDDLE_KNUCKLE_POINT]
            length = float(np.hypot(*(wrist - knuckle)))
            if length > 1.0:
                elbow = wrist + (wrist - knuckle) / length * FOREARM_HANDS * span
                width = max(1, int(FOREARM_WIDTH * span))
                cv2.line(body, (int(wrist[0]), int(wrist[1])), (int(elbow[0]), int(elbow[1])), (1,), width)
        return body.astype(bool)


__all__ = ["BodyMap", "colour_at"]
