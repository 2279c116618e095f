"""What the ``local`` reasoner measures in a person crop: a perception component.

:class:`CropMeasurer` turns one person crop into a
:class:`~carma.perception.crops_types.CropMeasurement`, with no decision in it. The
measurement is put together from these pieces, each its own module:

* **view** (:mod:`carma.perception.crops_view`): the crop turned upright by quarter turns
  when the person's shoulder line says "down" is to a side, resampled so that the
  shoulders are :data:`~carma.perception.crops_view.CANONICAL_SCALE` pixels wide, and its
  padding (rows and columns copied from the edge) marked as no scene; the roll that
  remains is learnt per person (:attr:`CropMeasurement.roll`, the median over their crops)
  and positions are measured along the person's own "down"; so is the view of the table
  (:attr:`CropMeasurement.depth_factor`: a camera looking down on it shows it closer below
  the shoulders, and depths are stretched back); a measurement keeps the view of the moment
  it was made, :meth:`CropMeasurer.current_view` gives the one learnt since;
* **lighting** (:mod:`carma.perception.colour`): white balance from the table, for the crop
  and the reference crops alike (statistics from the scene pixels only); then the crop's
  levels, and a gamma read off the room behind the person above their shoulders (the
  person segmentation left out; per person, the median over their crops so far), so their
  clothes do not set it;
* **object scale** (:mod:`carma.perception.crops_scale`): each object's size relative to
  the person, learnt from confident localisations on the table, per person (the
  ``person`` given to :meth:`CropMeasurer.measure`);
* **object locations**: where each coloured object (and the robot's hand) is, at its
  learnt scale, the face left out (skin and hair have the colours of fruit);
* **clothes** (:mod:`carma.perception.crops_clothes`): the colours of the person's chest,
  learnt per person over their crops;
* **hand contents** (:mod:`carma.perception.crops_hands`): per hand, which object it holds,
  by colour share at the grasp point (the person's skin and clothes colours left out) and
  then whole appearance;
* on demand: **bodies** (:mod:`carma.perception.crops_bodies`: person segmentation and hand
  landmarks; is a place covered, what colour it shows), **support**
  (:mod:`carma.perception.crops_support`: what a placed object stands on), **tilt**
  (:mod:`carma.perception.crops_shape`: how far a held cup is turned).

Lengths are in shoulder widths, colour shares in [0, 1]. Assumptions: a person at a table
seen from the front or from above, the table top the brightest surface in view, reference
crops taken with the same camera (when they are all one size, as prompt tiles are, their
sizes are not compared). When the pose is not found the crop is measured at a fallback
scale and reports ``hands.found = False`` (no hands, so nothing in them).
"""

from __future__ import annotations

import dataclasses
import hashlib
import threading
from collections.abc import Sequence

import numpy as np

from carma.errors import PerceptionError
from carma.perception import crops_shape
from carma.perception.colour import balance, normalise_lighting
from carma.perception.crops_bodies import BodyMap, colour_at
from carma.perception.crops_clothes import ClothingModel, chest_mask
from carma.perception.crops_hands import hand_contents, skin_histogram
from carma.perception.crops_scale import SceneScale, probe_scales
from carma.perception.crops_support import larger, reference_colours, support
from carma.perception.crops_types import (
    ELSEWHERE_DISTANCE,
    ELSEWHERE_SCORE,
    HAND_VISIBILITY,
    IN_HAND_SHARE,
    REST_BELOW_SHOULDERS,
    CropMeasurement,
    HandContent,
    grasp_point,
)
from carma.perception.crops_view import (
    CANONICAL_SCALE,
    ROLL_NOISE,
    ROLL_QUORUM,
    ROLL_SPREAD,
    canonical_view,
    content_mask,
    foreshortening,
    person_roll,
    table_line,
    upright_view,
)
from carma.perception.hands import L_SHOULDER, NOSE, R_SHOULDER, HandDetector, HandObservation
from carma.perception.imagecache import ImageCache
from carma.perception.localize import WIDE_SCALES, ObjectLocalizer, ObjectLocation
from carma.perception.segmentation import PersonSegmenter
from carma.types import ROBOT_HAND

#: Radius (shoulder widths) around the nose where no object is looked for: skin and hair
#: have the colours of fruit.
FACE_RADIUS = 0.7

#: The robot's hand (caption ``robot_hand``) localised this well within ROBOT_NEAR shoulder
#: widths of one of the person's hands takes part in what the person does.
ROBOT_SCORE = 0.6
ROBOT_NEAR = 0.5

