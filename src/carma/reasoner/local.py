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
  that is no longer seen lying where it lay (nor elsewhere on the table, matching better
  there than at the hand: one object is in one place); a hand held still above the table (in front
  of the body, where the colour may be the clothes') counts only once a hand was seen where
  the object lay; or an object seen lying at its resting place,
  gone from there once a hand reached it and left again, and seen nowhere else; gone means
  emptied: no body (this person's or another's arm, found by the person segmentation and
  the hand landmarker) covers the place, and it no longer shows the object's colour;
* **grip**: a hand closed on an object still lying on the table for three crops (its
  colour in the grasp disc, part of it hidden by the fingers), before it moves; a carry whose
  starting place still shows the object is the hand moving (skin read as fruit), no grasp;
* **another object taken**: while holding one object, another carried by a hand that does
  not hold it is a new grasp (the first one's release was missed, or its hold was read from
  clothes of its colour), but not within a second of the first one's grasp (too soon to
  have put it down and taken another: it is the same object, misread);
* **place_down**: a held object that comes down to table height with a larger known object
  (plate, bowl) around it, or that is seen lying away from the hands near where it was last
  held; the support is the larger object whose colour surrounds it (not one seen lying
  clearly elsewhere in that crop), else the table;
* **hold**: a held object stays held (the answer repeats its grasp) while it is seen in a
  hand; belief decays: not seen in any hand for
  :data:`~carma.reasoner.local_holding.HOLD_DECAY_S` while the hands are in view, it is no
  longer held (one missed release does not freeze the person);
* after a placement, the answer repeats it until the next grasp (nothing is written twice),
  or until no hand of the person is in view in the newest two crops (then idle, unsure);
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
  is measured turned upright by quarter turns; a smaller roll is learnt per person (the
  median over their crops of their shoulder line's normal, away from the face) and every
  depth and "below" is measured along it; a median within
  :data:`~carma.perception.crops_view.ROLL_NOISE` is a lean, not the camera, and rolls
  that scatter (:data:`~carma.perception.crops_view.ROLL_SPREAD`: a pose guessing a body it
  only partly sees) are no roll: both are taken as none;
* the table's distance below the shoulders is learnt per person too: the median over their
  crops of where its bright top begins; a camera looking down on the table shows it closer
  than :data:`~carma.perception.crops_view.TABLE_LINE` (beyond
  :data:`~carma.perception.crops_view.VIEW_NOISE`), and every depth below the shoulders is
  stretched back by that factor (a table seen from the front needs none; a table top seen
  from below is never taken: a line deeper than nominal is the pose's scale error). No
  table found (a crop of the person alone, a dark table): the nominal view; a prompt's
  crops are all read in the roll and view learnt so far, also those measured before it was
  learnt (a still hand is not read as moving by the correction);
* another person's arm or hand in this person's crop is no hand of this person (the pose
  model follows one body); it can hide an object lying still, which then is not taken;
* a table whose top is the brightest surface in view (the white reference for colour):
  otherwise colours are corrected by whatever is brightest, within bounded gains;
* reference crops of the objects from the same camera: their relative sizes tell which
  object can carry which (when all references have one size, as prompt tiles do, only the
  sizes measured in the scene count); the objects' sizes are learnt per person, in that
  person's shoulder widths (an object on the table looks larger next to a person across
  the table than next to one near the camera); until a person's crops have shown them,
  that person's hand contents are judged by colour alone. References within
  :data:`~carma.perception.crops.REENCODED_GREY` of the last ones (a prompt mosaic's own
  JPEG copy of the tiles) are the same camera and people: each person's clothes and roll
  are kept, the objects' sizes learnt afresh; other references are another scene;
* the objects differ in colour or shape from each other and from skin; two objects of the
  same colour and size cannot be told apart;
* one object per hand; a person's grasp is judged from that person's crops only;
* **pour** only for a held object with a measurable orientation (a cup, a bottle: its
  reference silhouette elongated, coloured) seen turned at least
  :data:`~carma.reasoner.local_holding.POUR_TILT` from its reference pose in two crops, with
  another known object below it; answered once per tilting (then the hold repeats). A round
  or achromatic object is never poured (no tilt can be measured: no evidence, no answer);
* **handover** only when the held object is seen in this person's hand and, in a crop at
  most :data:`~carma.reasoner.local_state.HANDOVER_SYNC` apart, in another person's (both
  hands on it), as measured by an earlier prompt of that person (so the answer does not depend on who of one frame is
  asked first); the receiver answers idle while both hands are on it, and holds it once the
  giver's hand is seen without it. With one person in view neither is ever answered;
* a crop whose pose gives a shoulder width more than :data:`~carma.reasoner.local_state.POSE_SCALE_JUMP` off the
  window's other crops, or off the person's own median over their crops so far (from
  :data:`~carma.perception.crops.SIZE_QUORUM` crops on: a window of phantom skeletons, as the
  pose model guesses at a person leaving or cut off, agrees with itself), is a failed pose
  and is measured as showing nothing;
* the person stays in place while handling things: positions are relative to the
  shoulders, so while the person's size in the crop changes by more than
  :data:`~carma.reasoner.local_state.BODY_SCALE_CHANGE` (beyond the pose's pixel error) within a window (turning,
  standing up, walking away) objects lying still seem to move, and no grasp is judged
  from that window (the answer stays what it was, or idle with low confidence); while the
  change is within that error, every crop of the window is measured in one shoulder width,
  their median (:func:`~carma.reasoner.local_state.steady_unit`: each crop's own would read
  the pose's scale noise on a small or squeezed person as motion);
* a placement's support is read in the newest crop (an older one shows the object on its
  way); a released object not seen clearly anywhere is looked for where it was last held.

