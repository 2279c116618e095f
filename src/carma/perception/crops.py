"""What the ``local`` reasoner measures in a person crop: a perception component.

:class:`CropMeasurer` turns one person crop into a :class:`CropMeasurement`, with no
decision in it:

* **view**: the crop is turned upright by quarter turns when the person's shoulder line
  says "down" is to a side (:func:`_upright_view`);
* **bodies** (:meth:`CropMeasurer.covered`, on demand): someone's body (the person
  segmentation, darker than the table, and every hand the hand landmarker finds, with its
  forearm), and an object's colour at a place (:meth:`CropMeasurer.colour_at`);
* **scale**: the person's pose (:class:`~carma.perception.hands.HandDetector`) gives the
  shoulder width; the crop is resampled so that it is :data:`CANONICAL_SCALE` pixels, so
  every size below means the same at any camera resolution or distance;
* **padding** (:func:`content_mask`): rows and columns at the border that copy their
  neighbour (edge replication, a flat fill: a crop cut at the camera frame's border) are no
  scene; they are left out of the lighting statistics, the hand colours and the support ring;
* **lighting** (:mod:`carma.perception.colour`): white balance from the table, then levels
  and gamma (statistics from the scene pixels only), for the crop and the reference crops
  alike;
* **object scale**: each object's size relative to the person is learnt from confident
  localisations on the table (below the shoulders, 0.1-1.2 shoulder widths across), two
  crops agreeing; coloured objects set the scene's scale, plain ones are looked for near
  it, one never seen clearly is assumed at the scene's typical scale;
* **hand contents**: per hand, the share of each object's expected area found in a disc at
  the grasp point in that object's colour (the person's own skin colour, sampled from the
  face, taken out), then the whole appearance in a window at the hand decides which one;
* **object locations**: where each coloured object (and the robot's hand) is;
* **support**: which larger object (or the table) is under a point, from the colours of a
  ring around it; shadowed neutral pixels (the placed object's and the hand's shadow, in
  which a pale support and the table look alike) count for neither;
* **tilt** (:meth:`CropMeasurer.tilt`): how far a held elongated, coloured object (a cup) is
  turned from its reference pose, from the principal axis of its colour at the hand; such
  an object held turned is matched at the hand turned back upright. Round or achromatic
  objects have no measurable tilt (``None``).

Lengths are in shoulder widths, colour shares in [0, 1]. Assumptions: a person seen from
the front at a table, the table top the brightest surface in view, reference crops taken
with the same camera (when they are all one size, as prompt tiles are, their sizes are
not compared). When the pose is not found the crop is measured at a fallback scale and
reports ``hands.found = False``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from carma.errors import PerceptionError
from carma.perception.colour import HIGHLIGHT_SHARE, balance, normalise_lighting
from carma.perception.handmarks import HandLandmarker
from carma.perception.hands import (
    L_ELBOW,
    L_INDEX,
    L_SHOULDER,
    L_WRIST,
    NOSE,
    R_ELBOW,
    R_INDEX,
    R_SHOULDER,
    R_WRIST,
    Hand,
    HandDetector,
    HandObservation,
    observation_from_keypoints,
)
from carma.perception.imagecache import ImageCache
from carma.perception.localize import H_BINS, MIN_SATURATION, S_BINS, WIDE_SCALES, ObjectLocalizer, ObjectLocation
from carma.perception.segmentation import PersonSegmenter
from carma.types import ROBOT_HAND

logger = logging.getLogger(__name__)

#: Radius of the disc around a hand's grasp point that is searched for a held object.
HAND_RADIUS = 0.25

#: Share of the object's expected visible area (its silhouette at the scene's scale) that
#: must be in the disc, in its colour, for the object to be "in" the hand (a hand covers
#: up to about half of an apple).
IN_HAND_SHARE = 0.30

#: Two localisations this good that agree on the scale calibrate an object's size in the
#: scene (its scale).
CALIBRATION_SCORE = 0.60

#: Crops an object is looked for before the scene's typical scale is assumed for it.
CALIBRATION_ATTEMPTS = 12

#: How far (factor) one object's scale may be from the scene's typical one: reference
#: crops from one camera, cut a little differently.
SCALE_SPREAD = 1.4

#: Sizes (longer side, shoulder widths) of the things people handle at a table.
MIN_OBJECT_SW = 0.1
MAX_OBJECT_SW = 1.2

#: An object localised this well farther than ELSEWHERE_DISTANCE from a hand is resting
#: there, so the colour near that hand is something else (shadowed skin, another fruit).
ELSEWHERE_SCORE = 0.65
ELSEWHERE_DISTANCE = 0.6

#: Share of the ring's telling pixels (a support's colour or the lit table, see
#: :data:`TABLE_SHADOW`) around a placed object that must have a support's colour.
SUPPORT_SHARE = 0.30

#: ... and the telling pixels must be at least this share of the ring's pixels that are not
#: the object itself (else the ring, all shadow and hand, tells nothing: no support).
SUPPORT_EVIDENCE = 0.2

#: A support must be at least this much larger (silhouette area) than the placed object.
SUPPORT_AREA_RATIO = 2.0

#: Width (shoulder widths) of a forearm, left out of the ring that tells a support.
ARM_WIDTH = 0.22
#: Ring around a placed object whose colours tell its support (in object radii).
RING_INNER = 1.5
RING_OUTER = 3.0

#: Lightness of the table relative to its brightest part: lit, and in soft/deep shadow.
TABLE_LIGHTNESS = (100.0, 80.0, 60.0, 45.0)
#: At or below this relative lightness a neutral pixel is in a shadow (of the placed object,
#: of the hand placing it). A shadow darkens what it falls on and shrinks its chroma with
#: its lightness, so a pale, faintly tinted support in shadow (a grey-blue plate) looks
#: like the table in shadow: such pixels are evidence for neither.
TABLE_SHADOW = 60.0

#: The disc in which an object's position is measured, in grasp-disc radii.
CENTROID_RADIUS = 2.0

#: An object with fewer in-hand pixels than this share of the most present one is not held.
DOMINANT_SHARE = 0.5

#: Half-size (shoulder widths) of the window around a hand in which a candidate object's
#: whole appearance is matched, and the match score it needs to count as held.
LOCAL_WINDOW = 0.5
LOCAL_SCORE = 0.35

#: ... and how far (shoulder widths) from the grasp point that match may be.
LOCAL_OFFSET = 0.35

#: Radius (shoulder widths) around the nose where no object is looked for: skin and hair
#: have the colours of fruit.
FACE_RADIUS = 0.7

#: Objects rest on the table: a resting place is at least this far below the shoulders.
REST_BELOW_SHOULDERS = 0.5

#: The robot's hand (caption ``robot_hand``) localised this well within ROBOT_NEAR shoulder
#: widths of one of the person's hands takes part in what the person does.
ROBOT_SCORE = 0.6
ROBOT_NEAR = 0.5

#: Shoulder width (pixels) every crop is resampled to before it is measured, and the most it
#: is enlarged or shrunk for that.
CANONICAL_SCALE = 120.0
MAX_RESAMPLE = 4.0

#: Minimum pose visibility of a hand that is reasoned about.
HAND_VISIBILITY = 0.25

#: An object has a measurable orientation when its silhouette is this elongated (ratio of
#: its principal axes): a cup, a bottle, a jug. A round one (fruit, a bowl from the front)
#: has none, so its tilt is never measured.
ELONGATED = 1.5

#: Fewest pixels of the object's colour at a hand for its orientation to be measured.
TILT_MIN_PIXELS = 12


@dataclass(frozen=True)
class HandContent:
    """What one hand holds in one crop: per object, the share of its expected area found in
    the grasp disc in its colour, and where (centroid, pixels) those pixels are."""

    side: str
    grasp: tuple[float, float]  # pixels
    shares: dict[str, float]
    visibility: float
    centroids: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: Appearance match score of each candidate object right at the hand.
    matches: dict[str, float] = field(default_factory=dict)
    #: The colour shares before one hand was given one thing (``shares`` keeps only the
    #: winner of the appearance match).
    colour_shares: dict[str, float] = field(default_factory=dict)

    def share_of(self, obj: str) -> float:
        """Evidence that ``obj`` is in this hand when it is known to have been: its colour
        share, also when another object's appearance matched better, provided its own
        appearance matches at the hand (:data:`LOCAL_SCORE`)."""
        share = self.shares.get(obj, 0.0)
        raw = self.colour_shares.get(obj, 0.0)
        if share < IN_HAND_SHARE <= raw and self.matches.get(obj, 0.0) >= LOCAL_SCORE:
            return raw
        return share


@dataclass(frozen=True)
class CropMeasurement:
    """Everything measured in one person crop (pixels of the canonical crop)."""

    hands: HandObservation
    contents: tuple[HandContent, ...]
    locations: dict[str, ObjectLocation]
    hsv: np.ndarray = field(repr=False)
    lab: np.ndarray = field(repr=False)
    #: The canonical crop itself (resampled, lighting normalised, BGR).
    image: np.ndarray | None = field(default=None, repr=False)
    #: HxW bool, false where the crop is padding (rows or columns copied from the edge, or
    #: flat): a crop cut at the camera frame's border carries no scene there.
    content: np.ndarray | None = field(default=None, repr=False)
    #: Factor the crop was resampled by to bring the shoulders to CANONICAL_SCALE; the
    #: person's shoulder width in the crop as given is ``hands.scale / resample``.
    resample: float = 1.0

    @property
    def person_px(self) -> float | None:
        """The person's shoulder width in pixels of the crop as given (``None``: no pose)."""
        return self.hands.scale / self.resample if self.hands.found else None

    def rel(self, point: tuple[float, float]) -> tuple[float, float]:
        """``point`` in shoulder widths from the shoulders' mid-point (y grows downwards)."""
        sx, sy = self.hands.shoulders or (self.hands.image_size[0] / 2.0, 0.0)
        return ((point[0] - sx) / self.hands.scale, (point[1] - sy) / self.hands.scale)


