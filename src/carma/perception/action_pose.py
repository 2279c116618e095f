"""The training-free ``pose`` action detector: triggers from how the hands move.

The paper's detector (first layers of an I3D network trained on their data) is not public.
What it is for is simple: tell the reasoner *when* to look, i.e. fire a trigger whenever
the person's action changes. A hand-object interaction is a sequence of motion segments
of one hand - reach (moving), contact (still, at the object), carry (moving), release
(still, at the goal), return (moving), rest (still) - so a change between *moving* and
*still* of the active hand is an action change. Speeds are in shoulder widths per second,
relative to the shoulders (the person may lean; the crop may be cut differently each
frame), over a window of the last 4 frames, so the same numbers hold for any camera
distance and frame rate.

Labels follow that segment sequence in the task's vocabulary: ``idle`` at rest, ``grasp``
while reaching and at contact, ``hold`` while carrying, ``place_down`` at the release, and
``idle`` again once the hand is back near its resting place. A frame after a gap in the
recording (or the first frame of a person) also triggers: the detector has not seen what
happened meanwhile; so does a movement that lasts :data:`RETRIGGER_S` without a trigger
(a quick grasp needs no stop, so reach and carry can be one movement).

Thresholds were chosen on the first half of scene_009 (before 1742756716).
"""

from __future__ import annotations

import itertools
import logging
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from carma.perception.action import ActionDetector, register_detector
from carma.perception.hands import HandDetector, HandObservation, observation_from_keypoints, pose_array
from carma.types import Action, PersonView

logger = logging.getLogger(__name__)

#: A hand is moving above this speed and still below STILL_SPEED (hysteresis), in shoulder
#: widths per second; a resting hand's jitter in MediaPipe Pose is about 0.1-0.25.
MOVE_SPEED = 0.55
STILL_SPEED = 0.35
#: Hands the pose model is less sure of than this are ignored (hidden hands jitter).
MIN_VISIBILITY = 0.3
#: Frames in a row a new motion state must last before it counts (debounce).
CONFIRM_FRAMES = 2
#: A hand farther than this (shoulder widths) from its resting place is "out" at work.
EXTENDED = 0.3
#: A gap in the frames longer than this (seconds) triggers on the next frame.
GAP_S = 1.0
#: While a hand keeps moving this long (seconds) since the last trigger, trigger again.
RETRIGGER_S = 0.75
#: Frames over which the speed is measured (the 4-frame window: 3 intervals).
WINDOW = 4


@dataclass
class _Track:
    """One person's recent hands and the current motion segment."""

    times: deque[float] = field(default_factory=lambda: deque(maxlen=WINDOW))
    hands: deque[dict[str, tuple[float, float]]] = field(default_factory=lambda: deque(maxlen=WINDOW))
    rest: dict[str, tuple[float, float]] = field(default_factory=dict)
    moving: bool = False
    pending: int = 0
    active: str = ""
    phase: str = Action.IDLE.value
    segments: int = 0  # motion segments since the hand left its rest
    last_t: float | None = None
    last_trigger: float | None = None


