"""The ``local`` reasoner's rules for a person whose hands are free: what did they take?

:func:`while_free` decides, in this order:

1. **receiving** a handover (:func:`receiving`): an object another person holds, in this
   person's hand now; idle while the giver's hand is still on it, a grasp once it is not;
2. **carry**: an object in one hand now and earlier in the window that travels with the hand
   (:data:`~carma.reasoner.local_state.CARRY_DISTANCE`, relative to the shoulders), or from
   where it lay before, or that is lifted off the table (:data:`LIFTED_DEPTH`; held still
   above the table only once a hand was seen where it lay: in front of the body the colour
   may be the clothes'), and that is not still seen lying where it was;
3. **left its resting place** (:func:`left_rest`): seen lying there earlier in the window,
   gone from there in the last two crops once a hand reached it and left again, seen
   nowhere else, and the place emptied, not hidden (:data:`HIDDEN_SHARE`) nor still showing
   its colour (:data:`STILL_THERE_SHARE`);
4. otherwise the last placement still describes the person (repeated, so nothing is written
   twice), or idle.

What fails and how: while the person turns or moves in depth
(:data:`~carma.reasoner.local_state.BODY_SCALE_CHANGE`) no carry is judged and the answer
is idle (or the last placement) with low confidence; an object another person holds is not
grasped.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from carma.perception.crops import (
    ELSEWHERE_DISTANCE,
    ELSEWHERE_SCORE,
    IN_HAND_SHARE,
    CropMeasurement,
    CropMeasurer,
    HandContent,
)
from carma.perception.crops_types import distance
from carma.reasoner.local_state import (
    BODY_SCALE_CHANGE,
    CARRY_DISTANCE,
    REACH_DISTANCE,
    SAME_TIME,
    Decision,
    PersonState,
    body_scale_change,
    nearest_hand_px,
    nearest_reach,
    others_seen,
    still_at_rest,
)
from carma.reasoner.prompt import Prompt
from carma.types import ROBOT_HAND, Action, Triplet

#: An object whose centre is at most this far (shoulder widths) below the shoulder line is
#: off the table (lifted): the table is about a shoulder width below the shoulders.
LIFTED_DEPTH = 0.95

#: An object's resting place counts as hidden, not emptied, when someone's body covers at
#: least this share of a disc of this radius (shoulder widths: a fruit's size) about it:
#: an arm reaching over the table hides what lies under it.
HIDDEN_RADIUS = 0.15
HIDDEN_SHARE = 0.5
#: ... and still occupied when this share of that disc shows the object's own colour (a
#: fruit of 0.15 shoulder widths' radius fills it; an emptied place shows table or plate).
STILL_THERE_SHARE = 0.3

#: Confidences: a grasp inferred from an emptied place (the object never seen in the hand);
#: a taking from another person's hand; waiting while both hands are on it; an answer while
#: the person moves (no carry judged) and one when nothing moved.
LEFT_REST_CONFIDENCE = 0.6
RECEIVED_CONFIDENCE = 0.55
HANDING_CONFIDENCE = 0.3
MOVING_CONFIDENCE = 0.2
NOTHING_CONFIDENCE = 0.5


def hand_tracks(
    analyses: Sequence[CropMeasurement], obj: str, usable: Sequence[bool]
) -> dict[str, list[tuple[int, HandContent]]]:
    """Per hand side, the crops (index, content) in which ``obj`` is in that hand."""
    tracks: dict[str, list[tuple[int, HandContent]]] = {}
    for i, a in enumerate(analyses):
        if not usable[i]:
            continue
        for c in a.contents:
            if c.shares.get(obj, 0.0) >= IN_HAND_SHARE:
                tracks.setdefault(c.side, []).append((i, c))
    return tracks


def resting(analyses: Sequence[CropMeasurement], obj: str, usable: Sequence[bool]) -> float | None:
    """How far (shoulder widths) ``obj`` moved between the first and the last crop when
    it is clearly localised in both and did not move; else ``None``."""
    first = next((a for a, ok in zip(analyses, usable, strict=True) if ok), None)
    if first is None:
        return None
    a0, a1 = first.locations.get(obj), analyses[-1].locations.get(obj)
    if a0 is None or a1 is None or min(a0.score, a1.score) < ELSEWHERE_SCORE:
        return None
    moved = distance(analyses[-1].rel(a1.centre), first.rel(a0.centre))
    return moved if moved < CARRY_DISTANCE else None


def _carry(
    analyses: Sequence[CropMeasurement],
    obj: str,
    side: str,
    track: list[tuple[int, HandContent]],
    usable: Sequence[bool],
    state: PersonState,
) -> tuple[float, dict[str, Any]] | str:
    """The score and evidence of ``obj`` carried in the ``side`` hand along ``track``, or why
    it is not taken."""
    idx = [i for i, _ in track]
    first_i, first = track[0]
    last_c = track[-1][1]
    # The object itself (its colour's centroid) must travel, not only the hand.
    p0 = analyses[first_i].rel(first.centroids.get(obj, first.grasp))
    p1 = analyses[-1].rel(last_c.centroids.get(obj, last_c.grasp))
    travel = distance(p1, p0)
    # A slow carry spreads over more crops than one window: where the object lay before
    # (its resting place, from earlier prompts) measures it too, once a hand of the window
    # was there to take it (an object does not jump into a hand that never reached it: that
    # is another thing of its colour).
    rest = state.rest.get(obj)
    reach = min((nearest_reach(a, rest) for a in analyses), default=np.inf) if rest is not None else None
    from_rest = distance(p1, rest) if rest is not None and reach is not None and reach <= REACH_DISTANCE else 0.0
    depth = p1[1]
    lifted = depth <= LIFTED_DEPTH
    share = float(np.mean([c.shares[obj] for _, c in track]))
    carried = max(travel, from_rest) >= CARRY_DISTANCE
    if not carried and not lifted:
        return f"in the {side} hand, not carried ({travel:.2f} sw, {from_rest:.2f} from its rest, depth {depth:.2f})"
    if not carried and (reach is None or reach > REACH_DISTANCE):
        # A hand above the table height is in front of the person's body: its colour there
        # may be the clothes'. Held still there, the object counts only when a hand was
        # seen where it lay.
        return f"in the {side} hand above the table, not carried, and not reached where it lay: clothing of its colour?"
    if resting(analyses, obj, usable) is not None:
        return "localised where it was: the hand only passes by"
    if still_at_rest(state, analyses[-1], obj) is not None:
        return "still lies where it was last seen lying"
    return share * (1.0 + min(travel, 1.0)), {
        "hand": side,
        "share": round(share, 3),
        "travel_sw": round(travel, 3),
        "from_rest_sw": round(from_rest, 3),
        "reach_rest_sw": None if reach is None else round(reach, 3),
        "depth_sw": round(depth, 3),
        "lifted": lifted,
        "crops_in_hand": idx,
    }


def while_free(
    measurer: CropMeasurer,
    people: Mapping[str, PersonState],
    prompt: Prompt,
    analyses: Sequence[CropMeasurement],
    ids: Sequence[str],
    *,
    evidence: dict[str, Any],
    world: Any,
    times: Sequence[float],
    released: dict[str, float],
    state: PersonState,
) -> Decision:
    """What a person with free hands did in this window (see the module docstring)."""
    n = len(analyses)
    taking = receiving(people, prompt, analyses, ids, world, times)
    if taking is not None:
        return taking
    best: tuple[float, str, str, dict[str, Any]] | None = None
    #: Objects seen in a hand but not taken, and why (evidence).
    passed: dict[str, str] = {}
    body = body_scale_change(analyses)
    evidence["body_scale_change"] = round(body, 3)
    moving = body > BODY_SCALE_CHANGE
    for obj in [] if moving else ids:  # the person turns or moves: the shoulders are no frame
        if world is not None and world.holder(obj) not in (None, prompt.person_id):
            continue
        # Crops from before this person last put the object down show the old carry.
        cut = released.get(obj)
        usable = [not (cut is not None and times and times[i] <= cut + SAME_TIME) for i in range(n)]
        for side, track in hand_tracks(analyses, obj, usable).items():
            idx = [i for i, _ in track]
            if n - 1 not in idx or len(idx) < 2:
                continue  # must be in the hand now and before
            carried = _carry(analyses, obj, side, track, usable, state)
            if isinstance(carried, str):
                passed[obj] = carried
                continue
            score, ev = carried
            if best is None or score > best[0]:
                best = (score, obj, side, ev)
    if passed:
        evidence["not_taken"] = passed
    if best is not None:
        score, obj, side, ev = best
        evidence.update(ev)
        evidence["reason"] = f"{obj} in the {side} hand and carried"
        return Triplet(action=Action.GRASP.value, object=obj), min(0.95, 0.4 + score), evidence
    taken = None if moving else left_rest(measurer, state, analyses, ids, world, prompt.person_id)
    if taken is not None:
        obj, ev = taken
        evidence.update(ev)
        evidence["reason"] = f"{obj} left its resting place under the {ev['hand']} hand"
        return Triplet(action=Action.GRASP.value, object=obj), LEFT_REST_CONFIDENCE, evidence
    why = (
        f"the person's size changes {body:.2f}x in the window (turning, moving): no carry judged"
        if moving
        else "no object moves with a hand"
    )
    confidence = MOVING_CONFIDENCE if moving else NOTHING_CONFIDENCE
    placed = state.last_place
    if placed is not None and placed.object in ids and (world is None or world.holder(placed.object) is None):
        # Nothing new: the last placement still describes what this person did (the answer
        # repeats, so nothing is written twice).
        evidence["reason"] = f"{why}; {placed.object} stays where it was put"
        return placed, confidence, evidence
    evidence["reason"] = why
    return Triplet.idle(), confidence, evidence


def receiving(
    people: Mapping[str, PersonState],
    prompt: Prompt,
    analyses: Sequence[CropMeasurement],
    ids: Sequence[str],
    world: Any,
    times: Sequence[float],
) -> Decision | None:
    """The receiving side of a handover: an object another person holds, in this person's
    hand in the last crop. While the giver's hand is seen on it too, it is in both
    hands (the giver answers the handover): idle, waiting. Once the giver's hand is seen
    without it, this person has taken it."""
    n = len(analyses)
    if n < 2 or len(times) != n:
        return None
    actor = prompt.person_id
    for obj in ids:
        holder = world.holder(obj) if world is not None else None
        if holder is None:
            holder = next((p for p in sorted(people) if p != actor and people[p].held == obj), None)
        if holder is None or holder in (actor, ROBOT_HAND):
            continue
        if not any(c.shares.get(obj, 0.0) >= IN_HAND_SHARE for c in analyses[-1].contents):
            continue
        giver = others_seen(people, actor, obj, times[-1], prompt.timestamp).get(holder)
        ev = {"giver": holder, "giver_hand_has_it": giver}
        if giver is None:
            continue  # the giver's hands not seen at that moment: no evidence either way
        if giver:
            reason = f"{obj} in this person's and {holder}'s hands: being handed over"
            return Triplet.idle(), HANDING_CONFIDENCE, {"reason": reason, **ev}
        reason = f"{obj} taken from {holder}: in this hand, no longer in theirs"
        return Triplet(action=Action.GRASP.value, object=obj), RECEIVED_CONFIDENCE, {"reason": reason, **ev}
    return None


def left_rest(
    measurer: CropMeasurer,
    state: PersonState,
    analyses: Sequence[CropMeasurement],
    ids: Sequence[str],
    world: Any,
    actor: str,
) -> tuple[str, dict[str, Any]] | None:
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
        seen = [still_at_rest(state, a, obj) is not None for a in analyses]
        if not any(seen[: n - 2]) or seen[-1] or seen[-2]:
            continue
        lying = False
        for a in analyses[-2:]:
            loc = a.locations.get(obj)
            if (
                loc is not None
                and loc.score >= ELSEWHERE_SCORE
                and nearest_hand_px(a, loc.centre) > ELSEWHERE_DISTANCE * a.hands.scale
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
        if dist <= REACH_DISTANCE and gone:
            return obj, {
                "hand": side,
                "rest_sw": [round(v, 3) for v in rest],
                "reach_sw": round(dist, 3),
                "at_rest": seen,
            }
    return None


__all__ = ["left_rest", "receiving", "while_free"]
