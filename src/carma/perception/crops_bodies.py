"""Where someone's body is in a person crop, and what colour a small place shows.

:class:`BodyMap` answers "is this place covered by a body?" (:meth:`BodyMap.covered`): the
person segmentation (:class:`~carma.perception.segmentation.PersonSegmenter`), darker than
the table, and every hand the hand landmarker (:class:`~carma.perception.handmarks.HandLandmarker`)
finds, with its forearm, whoever it belongs to: the segmentation misses an arm whose body
is outside the crop, the hand model does not. :meth:`BodyMap.person` is the crop's person
alone (the segmentation's largest part, without the dark objects it takes in on the table).
:func:`colour_at` gives the share of a disc in an object's colour. Both tell an emptied
place from a hidden one.

Assumed: the table is brighter than clothes and skin (:data:`BODY_BELOW_WHITE`). The
segmentation spills onto the table next to a person, so a dark object lying right there
may count as covered too (then it is taken as hidden, not emptied: no grasp is inferred).
The two models run here only when asked, once per crop (cached); the segmentation of the
crop as given also sets its lighting (:mod:`carma.perception.crops`).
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
#: A landmarked hand whose wrist lies farther than this (shoulder widths) from both of the
#: crop owner's pose wrists is someone else's: the pose's wrist and the hand model's wrist
#: are the same joint, a few centimetres apart at most, while another person's hand
#: reaching into the crop comes from outside the owner's reach.
OWN_WRIST = 0.25
#: A hand continues its forearm: seen from the camera, the wrist bends sideways by a few
#: tens of degrees at most when a hand reaches for the table, so the hand model's
#: wrist-to-knuckle line of the owner's hand lies within this angle of the pose's
#: elbow-to-wrist line.
FOREARM_AGREEMENT_DEG = 45.0
#: Landmark indices (MediaPipe's hand model) of the wrist and the middle finger's knuckle:
#: the forearm continues the line from the knuckle through the wrist.
WRIST_POINT, MIDDLE_KNUCKLE_POINT = 0, 9
#: An object's colour is taken to show on at least this share of it: a reference with less
#: (glare, a tiny silhouette) would make any stray pixel of its colour a whole object.
MIN_OWN_COLOUR = 0.5


def disc(
    analysis: CropMeasurement, point: tuple[float, float], radius_sw: float
) -> tuple[slice, slice, np.ndarray] | None:
    """Rows, columns and the disc mask (in that box) of a disc ``radius_sw`` shoulder
    widths about ``point`` (shoulder widths from the shoulders); ``None`` when no pixel of
    it is in the crop."""
    x, y = analysis.pixel(point)
    r = max(1.0, radius_sw * analysis.sw)
    h, w = analysis.hsv.shape[:2]
    x0, x1, y0, y1 = max(0, int(x - r)), min(w, int(x + r) + 1), max(0, int(y - r)), min(h, int(y + r) + 1)
    if x1 <= x0 or y1 <= y0:
        return None
    yy, xx = np.mgrid[y0:y1, x0:x1]
    inside = (xx - x) ** 2 + (yy - y) ** 2 <= r * r
    # A centre off the crop can leave a box with no pixel of the disc in it.
    return (slice(y0, y1), slice(x0, x1), inside) if inside.any() else None


def colour_at(
    localizer: ObjectLocalizer | None,
    analysis: CropMeasurement,
    obj: str,
    point: tuple[float, float],
    radius_sw: float,
    search_sw: float = 0.0,
) -> float | None:
    """The share of a disc about ``point`` in ``obj``'s colour, over the share of the
    object's own reference that shows it (:data:`MIN_OWN_COLOUR` at least): a dark apple
    shows its hue on less of itself than an orange does, and lying there it fills the disc
    as much (``None`` for an object without a hue to look for, or off the crop). An object
    that lies there still shows its colour even when a neighbour's arm spoils its whole
    appearance. With ``search_sw``, the best such disc whose centre lies within that many
    shoulder widths of ``point``: a place known only roughly (where a hand held the object,
    not its centre), and at or below it along the person's "down": a hand reaches an object
    from the person's side and sits on its near half, so the object's centre lies beyond
    the hand, not towards the body (where clothes of its colour may hang)."""
    ref = next((t for t in localizer.templates if t.object_id == obj), None) if localizer else None
    where = disc(analysis, point, radius_sw + search_sw)
    if localizer is None or ref is None or not ref.chromatic or where is None:
        return None
    rows, cols, inside = where
    own = max(localizer.own_colour(obj), MIN_OWN_COLOUR)
    colour = (localizer.backproject(analysis.hsv[rows, cols], obj) > 0.5).astype(np.float32)
    if search_sw <= 0.0:
        return min(1.0, float(colour[inside].mean()) / own)
    import cv2

    # Each centre's share over the disc's pixels that lie in the crop (the box is clipped
    # at the crop's edge), for the centres within ``search_sw`` of ``point``.
    r = max(1.0, radius_sw * analysis.sw)
    k = int(np.ceil(r))
    yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
    kernel = ((xx**2 + yy**2) <= r * r).astype(np.float32)
    hits = cv2.filter2D(colour, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    area = cv2.filter2D(np.ones_like(colour), -1, kernel, borderType=cv2.BORDER_CONSTANT)
    x, y = analysis.pixel(point)
    by, bx = np.mgrid[rows, cols]
    centres = (bx - x) ** 2 + (by - y) ** 2 <= (search_sw * analysis.sw) ** 2
    centres &= -np.sin(analysis.roll) * (bx - x) + np.cos(analysis.roll) * (by - y) >= 0
    if not centres.any():
        return colour_at(localizer, analysis, obj, point, radius_sw)  # the point off the crop: no search
    # Float filtering leaves rounding dust (1e-17) where no pixel has the colour.
    return float(np.clip((hits[centres] / np.maximum(area[centres], 1.0)).max() / own, 0.0, 1.0))


class BodyMap:
    """Someone's body in a crop, measured on demand (see the module docstring)."""

    def __init__(self, segmenter: PersonSegmenter | None = None) -> None:
        self.segmenter = segmenter or PersonSegmenter()
        self.landmarker = HandLandmarker()
        self._bodies: ImageCache[np.ndarray] = ImageCache(16)
        self._persons: ImageCache[np.ndarray] = ImageCache(16)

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

    def person(self, crop: np.ndarray) -> np.ndarray:
        """The crop's person alone (cached by the crop's pixels): the largest connected part
        of the segmented pixels darker than the table (:data:`BODY_BELOW_WHITE`). The
        segmentation also takes in dark objects lying apart on the table; those are other,
        smaller parts."""
        return self._persons.get(crop, self._person)

    def _segmented(self, crop: np.ndarray) -> np.ndarray:
        """Segmented person pixels darker than the table (:data:`BODY_BELOW_WHITE`)."""
        person = self.segmenter.mask(crop)
        lum = crop.mean(axis=2)
        white = float(np.quantile(lum, 1.0 - HIGHLIGHT_SHARE))
        return person & (lum < BODY_BELOW_WHITE * white)

    def _person(self, crop: np.ndarray) -> np.ndarray:
        import cv2

        body = self._segmented(crop).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(body, connectivity=8)
        if n <= 1:
            return body.astype(bool)
        largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        return labels == largest

    def foreign_hand_near(self, analysis: CropMeasurement, point: tuple[float, float], radius_sw: float) -> bool:
        """Whether a hand that is not the crop owner's has a landmark within ``radius_sw``
        shoulder widths of ``point`` (shoulder-relative): another person's hand there.

        Not the owner's: its wrist farther than :data:`OWN_WRIST` from both of the owner's
        pose wrists, or at one of them but not continuing that arm's forearm (its
        wrist-to-knuckle line off the pose's elbow-to-wrist line by more than
        :data:`FOREARM_AGREEMENT_DEG`: the pose put the owner's wrist on a hand whose arm
        lies elsewhere). ``False`` without the crop's image or the owner's pose."""
        from carma.perception.hands import L_ELBOW, L_WRIST, R_ELBOW, R_WRIST

        kp = analysis.hands.keypoints
        if analysis.image is None or not analysis.hands.found or kp is None:
            return False
        sw = analysis.sw
        arms = [
            (np.asarray(kp[e, :2], np.float64), np.asarray(kp[w, :2], np.float64))
            for e, w in ((L_ELBOW, L_WRIST), (R_ELBOW, R_WRIST))
        ]
        x, y = analysis.pixel(point)
        for pts in self.landmarker.hands(analysis.image):
            if float(np.hypot(pts[:, 0] - x, pts[:, 1] - y).min()) > radius_sw * sw:
                continue
            wrist, knuckle = pts[WRIST_POINT], pts[MIDDLE_KNUCKLE_POINT]
            elbow, own = min(arms, key=lambda arm: float(np.hypot(*(wrist - arm[1]))))
            if float(np.hypot(*(wrist - own))) > OWN_WRIST * sw:
                return True  # no wrist of the owner's there
            hand, forearm = knuckle - wrist, own - elbow
            norms = float(np.linalg.norm(hand) * np.linalg.norm(forearm))
            if norms > 0 and float(hand @ forearm) / norms < np.cos(np.radians(FOREARM_AGREEMENT_DEG)):
                return True  # the owner's wrist put on a hand that does not continue their forearm
        return False

    def body(self, crop: np.ndarray) -> np.ndarray:
        """Someone's body in ``crop``: segmented person pixels darker than the table
        (:data:`BODY_BELOW_WHITE`), and every hand the hand landmarker finds (its points'
        hull, widened by :data:`HAND_MARGIN`, and its forearm)."""
        import cv2

        body = self._segmented(crop).astype(np.uint8)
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