def grasp_point(hand: Hand) -> tuple[float, float]:
    """Where a held object sits: just beyond the palm, towards the fingers."""
    px, py = hand.palm
    wx, wy = hand.wrist
    return (px + 0.6 * (px - wx), py + 0.6 * (py - wy))


class CropMeasurer:
    """Measures person crops against one set of reference crops (see the module docstring)."""

    def __init__(self, hands: HandDetector | None = None, segmenter: PersonSegmenter | None = None) -> None:
        self.hands = hands or HandDetector()
        self.segmenter = segmenter or PersonSegmenter()
        self.landmarker = HandLandmarker()
        self._bodies: ImageCache[np.ndarray] = ImageCache(16)
        self._localizer: ObjectLocalizer | None = None
        self._localizer_key = ""
        self._ref_colours: dict[str, tuple[np.ndarray, float, float]] = {}
        self._cache: ImageCache[CropMeasurement] = ImageCache(64)
        #: Per object: (silhouette area in shoulder widths squared, scale vs reference,
        #: shoulder width in pixels when calibrated).
        self._calibration: dict[str, tuple[float, float, float]] = {}
        self._attempts: dict[str, int] = {}
        #: Per object, the scales of confident localisations not yet confirmed by another.
        self._candidates: dict[str, list[float]] = {}
        self._refs_keep_size = True
        self._lock = threading.RLock()

    @property
    def localizer(self) -> ObjectLocalizer | None:
        return self._localizer

    def close(self) -> None:
        self.hands.close()
        self.segmenter.close()
        self.landmarker.close()

    def set_references(self, references: Sequence[tuple[str, np.ndarray]]) -> ObjectLocalizer:
        """Use these reference crops (id, BGR image) from now on; a new set resets what was
        learnt about the scene (its scale, the cache)."""
        import cv2

        # References are white-balanced like the crops, so both speak of the same colours
        # whatever the camera's balance.
        key = hashlib.blake2b(
            b"".join(np.ascontiguousarray(a).tobytes() + str(a.shape).encode() + i.encode() for i, a in references),
            digest_size=16,
        ).hexdigest()
        if self._localizer is None or key != self._localizer_key:
            self._localizer = ObjectLocalizer([(i, balance(a)) for i, a in references], scales=WIDE_SCALES)
            self._localizer_key = key
            self._cache.clear()
            self._calibration = {}
            self._attempts = {}
            self._candidates = {}
            self._refs_keep_size = len({a.shape[:2] for _, a in references}) > 1
            self._ref_colours = {}
            for t in self._localizer.templates:
                lab = cv2.cvtColor(t.image, cv2.COLOR_BGR2LAB).astype(np.float32)
                fg = lab[t.mask > 0]
                border = np.concatenate([lab[:3].reshape(-1, 3), lab[-3:].reshape(-1, 3)])
                table_l = float(np.percentile(border[:, 0], 90))
                # Mean colour with lightness relative to the table's (lighting-invariant).
                colour = np.array([np.median(fg[:, 0]) / max(table_l, 1.0), np.median(fg[:, 1]), np.median(fg[:, 2])])
                self._ref_colours[t.object_id] = (colour, float(t.mask.sum()), table_l)
        return self._localizer

    def expected_area(self, obj: str, obs: HandObservation) -> float | None:
        """The object's silhouette area in pixels of a crop with person scale ``obs.scale``."""
        cal = self._calibration.get(obj)
        if cal is not None:
            return cal[0] * obs.scale**2  # area in shoulder widths squared -> pixels
        if not self._calibration or self._localizer is None:
            return None
        # Not seen clearly yet: assume the scene's typical scale (one camera, one set of
        # reference crops) and this object's own reference silhouette.
        ref = next((t for t in self._localizer.templates if t.object_id == obj), None)
        if ref is None:
            return None
        scale_px = float(np.median([c[2] for c in self._calibration.values()]))
        ref_scale = float(np.median([c[1] for c in self._calibration.values()]))
        return float(ref.mask.sum()) * ref_scale**2 * (obs.scale / scale_px) ** 2

    def object_scale(self, obj: str) -> float | None:
        """The object's scale relative to its reference crop in this scene (or the typical one)."""
        cal = self._calibration.get(obj)
        if cal is not None:
            return cal[1]
        if not self._calibration:
            return None
        return float(np.median([c[1] for c in self._calibration.values()]))

    def _plausible_scales(self, template: Any, obs: HandObservation) -> list[float]:
        """Reference scales at which ``template``'s object would measure 0.1-1.2 shoulder
        widths across: the size of things handled at a table, relative to the person."""
        fx0, fy0, fx1, fy1 = template.fg_box
        side = float(max(fx1 - fx0, fy1 - fy0, 1))
        lo, hi = MIN_OBJECT_SW * obs.scale / side, MAX_OBJECT_SW * obs.scale / side
        return [sc for sc in WIDE_SCALES if lo <= sc <= hi] or [min(WIDE_SCALES, key=lambda v: abs(v - lo))]

    def _calibrate(self, crop: np.ndarray, obs: HandObservation, localizer: ObjectLocalizer, face: np.ndarray) -> None:
        """Learn each object's size relative to the person (scenes differ in zoom and
        distance) from confident localisations on the table, below the shoulders, at a
        physically plausible size; two crops must agree on it, so one chance match (a dark
        chair leg for a black bowl) does not decide."""
        todo = [
            t
            for t in localizer.templates
            if t.object_id not in self._calibration
            and t.object_id != ROBOT_HAND
            and self._attempts.get(t.object_id, 0) < CALIBRATION_ATTEMPTS
        ]
        if not any(t.chromatic for t in localizer.templates if t.object_id in self._calibration):
            # Colour and shape together are the surer match: coloured objects set the scene's
            # scale, plain ones (matched by shape alone) are then looked for near it.
            todo = [t for t in todo if t.chromatic] or todo
        if not todo or not obs.found or obs.shoulders is None:
            return
        for t in todo:
            obj = t.object_id
            self._attempts[obj] = self._attempts.get(obj, 0) + 1
            scales = self._plausible_scales(t, obs)
            if self._calibration:
                # Same camera, same reference crops: the others are near the known scales.
                typical = float(np.median([c[1] for c in self._calibration.values()]))
                near = [sc for sc in scales if abs(np.log(sc / typical)) <= np.log(SCALE_SPREAD)]
                scales = near or scales
            loc = localizer.locate(crop, object_ids=[obj], suppress=face, scales=scales).get(obj)
            if loc is None or loc.score < CALIBRATION_SCORE:
                continue
            if (loc.centre[1] - obs.shoulders[1]) / obs.scale < REST_BELOW_SHOULDERS:
                continue  # not on the table
            seen = self._candidates.setdefault(obj, [])
            agree = [v for v in seen if abs(np.log(v / loc.scale)) <= np.log(1.25)]
            seen.append(loc.scale)
            if not agree:
                continue
            scale = float(np.exp(np.mean(np.log([*agree, loc.scale]))))
            area = float(t.mask.sum()) * scale**2
            self._calibration[obj] = (area / obs.scale**2, scale, obs.scale)
            logger.debug("calibrated %s: scale %.3f, area %.4f sw^2", obj, scale, area / obs.scale**2)

    def measure(self, crop: np.ndarray) -> CropMeasurement:
        """Hands, hand contents and object locations in one person crop (cached by pixel
        content: a crop is in up to four prompts).

        The pose is measured on the crop itself even where the person tracker has one: the
        tracker's full-frame pose gives a shoulder width about a quarter narrower (83 vs
        112 px on the live test clip), and every length here is in shoulder widths."""
        if self._localizer is None:
            raise PerceptionError("set_references() before measure()")
        return self._cache.get(crop, self._measure)

    def _measure(self, crop: np.ndarray) -> CropMeasurement:
        import cv2

        localizer = self._localizer
        assert localizer is not None  # measure() checked
        crop, obs, factor = self._canonical(crop)
        content = content_mask(crop)
        crop = normalise_lighting(crop, mask=content)
        hsv = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV)
        lab = cv2.cvtColor(crop, cv2.COLOR_BGR2LAB)
        h, w = crop.shape[:2]
        face = np.zeros((h, w), np.uint8)
        if obs.found and obs.keypoints is not None:
            nx, ny = obs.keypoints[NOSE, :2]
            cv2.circle(face, (int(nx), int(ny)), max(2, int(FACE_RADIUS * obs.scale)), (1,), -1)
        with self._lock:
            self._calibrate(crop, obs, localizer, face)
        # Localise every fruit-like (chromatic) object at its known scale; one never seen
        # clearly enough to calibrate is searched at the scene's typical scale once the
        # calibration attempts are used up.
        locations: dict[str, ObjectLocation] = {}
        for t in localizer.templates:
            obj = t.object_id
            if not t.chromatic or obj == ROBOT_HAND:
                continue
            if obj not in self._calibration and self._attempts.get(obj, 0) < CALIBRATION_ATTEMPTS:
                continue
            sc = self.object_scale(obj)
            if sc is None:
                continue
            locations.update(localizer.locate(crop, object_ids=[obj], scales=(sc / 1.16, sc, sc * 1.16), suppress=face))
        robot = next((t for t in localizer.templates if t.object_id == ROBOT_HAND), None)
        if robot is not None:
            scales = self._plausible_scales(robot, obs)
            locations.update(localizer.locate(crop, object_ids=[ROBOT_HAND], suppress=face, scales=scales))
        bins = localizer.bins(hsv)
        skin_hist = self._skin_histogram(bins, hsv, obs)
        contents: list[HandContent] = []
        yy, xx = np.mgrid[0:h, 0:w]
        for hand in obs.hands:
            if hand.visibility < HAND_VISIBILITY:
                continue
            g = grasp_point(hand)
            r = HAND_RADIUS * obs.scale
            # The object's position is measured in a disc twice as large, so that an object
            # only partly inside the grasp disc does not seem to move with the hand.
            r2 = CENTROID_RADIUS * r
            x0, x1 = max(0, int(g[0] - r2)), min(w, int(g[0] + r2) + 1)
            y0, y1 = max(0, int(g[1] - r2)), min(h, int(g[1] + r2) + 1)
            if x1 <= x0 or y1 <= y0:
                continue
            d2 = (xx[y0:y1, x0:x1] - g[0]) ** 2 + (yy[y0:y1, x0:x1] - g[1]) ** 2
            disc, wide = d2 <= r * r, d2 <= r2 * r2
            disc_area = float(np.pi * r * r)
            shares: dict[str, float] = {}
            counts: dict[str, float] = {}
            centroids: dict[str, tuple[float, float]] = {}
            sub = hsv[y0:y1, x0:x1]
            sub_bins = bins[y0:y1, x0:x1]
            for t in localizer.templates:
                if t.object_id == ROBOT_HAND or not t.chromatic:
                    continue  # hue says nothing about black, white or grey things
                prob = localizer.backproject(sub, t.object_id)
                colour = prob > 0.5
                if skin_hist is not None:
                    # Skin has the hue of apples and oranges: drop pixels whose colour is
                    # more typical of this person's face than of the object.
                    obj_hist = localizer.histogram(t.object_id).reshape(-1)
                    colour &= obj_hist[sub_bins] >= skin_hist[sub_bins]
                colour &= content[y0:y1, x0:x1]
                hit = colour & disc
                count = float(hit.sum())
                expected = self.expected_area(t.object_id, obs)
                share = min(1.0, count / expected) if expected else count / disc_area * 4.0
                loc = locations.get(t.object_id)
                if (
                    loc is not None
                    and loc.score >= ELSEWHERE_SCORE
                    and np.hypot(loc.centre[0] - g[0], loc.centre[1] - g[1]) > ELSEWHERE_DISTANCE * obs.scale
                ):
                    share = 0.0  # the object is seen resting elsewhere
                shares[t.object_id] = share
                counts[t.object_id] = count
                around = colour & wide
                if around.any():
                    ys, xs = np.nonzero(around)
                    centroids[t.object_id] = (float(xs.mean() + x0), float(ys.mean() + y0))
            # Colour alone mistakes skin for a dark red apple, and a shadowed orange has some
            # of its colour too: the whole appearance (shape, colour, and no such colour
            # around it) right at the hand decides, and one hand holds one thing.
            matches: dict[str, float] = {}
            colour_shares = dict(shares)
            candidates = [o for o, v in shares.items() if v >= IN_HAND_SHARE]
            if candidates:
                rr = int(LOCAL_WINDOW * obs.scale)
                wx0, wx1 = max(0, int(g[0]) - rr), min(w, int(g[0]) + rr + 1)
                wy0, wy1 = max(0, int(g[1]) - rr), min(h, int(g[1]) + rr + 1)
                window = crop[wy0:wy1, wx0:wx1]
                for o in candidates:
                    known = self.object_scale(o)
                    if window.shape[0] < 8 or window.shape[1] < 8 or known is None:
                        continue
                    probe_scales = (known / 1.16, known, known * 1.16)
                    found = localizer.locate(window, object_ids=[o], scales=probe_scales).get(o)
                    if found is not None:
                        # The match must be at the hand, not a neighbour lying next to it.
                        off = np.hypot(found.centre[0] + wx0 - g[0], found.centre[1] + wy0 - g[1]) / obs.scale
                        matches[o] = found.score if off <= LOCAL_OFFSET else 0.0
                    turned = self._upright(window, hsv[wy0:wy1, wx0:wx1], o)
                    if turned is not None:
                        # An elongated object held turned (a cup being poured) is matched
                        # turned back to its reference pose; the window's centre stays put.
                        again = localizer.locate(turned, object_ids=[o], scales=probe_scales).get(o)
                        if again is not None:
                            cx, cy = (turned.shape[1] - 1) / 2.0, (turned.shape[0] - 1) / 2.0
                            off = np.hypot(again.centre[0] - cx, again.centre[1] - cy) / obs.scale
                            gx, gy = g[0] - wx0 - (window.shape[1] - 1) / 2.0, g[1] - wy0 - (window.shape[0] - 1) / 2.0
                            off = max(0.0, off - np.hypot(gx, gy) / obs.scale)
                            if off <= LOCAL_OFFSET:
                                matches[o] = max(matches.get(o, 0.0), again.score)
                if matches:
                    best = max(matches, key=lambda o: matches[o])
                    for o in candidates:
                        if o != best or matches[best] < LOCAL_SCORE:
                            shares[o] = 0.0
                else:
                    most = max(counts[o] for o in candidates)
                    for o in candidates:
                        if counts[o] < DOMINANT_SHARE * most:
                            shares[o] = 0.0
            contents.append(HandContent(hand.side, g, shares, hand.visibility, centroids, matches, colour_shares))
        result = CropMeasurement(obs, tuple(contents), locations, hsv, lab, crop, content, factor)
        return result

    def _disc(
        self, analysis: CropMeasurement, point: tuple[float, float], radius_sw: float
    ) -> tuple[slice, slice, np.ndarray] | None:
        """Rows, columns and the disc mask (in that box) of a disc ``radius_sw`` shoulder
        widths about ``point`` (shoulder widths from the shoulders); ``None`` when no pixel of
        it is in the crop."""
        sx, sy = analysis.hands.shoulders or (analysis.hands.image_size[0] / 2.0, 0.0)
        scale = analysis.hands.scale
        x, y = sx + point[0] * scale, sy + point[1] * scale
        r = max(1.0, radius_sw * scale)
        h, w = analysis.hsv.shape[:2]
        x0, x1, y0, y1 = max(0, int(x - r)), min(w, int(x + r) + 1), max(0, int(y - r)), min(h, int(y + r) + 1)
        if x1 <= x0 or y1 <= y0:
            return None
        yy, xx = np.mgrid[y0:y1, x0:x1]
        inside = (xx - x) ** 2 + (yy - y) ** 2 <= r * r
        # A centre off the crop can leave a box with no pixel of the disc in it.
        return (slice(y0, y1), slice(x0, x1), inside) if inside.any() else None

    def colour_at(
        self, analysis: CropMeasurement, obj: str, point: tuple[float, float], radius_sw: float
    ) -> float | None:
        """The share of a disc about ``point`` in ``obj``'s colour (``None`` for an object
        without a hue to look for, or off the crop): an object that lies there still shows
        its colour even when a neighbour's arm spoils its whole appearance."""
        localizer = self._localizer
        ref = next((t for t in localizer.templates if t.object_id == obj), None) if localizer else None
        disc = self._disc(analysis, point, radius_sw)
        if localizer is None or ref is None or not ref.chromatic or disc is None:
            return None
        rows, cols, inside = disc
        colour = localizer.backproject(analysis.hsv[rows, cols], obj) > 0.5
        return float(colour[inside].mean())

    def covered(self, analysis: CropMeasurement, point: tuple[float, float], radius_sw: float) -> float:
        """The share of a disc (``radius_sw`` shoulder widths) about ``point`` (shoulder
        widths from the shoulders, as :meth:`CropMeasurement.rel` gives) that someone's
        body covers: this person's or another's arm, hand or clothes. Measured only when
        asked (two more models run on the crop), 0 without the crop's image. The
        segmentation spills onto the table next to a person, so a dark object lying there
        may count as covered too; the bright table itself never does."""
        if analysis.image is None:
            return 0.0
        disc = self._disc(analysis, point, radius_sw)
        if disc is None:
            return 0.0
        rows, cols, inside = disc
        return float(self._bodies.get(analysis.image, self._body)[rows, cols][inside].mean())

    def _body(self, crop: np.ndarray) -> np.ndarray:
        """Someone's body in ``crop``: segmented person pixels darker than the table
        (:data:`BODY_BELOW_WHITE`), and every hand the hand landmarker finds (its points'
        hull, widened by :data:`HAND_MARGIN`, and its forearm), whoever it belongs to: the segmentation
        misses an arm whose body is outside the crop, the hand model does not."""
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
            # A hand hangs on a forearm: from the wrist (point 0) away from the middle
            # finger's knuckle (point 9), as wide as the hand.
            wrist, knuckle = pts[0], pts[9]
            length = float(np.hypot(*(wrist - knuckle)))
            if length > 1.0:
                elbow = wrist + (wrist - knuckle) / length * FOREARM_HANDS * span
                width = max(1, int(0.8 * span))
                cv2.line(body, (int(wrist[0]), int(wrist[1])), (int(elbow[0]), int(elbow[1])), (1,), width)
        return body.astype(bool)

    def _upright(self, window: np.ndarray, hsv: np.ndarray, obj: str) -> np.ndarray | None:
        """``window`` rotated about its centre so that the pixels of ``obj``'s colour line up
        with the reference silhouette's principal axis; ``None`` when the object has no
        measurable orientation (see :data:`ELONGATED`) or is already within 20 degrees."""
        import cv2

        localizer = self._localizer
        ref = next((t for t in localizer.templates if t.object_id == obj), None) if localizer else None
        if localizer is None or ref is None or not ref.chromatic:
            return None
        ref_axis = _principal_axis(ref.mask > 0)
        seen = _principal_axis(localizer.backproject(hsv, obj) > 0.5)
        if ref_axis is None or seen is None or ref_axis[1] < ELONGATED or seen[1] < ELONGATED:
            return None
        turn = ((seen[0] - ref_axis[0]) + 90.0) % 180.0 - 90.0
        if abs(turn) < 20.0:
            return None
        h, w = window.shape[:2]
        # Image y grows downwards: turning the seen axis back is a positive OpenCV angle.
        m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), turn, 1.0)
        return cv2.warpAffine(window, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _canonical(self, crop: np.ndarray) -> tuple[np.ndarray, HandObservation, float]:
        """The crop resampled so that the person's shoulders are :data:`CANONICAL_SCALE` pixels
        wide, with its pose: every pixel count below then means the same whatever the camera's
        resolution or distance."""
        import cv2

        obs = self.hands.detect(crop)
        if not obs.found or obs.keypoints is None:
            return crop, obs, 1.0
        crop, obs = _upright_view(crop, obs)
        assert obs.keypoints is not None  # _upright_view keeps the pose
        f = float(np.clip(CANONICAL_SCALE / obs.scale, 1.0 / MAX_RESAMPLE, MAX_RESAMPLE))
        if abs(np.log(f)) < np.log(1.2):
            return crop, obs, 1.0
        h, w = crop.shape[:2]
        size = (max(8, round(w * f)), max(8, round(h * f)))
        resized = cv2.resize(crop, size, interpolation=cv2.INTER_CUBIC if f > 1 else cv2.INTER_AREA)
        kp = np.array(obs.keypoints, dtype=np.float64, copy=True)
        kp[:, 0] *= size[0] / w
        kp[:, 1] *= size[1] / h
        return resized, observation_from_keypoints(kp, size), f

    @staticmethod
    def _skin_histogram(bins: np.ndarray, hsv: np.ndarray, obs: HandObservation) -> np.ndarray | None:
        """This person's skin colour (normalised hue/sat histogram) sampled from the face."""
        import cv2

        if not obs.found or obs.keypoints is None:
            return None
        nx, ny = obs.keypoints[NOSE, :2]
        face = np.zeros(hsv.shape[:2], np.uint8)
        cv2.circle(face, (int(nx), int(ny)), max(2, int(0.18 * obs.scale)), (1,), -1)
        sel = (face > 0) & (hsv[..., 1] >= MIN_SATURATION)
        if sel.sum() < 10:
            return None
        counts = np.bincount(bins[sel], minlength=H_BINS * S_BINS).astype(np.float64)
        return counts / counts.sum()

    def larger(self, support: str, obj: str) -> bool:
        """Is ``support`` large enough to carry ``obj``?

        Reference crops cut from the camera's own frames keep the objects' relative sizes
        and are measured exactly (their silhouettes): they decide, and the scene's sizes
        (in shoulder widths, learnt on a grid of scales a factor 1.16 apart, so off by up
        to a step, a factor 1.35 in area) only veto a support they show no larger than the
        object. Crops all resized to one shape (prompt tiles, a user's photos) carry no
        relative size: then the scene's sizes decide alone, or, before the scene has shown
        both, anything may carry anything."""
        by_refs = self._ref_colours[support][1] >= SUPPORT_AREA_RATIO * self._ref_colours[obj][1]
        a, b = self._calibration.get(support), self._calibration.get(obj)
        if self._refs_keep_size:
            return by_refs and (a is None or b is None or a[0] > b[0])
        if a is not None and b is not None:
            return a[0] >= SUPPORT_AREA_RATIO * b[0]
        return True

    def support(
        self, analysis: CropMeasurement, centre: tuple[float, float], obj: str, object_ids: Sequence[str], radius: float
    ) -> tuple[str, float, dict[str, float]]:
        """Which larger known object (or the table, ``""``) is under ``centre``.

        Looks at a ring just below the object: each pixel goes to the nearest of the
        supports' colours, the object's own, and the table lit or in shadow (lightness
        relative to the table's, so brightness changes do not matter; chroma weighs more
        than lightness). The object's own pixels, and shadowed neutral ones (at or below
        :data:`TABLE_SHADOW`: a pale support in the placed object's shadow looks just like
        the table in shadow), tell nothing; of the telling rest, the support with the
        largest share wins when the share is large enough (:data:`SUPPORT_SHARE`) and the
        telling pixels are enough of the ring (:data:`SUPPORT_EVIDENCE`).
        """
        colours = self._ref_colours
        localizer = self._localizer
        if obj not in colours or localizer is None:
            return "", 0.0, {}
        supports = [o for o in object_ids if o != obj and o in colours and self.larger(o, obj)]
        if not supports:
            return "", 0.0, {}
        lab = analysis.lab
        h, w = lab.shape[:2]
        scale = analysis.hands.scale
        # A ring just outside the object (radius ``radius``): what it stands on or in.
        r_in = max(RING_INNER * radius, 0.05 * scale)
        r_out = max(r_in + 2.0, RING_OUTER * radius)
        yy, xx = np.mgrid[0:h, 0:w]
        d2 = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2
        ring = (d2 >= r_in**2) & (d2 <= r_out**2) & (yy >= centre[1]) & ~self._arms(analysis)
        if analysis.content is not None:
            ring &= analysis.content  # padding is no support
        total = int(ring.sum())
        if total < 10:
            return "", 0.0, {}
        lower = lab[int(h * 0.5) :, :, 0]
        if analysis.content is not None and analysis.content[int(h * 0.5) :].any():
            lower = lower[analysis.content[int(h * 0.5) :]]
        table_l = float(np.percentile(lower, 95)) if lower.size else 255.0
        pix = lab[ring].astype(np.float32)
        feats = np.stack([pix[:, 0] / max(table_l, 1.0) * 100.0, pix[:, 1], pix[:, 2]], axis=1)
        # The table, lit or in shadow (neutral grey at any lightness a shadow gives), and
        # every support's own colour; each ring pixel goes to the nearest. Chroma counts
        # more than lightness: lighting changes lightness, hardly chroma.
        protos: list[tuple[str, np.ndarray]] = [("", np.array([v, 128.0, 128.0])) for v in TABLE_LIGHTNESS]
        for o in [*supports, obj]:
            c = colours[o][0]
            protos.append((o, np.array([c[0] * 100.0, c[1], c[2]])))
        weights = np.array([0.25, 1.0, 1.0], np.float32)
        dist = np.stack([(((feats - ref) ** 2) * weights).sum(axis=1) for _, ref in protos], axis=1)
        label = dist.argmin(axis=1)
        # Pixels of the object itself (its dark side, its rim) say nothing about the support,
        # nor do shadows on a pale surface (see TABLE_SHADOW).
        own = label == len(protos) - 1
        shadow = np.isin(label, [i for i, v in enumerate(TABLE_LIGHTNESS) if v <= TABLE_SHADOW])
        telling = max(1, int((~own & ~shadow).sum()))
        shares: dict[str, float] = {o: 0.0 for o in supports}
        for i, (name, _) in enumerate(protos[:-1]):
            if name:
                shares[name] += float((label == i).sum()) / telling
        best = max(supports, key=lambda o: shares[o])
        shares[""] = max(0.0, 1.0 - sum(shares.values()))
        if telling < max(10, SUPPORT_EVIDENCE * int((~own).sum())):
            return "", 0.0, shares  # all shadow and hand: no evidence of a support
        if shares[best] >= SUPPORT_SHARE:
            return best, shares[best], shares
        return "", shares[""], shares

    def locate_near(
        self, analysis: CropMeasurement, obj: str, point: tuple[float, float], radius: float
    ) -> ObjectLocation | None:
        """``obj`` looked for at its known scale only within ``radius`` shoulder widths of
        ``point`` (shoulder-relative, as :meth:`CropMeasurement.rel` gives): where it was
        last seen, a small neighbourhood, so a weaker match means more than one anywhere in
        the crop. ``None`` when the object's scale is unknown or the window is empty."""
        localizer, image, known = self._localizer, analysis.image, self.object_scale(obj)
        if localizer is None or image is None or known is None:
            return None
        scale = analysis.hands.scale
        sx, sy = analysis.hands.shoulders or (analysis.hands.image_size[0] / 2.0, 0.0)
        cx, cy = sx + point[0] * scale, sy + point[1] * scale
        h, w = image.shape[:2]
        r = int(radius * scale)
        x0, x1 = max(0, int(cx) - r), min(w, int(cx) + r + 1)
        y0, y1 = max(0, int(cy) - r), min(h, int(cy) + r + 1)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        found = localizer.locate(image[y0:y1, x0:x1], object_ids=[obj], scales=(known / 1.16, known, known * 1.16))
        loc = found.get(obj)
        if loc is None:
            return None
        shift = (float(x0), float(y0), float(x0), float(y0))
        return dataclasses.replace(
            loc,
            box=tuple(a + b for a, b in zip(loc.box, shift, strict=True)),  # type: ignore[arg-type]
            object_box=tuple(a + b for a, b in zip(loc.object_box, shift, strict=True)),  # type: ignore[arg-type]
            centre=(loc.centre[0] + x0, loc.centre[1] + y0),
        )

    def tilt(self, analysis: CropMeasurement, obj: str, centre: tuple[float, float]) -> tuple[float, float] | None:
        """How far (degrees, 0-90) the held ``obj`` near ``centre`` (pixels) is turned from
        its pose in the reference crop, and how elongated its visible part is.

        Measured from the principal axis of the pixels of the object's colour within two
        object radii of ``centre`` (the person's skin, sampled from the face, left out),
        against the reference silhouette's axis. ``None`` when the object is achromatic,
        round (its reference less than :data:`ELONGATED`), or too little of it is seen: then
        there is no evidence of tilt either way."""
        localizer = self._localizer
        ref = next((t for t in localizer.templates if t.object_id == obj), None) if localizer else None
        if localizer is None or ref is None or not ref.chromatic:
            return None
        ref_axis = _principal_axis(ref.mask > 0)
        if ref_axis is None or ref_axis[1] < ELONGATED:
            return None
        hsv = analysis.hsv
        h, w = hsv.shape[:2]
        r = int(2.0 * self.object_radius(obj, analysis))
        x0, x1 = max(0, int(centre[0]) - r), min(w, int(centre[0]) + r + 1)
        y0, y1 = max(0, int(centre[1]) - r), min(h, int(centre[1]) + r + 1)
        if x1 - x0 < 4 or y1 - y0 < 4:
            return None
        sub = hsv[y0:y1, x0:x1]
        colour = localizer.backproject(sub, obj) > 0.5
        skin = self._skin_histogram(localizer.bins(hsv), hsv, analysis.hands)
        if skin is not None:
            sub_bins = localizer.bins(sub)
            colour &= localizer.histogram(obj).reshape(-1)[sub_bins] >= skin[sub_bins]
        seen = _principal_axis(colour)
        if seen is None or seen[1] < ELONGATED:
            return None
        diff = abs(seen[0] - ref_axis[0]) % 180.0
        return float(min(diff, 180.0 - diff)), float(seen[1])

    def locate_known(self, analysis: CropMeasurement, obj: str) -> ObjectLocation | None:
        """``obj`` looked for in the whole crop at its known (or the scene's typical) scale,
        achromatic objects included (the per-crop localisation covers coloured ones only)."""
        loc = analysis.locations.get(obj)
        if loc is not None:
            return loc
        localizer, image, known = self._localizer, analysis.image, self.object_scale(obj)
        if localizer is None or image is None or known is None:
            return None
        return localizer.locate(image, object_ids=[obj], scales=(known / 1.16, known, known * 1.16)).get(obj)

    @staticmethod
    def robot_near(a: CropMeasurement) -> float | None:
        """Distance (shoulder widths) from the robot's hand, when it is clearly seen, to the
        person's nearest visible hand; ``None`` when it is not seen."""
        loc = a.locations.get(ROBOT_HAND)
        if loc is None or loc.score < ROBOT_SCORE or not a.contents:
            return None
        return float(
            min(np.hypot(loc.centre[0] - c.grasp[0], loc.centre[1] - c.grasp[1]) for c in a.contents) / a.hands.scale
        )

    @staticmethod
    def _arms(analysis: CropMeasurement) -> np.ndarray:
        """The person's forearms and hands (elbow to fingers, :data:`ARM_WIDTH` wide): a dark
        sleeve next to a held fruit is not a black bowl under it."""
        import cv2

        h, w = analysis.lab.shape[:2]
        mask = np.zeros((h, w), np.uint8)
        kp = analysis.hands.keypoints
        if kp is None:
            return mask.astype(bool)
        width = max(2, int(ARM_WIDTH * analysis.hands.scale))
        for elbow, wrist, index in ((L_ELBOW, L_WRIST, L_INDEX), (R_ELBOW, R_WRIST, R_INDEX)):
            pts = [(int(kp[k, 0]), int(kp[k, 1])) for k in (elbow, wrist, index)]
            cv2.line(mask, pts[0], pts[1], (1,), width)
            cv2.line(mask, pts[1], pts[2], (1,), width)
        return mask.astype(bool)

    def object_radius(self, obj: str, analysis: CropMeasurement) -> float:
        """The object's expected radius in this crop's pixels (silhouette as a disc)."""
        area = self.expected_area(obj, analysis.hands)
        if not area:
            return 0.15 * analysis.hands.scale
        return float(np.sqrt(area / np.pi))


#: Segmented person pixels darker than this share of the white patch's level are a body
#: (clothes, skin); brighter ones are the white table the segmentation spills onto next to
#: a person (the lit table is the brightest surface; cloth or skin in the same light
#: reflects at most ~0.7 of it).
BODY_BELOW_WHITE = 0.75
#: A hand's landmarks are its joints; the skin and the sleeve's cuff reach beyond them by
#: about this share of the hand's span on every side.
HAND_MARGIN = 0.15
#: A forearm is about this many hand spans long (wrist to elbow ~1.4 hand lengths).
FOREARM_HANDS = 1.4

#: Shoulders narrower than this share of the body scale (which the head's height also
#: bounds, see :func:`~carma.perception.hands.observation_from_keypoints`) are a person
#: seen from the side: the shoulder line's normal then says nothing about "down".
FRONTAL_SHOULDERS = 0.6


def _upright_view(crop: np.ndarray, obs: HandObservation) -> tuple[np.ndarray, HandObservation]:
    """``crop`` turned by the multiple of 90 degrees that puts the person's body below the
    shoulders, with its pose turned alike.

    The camera's roll is learnt from the person, not assumed: "down" is the normal of the
    shoulder line pointing away from the face (the torso's direction; a person at a table
    has the table on that side). A camera turned on its side, or a crop in which the table
    fills one side, is measured as if upright. Within 45 degrees of upright the crop is
    left as it is (a person leaning or reaching tilts the shoulders, the table stays
    below); without a visible nose, or seen from the side (:data:`FRONTAL_SHOULDERS`), the
    direction is unknown and nothing is turned.
    """
    kp = obs.keypoints
    assert kp is not None
    ls, rs, nose = kp[L_SHOULDER, :2], kp[R_SHOULDER, :2], kp[NOSE, :2]
    if kp[NOSE, 2] < HAND_VISIBILITY or float(np.hypot(*(rs - ls))) < FRONTAL_SHOULDERS * obs.scale:
        return crop, obs
    mid = (ls + rs) / 2.0
    normal = np.array([-(rs - ls)[1], (rs - ls)[0]])
    if float(np.dot(normal, nose - mid)) > 0:
        normal = -normal
    # np.rot90 (counter-clockwise) maps a vector (dx, dy) to (dy, -dx): pick the number of
    # quarter turns after which "down" points most nearly along +y.
    best, vec = 0, normal.copy()
    best_y = vec[1]
    for k in (1, 2, 3):
        vec = np.array([vec[1], -vec[0]])
        if vec[1] > best_y + 1e-9:
            best, best_y = k, vec[1]
    if best == 0:
        return crop, obs
    pts = np.array(kp, dtype=np.float64, copy=True)
    h, w = crop.shape[:2]
    for _ in range(best):
        # A pixel (x, y) of an image w wide goes to (y, w - 1 - x); width and height swap.
        pts[:, 0], pts[:, 1] = pts[:, 1].copy(), (w - 1) - pts[:, 0]
        h, w = w, h
    turned = np.ascontiguousarray(np.rot90(crop, best))
    return turned, observation_from_keypoints(pts, (turned.shape[1], turned.shape[0]))


#: Consecutive rows (columns) differing by less than this (mean absolute, grey levels) are
#: copies: padding, not scene (a real surface has sensor noise).
PADDING_DIFF = 1.0


def _scene_span(same: np.ndarray) -> tuple[int, int]:
    """First and last index of the scene along one axis, given ``same[i]`` (line ``i + 1``
    copies line ``i``); runs of more than two copied lines at either end are padding (one or
    two are a crop's resampled last line)."""
    n = len(same) + 1
    first = 0
    while first < n - 1 and same[first]:
        first += 1
    last = n - 1
    while last > first and same[last - 1]:
        last -= 1
    return (first if first > 2 else 0), (last if last < n - 3 else n - 1)


def content_mask(image: np.ndarray) -> np.ndarray:
    """HxW bool: false on the rows and columns at the border that are padding (each a copy of
    its inner neighbour, as edge replication or a flat fill gives), true elsewhere."""
    h, w = image.shape[:2]
    img = image.astype(np.int16)
    top, bottom = _scene_span(np.abs(np.diff(img, axis=0)).mean(axis=(1, 2)) < PADDING_DIFF)
    left, right = _scene_span(np.abs(np.diff(img, axis=1)).mean(axis=(0, 2)) < PADDING_DIFF)
    mask = np.zeros((h, w), bool)
    mask[top : bottom + 1, left : right + 1] = True
    return mask


def _principal_axis(mask: np.ndarray) -> tuple[float, float] | None:
    """Direction (degrees, 0-180, image axes) of the longer principal axis of the set pixels
    and the ratio of the axes' lengths; ``None`` for fewer than :data:`TILT_MIN_PIXELS`."""
    ys, xs = np.nonzero(mask)
    if len(xs) < TILT_MIN_PIXELS:
        return None
    cov = np.cov(np.stack([xs.astype(np.float64), ys.astype(np.float64)]))
    evals, evecs = np.linalg.eigh(cov)
    major = evecs[:, 1]
    angle = float(np.degrees(np.arctan2(major[1], major[0]))) % 180.0
    return angle, float(np.sqrt(max(evals[1], 1e-9) / max(evals[0], 1e-9)))


__all__ = ["CropMeasurement", "CropMeasurer", "HandContent", "grasp_point"]
