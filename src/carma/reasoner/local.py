"""The offline ``local`` reasoner: the VLM's question answered from what carma measures.

No network, no key, no learned weights beyond MediaPipe's bundled pose model. Per prompt
it looks at the four person crops (oldest first) and answers from

* **hands** (:mod:`carma.perception.hands`): a grasp point per hand and the shoulder width,
  the unit of every distance below (so thresholds hold at any camera distance);
* **lighting**: each crop's levels are stretched and its gamma brought to the typical
  mid-level of a person-at-a-table crop before any colour is judged;
* **what is in each hand**: the share of a disc around the grasp point whose colour is
  typical of each known object (the discriminative colour model of
  :mod:`carma.perception.localize`), with the person's own skin colour (sampled from the
  face) taken out, since skin has the hue of apples and oranges; then the whole
  appearance (:class:`~carma.perception.localize.ObjectLocalizer` in a window at the hand)
  decides which one object the hand holds;
* **where objects rest**: each fruit's size in the scene is calibrated from a clear view
  (so any camera distance works) and where it lies, away from the hands, is remembered;
  an object still seen lying there, or seen lying elsewhere, is not in a hand;
* **motion**: an object that stays in a hand while it travels (relative to the
  shoulders) or is lifted off the table has left its resting place with the hand: a grasp;
* **support**: when a held object comes down to table height and the pixels just around it
  have the colour of a larger known object (plate, bowl) rather than of the table, it was
  placed on/in that object; a held object seen lying away from the hands near where it
  was last held was put down there;
* **robot**: where the scene has a ``robot_hand`` reference, the robot's hand seen next
  to the person's hand sets ``robot_interaction``;
* **world state** (:func:`carma.memory.replay_world` over ``prompt.context["history"]``): an
  object can only be placed by the person who holds it, and a held object stays held
  (the answer repeats the grasp) until it is seen placed or handed over.

Every answer carries ``confidence`` and ``evidence`` (hand, distances in shoulder widths,
colour shares, motion); when nothing is decided the answer is ``idle`` with the reason.
Object ids come only from ``prompt.object_ids``.

The numbers below were chosen on the first half of scene_009 (before 1742756716) and are
physical: lengths in shoulder widths, colour shares in [0, 1].
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from carma.memory.worldstate import replay_world
from carma.perception.colour import balance, normalise_lighting
from carma.perception.hands import NOSE, Hand, HandDetector, HandObservation, observation_from_keypoints
from carma.perception.localize import DEFAULT_SCALES, H_BINS, MIN_SATURATION, S_BINS, ObjectLocalizer, ObjectLocation
from carma.reasoner.base import Reasoner, ReasonerAnswer, register_backend
from carma.reasoner.prompt import Prompt
from carma.types import Action, Triplet, eval_action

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
#: How far (shoulder widths, relative to the shoulders) a hand must travel with the object
#: in it between two crops of the window for the object to count as taken.
CARRY_DISTANCE = 0.30
#: An object whose centre is at most this far below the shoulder line is off the table
#: (lifted); one at least TABLE_DEPTH below it is down at table height.
LIFTED_DEPTH = 0.95
TABLE_DEPTH = 1.0
#: Share of the ring around a placed object that must have a support's colour.
SUPPORT_SHARE = 0.30
#: A support must be at least this much larger (silhouette area) than the placed object.
SUPPORT_AREA_RATIO = 2.0
#: A held object localised this well, farther than RELEASE_DISTANCE (shoulder widths)
#: from every hand and out of the hands for two crops, has been put down there.
RELEASE_SCORE = 0.45
RELEASE_DISTANCE = 0.4
#: ... and it must lie within this distance of where it was last seen in the hand.
RELEASE_NEAR_LAST = 0.6
#: Ring around a placed object whose colours tell its support (in object radii).
RING_INNER = 1.5
RING_OUTER = 3.0
#: Lightness of the table relative to its brightest part: lit, and in soft/deep shadow.
TABLE_LIGHTNESS = (100.0, 80.0, 60.0)
#: The disc in which an object's position is measured, in grasp-disc radii.
CENTROID_RADIUS = 2.0
#: An object with fewer in-hand pixels than this share of the most present one is not held.
DOMINANT_SHARE = 0.5
#: An object seen within this distance (shoulder widths) of where it last lay has not moved.
REST_TOLERANCE = 0.35
#: Localisation score that counts as "seen lying there" for the resting-place memory (a
#: position match is required as well, so this may be lower than ELSEWHERE_SCORE).
REST_SCORE = 0.5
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
#: A hand this close (shoulder widths) to where an object lay has reached it.
REACH_DISTANCE = 0.4
#: A held object not seen in any hand for this long (seconds) while the hands are in view is
#: no longer held (its release was missed).
HOLD_DECAY_S = 3.0
#: Shoulder width (pixels) every crop is resampled to before it is measured, and the most it
#: is enlarged or shrunk for that.
CANONICAL_SCALE = 120.0
MAX_RESAMPLE = 4.0
#: Minimum pose visibility of a hand that is reasoned about.
HAND_VISIBILITY = 0.25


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


@dataclass(frozen=True)
class CropAnalysis:
    """Everything the reasoner measures in one crop (cached: a crop is in up to 4 prompts)."""

    hands: HandObservation
    contents: tuple[HandContent, ...]
    locations: dict[str, ObjectLocation]
    hsv: np.ndarray = field(repr=False)
    lab: np.ndarray = field(repr=False)

    def rel(self, point: tuple[float, float]) -> tuple[float, float]:
        """``point`` in shoulder widths from the shoulders' mid-point (y grows downwards)."""
        sx, sy = self.hands.shoulders or (self.hands.image_size[0] / 2.0, 0.0)
        return ((point[0] - sx) / self.hands.scale, (point[1] - sy) / self.hands.scale)


