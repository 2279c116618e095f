"""The offline ``local`` reasoner: the VLM's question answered from what carma measures.

No network, no key, no learned weights beyond the models the MediaPipe wheel bundles (pose;
person segmentation and hand landmarks, run only to tell an emptied place from a hidden one). Per prompt it
measures the four person crops (oldest first) with
:class:`~carma.perception.crops.CropMeasurer` (scale from the person's shoulders, colour
constancy from the table, hand contents, object locations, supports) and decides with a few
physical rules, per person:

* **grasp**: an object that stays in one hand while the hand travels (relative to the
  shoulders; within the window, or from where the object was last seen lying, so a slow
  carry spread over more crops than one window counts) or lifts it off the table, and
  that is no longer seen lying where it lay; or an object seen lying at its resting place,
  gone from there once a hand reached it and left again, and seen nowhere else; gone means
  emptied: no body (this person's or another's arm, found by the person segmentation and
  the hand landmarker) covers the place, and it no longer shows the object's colour;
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
* "down" is learnt from the person, not from the image: a crop whose shoulder line is
  turned by more than 45 degrees (a camera on its side, a table at one side of the crop)
  is measured turned upright by quarter turns; a roll under 45 degrees is measured as it
  is (positions then mix "down" and "sideways" by up to that angle);
* another person's arm or hand in this person's crop is no hand of this person (the pose
  model follows one body); it can hide an object lying still, which then is not taken;
* a table whose top is the brightest surface in view (the white reference for colour):
  otherwise colours are corrected by whatever is brightest, within bounded gains;
* reference crops of the objects from the same camera: their relative sizes tell which
  object can carry which (when all references have one size, as prompt tiles do, only the
  sizes measured in the scene count), and one scene scale serves every object;
* the objects differ in colour or shape from each other and from skin; two objects of the
  same colour and size cannot be told apart;
* one object per hand; a person's grasp is judged from that person's crops only;
* **pour** only for a held object with a measurable orientation (a cup, a bottle: its
  reference silhouette elongated, coloured) seen turned at least :data:`POUR_TILT` from its
  reference pose in two crops, with another known object below it; answered once per
  tilting (then the hold repeats). A round or achromatic object is never poured (no tilt
  can be measured: no evidence, no answer);
* **handover** only when the held object is seen in this person's hand and, in a crop at
  most :data:`HANDOVER_SYNC` apart, in another person's (both hands on it), as measured by
  an earlier prompt of that person (so the answer does not depend on who of one frame is
  asked first); the receiver answers idle while both hands are on it, and holds it once the
  giver's hand is seen without it. With one person in view neither is ever answered;
* a crop whose pose gives a shoulder width more than :data:`POSE_SCALE_JUMP` off the
  window's other crops is a failed pose and is measured as showing nothing;
* the person stays in place while handling things: positions are relative to the
  shoulders, so while the person's size in the crop changes by more than
  :data:`BODY_SCALE_CHANGE` (beyond the pose's pixel error) within a window (turning,
  standing up, walking away) objects lying still seem to move, and no grasp is judged
  from that window (the answer stays what it was, or idle with low confidence);
* a placement's support is read in the newest crop (an older one shows the object on its
  way); a released object not seen clearly anywhere is looked for where it was last held.

The numbers below are physical (lengths in shoulder widths, times in seconds) and were
checked on scene_009 under the changes of :data:`carma.testing.variants.VARIANTS` (other
resolution, distance, white balance, lighting, compression, noise, blur, mirror; and
content: clothing in each object's colour, the crop turned, another person's arm, 128 px
tiles).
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
from carma.reasoner.base import Reasoner, ReasonerAnswer, ReasonerTraits, register_backend
from carma.reasoner.prompt import Prompt
from carma.types import ROBOT_HAND, Action, Triplet, eval_action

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

#: ... or found this well when looked for only within RELEASE_NEAR_LAST of that place.
NEAR_LAST_SCORE = 0.45

#: An object seen within this distance (shoulder widths) of where it last lay has not moved.
REST_TOLERANCE = 0.35

#: Localisation score that counts as "seen lying there" for the resting-place memory (a
#: position match is required as well, so this may be lower than ELSEWHERE_SCORE).
REST_SCORE = 0.5

#: A hand this close (shoulder widths) to where an object lay has reached it.
REACH_DISTANCE = 0.4

#: A person's shoulder width does not change by more than this factor between crops a
#: fraction of a second apart: a crop whose pose says otherwise (a mis-detected, tiny or
#: huge skeleton) is measured as showing nothing.
POSE_SCALE_JUMP = 1.5

#: A held object (one with a measurable orientation, see
#: :data:`carma.perception.crops.ELONGATED`) turned at least this far (degrees) from its
#: reference pose in the last two crops ...
POUR_TILT = 50.0
#: ... with another known object below it, at most this far to the side (shoulder widths),
#: is being poured into that object.
POUR_OVER = 0.6

#: An object seen in this person's hand and in another person's hand in crops at most this
#: far apart (seconds) is in both hands: being handed over.
HANDOVER_SYNC = 0.5

#: An object's resting place counts as hidden, not emptied, when someone's body covers at
#: least this share of a disc of this radius (shoulder widths: a fruit's size) about it:
#: an arm reaching over the table hides what lies under it.
HIDDEN_RADIUS = 0.15
HIDDEN_SHARE = 0.5
#: ... and still occupied when this share of that disc shows the object's own colour (a
#: fruit of 0.15 shoulder widths' radius fills it; an emptied place shows table or plate).
STILL_THERE_SHARE = 0.3

#: How long (seconds of crop time) what a person's hands held is remembered for that.
SIGHTINGS_S = 10.0

#: A held object not seen in any hand for this long (seconds) while the hands are in view is
#: no longer held (its release was missed).
HOLD_DECAY_S = 3.0


def _consistent_poses(analyses: list[CropMeasurement]) -> list[CropMeasurement]:
    """The measurements with those whose pose is implausible next to the others' (shoulder
    width off by more than :data:`POSE_SCALE_JUMP` from the window's median) emptied: no hands,
    no locations (their positions relative to a wrong skeleton mean nothing)."""
    sizes = [a.person_px for a in analyses]
    known = [v for v in sizes if v]
    if len(known) < 3:
        return analyses
    median = float(np.median(known))
    return [
        dataclasses.replace(a, contents=(), locations={})
        if v and abs(np.log(v / median)) > np.log(POSE_SCALE_JUMP)
        else a
        for a, v in zip(analyses, sizes, strict=True)
    ]


def _body_scale_change(analyses: Sequence[CropMeasurement]) -> float:
    """How much the person turned or moved in depth over the window: the factor between
    the largest and the smallest shoulder width of its crops (failed poses, see
    :func:`_consistent_poses`, left out), beyond what the pose's error
    (:data:`POSE_PX_ERROR` on each shoulder) explains; 1.0 without poses."""
    sizes = [v for a in analyses if (v := a.person_px)]
    if len(sizes) >= 3:
        median = float(np.median(sizes))
        sizes = [v for v in sizes if abs(np.log(v / median)) <= np.log(POSE_SCALE_JUMP)]
    if len(sizes) < 2:
        return 1.0
    lo, hi = min(sizes), max(sizes)
    noise = (1.0 + 2.0 * POSE_PX_ERROR / hi) / max(1e-6, 1.0 - 2.0 * POSE_PX_ERROR / lo)
    return max(1.0, hi / lo / noise)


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
    #: [object, target] of the pour being answered (answered once per pouring).
    pouring: list[str] | None = None
    #: What this person's hands held, per crop: [crop time, time of the prompt that measured
    #: it, objects in a hand]; other people's prompts read it (handover).
    sightings: list[tuple[float, float, list[str]]] = field(default_factory=list)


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
        analyses = _consistent_poses([self.measurer.measure(c) for c in crops])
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
            self._record_sightings(state, analyses, times, prompt.timestamp)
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

    @staticmethod
    def _record_sightings(
        state: _PersonState, analyses: Sequence[CropMeasurement], times: Sequence[float], now: float
    ) -> None:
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

    def _others_seen(self, actor: str, obj: str, around: float, now: float) -> dict[str, bool]:
        """Per other person measured by an earlier prompt (so the answer does not depend on
        which of two people of one frame is asked first) in a crop within
        :data:`HANDOVER_SYNC` of ``around``: whether ``obj`` was in one of their hands."""
        out: dict[str, bool] = {}
        for person in sorted(self._state):
            if person == actor:
                continue
            near = [
                obj in objs
                for t, asked, objs in self._state[person].sightings
                if asked < now - 1e-6 and abs(t - around) <= HANDOVER_SYNC
            ]
            if near:
                out[person] = any(near)
        return out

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
        taking = self._receiving(prompt, analyses, ids, world, times)
        if taking is not None:
            return taking
        best: tuple[float, str, str, dict[str, Any]] | None = None
        #: Objects seen in a hand but not taken, and why (evidence).
        passed: dict[str, str] = {}
        body = _body_scale_change(analyses)
        evidence["body_scale_change"] = round(body, 3)
        for obj in ids:
            if body > BODY_SCALE_CHANGE:
                break  # the person turns or moves: the shoulders are no frame for a carry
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
                # A slow carry spreads over more crops than one window: where the object
                # lay before (its resting place, from earlier prompts) measures it too, once
                # a hand of the window was there to take it (an object does not jump into a
                # hand that never reached it: that is another thing of its colour).
                rest = state.rest.get(obj)
                reach = (
                    min(
                        (
                            float(np.hypot(a.rel(c.grasp)[0] - rest[0], a.rel(c.grasp)[1] - rest[1]))
                            for a in analyses
                            for c in a.contents
                        ),
                        default=np.inf,
                    )
                    if rest is not None
                    else None
                )
                from_rest = (
                    float(np.hypot(p1[0] - rest[0], p1[1] - rest[1]))
                    if rest is not None and reach is not None and reach <= REACH_DISTANCE
                    else 0.0
                )
                depth = p1[1]
                lifted = depth <= LIFTED_DEPTH
                share = float(np.mean([c.shares[obj] for _, c in track]))
                if max(travel, from_rest) < CARRY_DISTANCE and not lifted:
                    passed[obj] = (
                        f"in the {side} hand, not carried ({travel:.2f} sw, {from_rest:.2f} from its rest, "
                        f"depth {depth:.2f})"
                    )
                    continue
                still = self._resting(analyses, obj, usable)
                if still is not None:
                    passed[obj] = "localised where it was: the hand only passes by"
                    continue
                if self._still_at_rest(state, analyses[-1], obj) is not None:
                    passed[obj] = "still lies where it was last seen lying"
                    continue
                score = share * (1.0 + min(travel, 1.0))
                ev = {
                    "hand": side,
                    "share": round(share, 3),
                    "travel_sw": round(travel, 3),
                    "from_rest_sw": round(from_rest, 3),
                    "reach_rest_sw": None if reach is None else round(reach, 3),
                    "depth_sw": round(depth, 3),
                    "lifted": lifted,
                    "crops_in_hand": idx,
                }
                if best is None or score > best[0]:
                    best = (score, obj, side, ev)
        if passed:
            evidence["not_taken"] = passed
        if best is None:
            moving = body > BODY_SCALE_CHANGE
            taken = None if moving else self._left_rest(state, analyses, ids, world, prompt.person_id)
            if taken is not None:
                obj, ev = taken
                evidence.update(ev)
                evidence["reason"] = f"{obj} left its resting place under the {ev['hand']} hand"
                return Triplet(action=Action.GRASP.value, object=obj), 0.6, evidence
            why = (
                f"the person's size changes {body:.2f}x in the window (turning, moving): no carry judged"
                if moving
                else "no object moves with a hand"
            )
            placed = state.last_place
            if placed is not None and placed.object in ids and (world is None or world.holder(placed.object) is None):
                # Nothing new: the last placement still describes what this person did (the
                # answer repeats, so nothing is written twice).
                evidence["reason"] = f"{why}; {placed.object} stays where it was put"
                return placed, 0.2 if moving else 0.5, evidence
            evidence["reason"] = why
            return Triplet.idle(), 0.2 if moving else 0.5, evidence
        score, obj, side, ev = best
        evidence.update(ev)
        evidence["reason"] = f"{obj} in the {side} hand and carried"
        return Triplet(action=Action.GRASP.value, object=obj), min(0.95, 0.4 + score), evidence

    def _receiving(
        self,
        prompt: Prompt,
        analyses: Sequence[CropMeasurement],
        ids: Sequence[str],
        world: Any,
        times: Sequence[float],
    ) -> tuple[Triplet, float, dict[str, Any]] | None:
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
                holder = next((p for p in sorted(self._state) if p != actor and self._state[p].held == obj), None)
            if holder is None or holder in (actor, ROBOT_HAND):
                continue
            if not any(c.shares.get(obj, 0.0) >= IN_HAND_SHARE for c in analyses[-1].contents):
                continue
            giver = self._others_seen(actor, obj, times[-1], prompt.timestamp).get(holder)
            ev = {"giver": holder, "giver_hand_has_it": giver}
            if giver is None:
                continue  # the giver's hands not seen at that moment: no evidence either way
            if giver:
                return (
                    Triplet.idle(),
                    0.3,
                    {"reason": f"{obj} in this person's and {holder}'s hands: being handed over", **ev},
                )
            return (
                Triplet(action=Action.GRASP.value, object=obj),
                0.55,
                {"reason": f"{obj} taken from {holder}: in this hand, no longer in theirs", **ev},
            )
        return None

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
            # Gone means the place is empty: not hidden under an arm (this person's or
            # another's), and not still showing the object's colour (a neighbour's arm next
            # to it spoils its appearance, not its colour).
            if self.measurer.covered(analyses[-1], rest, HIDDEN_RADIUS) >= HIDDEN_SHARE:
                continue
            if (self.measurer.colour_at(analyses[-1], obj, rest, HIDDEN_RADIUS) or 0.0) >= STILL_THERE_SHARE:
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

    def _pouring(
        self, analyses: Sequence[CropMeasurement], held: str, ids: Sequence[str], in_hand: Sequence[bool]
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
            tilt = self.measurer.tilt(a, held, centre)
            if tilt is None or tilt[0] < POUR_TILT:
                return None
            tilts.append(tilt[0])
        last = analyses[-1]
        hx, hy = last.rel(centre)
        best: tuple[float, str, float] | None = None
        for obj in ids:
            if obj in (held, ROBOT_HAND):
                continue
            loc = self.measurer.locate_known(last, obj)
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

    @staticmethod
    def _at_rest_in_hand(analyses: Sequence[CropMeasurement], i: int, held: str, centre: tuple[float, float]) -> bool:
        """Whether ``held``, at ``centre`` in crop ``i``, was in a hand at about the same
        place (less than :data:`CARRY_DISTANCE`) in the crop before: it had stopped."""
        if i < 1:
            return False
        prev = analyses[i - 1]
        cands = [c for c in prev.contents if c.share_of(held) >= IN_HAND_SHARE]
        if not cands:
            return False
        c = max(cands, key=lambda c: c.share_of(held))
        p0, p1 = prev.rel(c.centroids.get(held, c.grasp)), analyses[i].rel(centre)
        return float(np.hypot(p1[0] - p0[0], p1[1] - p0[1])) < CARRY_DISTANCE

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
        # The object known to be held needs only to be there, not to beat its neighbours.
        in_hand = [any(c.share_of(held) >= IN_HAND_SHARE for c in a.contents) for a in analyses]
        # Released: out of every hand in the last two crops and seen lying away from the hands.
        loc = last.locations.get(held)
        if n >= 2 and not in_hand[-1] and not in_hand[-2] and state.last_pos is not None:
            lp = state.last_pos
            if (
                loc is None
                or loc.score < RELEASE_SCORE
                or float(np.hypot(last.rel(loc.centre)[0] - lp[0], last.rel(loc.centre)[1] - lp[1])) > RELEASE_NEAR_LAST
            ):
                # Not clearly seen anywhere: look where it was last held (a weaker match near
                # a known place means more than one anywhere in the crop).
                near = self.measurer.locate_near(last, held, lp, RELEASE_NEAR_LAST)
                if near is not None:
                    evidence["near_last_score"] = round(near.score, 3)
                    if near.score >= NEAR_LAST_SCORE:
                        loc = near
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
        if len(times) == n:
            # Handover: in this person's hand and, at the same moment, in another's.
            for i in (n - 1, n - 2):
                if i < 0 or not in_hand[i]:
                    continue
                takers = [
                    p for p, has in self._others_seen(prompt.person_id, held, times[i], prompt.timestamp).items() if has
                ]
                if takers:
                    evidence.update({"crop": i, "receiver": takers[0]})
                    evidence["reason"] = f"{held} in this person's hand and in {takers[0]}'s at once: handed over"
                    return Triplet(action=Action.HANDOVER.value, object=held, receiver=takers[0]), 0.6, evidence
        pour = self._pouring(analyses, held, ids, in_hand)
        if pour is None:
            state.pouring = None  # not tilted: a later tilt is a new pour
        elif pour[0]:
            target, ev = pour
            evidence.update(ev)
            if state.pouring == [held, target]:
                evidence["reason"] = f"{held} still tilted over {target} (its pour already answered)"
                return keep, 0.6, evidence
            state.pouring = [held, target]
            evidence["reason"] = f"{held} tilted {ev['tilt_deg']:.0f} deg over {target}"
            return Triplet(action=Action.POUR.value, object=held, on=target), 0.6, evidence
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
            evidence.update(
                {"hand": c.side, "share": round(c.share_of(held), 3), "depth_sw": round(depth, 3), "crop": i}
            )
            if depth < TABLE_DEPTH:
                evidence["reason"] = f"{held} still in the {c.side} hand above the table"
                return keep, 0.7, evidence
            if i != n - 1 and not self._at_rest_in_hand(analyses, i, held, centre):
                # What is under the object is read where it came to rest: an older crop that
                # shows it moving shows it on its way (over whatever it passed).
                evidence["reason"] = f"{held} at table height in an earlier crop, moving; not placed yet"
                return keep, 0.5, evidence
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


@register_backend("local", traits=ReasonerTraits(needs_mediapipe=True))
def _factory(arg: str, options: object) -> Reasoner:
    return LocalReasoner()
