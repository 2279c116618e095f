"""The world as the triplet record implies it: who holds what, what stands on what.

Pure functions over triplets, no storage: :func:`replay_world` folds a time-ordered record
into a :class:`WorldState`; :meth:`WorldState.check` says whether a new triplet is possible
in that state (so a reasoner's answer "place down object_2" when nobody holds object_2 can
be flagged). Rules:

* grasp / pick_up / hold (and synonyms) of X: X is held by the actor, stands on nothing;
* place_down X on Y: X stands on Y (on nothing when no ``on``), nobody holds it;
* handover X to R: X is held by R (``robot_hand`` when the robot takes part and no receiver
  is named), stands on nothing;
* pour X (into Y): nothing changes, the holder keeps X;
* idle: nothing changes.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from carma.types import ROBOT_HAND, Action, TimedTriplet, Triplet, parse_action


def _action(triplet: Triplet) -> Action | None:
    try:
        return parse_action(triplet.action)
    except ValueError:
        return None


def changes_state(triplet: Triplet) -> bool:
    """Whether the triplet sets its object's holder and support (grasp, hold, place, handover).

    Such a triplet overwrites everything earlier triplets said about its object, which is
    what lets a store answer "state of X" from X's last state-changing triplet on.
    """
    return bool(triplet.object) and _action(triplet) in (Action.GRASP, Action.HOLD, Action.PLACE_DOWN, Action.HANDOVER)


@dataclass
class WorldState:
    """Holder and support of every object the record mentions (mutable; see :func:`replay_world`)."""

    holders: dict[str, str] = field(default_factory=dict)
    supports: dict[str, str] = field(default_factory=dict)
    last_t: float | None = None
    #: Per object: (time, actor, action) of the last timed triplet that set its holder or
    #: support; grounding reads it to tell a fresh grasp from the release seen again.
    moved: dict[str, tuple[float, str, Action]] = field(default_factory=dict)
    #: Per actor: the last non-idle triplet it was recorded doing.
    last: dict[str, Triplet] = field(default_factory=dict)

    def holder(self, object_id: str) -> str | None:
        return self.holders.get(object_id)

    def support(self, object_id: str) -> str | None:
        return self.supports.get(object_id)

    def held_by(self, actor: str) -> list[str]:
        """The objects ``actor`` holds, sorted."""
        return sorted(o for o, h in self.holders.items() if h == actor)

    def check(self, actor: str, triplet: Triplet) -> str | None:
        """``None`` when ``actor`` can do ``triplet`` now, else why not (one short sentence)."""
        action = _action(triplet)
        obj = triplet.object
        if action is None:
            return f"unknown action {triplet.action!r}"
        if action is Action.IDLE or not obj:
            return None
        holder = self.holders.get(obj)
        if triplet.on and triplet.on == obj:
            return f"{obj} cannot be {triplet.relation} itself"
        if action in (Action.GRASP, Action.HOLD):
            if holder is not None and holder != actor:
                return f"{obj} is held by {holder}"
            return None
        if action in (Action.PLACE_DOWN, Action.POUR):
            if holder != actor:
                return f"{obj} is not held by {actor}"
            return None
        if action is Action.HANDOVER:
            if holder is not None and holder not in (actor, triplet.receiver or None):
                return f"{obj} is held by {holder}"
            return None
        return None

    def apply(self, actor: str, triplet: Triplet, t: float | None = None) -> None:
        """Change the state as ``triplet`` says (impossible triplets are applied too: the
        record is the record; use :meth:`check` first to flag them)."""
        if t is not None:
            self.last_t = t if self.last_t is None else max(self.last_t, t)
        action = _action(triplet)
        obj = triplet.object
        if action is not None and action is not Action.IDLE:
            self.last[actor] = triplet
        if action is None or action in (Action.IDLE, Action.POUR) or not obj:
            return
        if t is not None:
            self.moved[obj] = (t, actor, action)
        if action in (Action.GRASP, Action.HOLD):
            self.holders[obj] = actor
            self.supports.pop(obj, None)
        elif action is Action.PLACE_DOWN:
            self.holders.pop(obj, None)
            if triplet.on and triplet.on != obj:
                self.supports[obj] = triplet.on
            else:
                self.supports.pop(obj, None)
        elif action is Action.HANDOVER:
            receiver = triplet.receiver or (ROBOT_HAND if triplet.robot_interaction else "")
            if receiver:
                self.holders[obj] = receiver
            else:
                self.holders.pop(obj, None)
            self.supports.pop(obj, None)

    def copy(self) -> WorldState:
        return WorldState(dict(self.holders), dict(self.supports), self.last_t, dict(self.moved), dict(self.last))


def replay_world(triplets: Iterable[TimedTriplet]) -> WorldState:
    """Fold a record into the world state it implies (stable-sorted by time first)."""
    world = WorldState()
    for tt in sorted(triplets, key=lambda r: r.t):
        world.apply(tt.actor, tt.triplet, tt.t)
    return world
