"""What the ``local`` reasoner remembers per person, and the checks on a window of crops
that every rule shares.

* :class:`PersonState`: what the person holds, where objects lay, what their hands held per
  crop (other people's prompts read it for a handover);
* :func:`consistent_poses`: a crop whose pose has another size than the window's others is
  a failed detection and is measured as showing nothing;
* :func:`body_scale_change`: how much the person turned or moved in depth over the window;
  positions relative to the shoulders measure a carry only while that stays within
  :data:`BODY_SCALE_CHANGE`;
* :func:`steady_unit`: while it stays within the pose's error, one shoulder width (the
  window's median) measures every crop, so that error is not read as motion;
* resting places (:func:`update_rest`, :func:`still_at_rest`): where each object lies when
  clearly seen away from every hand.

Lengths are in shoulder widths relative to the shoulders' mid-point (y grows downwards),
times in seconds of crop time.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from carma.perception.crops import ELSEWHERE_DISTANCE, IN_HAND_SHARE, REST_BELOW_SHOULDERS, CropMeasurement
from carma.perception.crops_types import distance
from carma.types import Triplet

#: What a rule decides: the triplet, its confidence and the evidence for it.
Decision = tuple[Triplet, float, dict[str, Any]]

#: How far (shoulder widths, relative to the shoulders) a hand must travel with the object
#: in it between two crops of the window for the object to count as taken.
CARRY_DISTANCE = 0.30

#: Objects a person at a table handles lie up to about this far (shoulder widths) from the
#: shoulders.
REACH_SPAN = 1.5

#: Positions relative to the shoulders measure a carry only while the person's size in the
#: crop holds: when the shoulder width changes by a factor ``k`` (the person turns, stands
#: up, walks towards or away from the camera) an object lying still REACH_SPAN away seems
#: to move by ``REACH_SPAN * (1 - 1/k)``; at this factor that is CARRY_DISTANCE. Beyond
#: it, no carry is judged from the window.
BODY_SCALE_CHANGE = 1.0 / (1.0 - CARRY_DISTANCE / REACH_SPAN)

#: How far (pixels of the crop as given) the pose model may place a shoulder: a person
#: seen small (a distant camera, prompt tiles) has a noisier shoulder width, so the bound
#: above widens by the ratio this error allows.
POSE_PX_ERROR = 2.0

#: A person's shoulder width does not change by more than this factor between crops a
#: fraction of a second apart: a crop whose pose says otherwise (a mis-detected, tiny or
#: huge skeleton) is measured as showing nothing.
POSE_SCALE_JUMP = 1.5

#: Fewest crops with a pose for their median to tell a failed pose from the others.
POSE_QUORUM = 3

#: An object seen within this distance (shoulder widths) of where it last lay has not moved.
REST_TOLERANCE = 0.35

#: Localisation score that counts as "seen lying there" for the resting-place memory (a
#: position match is required as well, so this may be lower than ELSEWHERE_SCORE).
REST_SCORE = 0.5

#: A hand this close (shoulder widths) to where an object lay has reached it.
REACH_DISTANCE = 0.4

#: An object seen in this person's hand and in another person's hand in crops at most this
#: far apart (seconds) is in both hands: being handed over.
HANDOVER_SYNC = 0.5

#: How long (seconds of crop time) what a person's hands held is remembered for that.
SIGHTINGS_S = 10.0

#: Two crop times this close (seconds) are one moment (times are written with microseconds).
SAME_TIME = 1e-6


@dataclass
class PersonState:
    """What the reasoner believes about one person, learnt from that person's prompts."""

    held: str = ""
    released: dict[str, float] = field(default_factory=dict)
    #: Where (shoulder-relative) the held object was last seen in the hand.
    last_pos: tuple[float, float] | None = None
    #: Per object, where it was last seen lying clearly, away from the hands.
    rest: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: When the held object was last seen in a hand.
    seen_held: float = 0.0
    #: When the held object was taken: this reasoner's grasp answer, else the record's
    #: latest grasp of it (0: not known).
    held_since: float = 0.0
    #: Per object, when this person was judged to hold it no longer (not seen in a hand
    #: for HOLD_DECAY_S): a hold in the record from before then no longer counts.
    let_go: dict[str, float] = field(default_factory=dict)
    #: The person's last placement, the state of the table it left until the next grasp.
    last_place: Triplet | None = None
    #: Whether the held object has been seen in the hand above the table since it was taken.
    lifted: bool = False
    #: (object, since when) the held object has been at rest at table height in the hand with
    #: no support seen under it, prompt after prompt (see ``local_holding.TABLE_REST_S``).
    table_rest: tuple[str, float] | None = None
    #: The object last let go at rest at table height (no support read, so no placement
    #: answered), until the next grasp: it lies there as a placed one does.
    rested: str = ""
    #: [object, target] of the pour being answered (answered once per pouring).
    pouring: list[str] | None = None
    #: What this person's hands held, per crop: [crop time, time of the prompt that measured
    #: it, objects in a hand]; other people's prompts read it (handover).
    sightings: list[tuple[float, float, list[str]]] = field(default_factory=list)

    def put_down(self) -> set[str]:
        """What this person put down last and has not taken again since: the object of
        their last placement, and the one they let go at rest at table height."""
        return {o for o in (self.last_place.object if self.last_place else "", self.rested) if o}


