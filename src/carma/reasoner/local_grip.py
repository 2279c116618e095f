"""The ``local`` reasoner's rules on objects lying on the table and the hands at them.

* :func:`gripped`: a hand closed on an object that still lies there (below);
* :func:`still_there`: a carry whose starting place still shows the object is the hand
  moving, not the object (skin has the colours of fruit);
* :func:`left_rest`: an object gone from its resting place after a hand reached it, the
  place emptied, not hidden (:data:`HIDDEN_SHARE`) nor still showing its colour
  (:data:`STILL_THERE_SHARE`).

A grasp begins before the object moves: the hand reaches it, closes on it and stays, and
only then lifts it. :func:`gripped` answers that moment, which the carry rule (the object
travelling with the hand) answers only a second later. It needs, in each of the last
:data:`GRIP_CROPS` crops (the hand staying on it for most of a second; a hand passing over
does not), the same hand

* at table height (below :data:`~carma.perception.crops_types.REST_BELOW_SHOULDERS`) and
  held still (within :data:`~carma.reasoner.local_state.CARRY_DISTANCE`),
* with the object's colour in its grasp disc (at least
  :data:`~carma.perception.crops_types.IN_HAND_SHARE` of its expected area, the person's
  skin and clothes left out, and more than any other object's) but not all of it (less
  than :data:`GRIP_VISIBLE`: fingers closed around it hide part of it, a hand lying beside
  it hides none; for the same reason its whole appearance is not asked for, but no other
  object's appearance may have won the hand: a red-cheeked apple has an orange's colours),
* and the object not seen whole beside the hand (localised with its centre farther than
  :data:`GRIP_OFFSET` from the grasp point: the hand lies next to it, not on it),
* and no other person's hand (a landmarked hand with no wrist of the owner's at it, or
  one that does not continue the owner's forearm: the pose can put the owner's wrist on
  another person's hand; see
  :meth:`~carma.perception.crops_bodies.BodyMap.foreign_hand_near`) within
  :data:`HIDDEN_RADIUS` of the grasp point: an arm reaching in over the object hides part
  of it as closed fingers do, and a grasp is only the crop owner's.

Not for what this person put down last
(:meth:`~carma.reasoner.local_state.PersonState.put_down`: a hand resting on what it just
put down is letting go of it, not taking it), for an object another person holds, or while
the person turns or moves in depth (the caller checks that). When the rule does not hold,
the caller goes on to its other rules.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from typing import Any

from carma.perception.crops import (
    ELSEWHERE_DISTANCE,
    ELSEWHERE_SCORE,
    IN_HAND_SHARE,
    REST_BELOW_SHOULDERS,
    CropMeasurement,
    CropMeasurer,
    HandContent,
)
from carma.perception.crops_clothes import CHEST_BOTTOM, CHEST_TOP
from carma.perception.crops_types import distance
from carma.reasoner.local_state import (
    CARRY_DISTANCE,
    REACH_DISTANCE,
    REST_SCORE,
    PersonState,
    nearest_hand_px,
    nearest_reach,
    still_at_rest,
)

#: An object's resting place counts as hidden, not emptied, when someone's body covers at
#: least this share of a disc of this radius (shoulder widths: a fruit's size) about it:
#: an arm reaching over the table hides what lies under it.
HIDDEN_RADIUS = 0.15
HIDDEN_SHARE = 0.5
#: ... and still occupied when this share of that disc shows the object's own colour (a
#: fruit of 0.15 shoulder widths' radius fills it; an emptied place shows table or plate).
STILL_THERE_SHARE = 0.3
#: Where a carry began is known only as the hand's grasp point on the object, which the
#: hand on top of it pulls off the object's centre by up to its radius: the object is
#: looked for that far (shoulder widths) about it.
START_UNCERTAINTY = 0.15

#: The middle of the person's chest (shoulder widths from the shoulders: on the body's
#: axis, below the collar, above the table): where the clothes show in every crop.
CHEST = (0.0, (CHEST_TOP + CHEST_BOTTOM) / 2.0)

#: Consecutive newest crops (about 0.27 s apart at the dataset's rate: most of a second) the
#: hand must stay closed on the object.
GRIP_CROPS = 3

#: Fingers closed around an object hide part of it: at most this share of its expected
#: area shows in its colour (a hand resting beside it leaves all of it in view).
GRIP_VISIBLE = 0.8

#: A fruit in a closed hand has its centre within about its radius (shoulder widths) of the
#: grasp point; an object localised farther away lies beside the hand.
GRIP_OFFSET = 0.15


def _grip_share(
    measurer: CropMeasurer, a: CropMeasurement, side: str, obj: str
) -> tuple[float, tuple[float, float]] | None:
    """The colour share of ``obj`` in the ``side`` hand of crop ``a`` and the hand's grasp
    point (shoulder-relative) when the hand is on the table with that colour dominant in it
    and no other person's hand is there."""
    c = next((c for c in a.contents if c.side == side), None)
    if c is None:
        return None
    colour = c.colour_shares or c.shares
    share = colour.get(obj, 0.0)
    if not IN_HAND_SHARE <= share < GRIP_VISIBLE or any(v >= share for o, v in colour.items() if o != obj):
        return None
    if c.shares.get(obj, 0.0) < IN_HAND_SHARE <= max(c.shares.values(), default=0.0):
        return None  # another object's appearance won this hand: its colours only resemble obj's
    g = a.rel(c.grasp)
    if g[1] < REST_BELOW_SHOULDERS:
        return None  # above the table: in front of the body, where the colour may be the clothes'
    loc = a.locations.get(obj)
    if loc is not None and loc.score >= REST_SCORE and distance(a.rel(loc.centre), g) > GRIP_OFFSET:
        return None  # seen whole beside the hand
    if measurer.bodies.foreign_hand_near(a, g, HIDDEN_RADIUS):
        return None  # another person's hand over it hides part of it, not this hand's fingers
    return share, g


