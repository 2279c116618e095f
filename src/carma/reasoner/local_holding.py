"""The ``local`` reasoner's rules for a person who holds an object: what became of it?

:func:`while_holding` decides, in this order:

1. **released** (put down where it lies): out of every hand in the last two crops and seen
   lying, at table height (:data:`TABLE_DEPTH`), farther than :data:`RELEASE_DISTANCE` from
   the hands and near where it was last held (:data:`RELEASE_NEAR_LAST`; a weaker match
   there counts, :data:`NEAR_LAST_SCORE`); its support is read around it;
2. **handover**: in this person's hand and, at the same moment, in another person's
   (measured by an earlier prompt, :data:`~carma.reasoner.local_state.HANDOVER_SYNC`);
3. **pour** (:func:`pouring`): an elongated coloured object turned at least
   :data:`POUR_TILT` in the last two crops over another known object; answered once per
   tilting;
4. **in hand**: above the table it is still held; at table height and at rest with a
   larger object's colour around it, placed on that object (never on one seen lying
   clearly elsewhere, :func:`lying_elsewhere`: one object is in one place); lifted since it was taken and at
   rest there with no such colour over prompts spanning :data:`TABLE_REST_S`, no longer held
   (idle with low confidence: put down on the table or on a support not read);
5. **not seen**: still held, until it has been out of every visible hand for
   :data:`HOLD_DECAY_S`; then idle with low confidence (one missed release does not freeze
   the person).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from carma.perception.crops import HAND_VISIBILITY, IN_HAND_SHARE, CropMeasurement, CropMeasurer
from carma.perception.crops_types import distance
from carma.reasoner.local_free import best_carry
from carma.reasoner.local_state import (
    BODY_SCALE_CHANGE,
    CARRY_DISTANCE,
    REST_SCORE,
    Decision,
    PersonState,
    after_release,
    body_scale_change,
    nearest_hand_px,
    others_seen,
    seen_away,
    still_at_rest,
)
from carma.reasoner.prompt import Prompt
from carma.types import ROBOT_HAND, Action, Triplet

#: An object at least this far (shoulder widths) below the shoulder line is down at table
#: height (the table is about a shoulder width below the shoulders).
TABLE_DEPTH = 1.0

#: A held object localised this well, farther than RELEASE_DISTANCE (shoulder widths)
#: from every hand and out of the hands for two crops, has been put down there.
RELEASE_SCORE = 0.45
RELEASE_DISTANCE = 0.4

#: ... and it must lie within this distance of where it was last seen in the hand.
RELEASE_NEAR_LAST = 0.6

#: ... or found this well when looked for only within RELEASE_NEAR_LAST of that place.
NEAR_LAST_SCORE = 0.45

#: A held object (one with a measurable orientation, see
#: :data:`carma.perception.crops_shape.ELONGATED`) turned at least this far (degrees) from its
#: reference pose in the last two crops ...
POUR_TILT = 50.0
#: ... with another known object below it, at most this far to the side (shoulder widths),
#: is being poured into that object.
POUR_OVER = 0.6

#: A held object, seen lifted above the table since it was taken, then at rest at table
#: height in the hand with no support seen under it for at least this long (seconds, over
#: consecutive prompts), has been put down: a hand brings a carried object back down and
#: keeps it still there only to put it down (one just taken and not yet lifted is still being
#: grasped). Its colour in the hand afterwards (the clothes behind the hand, the hand on it)
#: is no longer a hold.
TABLE_REST_S = 0.5

#: A held object not seen in any hand for this long (seconds) while the hands are in view is
#: no longer held (its release was missed).
HOLD_DECAY_S = 3.0

#: Confidences: the most a placement gets, and its base to which the support's share adds;
#: a placement on the table (no support seen); a handover; a pour; the hold above the table,
#: at table height, unseen, and the belief's decay.
PLACE_MAX_CONFIDENCE = 0.9
PLACE_BASE_CONFIDENCE = 0.4
TABLE_PLACE_CONFIDENCE = 0.5
HANDOVER_CONFIDENCE = 0.6
POUR_CONFIDENCE = 0.6
HOLD_CONFIDENCE = 0.7
#: A grasp of another object that supersedes the held one (its release not seen).
SUPERSEDED_CONFIDENCE = 0.6
#: A hold answered less than this long ago (seconds) is not superseded: putting one object
#: down unseen, reaching for another and carrying it takes longer (two reaches and a lift,
#: each a few tenths of a second); within it, "another object" in a hand is the one just
#: taken, misread (its colour dropped as the clothes', another person's arm beside it).
SUPERSEDE_AFTER_S = 1.0
LOW_HOLD_CONFIDENCE = 0.5
UNSEEN_HOLD_CONFIDENCE = 0.4
DECAY_CONFIDENCE = 0.3


def place(
    measurer: CropMeasurer,
    a: CropMeasurement,
    centre: tuple[float, float],
    held: str,
    ids: Sequence[str],
    evidence: dict[str, Any],
    why: str,
    state: PersonState,
) -> Decision | None:
    """``held`` placed on the larger object around ``centre``; ``None`` when none is seen.
    An object seen lying elsewhere (:func:`lying_elsewhere`) is not under it."""
    away = [o for o in lying_elsewhere(a, centre, ids, state) if o != held]
    if away:
        evidence["supports_elsewhere"] = away
    candidates = [o for o in ids if o not in away]
    support, share, shares = measurer.support(a, centre, held, candidates, measurer.object_radius(held, a))
    evidence["support_shares"] = {k: round(v, 3) for k, v in shares.items()}
    if support:
        evidence["reason"] = f"{held} {why} on {support}"
        confidence = min(PLACE_MAX_CONFIDENCE, PLACE_BASE_CONFIDENCE + share)
        return Triplet(action=Action.PLACE_DOWN.value, object=held, on=support), confidence, evidence
    return None


def lying_elsewhere(
    a: CropMeasurement, centre: tuple[float, float], ids: Sequence[str], state: PersonState
) -> list[str]:
    """The objects seen lying clearly away from ``centre`` (pixels) in this crop: localised
    there (:data:`~carma.reasoner.local_state.REST_SCORE`) farther than
    :data:`~carma.perception.crops_types.ELSEWHERE_DISTANCE`, and, when this person has seen
    them rest, still at that resting place. One object is in one place: such an object
    cannot be what another is put on (a dark apple lying across the table is not the dark
    bowl's inside)."""
    # Seen away from where it rested, it may be another thing of its colour.
    return [
        o
        for o in ids
        if seen_away(a, o, centre) is not None and not (o in state.rest and still_at_rest(state, a, o) is None)
    ]


def pouring(
    measurer: CropMeasurer, analyses: Sequence[CropMeasurement], held: str, ids: Sequence[str], in_hand: Sequence[bool]
) -> tuple[str, dict[str, Any]] | None:
    """The object ``held`` is being poured into: ``held`` in a hand and turned at least
    :data:`POUR_TILT` from its reference pose in the last two crops, with another known
    object lying below it (within :data:`POUR_OVER` to the side) in the last one. Only
    objects with a measurable orientation qualify (never a round fruit). ``None`` when
    it is not tilted; an empty target when it is, over nothing known."""
    n = len(analyses)
    if n < 2 or not (in_hand[-1] and in_hand[-2]):
        return None
    tilts: list[float] = []
    centre: tuple[float, float] = (0.0, 0.0)
    for a in analyses[-2:]:
        c = max(a.contents, key=lambda c: c.share_of(held))
        centre = c.centroids.get(held, c.grasp)
        tilt = measurer.tilt(a, held, centre)
        if tilt is None or tilt[0] < POUR_TILT:
            return None
        tilts.append(tilt[0])
    last = analyses[-1]
    hx, hy = last.rel(centre)
    best: tuple[float, str, float] | None = None
    for obj in ids:
        if obj in (held, ROBOT_HAND):
            continue
        loc = measurer.locate_known(last, obj)
        if loc is None or loc.score < REST_SCORE:
            continue
        ox, oy = last.rel(loc.centre)
        side = abs(ox - hx)
        if oy > hy and side <= POUR_OVER and (best is None or side < best[0]):
            best = (side, obj, loc.score)
    if best is None:
        return "", {"tilt_deg": round(min(tilts), 1)}  # tilted over nothing known
    return best[1], {
        "tilt_deg": round(min(tilts), 1),
        "target_side_sw": round(best[0], 3),
        "target_score": round(best[2], 3),
    }


def at_rest_in_hand(analyses: Sequence[CropMeasurement], i: int, held: str, centre: tuple[float, float]) -> bool:
    """Whether ``held``, at ``centre`` in crop ``i``, was in a hand at about the same
    place (less than :data:`CARRY_DISTANCE`) in the crop before: it had stopped."""
    if i < 1:
        return False
    prev = analyses[i - 1]
    cands = [c for c in prev.contents if c.share_of(held) >= IN_HAND_SHARE]
    if not cands:
        return False
    c = max(cands, key=lambda c: c.share_of(held))
    return distance(analyses[i].rel(centre), prev.rel(c.centroids.get(held, c.grasp))) < CARRY_DISTANCE


def _released(
    measurer: CropMeasurer,
    analyses: Sequence[CropMeasurement],
    held: str,
    ids: Sequence[str],
    evidence: dict[str, Any],
    state: PersonState,
    in_hand: Sequence[bool],
) -> Decision | None:
    """``held`` put down where it now lies, away from the hands (rule 1), or ``None``."""
    n, last = len(analyses), analyses[-1]
    if n < 2 or in_hand[-1] or in_hand[-2]:
        return None
    loc = last.locations.get(held)
    lp = state.last_pos
    if lp is not None and (
        loc is None or loc.score < RELEASE_SCORE or distance(last.rel(loc.centre), lp) > RELEASE_NEAR_LAST
    ):
        # Not clearly seen anywhere: look where it was last held (a weaker match near a
        # known place means more than one anywhere in the crop).
        near = measurer.locate_near(last, held, lp, RELEASE_NEAR_LAST)
        if near is not None:
            evidence["near_last_score"] = round(near.score, 3)
            if near.score >= NEAR_LAST_SCORE:
                loc = near
    if loc is None or loc.score < RELEASE_SCORE:
        return None
    far = nearest_hand_px(last, loc.centre) / last.sw
    depth = last.rel(loc.centre)[1]
    evidence.update(
        {
            "located": [round(v, 1) for v in loc.centre],
            "location_score": round(loc.score, 3),
            "hand_distance_sw": round(float(far), 3),
            "depth_sw": round(depth, 3),
        }
    )
    near_last = lp is None or distance(last.rel(loc.centre), lp) <= RELEASE_NEAR_LAST
    evidence["near_last_seen"] = near_last
    if far > RELEASE_DISTANCE and depth >= TABLE_DEPTH and near_last:
        placed = place(measurer, last, loc.centre, held, ids, evidence, "left lying away from the hand", state)
        if placed is not None:
            return placed
        evidence["reason"] = f"{held} left lying on the table"
        return Triplet(action=Action.PLACE_DOWN.value, object=held), TABLE_PLACE_CONFIDENCE, evidence
    return None


def _took_another(
    measurer: CropMeasurer,
    people: Mapping[str, PersonState],
    prompt: Prompt,
    analyses: Sequence[CropMeasurement],
    held: str,
    ids: Sequence[str],
    state: PersonState,
    times: Sequence[float],
) -> tuple[str, str, dict[str, Any]] | None:
    """Another object carried (the free hands' carry rule) by a hand that does not hold
    ``held`` in the newest crop: the person took it, so ``held`` was let go unseen (a
    missed release, or a hold read from the clothes' colour). ``None`` while the person
    turns or moves in depth, within :data:`SUPERSEDE_AFTER_S` of the hold's grasp, or when
    no other object is carried."""
    n = len(analyses)
    if body_scale_change(analyses) > BODY_SCALE_CHANGE:
        return None
    if state.held_since and prompt.timestamp - state.held_since < SUPERSEDE_AFTER_S:
        return None  # just taken: too soon to have put it down and taken another
    others = [
        o
        for o in ids
        if o not in (held, ROBOT_HAND) and not any(p != prompt.person_id and s.held == o for p, s in people.items())
    ]
    usable_of = after_release(others, state.released, times, n)
    best = best_carry(measurer, analyses, others, usable_of, state, {})
    if best is None:
        return None
    _, obj, side, ev = best
    hand = next((c for c in analyses[-1].contents if c.side == side), None)
    if hand is not None and hand.share_of(held) >= IN_HAND_SHARE:
        return None  # the same hand has the held object's colour too: one of the two is wrong
    return obj, side, ev


def _let_go(state: PersonState, held: str, now: float, evidence: dict[str, Any], why: str) -> Decision:
    """``held`` no longer held, ``why``: idle with low confidence (where it went is unknown)."""
    state.let_go[held] = now
    state.held = ""
    evidence["reason"] = f"{held} {why}: no longer held"
    return Triplet.idle(), DECAY_CONFIDENCE, evidence


def while_holding(
    measurer: CropMeasurer,
    people: Mapping[str, PersonState],
    prompt: Prompt,
    analyses: Sequence[CropMeasurement],
    held: str,
    ids: Sequence[str],
    evidence: dict[str, Any],
    state: PersonState,
    times: Sequence[float] = (),
) -> Decision:
    """What became of the object ``held`` in this window (see the module docstring)."""
    keep = Triplet(action=Action.GRASP.value, object=held)
    n = len(analyses)
    last = analyses[-1]
    # Kept only while this prompt again finds it at rest at table height (below).
    table_rest, state.table_rest = state.table_rest, None
    # The object known to be held needs only to be there, not to beat its neighbours.
    in_hand = [any(c.share_of(held) >= IN_HAND_SHARE for c in a.contents) for a in analyses]
    released = _released(measurer, analyses, held, ids, evidence, state, in_hand)
    if released is not None:
        return released
    if len(times) == n:
        # Handover: in this person's hand and, at the same moment, in another's.
        for i in (n - 1, n - 2):
            if i < 0 or not in_hand[i]:
                continue
            takers = [
                p for p, has in others_seen(people, prompt.person_id, held, times[i], prompt.timestamp).items() if has
            ]
            if takers:
                evidence.update({"crop": i, "receiver": takers[0]})
                evidence["reason"] = f"{held} in this person's hand and in {takers[0]}'s at once: handed over"
                triplet = Triplet(action=Action.HANDOVER.value, object=held, receiver=takers[0])
                return triplet, HANDOVER_CONFIDENCE, evidence
    pour = pouring(measurer, analyses, held, ids, in_hand)
    if pour is None:
        state.pouring = None  # not tilted: a later tilt is a new pour
    elif pour[0]:
        target, ev = pour
        evidence.update(ev)
        if state.pouring == [held, target]:
            evidence["reason"] = f"{held} still tilted over {target} (its pour already answered)"
            return keep, POUR_CONFIDENCE, evidence
        state.pouring = [held, target]
        evidence["reason"] = f"{held} tilted {ev['tilt_deg']:.0f} deg over {target}"
        return Triplet(action=Action.POUR.value, object=held, on=target), POUR_CONFIDENCE, evidence
    taken = _took_another(measurer, people, prompt, analyses, held, ids, state, times)
    if taken is not None:
        obj, side, ev = taken
        evidence.update(ev)
        state.let_go[held] = prompt.timestamp
        evidence["reason"] = f"{obj} carried in the {side} hand, which does not hold {held}: {held} was let go unseen"
        return Triplet(action=Action.GRASP.value, object=obj), SUPERSEDED_CONFIDENCE, evidence
    # Where is the held object now? In whichever hand has most of its colour.
    for i in range(n - 1, max(-1, n - 3), -1):
        a = analyses[i]
        cands = [c for c in a.contents if c.share_of(held) >= IN_HAND_SHARE]
        if not cands:
            continue
        c = max(cands, key=lambda c: c.share_of(held))
        centre = c.centroids.get(held, c.grasp)
        state.last_pos = a.rel(centre)
        state.seen_held = max(state.seen_held, times[i] if len(times) == n else prompt.timestamp)
        depth = a.rel(centre)[1]
        evidence.update({"hand": c.side, "share": round(c.share_of(held), 3), "depth_sw": round(depth, 3), "crop": i})
        if depth < TABLE_DEPTH:
            state.lifted = True
            evidence["reason"] = f"{held} still in the {c.side} hand above the table"
            return keep, HOLD_CONFIDENCE, evidence
        if i != n - 1 and not at_rest_in_hand(analyses, i, held, centre):
            # What is under the object is read where it came to rest: an older crop that
            # shows it moving shows it on its way (over whatever it passed).
            evidence["reason"] = f"{held} at table height in an earlier crop, moving; not placed yet"
            return keep, LOW_HOLD_CONFIDENCE, evidence
        placed = place(measurer, a, centre, held, ids, evidence, "down at table height", state)
        if placed is not None:
            return placed
        since = table_rest[1] if table_rest is not None and table_rest[0] == held else prompt.timestamp
        if state.lifted and prompt.timestamp - since >= TABLE_REST_S:
            # Put down where no support is read (the table, or one that is not seen): which,
            # is not known, so no placement is claimed; the hold is over.
            rested = prompt.timestamp - since
            state.rested = held
            return _let_go(
                state, held, prompt.timestamp, evidence, f"at rest at table height for {rested:.1f} s, no support read"
            )
        state.table_rest = (held, since)
        evidence["reason"] = f"{held} at table height, in hand, no support under it yet"
        return keep, LOW_HOLD_CONFIDENCE, evidence
    unseen = prompt.timestamp - state.seen_held
    evidence["unseen_s"] = round(unseen, 2)
    hands_seen = any(c.visibility >= HAND_VISIBILITY for c in last.contents)
    if unseen >= HOLD_DECAY_S and hands_seen:
        # Belief decays: one missed release must not freeze the person for good.
        return _let_go(state, held, prompt.timestamp, evidence, f"not seen in a hand for {unseen:.1f} s")
    evidence["reason"] = f"{held} not seen in a hand; still held (world state)"
    return keep, UNSEEN_HOLD_CONFIDENCE, evidence


__all__ = ["while_holding"]