def consistent_poses(analyses: list[CropMeasurement], typical: float | None = None) -> list[CropMeasurement]:
    """The measurements with those whose pose is implausible emptied: no hands, no
    locations (their positions relative to a wrong skeleton mean nothing). Implausible is a
    shoulder width off by more than :data:`POSE_SCALE_JUMP` from the window's median, or
    from ``typical``, the person's own over their crops so far
    (:meth:`~carma.perception.crops.CropMeasurer.typical_size`): a person leaving the table,
    whose pose the model then guesses at a body it hardly sees, can give a window of
    phantoms that agree with each other."""
    sizes = [a.person_px for a in analyses]
    known = [v for v in sizes if v]
    references = [typical] if typical else []
    if len(known) >= POSE_QUORUM:
        references.append(float(np.median(known)))
    if not references:
        return analyses
    return [
        dataclasses.replace(a, contents=(), locations={})
        if v and any(abs(np.log(v / ref)) > np.log(POSE_SCALE_JUMP) for ref in references)
        else a
        for a, v in zip(analyses, sizes, strict=True)
    ]


def body_scale_change(analyses: Sequence[CropMeasurement]) -> float:
    """How much the person turned or moved in depth over the window: the factor between
    the largest and the smallest shoulder width of its crops (failed poses, see
    :func:`consistent_poses`, left out), beyond what the pose's error
    (:data:`POSE_PX_ERROR` on each shoulder) explains; 1.0 without poses."""
    sizes = [v for a in analyses if (v := a.person_px)]
    if len(sizes) >= POSE_QUORUM:
        median = float(np.median(sizes))
        sizes = [v for v in sizes if abs(np.log(v / median)) <= np.log(POSE_SCALE_JUMP)]
    if len(sizes) < 2:
        return 1.0
    lo, hi = min(sizes), max(sizes)
    noise = (1.0 + 2.0 * POSE_PX_ERROR / hi) / max(1e-6, 1.0 - 2.0 * POSE_PX_ERROR / lo)
    return max(1.0, hi / lo / noise)


def steady_unit(analyses: list[CropMeasurement]) -> list[CropMeasurement]:
    """The window's crops with positions in one shoulder width, the median of theirs, when
    they differ by no more than the pose's error (:func:`body_scale_change`): the person
    has not moved in depth, and each crop's own width would turn the pose's scale noise
    into motion (a still hand 1.5 shoulder widths away moves 0.1 per 7 % of width)."""
    sizes = [v for a in analyses if (v := a.person_px)]
    if len(sizes) < 2 or body_scale_change(analyses) > 1.0:
        return analyses
    median = float(np.median(sizes))
    return [a.in_unit(median) if a.person_px else a for a in analyses]


def nearest_hand_px(a: CropMeasurement, point: tuple[float, float]) -> float:
    """Distance (pixels) from ``point`` (pixels) to the nearest hand's grasp point; infinite
    without hands."""
    return min((distance(point, c.grasp) for c in a.contents), default=float(np.inf))