def gripped(
    measurer: CropMeasurer,
    analyses: Sequence[CropMeasurement],
    ids: Sequence[str],
    usable: Mapping[str, Sequence[bool]],
    put_down: Collection[str],
) -> tuple[str, float, dict[str, Any]] | None:
    """The object a hand of this person closed on in the newest crops (see the module
    docstring): (object, mean colour share, evidence), the best by share, or ``None``.
    ``usable[obj]`` marks the crops from after this person last released ``obj``."""
    n = len(analyses)
    if n < GRIP_CROPS:
        return None
    best: tuple[str, float, dict[str, Any]] | None = None
    window = range(n - GRIP_CROPS, n)
    for obj in ids:
        if obj in put_down or not all(usable[obj][i] for i in window):
            continue
        for side in ("left", "right"):
            seen = [_grip_share(measurer, analyses[i], side, obj) for i in window]
            if any(s is None for s in seen):
                continue
            shares = [s[0] for s in seen if s is not None]
            points = [s[1] for s in seen if s is not None]
            if max(distance(p, q) for p in points for q in points) > CARRY_DISTANCE:
                continue  # the hand moves: passing over, or carrying (the carry rule's case)
            share = sum(shares) / len(shares)
            if best is None or share > best[1]:
                best = (obj, share, {"hand": side, "grip_shares": [round(v, 3) for v in shares]})
    return best


