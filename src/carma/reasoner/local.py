"""The offline ``local`` reasoner: the VLM's question answered from what carma measures.

No network, no key, no learned weights beyond MediaPipe's bundled pose model. Per prompt it
measures the four person crops (oldest first) with
:class:`~carma.perception.crops.CropMeasurer` (scale from the person's shoulders, colour
constancy from the table, hand contents, object locations, supports) and decides with a few
physical rules, per person:

* **grasp**: an object that stays in one hand while the hand travels (relative to the
  shoulders) or lifts it off the table, and that is no longer seen lying where it lay; or
  an object seen lying at its resting place, gone from there once a hand reached it and
  left again, and seen nowhere else;
* **place_down**: a held object that comes down to table height with a larger known object
  (plate, bowl) around it, or that is seen lying away from the hands near where it was last
  held; the support is the larger object whose colour surrounds it, else the table;
* **hold**: a held object stays held (the answer repeats its grasp) while it is seen in a
  hand; belief decays: not seen in any hand for :data:`HOLD_DECAY_S` while the hands are in
  view, it is no longer held (one missed release does not freeze the person);
* after a placement, the answer repeats it until the next grasp (nothing is written twice);
* **robot**: where the scene has a ``robot_hand`` reference, the robot's hand seen next to
  the person's hand sets ``robot_interaction``;
* **world state** (:func:`carma.memory.replay_world` over ``prompt.context["history"]``): an
  object another person holds is not grasped; the record of what was written wins over
  the reasoner's own memory.

Every answer carries ``confidence`` and ``evidence`` (hand, distances in shoulder widths,
colour shares, motion, the reason); when nothing is decided the answer is ``idle`` with
the reason. Object ids come only from ``prompt.object_ids``; the same crops give the same
answers (deterministic).

What it assumes about a scene, and what happens when an assumption fails:

* people seen from the front, upper body and hands in the crop: without a pose the crop
  gives no hands, and the person is idle for that crop;
* a table whose top is the brightest surface in view (the white reference for colour):
  otherwise colours are corrected by whatever is brightest, within bounded gains;
* reference crops of the objects from the same camera: their relative sizes tell which
  object can carry which (when all references have one size, as prompt tiles do, only the
  sizes measured in the scene count), and one scene scale serves every object;
* the objects differ in colour or shape from each other and from skin; two objects of the
  same colour and size cannot be told apart;
* one object per hand; handover and pour are never answered (there is no rule for them
  yet, so they are never guessed); a person's grasp is judged from that person's crops only.

The numbers below are physical (lengths in shoulder widths, times in seconds) and were
checked on scene_009 under the changes of :data:`carma.pipeline.variants.VARIANTS` (other
resolution, distance, white balance, lighting, compression, noise, blur, mirror).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from carma.memory.worldstate import replay_world
from carma.perception.crops import (
    ELSEWHERE_DISTANCE,
    ELSEWHERE_SCORE,
    HAND_VISIBILITY,
    IN_HAND_SHARE,
    REST_BELOW_SHOULDERS,
    ROBOT_NEAR,
    CropMeasurement,
    CropMeasurer,
    HandContent,
)
from carma.reasoner.base import Reasoner, ReasonerAnswer, register_backend
from carma.reasoner.prompt import Prompt
from carma.types import Action, Triplet, eval_action

#: How far (shoulder widths, relative to the shoulders) a hand must travel with the object
#: in it between two crops of the window for the object to count as taken.
CARRY_DISTANCE = 0.30

#: An object whose centre is at most this far below the shoulder line is off the table
#: (lifted); one at least TABLE_DEPTH below it is down at table height.
LIFTED_DEPTH = 0.95
TABLE_DEPTH = 1.0

#: A held object localised this well, farther than RELEASE_DISTANCE (shoulder widths)
#: from every hand and out of the hands for two crops, has been put down there.
RELEASE_SCORE = 0.45
RELEASE_DISTANCE = 0.4

#: ... and it must lie within this distance of where it was last seen in the hand.
RELEASE_NEAR_LAST = 0.6

#: An object seen within this distance (shoulder widths) of where it last lay has not moved.
REST_TOLERANCE = 0.35

#: Localisation score that counts as "seen lying there" for the resting-place memory (a
#: position match is required as well, so this may be lower than ELSEWHERE_SCORE).
REST_SCORE = 0.5

#: A hand this close (shoulder widths) to where an object lay has reached it.
REACH_DISTANCE = 0.4

#: A held object not seen in any hand for this long (seconds) while the hands are in view is
#: no longer held (its release was missed).
HOLD_DECAY_S = 3.0


@dataclass
class _PersonState:
    held: str = ""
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


class LocalReasoner(Reasoner):
    """Answers prompts from what :class:`~carma.perception.crops.CropMeasurer` measures, with
    rules on hands, motion, resting places, supports and world state."""

    # Per-person beliefs (what is held, where things lay) and the scene scale are learnt
    # from earlier prompts: a resumed run must show it those prompts again.
    stateful = True

    def __init__(self, options: dict[str, Any] | None = None) -> None:
        self.options = dict(options or {})
        self.measurer = CropMeasurer()
        self._state: dict[str, _PersonState] = {}
        self._lock = threading.RLock()

    def close(self) -> None:
        self.measurer.close()

    def answer(self, prompt: Prompt) -> ReasonerAnswer:
        start = time.perf_counter()
        ids = prompt.object_ids
        crops = [img.array for img in prompt.person_images]
        self.measurer.set_references([(img.caption, img.array) for img in prompt.objects])
        analyses = [self.measurer.measure(c) for c in crops]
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
                state.held = triplet.object
                state.last_place = None
                state.rest.pop(triplet.object, None)  # it rests there no more
            elif triplet.action in (Action.PLACE_DOWN.value, Action.HANDOVER.value):
                state.held = ""
                state.released[triplet.object] = prompt.timestamp
                state.last_place = triplet if triplet.action == Action.PLACE_DOWN.value else None
        evidence["crop_times"] = times
        robot = self.measurer.robot_near(analyses[-1]) if prompt.has_robot else None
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

    def _decide(
        self,
        prompt: Prompt,
        *,
        analyses: Sequence[CropMeasurement],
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
            grasped = max(
                (
                    row.t
                    for row in history
                    if row.actor == actor and row.triplet.object == held and eval_action(row.triplet.action) == "hold"
                ),
                default=-np.inf,
            )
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
        return self._while_free(
            prompt, analyses, ids, evidence=evidence, world=world, times=times, released=released, state=state
        )

    def _hand_tracks(
        self, analyses: Sequence[CropMeasurement], obj: str, usable: Sequence[bool]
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
    def _resting(analyses: Sequence[CropMeasurement], obj: str, usable: Sequence[bool]) -> float | None:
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
    def _update_rest(state: _PersonState, analyses: Sequence[CropMeasurement]) -> None:
        """Remember where each object lies when it is clearly seen away from every hand."""
        for a in analyses:
            for obj, loc in a.locations.items():
                if loc.score < REST_SCORE or a.rel(loc.centre)[1] < REST_BELOW_SHOULDERS:
                    continue  # things rest on the table, below the shoulders
                near = min(
                    (np.hypot(loc.centre[0] - c.grasp[0], loc.centre[1] - c.grasp[1]) for c in a.contents),
                    default=np.inf,
                )
                if near > ELSEWHERE_DISTANCE * a.hands.scale:
                    state.rest[obj] = a.rel(loc.centre)

    @staticmethod
    def _still_at_rest(state: _PersonState, a: CropMeasurement, obj: str) -> float | None:
        """Distance (shoulder widths) of ``obj`` from its remembered resting place when it is
        clearly seen there now, else ``None``."""
        rest, loc = state.rest.get(obj), a.locations.get(obj)
        if rest is None or loc is None or loc.score < REST_SCORE:
            return None
        p = a.rel(loc.centre)
        d = float(np.hypot(p[0] - rest[0], p[1] - rest[1]))
        return d if d <= REST_TOLERANCE else None

    def _while_free(
        self,
        prompt: Prompt,
        analyses: Sequence[CropMeasurement],
        ids: Sequence[str],
        *,
        evidence: dict[str, Any],
        world: Any,
        times: Sequence[float],
        released: dict[str, float],
        state: _PersonState,
    ) -> tuple[Triplet, float, dict[str, Any]]:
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
                ev = {
                    "hand": side,
                    "share": round(share, 3),
                    "travel_sw": round(travel, 3),
                    "depth_sw": round(depth, 3),
                    "lifted": lifted,
                    "crops_in_hand": idx,
                }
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

    def _left_rest(
        self, state: _PersonState, analyses: Sequence[CropMeasurement], ids: Sequence[str], world: Any, actor: str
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
            seen = [self._still_at_rest(state, a, obj) is not None for a in analyses]
            if not any(seen[: n - 2]) or seen[-1] or seen[-2]:
                continue
            lying = False
            for a in analyses[-2:]:
                loc = a.locations.get(obj)
                if (
                    loc is not None
                    and loc.score >= ELSEWHERE_SCORE
                    and all(
                        np.hypot(loc.centre[0] - c.grasp[0], loc.centre[1] - c.grasp[1])
                        > ELSEWHERE_DISTANCE * a.hands.scale
                        for c in a.contents
                    )
                ):
                    lying = True  # seen lying elsewhere, away from the hands
            if lying:
                continue
            reach = [
                (float(np.hypot(a.rel(c.grasp)[0] - rest[0], a.rel(c.grasp)[1] - rest[1])), c.side)
                for a in analyses[n - 3 :]
                for c in a.contents
            ]
            if not reach:
                continue
            dist, side = min(reach)
            # The hand must have left the place again: a hand still there may only hide it.
            gone = all(
                float(np.hypot(analyses[-1].rel(c.grasp)[0] - rest[0], analyses[-1].rel(c.grasp)[1] - rest[1]))
                > REACH_DISTANCE
                for c in analyses[-1].contents
            )
            if dist <= REACH_DISTANCE and gone:
                return obj, {
                    "hand": side,
                    "rest_sw": [round(v, 3) for v in rest],
                    "reach_sw": round(dist, 3),
                    "at_rest": seen,
                }
        return None

    def _place(
        self,
        a: CropMeasurement,
        centre: tuple[float, float],
        held: str,
        ids: Sequence[str],
        evidence: dict[str, Any],
        why: str,
    ) -> tuple[Triplet, float, dict[str, Any]] | None:
        support, share, shares = self.measurer.support(a, centre, held, ids, self.measurer.object_radius(held, a))
        evidence["support_shares"] = {k: round(v, 3) for k, v in shares.items()}
        if support:
            evidence["reason"] = f"{held} {why} on {support}"
            return Triplet(action=Action.PLACE_DOWN.value, object=held, on=support), min(0.9, 0.4 + share), evidence
        return None

    def _while_holding(
        self,
        prompt: Prompt,
        analyses: Sequence[CropMeasurement],
        held: str,
        ids: Sequence[str],
        evidence: dict[str, Any],
        state: _PersonState,
        times: Sequence[float] = (),
    ) -> tuple[Triplet, float, dict[str, Any]]:
        keep = Triplet(action=Action.GRASP.value, object=held)
        n = len(analyses)
        last = analyses[-1]
        in_hand = [any(c.shares.get(held, 0.0) >= IN_HAND_SHARE for c in a.contents) for a in analyses]
        # Released: out of every hand in the last two crops and seen lying away from the hands.
        loc = last.locations.get(held)
        if n >= 2 and not in_hand[-1] and not in_hand[-2] and loc is not None and loc.score >= RELEASE_SCORE:
            far = (
                min(
                    (np.hypot(loc.centre[0] - c.grasp[0], loc.centre[1] - c.grasp[1]) for c in last.contents),
                    default=np.inf,
                )
                / last.hands.scale
            )
            depth = last.rel(loc.centre)[1]
            evidence.update(
                {
                    "located": [round(v, 1) for v in loc.centre],
                    "location_score": round(loc.score, 3),
                    "hand_distance_sw": round(float(far), 3),
                    "depth_sw": round(depth, 3),
                }
            )
            last_seen = state.last_pos
            rel = last.rel(loc.centre)
            near_last = (
                last_seen is None or float(np.hypot(rel[0] - last_seen[0], rel[1] - last_seen[1])) <= RELEASE_NEAR_LAST
            )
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
            evidence.update({"hand": c.side, "share": round(c.shares[held], 3), "depth_sw": round(depth, 3), "crop": i})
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
