"""Memory decides what is an event: every answer is checked against the world state first.

A reasoner's answer ("person P holds object_2") is a claim about the table. The paper's
write rule (:data:`ANSWER_CHANGES`) records it when it differs from P's previous answer and is
not idle, which turns a VLM's flicker into events: hold X, idle, hold X is written twice. The
grounded rule (:data:`GROUNDED`) folds the answers into one :class:`WorldState` per scene
(who holds what, what stands on what, what the robot holds) and lets an answer become an event
only when it is possible and new there. The rules, all physical, none naming a scene, a time
or an object:

1. **Idle releases nothing.** An idle answer (or one naming no object) states no event and
   leaves every hand as it was.
2. **Holding what one holds is no event.** Grasp/hold X by P while P holds X is the same
   holding seen again, unless the robot's part in it changed (the robot joins or leaves).
3. **A release is not a grasp.** Grasp/hold X by P less than :attr:`GroundingRules.release_s`
   after P put X down is the hand still at X, seen again: rejected.
4. **One cannot put down what is not in one's hand.** A place_down of X by P when P does not
   hold X is dropped when it repeats P's own recent placement of X (same support, or none
   said), and when someone else holds X. Otherwise X lies free and P has it in hand now: the
   grasp was missed, and the place_down implies it (repaired: grasp X, then place_down X).
5. **A handover moves an object between people** (or to the robot hand): the giver must hold
   it (a missed grasp is implied as in 4); afterwards the object is in transit, so the
   receiver's own hold is the receiving side of the same handover and is kept. A hold of X
   by P while Q holds X is P taking X from Q: accepted, X changes hands.
6. **A pour needs a held container.** Pour X (into Y) by P when P does not hold X: a missed
   grasp when X lies free (implied, as in 4), else rejected; X stays in P's hand.

Answers naming an object the scene does not know are rejected; grounding never emits an id
that is not in the answer it grounds. Every decision is recorded with its reason.

Example::

    from carma.memory.grounding import ground_answers

    result = ground_answers(scene.run("trigger-label-gpt-4o-0").results, objects=scene.object_ids())
    for d in result.decisions:
        if d.decision != "accepted":
            print(d.t, d.actor, d.answer.describe(), d.decision, d.reason)
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from carma.errors import ConfigError
from carma.memory.worldstate import ROBOT_HAND, WorldState, _action
from carma.types import Action, TimedTriplet, Triplet

#: The paper's write rule: an answer is written when it differs from the person's previous one.
ANSWER_CHANGES = "answer-changes"
#: World-state grounding (the default).
GROUNDED = "grounded"
WRITE_RULES = (GROUNDED, ANSWER_CHANGES)

ACCEPTED, REPAIRED, REJECTED = "accepted", "repaired", "rejected"


def parse_write_rule(name: str) -> str:
    """``grounded`` or ``answer-changes``; anything else is a :class:`ConfigError`."""
    if name not in WRITE_RULES:
        raise ConfigError(f"unknown write rule {name!r}; expected one of {', '.join(WRITE_RULES)}")
    return name


@dataclass(frozen=True)
class GroundingRules:
    """The grounding's time constants (seconds)."""

    #: A grasp/hold of X within this long after the same person put X down is the release
    #: seen again (a hand stays next to what it just let go).
    release_s: float = 4.0
    #: A place_down of X within this long after the same person put X down repeats it.
    repeat_s: float = 10.0