class PoseActionDetector(ActionDetector):
    """Labels and triggers from the motion of the hands in the person crops."""

    name = "pose"

    def __init__(self, hand_detector: HandDetector | None = None) -> None:
        self.hands = hand_detector or HandDetector()
        self._tracks: dict[str, _Track] = {}

    def reset(self) -> None:
        self._tracks.clear()

    def _observe(self, view: PersonView) -> HandObservation:
        # Keypoints the person tracker already computed spare a second pose-model run.
        kp = pose_array(view.keypoints)
        if kp is not None:
            h, w = view.crop.shape[:2]
            return observation_from_keypoints(kp, (w, h))
        return self.hands.detect(view.crop)

    def update(self, view: PersonView) -> PersonView:
        track = self._tracks.setdefault(view.person_id, _Track())
        t = float(view.timestamp)
        gap = track.last_t is None or t - track.last_t > GAP_S
        track.last_t = t
        obs = self._observe(view)
        rel: dict[str, tuple[float, float]] = {}
        if obs.found and obs.shoulders is not None:
            sx, sy = obs.shoulders
            for hand in obs.hands:
                if hand.visibility >= MIN_VISIBILITY:
                    rel[hand.side] = ((hand.palm[0] - sx) / obs.scale, (hand.palm[1] - sy) / obs.scale)
        if gap:
            track.times.clear()
            track.hands.clear()
            track.pending = 0
        track.times.append(t)
        track.hands.append(rel)
        speeds = self._speeds(track)
        trigger = gap
        side, speed = max(speeds.items(), key=lambda kv: kv[1]) if speeds else ("", 0.0)
        wants_change = speed < STILL_SPEED if track.moving else speed > MOVE_SPEED
        track.pending = track.pending + 1 if wants_change else 0
        if track.pending >= CONFIRM_FRAMES or (wants_change and gap):
            track.pending = 0
            track.moving = not track.moving
            if track.moving and side:
                track.active = side
            trigger = True
            track.last_trigger = t
            self._advance(track, rel)
        elif track.moving and track.last_trigger is not None and t - track.last_trigger >= RETRIGGER_S:
            # A quick grasp needs no stop: during a long movement look again now and then.
            trigger = True
            track.last_trigger = t
        if gap:
            track.last_trigger = t
        if not track.moving:
            self._learn_rest(track, rel)
        label = track.phase
        if trigger:
            logger.debug(
                "pose detector: %s at %.3f -> %s (speed %.2f sw/s, %s hand)",
                view.person_id,
                t,
                label,
                speed,
                side or "no",
            )
        return replace(view, label=label, trigger=trigger)

    @staticmethod
    def _speeds(track: _Track) -> dict[str, float]:
        """Per hand, displacement over the window / its duration (shoulder widths / s)."""
        out: dict[str, float] = {}
        if len(track.times) < 2:
            return out
        for side in ("left", "right"):
            pts = [(ti, h[side]) for ti, h in zip(track.times, track.hands, strict=True) if side in h]
            if len(pts) < 2:
                continue
            # Path length over consecutive samples: a reach and return within the window
            # still counts as motion.
            path = sum(float(np.hypot(b[1][0] - a[1][0], b[1][1] - a[1][1])) for a, b in itertools.pairwise(pts))
            dt = pts[-1][0] - pts[0][0]
            if dt > 0:
                out[side] = path / dt
        return out

    @staticmethod
    def _learn_rest(track: _Track, rel: dict[str, tuple[float, float]]) -> None:
        """The first still position of each hand is its rest; refined while it stays near."""
        for side, p in rel.items():
            r = track.rest.get(side)
            if r is None:
                track.rest[side] = p
            elif np.hypot(p[0] - r[0], p[1] - r[1]) < EXTENDED:
                track.rest[side] = (0.8 * r[0] + 0.2 * p[0], 0.8 * r[1] + 0.2 * p[1])

    @staticmethod
    def _advance(track: _Track, rel: dict[str, tuple[float, float]]) -> None:
        """Next label of the reach-contact-carry-release-return cycle."""
        side = track.active
        at_rest = True
        if side and side in rel and side in track.rest:
            p, r = rel[side], track.rest[side]
            at_rest = float(np.hypot(p[0] - r[0], p[1] - r[1])) < EXTENDED
        if not track.moving and at_rest and track.segments >= 3:
            # Still again where the hand rests: the cycle is over.
            track.phase, track.segments = Action.IDLE.value, 0
            return
        track.segments += 1
        cycle = {1: Action.GRASP, 2: Action.GRASP, 3: Action.HOLD, 4: Action.PLACE_DOWN}
        track.phase = cycle.get(track.segments, Action.IDLE).value


@register_detector("pose")
def _factory(arg: str, options: object) -> ActionDetector:
    return PoseActionDetector()
