"""What a person crop's measurement holds: the containers the ``local`` reasoner reads.

:class:`CropMeasurement` is one crop measured by :class:`~carma.perception.crops.CropMeasurer`
(pixels of the canonical crop: the person's shoulders :data:`~carma.perception.crops_view.CANONICAL_SCALE`
pixels wide); :class:`HandContent` is what one hand holds in it. Lengths that leave this
module are in shoulder widths (:meth:`CropMeasurement.rel`), colour shares in [0, 1].

The thresholds here are the ones both the measurement and the decision use.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from carma.perception.hands import Hand, HandObservation
from carma.perception.localize import ObjectLocation

#: Radius (shoulder widths) of the disc around a hand's grasp point that is searched for a
#: held object: a fruit in a hand (about 0.2 shoulder widths across) plus the fingers' spread.
HAND_RADIUS = 0.25

#: Share of the object's expected visible area (its silhouette at the scene's scale) that
#: must be in the disc, in its colour, for the object to be "in" the hand (a hand covers
#: up to about half of an apple).
IN_HAND_SHARE = 0.30

#: Appearance match score (shape and colour, right at the hand) an object needs to count as
#: held when its colour alone is shared with another candidate.
LOCAL_SCORE = 0.35

#: An object localised this well farther than ELSEWHERE_DISTANCE (shoulder widths) from a
#: hand is resting there, so the colour near that hand is something else (shadowed skin,
#: another fruit).
ELSEWHERE_SCORE = 0.65
ELSEWHERE_DISTANCE = 0.6

#: Objects rest on the table: a resting place is at least this far (shoulder widths) below
#: the shoulders (a seated or standing person's table is below the chest).
REST_BELOW_SHOULDERS = 0.5

#: Minimum pose visibility of a hand that is reasoned about (below it the pose model guesses
#: a hand it does not see).
HAND_VISIBILITY = 0.25

#: Where a held object sits, as a share of the wrist-to-palm vector beyond the palm: the
#: fingers close around it just past the palm.
GRASP_BEYOND_PALM = 0.6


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
    #: Whose crop it is (as given to the measurer; object sizes are learnt per person).
    person: str = ""
    #: The person's roll in the crop (radians, clockwise on screen positive; learnt per
    #: person, see :func:`~carma.perception.crops_view.person_roll`): their "down" is
    #: ``(-sin roll, cos roll)`` in pixels, along which every depth here is measured.
    roll: float = 0.0
    #: Depths below the shoulders in this crop over those of the nominal view (learnt per
    #: person from where the table begins, see :func:`~carma.perception.crops_view.table_line`):
    #: a camera looking down on the table shows them shorter. :meth:`rel` undoes it.
    depth_factor: float = 1.0
    #: The shoulder width (pixels of this canonical crop) positions are measured in
    #: (:meth:`rel`); ``None``: this crop's own pose's. See :meth:`in_unit`.
    unit: float | None = None

    @property
    def person_px(self) -> float | None:
        """The person's shoulder width in pixels of the crop as given (``None``: no pose)."""
        return self.hands.scale / self.resample if self.hands.found else None

    def in_view(self, roll: float, depth_factor: float) -> CropMeasurement:
        """This measurement with its positions read in another (later learnt) view of the
        person; what was measured in the pixels stays."""
        if roll == self.roll and depth_factor == self.depth_factor:
            return self
        return replace(self, roll=roll, depth_factor=depth_factor)

    @property
    def sw(self) -> float:
        """Pixels of this canonical crop per shoulder width, the unit of :meth:`rel`."""
        return self.unit or self.hands.scale

    def in_unit(self, person_px: float) -> CropMeasurement:
        """This measurement with positions measured in a shoulder width of ``person_px``
        (pixels of the crop as given) instead of its own pose's."""
        return replace(self, unit=person_px * self.resample)

    def rel(self, point: tuple[float, float]) -> tuple[float, float]:
        """``point`` in shoulder widths from the shoulders' mid-point, along the person's
        shoulder line and their "down" (y grows towards the table; see :attr:`roll`), depths
        as a view from the front would show them (:attr:`depth_factor`)."""
        sx, sy = self.hands.shoulders or (self.hands.image_size[0] / 2.0, 0.0)
        x, y = body_frame((point[0] - sx) / self.sw, (point[1] - sy) / self.sw, self.roll)
        return x, y / self.depth_factor

    def pixel(self, point: tuple[float, float]) -> tuple[float, float]:
        """The inverse of :meth:`rel`: a shoulder-relative ``point`` in pixels of this crop."""
        sx, sy = self.hands.shoulders or (self.hands.image_size[0] / 2.0, 0.0)
        x, y = body_frame(point[0], point[1] * self.depth_factor, -self.roll)
        return sx + x * self.sw, sy + y * self.sw


def body_frame(dx: float, dy: float, roll: float) -> tuple[float, float]:
    """An image offset (``dx``, ``dy``) along the shoulder line and the person's "down" of a
    person rolled by ``roll`` radians (``-roll`` turns it back)."""
    if not roll:
        return dx, dy
    c, s = float(np.cos(roll)), float(np.sin(roll))
    return c * dx + s * dy, -s * dx + c * dy


def grasp_point(hand: Hand) -> tuple[float, float]:
    """Where a held object sits: just beyond the palm, towards the fingers."""
    px, py = hand.palm
    wx, wy = hand.wrist
    return (px + GRASP_BEYOND_PALM * (px - wx), py + GRASP_BEYOND_PALM * (py - wy))


def distance(p: tuple[float, float], q: tuple[float, float]) -> float:
    """Euclidean distance of two points (pixels or shoulder widths, as given)."""
    return float(np.hypot(p[0] - q[0], p[1] - q[1]))


__all__ = [
    "ELSEWHERE_DISTANCE",
    "ELSEWHERE_SCORE",
    "HAND_RADIUS",
    "HAND_VISIBILITY",
    "IN_HAND_SHARE",
    "LOCAL_SCORE",
    "REST_BELOW_SHOULDERS",
    "CropMeasurement",
    "HandContent",
    "body_frame",
    "distance",
    "grasp_point",
]