The rules live in :mod:`carma.reasoner.local_free` (free hands: carry, receiving),
:mod:`carma.reasoner.local_grip` (objects on the table: grip, emptied resting place),
:mod:`carma.reasoner.local_holding` (a held object: release, handover,
pour, placement, belief decay) and :mod:`carma.reasoner.local_state` (per-person memory,
pose checks); the measurement in :mod:`carma.perception.crops`. The numbers there are
physical (lengths in shoulder widths, times in seconds) and were checked on scene_009
under the changes of :data:`carma.testing.variants.VARIANTS` (other resolution, distance,
white balance, lighting, compression, noise, blur, mirror; and content: clothing in each
object's colour, the crop turned, another person's arm, 128 px tiles).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from carma.memory.worldstate import replay_world
from carma.perception.crops import ROBOT_NEAR, CropMeasurement, CropMeasurer
from carma.reasoner.base import Reasoner, ReasonerAnswer, ReasonerTraits, register_backend
from carma.reasoner.local_free import while_free
from carma.reasoner.local_holding import while_holding
from carma.reasoner.local_state import (
    Decision,
    PersonState,
    consistent_poses,
    record_sightings,
    steady_unit,
    update_rest,
)
from carma.reasoner.prompt import Prompt
from carma.types import Action, Triplet, eval_action

#: The actions after which the person's hands are free again (``place`` is an older name).
RELEASING = (Action.PLACE_DOWN.value, "place", Action.HANDOVER.value)


class LocalReasoner(Reasoner):
    """Answers prompts from what :class:`~carma.perception.crops.CropMeasurer` measures, with
    rules on hands, motion, resting places, supports and world state."""

    # Per-person beliefs (what is held, where things lay) and the scene scale are learnt
    # from earlier prompts: a resumed run must show it those prompts again.
    stateful = True

    def __init__(self, options: dict[str, Any] | None = None) -> None:
        self.options = dict(options or {})
        self.measurer = CropMeasurer()
        self._state: dict[str, PersonState] = {}
        self._lock = threading.RLock()

    def close(self) -> None:
        self.measurer.close()

    def answer(self, prompt: Prompt) -> ReasonerAnswer:
        start = time.perf_counter()
        ids = prompt.object_ids
        crops = [img.array for img in prompt.person_images]
        self.measurer.set_references([(img.caption, img.array) for img in prompt.objects])
        analyses = [self.measurer.measure(c, prompt.person_id) for c in crops]
        # Every crop in the view learnt so far, so positions compare across crops measured
        # before and after the view was learnt.
        view = self.measurer.current_view(prompt.person_id)
        typical = self.measurer.typical_size(prompt.person_id)
        analyses = steady_unit(consistent_poses([a.in_view(*view) for a in analyses], typical))
        views = prompt.context.get("views") or ()
        times = [float(getattr(v, "timestamp", prompt.timestamp)) for v in views] if len(views) == len(crops) else []
        history = tuple(prompt.context.get("history") or ())
        actor = prompt.person_id
        with self._lock:
            state = self._state.setdefault(actor, PersonState())
            triplet, confidence, evidence = self._decide(
                prompt, analyses=analyses, history=history, state=state, ids=ids, times=times
            )
            if eval_action(triplet.action) == "hold":
                if state.held != triplet.object:
                    state.seen_held = state.held_since = prompt.timestamp
                    state.lifted = False
                state.held = triplet.object
                state.last_place = None
                state.rested = ""
                state.rest.pop(triplet.object, None)  # it rests there no more
            elif triplet.action in (Action.PLACE_DOWN.value, Action.HANDOVER.value):
                state.held = ""
                state.released[triplet.object] = prompt.timestamp
                state.last_place = triplet if triplet.action == Action.PLACE_DOWN.value else None
            record_sightings(state, analyses, times, prompt.timestamp)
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
        state: PersonState,
        ids: Sequence[str],
        times: Sequence[float],
    ) -> Decision:
        """What the person holds (the record of what was written wins over this reasoner's
        memory), then the rules for a held object or for free hands."""
        actor = prompt.person_id
        world = replay_world(history) if history else None
        held_world = [o for o in world.held_by(actor) if o in ids] if world is not None else []
        # Of what the record says this person holds, what this reasoner saw last (a grasp of
        # another object supersedes one whose release was missed).
        held = (state.held if state.held in held_world else held_world[0]) if held_world else ""
        held = held or (state.held if state.held in ids else "")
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
                state.held_since = max(
                    (
                        row.t
                        for row in history
                        if row.actor == actor
                        and row.triplet.object == held
                        and eval_action(row.triplet.action) == "hold"
                    ),
                    default=0.0,
                )
            return while_holding(self.measurer, self._state, prompt, analyses, held, ids, evidence, state, times)
        # Resting places are learnt before deciding (the window's first crops show them).
        update_rest(state, analyses[:-1])
        released: dict[str, float] = dict(state.released)
        for row in history:
            if row.actor == actor and row.triplet.action in RELEASING:
                released[row.triplet.object] = max(released.get(row.triplet.object, row.t), row.t)
        return while_free(
            self.measurer,
            self._state,
            prompt,
            analyses,
            ids,
            evidence=evidence,
            world=world,
            times=times,
            released=released,
            state=state,
        )


@register_backend("local", traits=ReasonerTraits(needs_mediapipe=True))
def _factory(arg: str, options: object) -> Reasoner:
    return LocalReasoner()


__all__ = ["LocalReasoner"]