def still_there(
    measurer: CropMeasurer,
    analyses: Sequence[CropMeasurement],
    obj: str,
    track: list[tuple[int, HandContent]],
    put_down: bool = False,
) -> bool:
    """Whether the place where ``obj``'s carry along ``track`` began still shows ``obj`` in
    the newest crop (:data:`STILL_THERE_SHARE` of a disc there in its colour) with every
    hand gone from it: a carried object leaves its place empty. The place is searched
    :data:`START_UNCERTAINTY` beyond where the hand held the object. Only for a carry that
    began at table height (below
    :data:`~carma.perception.crops_types.REST_BELOW_SHOULDERS`): above it, in front of the
    body, clothes of the object's colour would keep the place "full"; and not when the
    person's chest (:data:`CHEST`) shows the object's colour as much and their body
    (person segmentation) covers the place (they wear it: a jacket hanging down to the
    table fills the place in that colour too; a plate beyond the body's reach does not),
    unless ``put_down``: the person put ``obj`` down last and has not taken it since
    (:meth:`~carma.reasoner.local_state.PersonState.put_down`), so it lies where it was put,
    and its colour there is itself (the hand leaving it shows its colour as the sleeve
    behind does). The place is searched only beyond the hand, away from the body (see
    :func:`~carma.perception.crops_bodies.colour_at`)."""
    first_i, first = track[0]
    start = analyses[first_i].rel(first.centroids.get(obj, first.grasp))
    last = analyses[-1]
    if first_i == len(analyses) - 1 or nearest_reach(last, start) <= REACH_DISTANCE:
        return False
    if start[1] < REST_BELOW_SHOULDERS:
        return False  # began in front of the body: the colour there may be the clothes'
    if not put_down and (
        (measurer.colour_at(last, obj, CHEST, HIDDEN_RADIUS) or 0.0) >= STILL_THERE_SHARE
        and measurer.covered(last, start, HIDDEN_RADIUS + START_UNCERTAINTY) >= HIDDEN_SHARE
    ):
        return False  # they wear the object's colour, and their body is there: colour cannot tell

    shows = measurer.colour_at(last, obj, start, HIDDEN_RADIUS, search_sw=START_UNCERTAINTY) or 0.0
    return shows >= STILL_THERE_SHARE


def left_rest(
    measurer: CropMeasurer,
    state: PersonState,
    analyses: Sequence[CropMeasurement],
    ids: Sequence[str],
    world: Any,
    actor: str,
) -> tuple[str, dict[str, Any]] | None:
    """An object seen lying at its resting place earlier in the window (uncovered at least
    once), gone from there in the last two crops and seen nowhere else, after a hand of this
    person reached it and left again: taken.

    Needs no view of the object in the hand, which a hand covers and a small or distant
    crop blurs; objects lying on a table are easy to see."""
    n = len(analyses)
    if n < 3:
        return None
    for obj in ids:
        rest = state.rest.get(obj)
        if rest is None or (world is not None and world.holder(obj) not in (None, actor)):
            continue
        seen = [still_at_rest(state, a, obj) is not None for a in analyses]
        if not any(seen[: n - 2]) or seen[-1] or seen[-2]:
            continue
        lying = False
        for a in analyses[-2:]:
            loc = a.locations.get(obj)
            if (
                loc is not None
                and loc.score >= ELSEWHERE_SCORE
                and nearest_hand_px(a, loc.centre) > ELSEWHERE_DISTANCE * a.sw
            ):
                lying = True  # seen lying elsewhere, away from the hands
        if lying:
            continue
        # Gone means the place is empty: not hidden under an arm (this person's or
        # another's), and not still showing the object's colour (a neighbour's arm next
        # to it spoils its appearance, not its colour).
        if measurer.covered(analyses[-1], rest, HIDDEN_RADIUS) >= HIDDEN_SHARE:
            continue
        if (measurer.colour_at(analyses[-1], obj, rest, HIDDEN_RADIUS) or 0.0) >= STILL_THERE_SHARE:
            continue
        reach = [(distance(a.rel(c.grasp), rest), c.side) for a in analyses[n - 3 :] for c in a.contents]
        if not reach:
            continue
        dist, side = min(reach)
        # The hand must have left the place again: a hand still there may only hide it.
        gone = nearest_reach(analyses[-1], rest) > REACH_DISTANCE
        # Seen there only under someone's hand, it may have been that hand (skin has a
        # fruit's colour): it must have been seen lying there uncovered.
        bare = any(seen[i] and measurer.covered(analyses[i], rest, HIDDEN_RADIUS) < HIDDEN_SHARE for i in range(n - 2))
        if dist <= REACH_DISTANCE and gone and bare:
            return obj, {
                "hand": side,
                "rest_sw": [round(v, 3) for v in rest],
                "reach_sw": round(dist, 3),
                "at_rest": seen,
            }
    return None


__all__ = ["GRIP_CROPS", "GRIP_OFFSET", "GRIP_VISIBLE", "HIDDEN_RADIUS", "gripped", "left_rest", "still_there"]