def nearest_reach(a: CropMeasurement, place: tuple[float, float]) -> float:
    """Distance (shoulder widths) from ``place`` (shoulder-relative) to the nearest hand."""
    return min((distance(a.rel(c.grasp), place) for c in a.contents), default=float(np.inf))


def record_sightings(
    state: PersonState, analyses: Sequence[CropMeasurement], times: Sequence[float], now: float
) -> None:
    """Remember which objects this person's hands held in each crop of the window (for
    :data:`SIGHTINGS_S`), measured by the prompt at ``now``."""
    if len(times) != len(analyses):
        return
    known = {t for t, _, _ in state.sightings}
    for t, a in zip(times, analyses, strict=True):
        if t in known or not a.contents:
            continue
        objs = sorted({o for c in a.contents for o, v in c.shares.items() if v >= IN_HAND_SHARE})
        state.sightings.append((t, now, objs))
    latest = max((t for t, _, _ in state.sightings), default=0.0)
    state.sightings = sorted(e for e in state.sightings if e[0] >= latest - SIGHTINGS_S)


def others_seen(people: Mapping[str, PersonState], actor: str, obj: str, around: float, now: float) -> dict[str, bool]:
    """Per other person measured by an earlier prompt (so the answer does not depend on
    which of two people of one frame is asked first) in a crop within
    :data:`HANDOVER_SYNC` of ``around``: whether ``obj`` was in one of their hands."""
    out: dict[str, bool] = {}
    for person in sorted(people):
        if person == actor:
            continue
        near = [
            obj in objs
            for t, asked, objs in people[person].sightings
            if asked < now - SAME_TIME and abs(t - around) <= HANDOVER_SYNC
        ]
        if near:
            out[person] = any(near)
    return out


def update_rest(state: PersonState, analyses: Sequence[CropMeasurement]) -> None:
    """Remember where each object lies when it is clearly seen away from every hand."""
    for a in analyses:
        for obj, loc in a.locations.items():
            if loc.score < REST_SCORE or a.rel(loc.centre)[1] < REST_BELOW_SHOULDERS:
                continue  # things rest on the table, below the shoulders
            if nearest_hand_px(a, loc.centre) > ELSEWHERE_DISTANCE * a.sw:
                state.rest[obj] = a.rel(loc.centre)


def seen_away(a: CropMeasurement, obj: str, point: tuple[float, float]) -> tuple[float, float] | None:
    """Where (shoulder-relative) ``obj`` is clearly localised in ``a`` (:data:`REST_SCORE`)
    farther than :data:`~carma.perception.crops_types.ELSEWHERE_DISTANCE` from ``point``
    (pixels), else ``None``: one object is in one place, so it is not at ``point``."""
    loc = a.locations.get(obj)
    if loc is None or loc.score < REST_SCORE:
        return None
    where = a.rel(loc.centre)
    return where if distance(where, a.rel(point)) > ELSEWHERE_DISTANCE else None


def still_at_rest(state: PersonState, a: CropMeasurement, obj: str) -> float | None:
    """Distance (shoulder widths) of ``obj`` from its remembered resting place when it is
    clearly seen there now, else ``None``."""
    rest, loc = state.rest.get(obj), a.locations.get(obj)
    if rest is None or loc is None or loc.score < REST_SCORE:
        return None
    d = distance(a.rel(loc.centre), rest)
    return d if d <= REST_TOLERANCE else None


def after_release(
    objects: Sequence[str], released: Mapping[str, float], times: Sequence[float], n: int
) -> dict[str, list[bool]]:
    """Per object, which of the window's ``n`` crops come after this person last put it down
    (``released``: object -> time); an older crop shows its old carry. Without crop times
    every crop counts."""
    return {
        o: [not (o in released and len(times) == n and times[i] <= released[o] + SAME_TIME) for i in range(n)]
        for o in objects
    }


__all__ = [
    "BODY_SCALE_CHANGE",
    "CARRY_DISTANCE",
    "REACH_SPAN",
    "Decision",
    "PersonState",
    "after_release",
    "body_scale_change",
    "consistent_poses",
    "seen_away",
    "steady_unit",
]