@dataclass(frozen=True)
class Decision:
    """What grounding made of one answer: the events it became (none when rejected) and why."""

    t: float
    actor: str
    answer: Triplet
    decision: str  # accepted | repaired | rejected
    reason: str
    events: tuple[Triplet, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {
            "t": self.t,
            "actor": self.actor,
            "answer": self.answer.to_dict(),
            "decision": self.decision,
            "reason": self.reason,
            "events": [e.to_dict() for e in self.events],
        }


@dataclass
class Grounder:
    """The world state of one scene and the rules that turn answers into events.

    Feed answers in time order with :meth:`ground`; each returns a :class:`Decision` whose
    ``events`` are what to record. ``objects`` (the scene's ids, ``robot_hand`` included or
    not) makes an answer naming another id a rejection; ``None`` accepts any id.
    """

    objects: frozenset[str] | None = None
    rules: GroundingRules = field(default_factory=GroundingRules)
    world: WorldState = field(default_factory=WorldState)

    def ground(self, t: float, actor: str, answer: Triplet) -> Decision:
        decision = self._decide(t, actor, answer)
        # An implied event (the missed grasp) shares the answer's time and comes first: the
        # record's order at equal times is kept by every reader (stable sorts, Memory's idx).
        for event in decision.events:
            self.world.apply(actor, event, t)
        return decision

    def _decide(self, t: float, actor: str, answer: Triplet) -> Decision:
        def verdict(kind: str, reason: str, *events: Triplet) -> Decision:
            return Decision(t, actor, answer, kind, reason, tuple(events))

        action = _action(answer)
        obj = answer.object
        if action is None:
            return verdict(REJECTED, f"unknown action {answer.action!r}")
        if action is Action.IDLE:
            return verdict(REJECTED, "idle: states no event and releases nothing")
        if not obj:
            return verdict(REJECTED, f"{answer.action} of no object")
        unknown = [x for x in (obj, answer.on) if x and self.objects is not None and x not in self.objects]
        if unknown:
            return verdict(REJECTED, f"{unknown[0]} is not an object of this scene")
        if answer.on == obj:
            answer = replace(answer, on="", relation="on")
        world = self.world
        holder = world.holder(obj)
        if action in (Action.GRASP, Action.HOLD):
            return self._hold(t, actor, answer, holder, verdict)
        if action is Action.PLACE_DOWN:
            return self._place(t, actor, answer, holder, verdict)
        # handover and pour: the object must be in the actor's hand
        if holder == actor:
            return verdict(ACCEPTED, f"{actor} holds {obj}", answer)
        if holder is not None:
            return verdict(REJECTED, f"{obj} is held by {holder}, not {actor}")
        grasp = Triplet(Action.GRASP.value, obj, robot_interaction=answer.robot_interaction)
        return verdict(
            REPAIRED, f"{obj} lay free: its grasp by {actor} was missed, {answer.action} implies it", grasp, answer
        )

    def _hold(
        self, t: float, actor: str, answer: Triplet, holder: str | None, verdict: Callable[..., Decision]
    ) -> Decision:
        obj = answer.object
        moved = self.world.moved.get(obj)
        if holder == actor and moved is not None and moved[2] is Action.HANDOVER and moved[1] != actor:
            return verdict(ACCEPTED, f"{actor} receives {obj} from {moved[1]}", answer)
        if holder == actor:
            last = self.world.last.get(actor)
            if last is not None and last.object == obj and last.robot_interaction != answer.robot_interaction:
                return verdict(ACCEPTED, f"{actor} holds {obj}; the robot's part changed", answer)
            return verdict(REJECTED, f"{actor} already holds {obj}: the same holding seen again")
        if (
            holder is None
            and moved is not None
            and moved[1] == actor
            and moved[2] is Action.PLACE_DOWN
            and 0 <= t - moved[0] < self.rules.release_s
        ):
            return verdict(REJECTED, f"{actor} put {obj} down {t - moved[0]:.2f} s ago: the release seen again")
        if holder is not None:
            return verdict(ACCEPTED, f"{actor} takes {obj} from {holder}", answer)
        return verdict(ACCEPTED, f"{obj} lay free", answer)

    def _place(
        self, t: float, actor: str, answer: Triplet, holder: str | None, verdict: Callable[..., Decision]
    ) -> Decision:
        obj = answer.object
        if holder == actor:
            return verdict(ACCEPTED, f"{actor} holds {obj}", answer)
        if holder is not None:
            return verdict(REJECTED, f"{obj} is held by {holder}, not {actor}")
        moved = self.world.moved.get(obj)
        if (
            moved is not None
            and moved[1] == actor
            and moved[2] is Action.PLACE_DOWN
            and t - moved[0] < self.rules.repeat_s
        ):
            support = self.world.support(obj) or ""
            if not answer.on or answer.on == support:
                return verdict(REJECTED, f"{actor} put {obj} down {t - moved[0]:.2f} s ago: a repeat")
        others = self.world.held_by(actor)
        if others:
            return verdict(REJECTED, f"{actor} holds {', '.join(others)}, not {obj}: a misnamed object")
        grasp = Triplet(Action.GRASP.value, obj, robot_interaction=answer.robot_interaction)
        return verdict(
            REPAIRED, f"{obj} lay free: its grasp by {actor} was missed, the place_down implies it", grasp, answer
        )


@dataclass
class GroundingResult:
    """The events grounding let through, and a decision for every answer."""

    events: list[TimedTriplet]
    decisions: list[Decision]

    @property
    def changed(self) -> list[Decision]:
        """The answers that were not taken as they were (rejected or repaired)."""
        return [d for d in self.decisions if d.decision != ACCEPTED]


def ground_answers(
    answers: Iterable[TimedTriplet],
    objects: Sequence[str] | None = None,
    rules: GroundingRules | None = None,
) -> GroundingResult:
    """Ground a time-ordered record of answers (all persons of one scene) into events."""
    known = frozenset([*objects, ROBOT_HAND]) if objects is not None else None
    grounder = Grounder(objects=known, rules=rules or GroundingRules())
    events: list[TimedTriplet] = []
    decisions: list[Decision] = []
    for row in sorted(answers, key=lambda r: (r.t, r.actor)):
        decision = grounder.ground(row.t, row.actor, row.triplet)
        decisions.append(decision)
        meta = {**row.meta, "grounding": decision.decision}
        events += [TimedTriplet(t=row.t, actor=row.actor, triplet=event, meta=meta) for event in decision.events]
    return GroundingResult(events, decisions)


def ground_scene(scene: Any, answers: list[TimedTriplet]) -> list[TimedTriplet]:
    """The events of a run folder's answers grounded in its scene (a report ``variants`` transform)."""
    return ground_answers(answers, objects=scene.object_ids()).events


def ground_run_folder(run_dir: Path, scene: Any, out: Path, overwrite: bool = False) -> GroundingResult:
    """Ground an existing run folder (a published run, carma's, another tool's) and write
    the grounded triplet files (the dataset's format, one file per answer that became
    events) to ``out``, with ``grounding.jsonl``: every answer rejected or repaired, and why.

    ``out`` must not hold triplet files already unless ``overwrite``. A run's
    ``processing_time.json`` is copied along, so the grounded run reports the same time.
    """
    import json

    from carma.datasets.carma import _RESULT_NAME, read_result_folder, result_name
    from carma.pipeline.outdir import MANIFEST, OutputFolder
    from carma.untrusted import read_untrusted

    run_dir, out = Path(run_dir), Path(out)
    answers = read_result_folder(run_dir)
    if out.resolve() == run_dir.resolve():
        raise ConfigError(f"{out}: --out must not be the run folder itself")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: --out exists and is not a folder")
    held = out.is_dir() and ((out / MANIFEST).exists() or any(_RESULT_NAME.match(p.name) for p in out.iterdir()))
    if held and not overwrite:
        raise ConfigError(f"{out}: already holds triplet files; pass --overwrite to replace them")
    result = ground_answers(answers, objects=scene.object_ids())
    files: dict[tuple[float, str], list[dict[str, Any]]] = {}
    for decision in result.decisions:
        if decision.events:
            files.setdefault((decision.t, decision.actor), []).extend(e.to_dict() for e in decision.events)
    # The output folder's manifest: --overwrite removes the files an earlier `carma ground`
    # wrote, and a triplet file it never wrote makes it stop rather than delete or mix with it.
    with OutputFolder(out, overwrite=overwrite, journal=False) as folder:
        if held:
            ours = folder.written()
            foreign = sorted(p.name for p in out.iterdir() if _RESULT_NAME.match(p.name) and p.name not in ours)
            if foreign:  # checked before anything is removed: nothing is lost
                raise ConfigError(
                    f"{out}: holds {len(foreign)} triplet files carma did not write (first: {foreign[0]}); "
                    "move them away or choose another --out"
                )
        folder.open("ground")
        for (t, actor), entries in files.items():
            folder.write(result_name(t, actor), json.dumps(entries, indent=4))
        lines = [json.dumps(d.to_json()) for d in result.changed]
        folder.write("grounding.jsonl", "".join(line + "\n" for line in lines))
        timing = run_dir / "processing_time.json"
        if timing.exists():
            folder.write(timing.name, read_untrusted(timing))
    return result


__all__ = [
    "ACCEPTED",
    "ANSWER_CHANGES",
    "GROUNDED",
    "REJECTED",
    "REPAIRED",
    "WRITE_RULES",
    "Decision",
    "Grounder",
    "GroundingResult",
    "GroundingRules",
    "ground_answers",
    "ground_run_folder",
    "ground_scene",
    "parse_write_rule",
]