#: Reference crops whose pixels differ by at most this many grey levels on average are the
#: same references re-encoded: each recorded prompt mosaic carries its own JPEG copy of the
#: tiles (0.00-0.03 apart from one mosaic to the next), and a re-encoding at JPEG quality 50
#: or better moves scene_009's references by 0.7-2.7; another camera's white balance,
#: lighting or objects move them by tens.
REENCODED_GREY = 3.0

#: Fewest crops of a person with a pose for their median size to tell a phantom skeleton
#: (the pose model's guess at a body it does not see) from the person: two prompts' crops.
SIZE_QUORUM = 8

#: An object whose size is not known yet is taken as a disc of this radius (shoulder widths:
#: a fruit's).
DEFAULT_OBJECT_RADIUS = 0.15


class CropMeasurer:
    """Measures person crops against one set of reference crops (see the module docstring)."""

    def __init__(self, hands: HandDetector | None = None, segmenter: PersonSegmenter | None = None) -> None:
        self.hands = hands or HandDetector()
        self.bodies = BodyMap(segmenter)
        self._localizer: ObjectLocalizer | None = None
        self._localizer_key = ""
        self._references: list[tuple[str, np.ndarray]] = []
        #: Per reference: median colour, silhouette area, its table's lightness.
        self.ref_colours: dict[str, tuple[np.ndarray, float, float]] = {}
        self._cache: ImageCache[CropMeasurement] = ImageCache(64)
        #: Per person (the ``person`` given to :meth:`measure`), the objects' learnt sizes:
        #: an object on the table measures differently in shoulder widths of a person near
        #: the camera and of one across the table.
        self.scales: dict[str, SceneScale] = {}
        #: Per person, the colours of their clothes, learnt from their crops' chests.
        self.clothes: dict[str, ClothingModel] = {}
        #: Per person, their roll (radians) in each of their crops so far: the camera's roll
        #: (or the side the table is on) is the person's typical one, not one crop's.
        self.rolls: dict[str, list[float]] = {}
        #: Per person, where the table began below their shoulders in each crop so far
        #: (shoulder widths): the camera's view of the table is the person's typical one.
        self.table_lines: dict[str, list[float]] = {}
        #: ... and the foreshortening taken from them so far (kept near its bound, see
        #: :data:`~carma.perception.crops_view.VIEW_RETURN`).
        self.views: dict[str, float] = {}
        #: Per person, their shoulder width (pixels of the crop as given) in each crop with a
        #: pose so far: one person's size changes slowly, a phantom skeleton's does not.
        self.sizes: dict[str, list[float]] = {}
        #: Per person, the median level of the room behind them (above their shoulders) in
        #: each crop so far: the gamma is the camera's, not that of what one crop's pose hides.
        self.levels: dict[str, list[float]] = {}
        self._refs_keep_size = True
        self._lock = threading.RLock()

    @property
    def localizer(self) -> ObjectLocalizer | None:
        return self._localizer

    def close(self) -> None:
        self.hands.close()
        self.bodies.close()

    def set_references(self, references: Sequence[tuple[str, np.ndarray]]) -> ObjectLocalizer:
        """Use these reference crops (id, BGR image) from now on.

        Another set is another scene: what was learnt (the objects' sizes, the persons'
        clothes and rolls, the cache) starts afresh. The same set re-encoded
        (:data:`REENCODED_GREY`) is the same camera and the same people: their clothes and
        rolls are kept (a roll needs :data:`~carma.perception.crops_view.ROLL_QUORUM` crops,
        more than one prompt's four). The objects' sizes are learnt afresh even then: kept,
        they let the hand rules judge a prompt mosaic's tiles by sizes matched in other
        mosaics, and configuration 4 of scene_009's prompts fell from 16 to 13 of 22."""
        # References are white-balanced like the crops, so both speak of the same colours
        # whatever the camera's balance.
        key = hashlib.blake2b(
            b"".join(np.ascontiguousarray(a).tobytes() + str(a.shape).encode() + i.encode() for i, a in references),
            digest_size=16,
        ).hexdigest()
        if self._localizer is None or key != self._localizer_key:
            same_scene = self._same_references(references)
            self._localizer = ObjectLocalizer([(i, balance(a)) for i, a in references], scales=WIDE_SCALES)
            self._localizer_key = key
            self._references = [(i, np.asarray(a)) for i, a in references]
            self._cache.clear()
            self._refs_keep_size = len({a.shape[:2] for _, a in references}) > 1
            self.scales = {}
            if not same_scene:
                self.clothes = {}
                self.rolls = {}
                self.table_lines = {}
                self.views = {}
                self.sizes = {}
                self.levels = {}
            self.ref_colours = reference_colours(self._localizer)
        return self._localizer

    def _same_references(self, references: Sequence[tuple[str, np.ndarray]]) -> bool:
        """Are these the references in use, up to a re-encoding (the same ids and sizes, the
        pixels within :data:`REENCODED_GREY` on average)?"""
        old = self._references
        if not old or [i for i, _ in old] != [i for i, _ in references]:
            return False
        for (_, a), (_, b) in zip(old, references, strict=True):
            if a.shape != b.shape:
                return False
            if float(np.mean(np.abs(a.astype(np.int16) - np.asarray(b).astype(np.int16)))) > REENCODED_GREY:
                return False
        return True

    def scale_of(self, person: str = "") -> SceneScale:
        """What is learnt about the objects' sizes relative to ``person``."""
        with self._lock:
            return self.scales.setdefault(person, SceneScale(refs_keep_size=self._refs_keep_size))

    @property
    def scale(self) -> SceneScale:
        """The sizes learnt for the unnamed person (crops measured without ``person``)."""
        return self.scale_of("")

    def expected_area(self, obj: str, analysis: CropMeasurement) -> float | None:
        """The object's silhouette area in pixels of ``analysis``'s crop."""
        return self.scale_of(analysis.person).expected_area(obj, analysis.hands, self._localizer)

    def object_scale(self, obj: str, person: str = "") -> float | None:
        """The object's scale relative to its reference crop in this scene (or the typical one)."""
        return self.scale_of(person).object_scale(obj)

    def measure(self, crop: np.ndarray, person: str = "") -> CropMeasurement:
        """Hands, hand contents and object locations in one person crop (cached by pixel
        content: a crop is in up to four prompts).

        The pose is measured on the crop itself even where the person tracker has one: the
        tracker's shoulder width agrees (x1.00 at the median on scene_009's recording), but
        its wrists lie 0.07 shoulder widths off at the median and 0.41 at p90
        (``benchmarks/bench_perception.py``), as much as the hand rules' distances."""
        if self._localizer is None:
            raise PerceptionError("set_references() before measure()")
        return self._cache.get(crop, lambda c: self._measure(c, person))

    def _measure(self, crop: np.ndarray, person: str) -> CropMeasurement:
        import cv2

        localizer = self._localizer
        assert localizer is not None  # measure() checked
        crop, obs, factor = canonical_view(crop, self.hands)
        content = content_mask(crop)
        # The room behind the person, above their shoulders, sets the gamma: not their
        # clothes, nor how much of the view the table fills (see colour.py). The pose
        # is the crop's own, measured before any lighting change.
        around = content & ~self.bodies.segmenter.mask(crop)
        if obs.found and obs.keypoints is not None:
            around[max(0, int(min(obs.keypoints[L_SHOULDER, 1], obs.keypoints[R_SHOULDER, 1]))) :] = False
        crop = normalise_lighting(crop, mask=content, levels=around, typical=lambda m: self._typical_level(person, m))
        hsv = cv2.cvtColor(crop, cv2.COLOR_BGR2HSV)
        lab = cv2.cvtColor(crop, cv2.COLOR_BGR2LAB)
        h, w = crop.shape[:2]
        face = np.zeros((h, w), np.uint8)
        if obs.found and obs.keypoints is not None:
            nx, ny = obs.keypoints[NOSE, :2]
            cv2.circle(face, (int(nx), int(ny)), max(2, int(FACE_RADIUS * obs.scale)), (1,), -1)
        scale = self.scale_of(person)
        roll = self._roll(person, obs)
        depth_factor = self._view(person, table_line(lab, content, obs, roll))
        # One padded pyramid of the crop serves every object and scale looked for in it.
        prepared = localizer.prepare(crop, suppress=face)
        with self._lock:
            scale.calibrate(prepared, obs, localizer, roll, body=lambda: self.bodies.person(crop))
        # Localise every fruit-like (chromatic) object at its known scale; one never seen
        # clearly enough to calibrate is searched at the scene's typical scale once the
        # calibration attempts are used up.
        locations: dict[str, ObjectLocation] = {}
        for t in localizer.templates:
            obj = t.object_id
            if not t.chromatic or obj == ROBOT_HAND or not scale.given_up(obj):
                continue
            sc = scale.object_scale(obj)
            if sc is None:
                continue
            locations.update(localizer.locate(prepared, object_ids=[obj], scales=probe_scales(sc)))
        robot = next((t for t in localizer.templates if t.object_id == ROBOT_HAND), None)
        if robot is not None:
            scales = SceneScale.plausible_scales(robot, obs)
            locations.update(localizer.locate(prepared, object_ids=[ROBOT_HAND], scales=scales))
        # What this person wears, from this crop's chest and every earlier one of theirs.
        chest = chest_mask(obs, (h, w), content)
        bins = localizer.bins(hsv)
        with self._lock:
            model = self.clothes.setdefault(person, ClothingModel())
            model.learn(bins, hsv, chest)
            clothes = model.colours()
        contents = hand_contents(localizer, scale, crop, hsv, content, obs, locations, clothes, bins)
        measured = CropMeasurement(
            obs, tuple(contents), locations, hsv, lab, crop, content, factor, person, roll, depth_factor
        )
        if measured.person_px:
            with self._lock:
                self.sizes.setdefault(person, []).append(measured.person_px)
        return measured

    def _typical_level(self, person: str, level: float) -> float:
        """The median of ``level`` and the person's crops' levels so far (see
        :func:`~carma.perception.colour.normalise_lighting`)."""
        with self._lock:
            seen = self.levels.setdefault(person, [])
            seen.append(level)
            return float(np.median(seen))

    def current_view(self, person: str) -> tuple[float, float]:
        """The person's roll and foreshortening as learnt from all their crops so far.

        A crop keeps the view learnt when it was measured (it is cached, and is in up to four
        prompts); the view changes once enough crops agree on it (:data:`ROLL_QUORUM`,
        :data:`~carma.perception.crops_view.VIEW_QUORUM`), and crops measured on either side
        of that moment would disagree by the whole correction (a still hand read as moving
        0.7 shoulder widths). The decision re-expresses every crop in this view
        (:meth:`CropMeasurement.in_view`)."""
        with self._lock:
            rolls = self.rolls.get(person, [])
            return self._typical_roll(rolls), self.views.get(person, 1.0)

    def typical_size(self, person: str) -> float | None:
        """The person's median shoulder width (pixels of the crop as given) over their crops
        with a pose so far; ``None`` before :data:`SIZE_QUORUM` of them."""
        with self._lock:
            seen = self.sizes.get(person, [])
            return float(np.median(seen)) if len(seen) >= SIZE_QUORUM else None

    def _view(self, person: str, line: float | None) -> float:
        """The person's foreshortening over their crops so far, this one's table ``line``
        included (see :func:`~carma.perception.crops_view.foreshortening`)."""
        with self._lock:
            seen = self.table_lines.setdefault(person, [])
            if line is not None:
                seen.append(line)
            self.views[person] = foreshortening(seen, self.views.get(person, 1.0))
            return self.views[person]

    def _roll(self, person: str, obs: HandObservation) -> float:
        """The person's typical roll (radians) over their crops so far, this one included;
        0 within :data:`~carma.perception.crops_view.ROLL_NOISE` (a lean, not a camera), and
        0 before :data:`~carma.perception.crops_view.ROLL_QUORUM` crops agree on it within
        :data:`~carma.perception.crops_view.ROLL_SPREAD` (scattered rolls are pose errors)."""
        with self._lock:
            seen = self.rolls.setdefault(person, [])
            now = person_roll(obs) if obs.found else None
            if now is not None:
                seen.append(now)
            return self._typical_roll(seen)

    @staticmethod
    def _typical_roll(seen: list[float]) -> float:
        if len(seen) < ROLL_QUORUM:
            return 0.0
        typical = float(np.median(seen))
        spread = float(np.degrees(np.median(np.abs(np.array(seen) - typical))))
        return typical if abs(np.degrees(typical)) > ROLL_NOISE and spread <= ROLL_SPREAD else 0.0

    def colour_at(
        self,
        analysis: CropMeasurement,
        obj: str,
        point: tuple[float, float],
        radius_sw: float,
        search_sw: float = 0.0,
    ) -> float | None:
        """The share of a disc about ``point`` (or the best below it within ``search_sw``)
        in ``obj``'s colour (see :func:`~carma.perception.crops_bodies.colour_at`)."""
        return colour_at(self._localizer, analysis, obj, point, radius_sw, search_sw)

    def covered(self, analysis: CropMeasurement, point: tuple[float, float], radius_sw: float) -> float:
        """The share of a disc about ``point`` that someone's body covers (see
        :meth:`~carma.perception.crops_bodies.BodyMap.covered`)."""
        return self.bodies.covered(analysis, point, radius_sw)

    def larger(self, support: str, obj: str, person: str = "") -> bool:
        """Is ``support`` large enough to carry ``obj``? (see
        :func:`~carma.perception.crops_support.larger`)."""
        return larger(self.ref_colours, self.scale_of(person), support, obj)

    def support(
        self, analysis: CropMeasurement, centre: tuple[float, float], obj: str, object_ids: Sequence[str], radius: float
    ) -> tuple[str, float, dict[str, float]]:
        """Which larger known object (or the table, ``""``) is under ``centre`` (see
        :func:`~carma.perception.crops_support.support`)."""
        if self._localizer is None:
            return "", 0.0, {}
        return support(self.ref_colours, self.scale_of(analysis.person), analysis, centre, obj, object_ids, radius)

    def locate_near(
        self, analysis: CropMeasurement, obj: str, point: tuple[float, float], radius: float
    ) -> ObjectLocation | None:
        """``obj`` looked for at its known scale only within ``radius`` shoulder widths of
        ``point`` (shoulder-relative, as :meth:`CropMeasurement.rel` gives): where it was
        last seen, a small neighbourhood, so a weaker match means more than one anywhere in
        the crop. ``None`` when the object's scale is unknown or the window is empty."""
        localizer, image, known = self._localizer, analysis.image, self.object_scale(obj, analysis.person)
        if localizer is None or image is None or known is None:
            return None
        cx, cy = analysis.pixel(point)
        h, w = image.shape[:2]
        r = int(radius * analysis.sw)
        x0, x1 = max(0, int(cx) - r), min(w, int(cx) + r + 1)
        y0, y1 = max(0, int(cy) - r), min(h, int(cy) + r + 1)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        loc = localizer.locate(image[y0:y1, x0:x1], object_ids=[obj], scales=probe_scales(known)).get(obj)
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
        its reference pose, and how elongated its visible part is (see
        :func:`~carma.perception.crops_shape.tilt`); ``None``: no evidence either way."""
        localizer = self._localizer
        if localizer is None:
            return None
        skin = skin_histogram(localizer.bins(analysis.hsv), analysis.hsv, analysis.hands)
        return crops_shape.tilt(localizer, analysis.hsv, obj, centre, self.object_radius(obj, analysis), skin)

    def locate_known(self, analysis: CropMeasurement, obj: str) -> ObjectLocation | None:
        """``obj`` looked for in the whole crop at its known (or the scene's typical) scale,
        achromatic objects included (the per-crop localisation covers coloured ones only)."""
        loc = analysis.locations.get(obj)
        if loc is not None:
            return loc
        localizer, image, known = self._localizer, analysis.image, self.object_scale(obj, analysis.person)
        if localizer is None or image is None or known is None:
            return None
        return localizer.locate(image, object_ids=[obj], scales=probe_scales(known)).get(obj)

    @staticmethod
    def robot_near(a: CropMeasurement) -> float | None:
        """Distance (shoulder widths) from the robot's hand, when it is clearly seen, to the
        person's nearest visible hand; ``None`` when it is not seen."""
        loc = a.locations.get(ROBOT_HAND)
        if loc is None or loc.score < ROBOT_SCORE or not a.contents:
            return None
        return float(min(np.hypot(loc.centre[0] - c.grasp[0], loc.centre[1] - c.grasp[1]) for c in a.contents) / a.sw)

    def object_radius(self, obj: str, analysis: CropMeasurement) -> float:
        """The object's expected radius in this crop's pixels (silhouette as a disc)."""
        area = self.expected_area(obj, analysis)
        if not area:
            return DEFAULT_OBJECT_RADIUS * analysis.sw
        return float(np.sqrt(area / np.pi))


__all__ = [
    "CANONICAL_SCALE",
    "ELSEWHERE_DISTANCE",
    "ELSEWHERE_SCORE",
    "HAND_VISIBILITY",
    "IN_HAND_SHARE",
    "REST_BELOW_SHOULDERS",
    "ROBOT_NEAR",
    "CropMeasurement",
    "CropMeasurer",
    "HandContent",
    "content_mask",
    "grasp_point",
    "upright_view",
]