@dataclass
class _PersonState:
    held: str = ""
    side: str = ""
    since: float = 0.0
    released: dict[str, float] = field(default_factory=dict)
    #: Where (shoulder-relative) the held object was last seen in the hand.
    last_pos: tuple[float, float] | None = None
    #: Per object, where it was last seen lying clearly, away from the hands.
    rest: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: When the held object was last seen in a hand.
    seen_held: float = 0.0
    #: Per object, when this person was judged to hold it no longer (not seen in a hand
    #: for HOLD_DECAY_S): a hold in the record from before then no longer counts.
    let_go: dict[str, float] = field(default_factory=dict)
    #: The person's last placement, the state of the table it left until the next grasp.
    last_place: Triplet | None = None


def _grasp_point(hand: Hand) -> tuple[float, float]:
    # Objects sit just beyond the palm, towards the fingers.
    px, py = hand.palm
    wx, wy = hand.wrist
    return (px + 0.6 * (px - wx), py + 0.6 * (py - wy))


class LocalReasoner(Reasoner):
    """Answers prompts from hands, object colours, motion, supports and world state."""

    def __init__(self, options: dict[str, Any] | None = None) -> None:
        self.options = dict(options or {})
        self.hands = HandDetector()
        self._localizer: ObjectLocalizer | None = None
        self._localizer_key = ""
        self._ref_colours: dict[str, tuple[np.ndarray, float, float]] = {}
        self._cache: OrderedDict[str, CropAnalysis] = OrderedDict()
        self._state: dict[str, _PersonState] = {}
        #: Per object: (silhouette area in shoulder widths squared, scale vs reference,
        #: shoulder width in pixels when calibrated).
        self._calibration: dict[str, tuple[float, float, float]] = {}
        self._attempts: dict[str, int] = {}
        #: Per object, the scales of confident localisations not yet confirmed by another.
        self._candidates: dict[str, list[float]] = {}
        self._refs_keep_size = True
        self._lock = threading.RLock()

    # ------------------------------------------------------------------ set-up
    def _ensure_objects(self, prompt: Prompt) -> ObjectLocalizer:
        import cv2

        # References are white-balanced like the crops, so both speak of the same colours
        # whatever the camera's balance.
        refs = [(img.caption, balance(img.array)) for img in prompt.objects]
        key = hashlib.blake2b(b"".join(img.jpeg for img in prompt.objects), digest_size=16).hexdigest()
        if self._localizer is None or key != self._localizer_key:
            self._localizer = ObjectLocalizer(refs)
            self._localizer_key = key
            self._cache.clear()
            self._calibration = {}
            self._attempts = {}
            self._candidates = {}
            self._refs_keep_size = len({img.array.shape[:2] for img in prompt.objects}) > 1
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

    # ------------------------------------------------------------------ per crop
    def _expected_area(self, obj: str, obs: HandObservation) -> float | None:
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

    def _object_scale(self, obj: str) -> float | None:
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
        return [sc for sc in DEFAULT_SCALES if lo <= sc <= hi] or [min(DEFAULT_SCALES, key=lambda v: abs(v - lo))]

    def _calibrate(self, crop: np.ndarray, obs: HandObservation, localizer: ObjectLocalizer, face: np.ndarray) -> None:
        """Learn each object's size relative to the person (scenes differ in zoom and
        distance) from confident localisations on the table, below the shoulders, at a
        physically plausible size; two crops must agree on it, so one chance match (a dark
        chair leg for a black bowl) does not decide."""
        todo = [t for t in localizer.templates if t.object_id not in self._calibration
                and t.object_id != "robot_hand" and self._attempts.get(t.object_id, 0) < CALIBRATION_ATTEMPTS]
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

    def analyse(self, crop: np.ndarray, prompt: Prompt) -> CropAnalysis:
        """Hands and hand contents of one crop (cached by pixel content)."""
        import cv2

        localizer = self._ensure_objects(prompt)
        key = hashlib.blake2b(np.ascontiguousarray(crop).data, digest_size=16).hexdigest() + str(crop.shape)
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None:
                return hit
        crop, obs = self._canonical(crop)
        crop = normalise_lighting(crop)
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
            if not t.chromatic or obj == "robot_hand":
                continue
            if obj not in self._calibration and self._attempts.get(obj, 0) < CALIBRATION_ATTEMPTS:
                continue
            sc = self._object_scale(obj)
            if sc is None:
                continue
            locations.update(localizer.locate(crop, object_ids=[obj], scales=(sc / 1.16, sc, sc * 1.16),
                                              suppress=face))
        if "robot_hand" in localizer.object_ids:
            locations.update(localizer.locate(crop, object_ids=["robot_hand"], suppress=face))
        bins = localizer.bins(hsv)
        skin_hist = self._skin_histogram(bins, hsv, obs)
        contents: list[HandContent] = []
        yy, xx = np.mgrid[0:h, 0:w]
        for hand in obs.hands:
            if hand.visibility < HAND_VISIBILITY:
                continue
            g = _grasp_point(hand)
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
                if t.object_id == "robot_hand" or not t.chromatic:
                    continue  # hue says nothing about black, white or grey things
                prob = localizer.backproject(sub, t.object_id)
                colour = prob > 0.5
                if skin_hist is not None:
                    # Skin has the hue of apples and oranges: drop pixels whose colour is
                    # more typical of this person's face than of the object.
                    obj_hist = localizer.histogram(t.object_id).reshape(-1)
                    colour &= obj_hist[sub_bins] >= skin_hist[sub_bins]
                hit = colour & disc
                count = float(hit.sum())
                expected = self._expected_area(t.object_id, obs)
                share = min(1.0, count / expected) if expected else count / disc_area * 4.0
                loc = locations.get(t.object_id)
                if loc is not None and loc.score >= ELSEWHERE_SCORE and \
                        np.hypot(loc.centre[0] - g[0], loc.centre[1] - g[1]) > ELSEWHERE_DISTANCE * obs.scale:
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
            candidates = [o for o, v in shares.items() if v >= IN_HAND_SHARE]
            if candidates:
                rr = int(LOCAL_WINDOW * obs.scale)
                wx0, wx1 = max(0, int(g[0]) - rr), min(w, int(g[0]) + rr + 1)
                wy0, wy1 = max(0, int(g[1]) - rr), min(h, int(g[1]) + rr + 1)
                window = crop[wy0:wy1, wx0:wx1]
                for o in candidates:
                    known = self._object_scale(o)
                    if window.shape[0] < 8 or window.shape[1] < 8 or known is None:
                        continue
                    found = localizer.locate(window, object_ids=[o], scales=(known / 1.16, known, known * 1.16)).get(o)
                    if found is not None:
                        # The match must be at the hand, not a neighbour lying next to it.
                        off = np.hypot(found.centre[0] + wx0 - g[0], found.centre[1] + wy0 - g[1]) / obs.scale
                        matches[o] = found.score if off <= LOCAL_OFFSET else 0.0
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
            contents.append(HandContent(hand.side, g, shares, hand.visibility, centroids, matches))
        result = CropAnalysis(obs, tuple(contents), locations, hsv, lab)
        with self._lock:
            self._cache[key] = result
            if len(self._cache) > 64:
                self._cache.popitem(last=False)
        return result

    def _canonical(self, crop: np.ndarray) -> tuple[np.ndarray, HandObservation]:
        """The crop resampled so that the person's shoulders are :data:`CANONICAL_SCALE` pixels
        wide, with its pose: every pixel count below then means the same whatever the camera's
        resolution or distance. A person too small for the pose model is looked for again in
        a crop enlarged twice."""
        import cv2

        obs = self.hands.detect(crop)
        if not obs.found and max(crop.shape[:2]) < 2 * CANONICAL_SCALE * 2.5:
            big = cv2.resize(crop, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
            obs2 = self.hands.detect(big)
            if obs2.found:
                crop, obs = big, obs2
        if not obs.found or obs.keypoints is None:
            return crop, obs
        f = float(np.clip(CANONICAL_SCALE / obs.scale, 1.0 / MAX_RESAMPLE, MAX_RESAMPLE))
        if abs(np.log(f)) < np.log(1.2):
            return crop, obs
        h, w = crop.shape[:2]
        size = (max(8, round(w * f)), max(8, round(h * f)))
        resized = cv2.resize(crop, size, interpolation=cv2.INTER_CUBIC if f > 1 else cv2.INTER_AREA)
        kp = np.array(obs.keypoints, dtype=np.float64, copy=True)
        kp[:, 0] *= size[0] / w
        kp[:, 1] *= size[1] / h
        return resized, observation_from_keypoints(kp, size)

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

    # ------------------------------------------------------------------ support
    def _larger(self, support: str, obj: str) -> bool:
        """Is ``support`` large enough to carry ``obj``? Sizes measured in the scene (in
        shoulder widths) decide; reference crops only when the scene has not shown both,
        since references may be photographed at any zoom."""
        by_refs = self._ref_colours[support][1] >= SUPPORT_AREA_RATIO * self._ref_colours[obj][1]
        a, b = self._calibration.get(support), self._calibration.get(obj)
        if a is not None and b is not None:
            by_scene = a[0] >= SUPPORT_AREA_RATIO * b[0]
            # Reference crops cut from the camera's frames keep the objects' relative sizes;
            # crops all resized to one shape (prompt tiles, a user's photos) do not.
            return by_scene and (by_refs or not self._refs_keep_size)
        return by_refs or not self._refs_keep_size

    def _support(self, analysis: CropAnalysis, centre: tuple[float, float], obj: str,
                 object_ids: Sequence[str], radius: float) -> tuple[str, float, dict[str, float]]:
        """Which larger known object (or the table, ``""``) is under ``centre``.

        Looks at a ring just below the object (outside it and its shadow): a chromatic
        support (a light blue plate) claims the pixels of its colour model; an achromatic
        one (a black bowl) the unsaturated pixels of its lightness relative to the table's
        (so brightness changes do not matter). The support with the largest share wins
        when the share is large enough.
        """
        colours = self._ref_colours
        localizer = self._localizer
        if obj not in colours or localizer is None:
            return "", 0.0, {}
        supports = [o for o in object_ids if o != obj and o in colours and self._larger(o, obj)]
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
        ring = (d2 >= r_in**2) & (d2 <= r_out**2) & (yy >= centre[1])
        total = int(ring.sum())
        if total < 10:
            return "", 0.0, {}
        lower = lab[int(h * 0.5):, :, 0]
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
        # Pixels of the object itself (its dark side, its rim) say nothing about the support.
        own = label == len(protos) - 1
        counted = max(1, int((~own).sum()))
        shares: dict[str, float] = {o: 0.0 for o in supports}
        for i, (name, _) in enumerate(protos[:-1]):
            if name:
                shares[name] += float((label == i).sum()) / counted
        best = max(supports, key=lambda o: shares[o])
        shares[""] = max(0.0, 1.0 - sum(shares.values()))
        if shares[best] >= SUPPORT_SHARE:
            return best, shares[best], shares
        return "", shares[""], shares

    # ------------------------------------------------------------------ answer
    def answer(self, prompt: Prompt) -> ReasonerAnswer:
        start = time.perf_counter()
        ids = prompt.object_ids
        crops = [img.array for img in prompt.person_images]
        analyses = [self.analyse(c, prompt) for c in crops]
        views = prompt.context.get("views") or ()
        times = [float(getattr(v, "timestamp", prompt.timestamp)) for v in views] if len(views) == len(crops) else []
        history = tuple(prompt.context.get("history") or ())
        actor = prompt.person_id
        with self._lock:
            state = self._state.setdefault(actor, _PersonState())
            triplet, confidence, evidence = self._decide(
                prompt, analyses=analyses, history=history, state=state, ids=ids, times=times
            )
            if eval_action(triplet.action) == "hold":
                if state.held != triplet.object:
                    state.seen_held = prompt.timestamp
                state.held, state.since = triplet.object, prompt.timestamp
                state.last_place = None
                state.rest.pop(triplet.object, None)  # it rests there no more
            elif triplet.action in (Action.PLACE_DOWN.value, Action.HANDOVER.value):
                state.held = ""
                state.released[triplet.object] = prompt.timestamp
                state.last_place = triplet if triplet.action == Action.PLACE_DOWN.value else None
        evidence["crop_times"] = times
        robot = self._robot_near(analyses[-1]) if prompt.has_robot else None
        if robot is not None:
            evidence["robot_hand_distance_sw"] = round(robot, 3)
            if robot <= ROBOT_NEAR and not triplet.is_idle:
                triplet = dataclasses.replace(triplet, robot_interaction=True)
        if (triplet.object and triplet.object not in ids) or (triplet.on and triplet.on not in ids):
            # Never name an id the prompt does not offer (cannot happen; belt and braces).
            triplet, confidence = Triplet.idle(), 0.0
            evidence["reason"] = "object id not in prompt"
        return ReasonerAnswer(
            triplet=triplet,
            raw="",
            latency_s=time.perf_counter() - start,
            images=len(prompt.objects) + len(prompt.person_images),
            confidence=confidence,
            evidence=evidence,
        )

    @staticmethod
    def _robot_near(a: CropAnalysis) -> float | None:
        """Distance (shoulder widths) from the robot's hand, when it is clearly seen, to the
        person's nearest visible hand; ``None`` when it is not seen."""
        loc = a.locations.get("robot_hand")
        if loc is None or loc.score < ROBOT_SCORE or not a.contents:
            return None
        return float(min(np.hypot(loc.centre[0] - c.grasp[0], loc.centre[1] - c.grasp[1]) for c in a.contents)
                     / a.hands.scale)

    def _decide(
        self,
        prompt: Prompt,
        *,
        analyses: Sequence[CropAnalysis],
        history: Sequence[Any],
        state: _PersonState,
        ids: Sequence[str],
        times: Sequence[float],
    ) -> tuple[Triplet, float, dict[str, Any]]:
        actor = prompt.person_id
        world = replay_world(history) if history else None
        held_world = [o for o in world.held_by(actor) if o in ids] if world is not None else []
        held = held_world[0] if held_world else (state.held if state.held in ids else "")
        if world is not None and state.held and state.held not in held_world and history:
            # The record (what was written) wins over our own memory.
            held = held_world[0] if held_world else ""
        if held and held in state.let_go:
            grasped = max((row.t for row in history if row.actor == actor and row.triplet.object == held
                           and eval_action(row.triplet.action) == "hold"), default=-np.inf)
            if state.let_go[held] >= grasped and state.held != held:
                held = ""  # it went out of sight after that grasp: no longer held
        evidence: dict[str, Any] = {
            "scale_px": [round(a.hands.scale, 1) for a in analyses],
            "pose_found": [a.hands.found for a in analyses],
            "held_before": held,
            "hands": [
                {c.side: {o: round(s, 3) for o, s in c.shares.items() if s > 0.02} for c in a.contents}
                for a in analyses
            ],
        }
        if held:
            if state.held != held:
                state.seen_held = prompt.timestamp  # a hold we learn of now starts the clock
            return self._while_holding(prompt, analyses, held, ids, evidence, state, times)
        # Resting places are learnt before deciding (the window's first crops show them).
        self._update_rest(state, analyses[:-1])
        released: dict[str, float] = dict(state.released)
        for row in history:
            if row.actor == actor and row.triplet.action in (Action.PLACE_DOWN.value, "place", Action.HANDOVER.value):
                released[row.triplet.object] = max(released.get(row.triplet.object, row.t), row.t)
        return self._while_free(prompt, analyses, ids, evidence=evidence, world=world, times=times, released=released,
                                state=state)

    def _hand_tracks(
        self, analyses: Sequence[CropAnalysis], obj: str, usable: Sequence[bool]
    ) -> dict[str, list[tuple[int, HandContent]]]:
        tracks: dict[str, list[tuple[int, HandContent]]] = {}
        for i, a in enumerate(analyses):
            if not usable[i]:
                continue
            for c in a.contents:
                if c.shares.get(obj, 0.0) >= IN_HAND_SHARE:
                    tracks.setdefault(c.side, []).append((i, c))
        return tracks

    @staticmethod
    def _resting(analyses: Sequence[CropAnalysis], obj: str, usable: Sequence[bool]) -> float | None:
        """How far (shoulder widths) ``obj`` moved between the first and the last crop when
        it is clearly localised in both and did not move; else ``None``."""
        first = next((a for a, ok in zip(analyses, usable, strict=True) if ok), None)
        if first is None:
            return None
        a0, a1 = first.locations.get(obj), analyses[-1].locations.get(obj)
        if a0 is None or a1 is None or min(a0.score, a1.score) < ELSEWHERE_SCORE:
            return None
        p0, p1 = first.rel(a0.centre), analyses[-1].rel(a1.centre)
        moved = float(np.hypot(p1[0] - p0[0], p1[1] - p0[1]))
        return moved if moved < CARRY_DISTANCE else None

    @staticmethod
    def _update_rest(state: _PersonState, analyses: Sequence[CropAnalysis]) -> None:
        """Remember where each object lies when it is clearly seen away from every hand."""
        for a in analyses:
            for obj, loc in a.locations.items():
                if loc.score < REST_SCORE or a.rel(loc.centre)[1] < REST_BELOW_SHOULDERS:
                    continue  # things rest on the table, below the shoulders
                near = min((np.hypot(loc.centre[0] - c.grasp[0], loc.centre[1] - c.grasp[1]) for c in a.contents),
                           default=np.inf)
                if near > ELSEWHERE_DISTANCE * a.hands.scale:
                    state.rest[obj] = a.rel(loc.centre)

    @staticmethod
    def _still_at_rest(state: _PersonState, a: CropAnalysis, obj: str) -> float | None:
        """Distance (shoulder widths) of ``obj`` from its remembered resting place when it is
        clearly seen there now, else ``None``."""
        rest, loc = state.rest.get(obj), a.locations.get(obj)
        if rest is None or loc is None or loc.score < REST_SCORE:
            return None
        p = a.rel(loc.centre)
        d = float(np.hypot(p[0] - rest[0], p[1] - rest[1]))
        return d if d <= REST_TOLERANCE else None

    def _while_free(self, prompt: Prompt, analyses: Sequence[CropAnalysis], ids: Sequence[str], *,
                    evidence: dict[str, Any], world: Any, times: Sequence[float],
                    released: dict[str, float], state: _PersonState) -> tuple[Triplet, float, dict[str, Any]]:
        n = len(analyses)
        best: tuple[float, str, str, dict[str, Any]] | None = None
        for obj in ids:
            if world is not None and world.holder(obj) not in (None, prompt.person_id):
                continue
            # Crops from before this person last put the object down show the old carry.
            cut = released.get(obj)
            usable = [not (cut is not None and times and times[i] <= cut + 1e-6) for i in range(n)]
            for side, track in self._hand_tracks(analyses, obj, usable).items():
                idx = [i for i, _ in track]
                if n - 1 not in idx or len(idx) < 2:
                    continue  # must be in the hand now and before
                first_i, first = track[0]
                last_c = track[-1][1]
                # The object itself (its colour's centroid) must travel, not only the hand.
                c0 = first.centroids.get(obj, first.grasp)
                c1 = last_c.centroids.get(obj, last_c.grasp)
                p0 = analyses[first_i].rel(c0)
                p1 = analyses[-1].rel(c1)
                travel = float(np.hypot(p1[0] - p0[0], p1[1] - p0[1]))
                depth = p1[1]
                lifted = depth <= LIFTED_DEPTH
                share = float(np.mean([c.shares[obj] for _, c in track]))
                if travel < CARRY_DISTANCE and not lifted:
                    continue
                still = self._resting(analyses, obj, usable)
                if still is not None:
                    continue  # the localiser sees it where it was: the hand only passes by
                if self._still_at_rest(state, analyses[-1], obj) is not None:
                    continue  # it still lies where it was last seen lying
                score = share * (1.0 + min(travel, 1.0))
                ev = {"hand": side, "share": round(share, 3), "travel_sw": round(travel, 3),
                      "depth_sw": round(depth, 3), "lifted": lifted, "crops_in_hand": idx}
                if best is None or score > best[0]:
                    best = (score, obj, side, ev)
        if best is None:
            taken = self._left_rest(state, analyses, ids, world, prompt.person_id)
            if taken is not None:
                obj, ev = taken
                evidence.update(ev)
                evidence["reason"] = f"{obj} left its resting place under the {ev['hand']} hand"
                return Triplet(action=Action.GRASP.value, object=obj), 0.6, evidence
            placed = state.last_place
            if placed is not None and placed.object in ids and (world is None or world.holder(placed.object) is None):
                # Nothing new: the last placement still describes what this person did (the
                # answer repeats, so nothing is written twice).
                evidence["reason"] = f"no object moves with a hand; {placed.object} stays where it was put"
                return placed, 0.5, evidence
            evidence["reason"] = "no object moves with a hand"
            return Triplet.idle(), 0.5, evidence
        score, obj, side, ev = best
        evidence.update(ev)
        evidence["reason"] = f"{obj} in the {side} hand and carried"
        return Triplet(action=Action.GRASP.value, object=obj), min(0.95, 0.4 + score), evidence

    def _left_rest(self, state: _PersonState, analyses: Sequence[CropAnalysis], ids: Sequence[str], world: Any,
                   actor: str) -> tuple[str, dict[str, Any]] | None:
        """An object seen lying at its resting place earlier in the window, gone from there in
        the last two crops and seen nowhere else, after a hand of this person reached it and
        left again: taken.

        Needs no view of the object in the hand, which a hand covers and a small or distant
        crop blurs; objects lying on a table are easy to see."""
        n = len(analyses)
        if n < 3:
            return None
        for obj in ids:
            rest = state.rest.get(obj)
            if rest is None or (world is not None and world.holder(obj) not in (None, actor)):
                continue
            seen = [self._still_at_rest(state, a, obj) is not None for a in analyses]
            if not any(seen[: n - 2]) or seen[-1] or seen[-2]:
                continue
            lying = False
            for a in analyses[-2:]:
                loc = a.locations.get(obj)
                if loc is not None and loc.score >= ELSEWHERE_SCORE and all(
                        np.hypot(loc.centre[0] - c.grasp[0], loc.centre[1] - c.grasp[1]) > ELSEWHERE_DISTANCE
                        * a.hands.scale for c in a.contents):
                    lying = True  # seen lying elsewhere, away from the hands
            if lying:
                continue
            reach = [(float(np.hypot(a.rel(c.grasp)[0] - rest[0], a.rel(c.grasp)[1] - rest[1])), c.side)
                     for a in analyses[n - 3:] for c in a.contents]
            if not reach:
                continue
            dist, side = min(reach)
            # The hand must have left the place again: a hand still there may only hide it.
            gone = all(float(np.hypot(analyses[-1].rel(c.grasp)[0] - rest[0], analyses[-1].rel(c.grasp)[1] - rest[1]))
                       > REACH_DISTANCE for c in analyses[-1].contents)
            if dist <= REACH_DISTANCE and gone:
                return obj, {"hand": side, "rest_sw": [round(v, 3) for v in rest], "reach_sw": round(dist, 3),
                             "at_rest": seen}
        return None

    def _object_radius(self, obj: str, analysis: CropAnalysis) -> float:
        """The object's expected radius in this crop's pixels (silhouette as a disc)."""
        area = self._expected_area(obj, analysis.hands)
        if not area:
            return 0.15 * analysis.hands.scale
        return float(np.sqrt(area / np.pi))

    def _place(self, a: CropAnalysis, centre: tuple[float, float], held: str, ids: Sequence[str],
               evidence: dict[str, Any], why: str) -> tuple[Triplet, float, dict[str, Any]] | None:
        support, share, shares = self._support(a, centre, held, ids, self._object_radius(held, a))
        evidence["support_shares"] = {k: round(v, 3) for k, v in shares.items()}
        if support:
            evidence["reason"] = f"{held} {why} on {support}"
            return Triplet(action=Action.PLACE_DOWN.value, object=held, on=support), min(0.9, 0.4 + share), evidence
        return None

    def _while_holding(self, prompt: Prompt, analyses: Sequence[CropAnalysis], held: str, ids: Sequence[str],
                       evidence: dict[str, Any], state: _PersonState,
                       times: Sequence[float] = ()) -> tuple[Triplet, float, dict[str, Any]]:
        keep = Triplet(action=Action.GRASP.value, object=held)
        n = len(analyses)
        last = analyses[-1]
        in_hand = [any(c.shares.get(held, 0.0) >= IN_HAND_SHARE for c in a.contents) for a in analyses]
        # Released: out of every hand in the last two crops and seen lying away from the hands.
        loc = last.locations.get(held)
        if n >= 2 and not in_hand[-1] and not in_hand[-2] and loc is not None and loc.score >= RELEASE_SCORE:
            far = min((np.hypot(loc.centre[0] - c.grasp[0], loc.centre[1] - c.grasp[1]) for c in last.contents),
                      default=np.inf) / last.hands.scale
            depth = last.rel(loc.centre)[1]
            evidence.update({"located": [round(v, 1) for v in loc.centre], "location_score": round(loc.score, 3),
                             "hand_distance_sw": round(float(far), 3), "depth_sw": round(depth, 3)})
            last_seen = state.last_pos
            rel = last.rel(loc.centre)
            near_last = last_seen is None or float(np.hypot(rel[0] - last_seen[0], rel[1] - last_seen[1])) \
                <= RELEASE_NEAR_LAST
            evidence["near_last_seen"] = near_last
            if far > RELEASE_DISTANCE and depth >= TABLE_DEPTH and near_last:
                placed = self._place(last, loc.centre, held, ids, evidence, "left lying away from the hand")
                if placed is not None:
                    return placed
                evidence["reason"] = f"{held} left lying on the table"
                return Triplet(action=Action.PLACE_DOWN.value, object=held), 0.5, evidence
        # Where is the held object now? In whichever hand has most of its colour.
        for i in range(n - 1, max(-1, n - 3), -1):
            a = analyses[i]
            cands = [c for c in a.contents if c.shares.get(held, 0.0) >= IN_HAND_SHARE]
            if not cands:
                continue
            c = max(cands, key=lambda c: c.shares[held])
            centre = c.centroids.get(held, c.grasp)
            state.last_pos = a.rel(centre)
            state.seen_held = max(state.seen_held, times[i] if len(times) == n else prompt.timestamp)
            depth = a.rel(centre)[1]
            evidence.update({"hand": c.side, "share": round(c.shares[held], 3), "depth_sw": round(depth, 3),
                             "crop": i})
            if depth < TABLE_DEPTH:
                evidence["reason"] = f"{held} still in the {c.side} hand above the table"
                return keep, 0.7, evidence
            placed = self._place(a, centre, held, ids, evidence, "down at table height")
            if placed is not None:
                return placed
            evidence["reason"] = f"{held} at table height, in hand, no support under it yet"
            return keep, 0.5, evidence
        unseen = prompt.timestamp - state.seen_held
        evidence["unseen_s"] = round(unseen, 2)
        hands_seen = any(c.visibility >= HAND_VISIBILITY for c in last.contents)
        if unseen >= HOLD_DECAY_S and hands_seen:
            # Belief decays: one missed release must not freeze the person for good.
            state.let_go[held] = prompt.timestamp
            state.held = ""
            evidence["reason"] = f"{held} not seen in a hand for {unseen:.1f} s: no longer held"
            return Triplet.idle(), 0.3, evidence
        evidence["reason"] = f"{held} not seen in a hand; still held (world state)"
        return keep, 0.4, evidence


@register_backend("local")
def _factory(arg: str, options: dict[str, Any]) -> Reasoner:
    return LocalReasoner(options)
