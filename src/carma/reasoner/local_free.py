"""The ``local`` reasoner's rules for a person whose hands are free: what did they take?

:func:`while_free` decides, in this order:

1. **receiving** a handover (:func:`receiving`): an object another person holds, in this
   person's hand now; idle while the giver's hand is still on it, a grasp once it is not;
2. **carry**: an object in one hand now and earlier in the window that travels with the hand
   (:data:`~carma.reasoner.local_state.CARRY_DISTANCE`, relative to the shoulders), or from
   where it lay before, or that is lifted off the table (:data:`LIFTED_DEPTH`; held still
   above the table only once a hand was seen where it lay: in front of the body the colour
   may be the clothes'), and that is not still seen lying where it was, nor seen lying on
   the table away from the hand matching better there than at it (:func:`lies_on_table`:
   one object is in one place), nor still showing where the carry began
   (:func:`~carma.reasoner.local_grip.still_there`: then the hand moved, not the object);
3. **a grip** (:func:`~carma.reasoner.local_grip.gripped`): a hand closed on an object still
   on the table, for three crops;
4. **left its resting place** (:func:`~carma.reasoner.local_grip.left_rest`): seen lying
   there earlier in the window, uncovered by any body at least once (under a hand it may
   be the hand), gone from there in the last two crops once a hand reached
   it and left again, seen nowhere else, and the place emptied, not hidden nor still
   showing its colour;
5. otherwise the last placement still describes the person (repeated, so nothing is written
   twice) until no hand of theirs is in view in the newest two crops (turned away, leaving:
   then idle with low confidence, and the placement is over), or idle.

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
    ELSEWHERE_SCORE,
    IN_HAND_SHARE,
    CropMeasurement,
    CropMeasurer,
    HandContent,
)
from carma.perception.crops_types import distance
from carma.reasoner.local_grip import gripped, left_rest, still_there
from carma.reasoner.local_state import (
    BODY_SCALE_CHANGE,
    CARRY_DISTANCE,
    REACH_DISTANCE,
    Decision,
    PersonState,
    after_release,
    body_scale_change,
    nearest_reach,
    others_seen,
    seen_away,
    still_at_rest,
)
from carma.reasoner.prompt import Prompt
from carma.types import ROBOT_HAND, Action, Triplet

#: An object whose centre is at most this far (shoulder widths) below the shoulder line is
#: off the table (lifted): the table is about a shoulder width below the shoulders.
LIFTED_DEPTH = 0.95

#: How much better (appearance score) an object must match lying on the table than at a
#: hand to be taken as lying there (:func:`lies_on_table`).
LYING_MARGIN = 0.1

#: Confidences: a grasp inferred from an emptied place (the object never seen in the hand);
#: a hand closed on an object still on the table (:func:`~carma.reasoner.local_grip.gripped`);
#: a taking from another person's hand; waiting while both hands are on it; an answer while
#: the person moves (no carry judged) and one when nothing moved.
LEFT_REST_CONFIDENCE = 0.6
GRIP_CONFIDENCE = 0.5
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


def lies_on_table(a: CropMeasurement, obj: str, hand: HandContent) -> bool:
    """Whether ``obj`` is seen lying on the table away from ``hand`` in crop ``a``: localised
    clearly (:data:`~carma.reasoner.local_state.REST_SCORE`) at table height (deeper than
    :data:`LIFTED_DEPTH`: not the clothes in front of the body), farther than
    :data:`~carma.perception.crops_types.ELSEWHERE_DISTANCE` from the hand, and matching
    :data:`LYING_MARGIN` better there than its appearance at the hand. One object is in one
    place: what the hand shows then only has its colour (a sleeve beside a fruit just let
    go, skin). Scores vary with the camera (a squeezed view lowers every one); one object's
    two matches in one crop compare alike."""
    where = seen_away(a, obj, hand.grasp)
    if where is None or where[1] <= LIFTED_DEPTH:
        return False
    return a.locations[obj].score >= hand.matches.get(obj, 0.0) + LYING_MARGIN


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
    if lies_on_table(analyses[-1], obj, last_c):
        return "seen lying on the table away from the hand, better than at it"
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


def best_carry(
    measurer: CropMeasurer,
    analyses: Sequence[CropMeasurement],
    objects: Sequence[str],
    usable_of: Mapping[str, Sequence[bool]],
    state: PersonState,
    passed: dict[str, str],
) -> tuple[float, str, str, dict[str, Any]] | None:
    """The object of ``objects`` best carried by a hand in the window (rule 2): (score,
    object, hand side, evidence), or ``None``; why the others are not taken goes to
    ``passed``. ``usable_of[obj]`` marks the crops from after this person last released it."""
    n = len(analyses)
    best: tuple[float, str, str, dict[str, Any]] | None = None
    for obj in objects:
        usable = usable_of[obj]
        for side, track in hand_tracks(analyses, obj, usable).items():
            idx = [i for i, _ in track]
            if n - 1 not in idx or len(idx) < 2:
                continue  # must be in the hand now and before
            carried = _carry(analyses, obj, side, track, usable, state)
            if not isinstance(carried, str) and still_there(measurer, analyses, obj, track, obj in state.put_down()):
                # What moved is the hand (skin has the colours of fruit): the object still
                # lies where the carry began.
                carried = "still shows where the carry began"
            if isinstance(carried, str):
                passed[obj] = carried
                continue
            score, ev = carried
            if best is None or score > best[0]:
                best = (score, obj, side, ev)
    return best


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
    #: Objects seen in a hand but not taken, and why (evidence).
    passed: dict[str, str] = {}
    body = body_scale_change(analyses)
    evidence["body_scale_change"] = round(body, 3)
    moving = body > BODY_SCALE_CHANGE
    # Crops from before this person last put an object down show its old carry.
    usable_of = after_release(ids, released, times, n)
    free = [o for o in ids if world is None or world.holder(o) in (None, prompt.person_id)]
    # The person turns or moves: the shoulders are no frame.
    best = None if moving else best_carry(measurer, analyses, free, usable_of, state, passed)
    if passed:
        evidence["not_taken"] = passed
    if best is not None:
        score, obj, side, ev = best
        evidence.update(ev)
        evidence["reason"] = f"{obj} in the {side} hand and carried"
        return Triplet(action=Action.GRASP.value, object=obj), min(0.95, 0.4 + score), evidence
    grip = None if moving else gripped(measurer, analyses, free, usable_of, state.put_down())
    if grip is not None:
        obj, _share, ev = grip
        evidence.update(ev)
        evidence["reason"] = f"the {ev['hand']} hand closed on {obj} on the table"
        return Triplet(action=Action.GRASP.value, object=obj), GRIP_CONFIDENCE, evidence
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
    if placed is not None and n >= 2 and not analyses[-1].contents and not analyses[-2].contents:
        # No hand of the person in view in the newest two crops (turned away, leaving, a
        # failed pose): the placement is over, and nothing is known of what they do now.
        state.last_place = None
        evidence["reason"] = f"{why}; no hand in view: {placed.object}'s placement is over"
        return Triplet.idle(), MOVING_CONFIDENCE, evidence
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


__all__ = ["best_carry", "receiving", "while_free"]
