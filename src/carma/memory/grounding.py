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
   hold X is dropped when it repeats P's own recent placement of X (no support said), and
   when someone else holds X. Otherwise X lies free and P has it in hand now: the grasp was
   missed, and the place_down implies it (repaired: grasp X, then place_down X).
5. **A missed grasp is dated when it can have happened**: before the answer that implies it,
   never at the same instant. A hand carries an object about :attr:`GroundingRules.carry_s`
   from grasp to placement, so the grasp is put that long before; never at or before the last
   recorded event of the object or of the person (then halfway between that and the answer).
6. **A placement reported again is not a second placement.** A place_down of X onto the
   support X already lies on is no event. A place_down of X onto another support less than
   :attr:`GroundingRules.correction_s` after X was put down (too soon for a release, a new
   grasp and a new placement) corrects the support of that placement: the recorded
   place_down says the new support, and no event is added.
7. **A handover moves an object between people** (or to the robot hand): the giver must hold
   it (a missed grasp is implied as in 4); afterwards the object is in transit, so the
   receiver's own hold is the receiving side of the same handover and is kept. A hold of X
   by P while Q holds X is P taking X from Q: accepted, X changes hands.
8. **A pour needs a held container.** Pour X (into Y) by P when P does not hold X: a missed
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

from collections.abc import Callable, Iterable, Mapping, Sequence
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

ACCEPTED, REPAIRED, REJECTED, CORRECTED = "accepted", "repaired", "rejected", "corrected"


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
    #: A hand carries an object at least about this long from grasp to placement (the 16
    #: scenes' annotations: 90% of carries take 1.0 s or more, median 1.75 s), so a missed
    #: grasp is dated this long before the placement that implies it. Measured over the
    #: published runs of all 16 scenes (0.3, 0.6, 1.0, 1.5, 2.5 s): 1.0 s keeps every family's
    #: event F1 at or above the grasp dated at the placement, at ±5 s and ±1 s.
    carry_s: float = 1.0
    #: A placement reported on another support within this long corrects its support: a
    #: release, a new grasp and a carry to another support take longer (the annotated carry
    #: alone takes 1.75 s at the median; no annotated object is put down twice within 2 s,
    #: nor at all). Measured over the 16 scenes (1.0, 1.5, 2.0, 3.0 s): 2.0 s is where every
    #: family's event F1 stops rising.
    correction_s: float = 2.0


@dataclass(frozen=True)
class Decision:
    """What grounding made of one answer: the events it became (none when rejected) and why."""

    t: float
    actor: str
    answer: Triplet
    decision: str  # accepted | repaired | rejected | corrected
    reason: str
    events: tuple[Triplet, ...] = ()
    #: Each event's time (a missed grasp comes before the answer); empty: all at ``t``.
    times: tuple[float, ...] = ()
    #: A correction: the time of the recorded placement and that placement as it now reads.
    corrects: tuple[float, Triplet] | None = None

    def timed(self) -> list[tuple[float, Triplet]]:
        """``(time, event)`` of every event, in order."""
        times = self.times or (self.t,) * len(self.events)
        return list(zip(times, self.events, strict=True))

    def to_json(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            "t": self.t,
            "actor": self.actor,
            "answer": self.answer.to_dict(),
            "decision": self.decision,
            "reason": self.reason,
            "events": [{"t": t, **e.to_dict()} for t, e in self.timed()],
        }
        if self.corrects is not None:
            data["corrects"] = {"t": self.corrects[0], **self.corrects[1].to_dict()}
        return data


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
    #: Per person: the time of their last recorded event (a missed grasp is dated after it).
    last_event: dict[str, float] = field(default_factory=dict)
    #: Per object: its last recorded place_down (what a correction changes).
    placements: dict[str, Triplet] = field(default_factory=dict)

    def ground(self, t: float, actor: str, answer: Triplet) -> Decision:
        decision = self._decide(t, actor, answer)
        for when, event in decision.timed():
            self.world.apply(actor, event, when)
            self.last_event[actor] = max(when, self.last_event.get(actor, when))
            if _action(event) is Action.PLACE_DOWN:
                self.placements[event.object] = event
        if decision.corrects is not None:
            placed = decision.corrects[1]
            self.placements[placed.object] = placed
            if placed.on:
                self.world.supports[placed.object] = placed.on
            else:
                self.world.supports.pop(placed.object, None)
        return decision

    def _missed_grasp(self, t: float, actor: str, answer: Triplet) -> tuple[Triplet, float]:
        """The grasp an answer implies, and when it can have happened (rule 5)."""
        obj = answer.object
        grasp = Triplet(Action.GRASP.value, obj, robot_interaction=answer.robot_interaction)
        known = [x for x in (self.last_event.get(actor), (self.world.moved.get(obj) or (None,))[0]) if x is not None]
        when = t - self.rules.carry_s
        if known and when <= max(known):
            # after what is known to have happened; at the answer's instant only when that is
            # as late (two answers of one person at one time)
            when = (max(known) + t) / 2 if max(known) < t else t
        return grasp, when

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
        return self._repair(
            t, actor, answer, f"{obj} lay free: its grasp by {actor} was missed, {answer.action} implies it"
        )

    def _repair(self, t: float, actor: str, answer: Triplet, reason: str) -> Decision:
        grasp, when = self._missed_grasp(t, actor, answer)
        return Decision(
            t, actor, answer, REPAIRED, f"{reason} (dated {t - when:.2f} s before)", (grasp, answer), (when, t)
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
        support = self.world.support(obj) or ""
        if answer.on and answer.on == support:
            return verdict(REJECTED, f"{obj} already lies {answer.relation} {support}: no event")
        placed_at = moved[0] if moved is not None and moved[2] is Action.PLACE_DOWN else None
        if placed_at is not None and answer.on and 0 <= t - placed_at < self.rules.correction_s:
            corrected = replace(self.placements[obj], on=answer.on, relation=answer.relation)
            return Decision(
                t,
                actor,
                answer,
                CORRECTED,
                f"{obj} was put down {t - placed_at:.2f} s ago, too soon to be moved again: "
                f"it lies {answer.relation} {answer.on}, not {support or 'where first said'}",
                corrects=(placed_at, corrected),
            )
        since = t - placed_at if placed_at is not None else None
        if (
            since is not None
            and since < self.rules.repeat_s
            and moved is not None
            and moved[1] == actor
            and not answer.on
        ):
            return verdict(REJECTED, f"{actor} put {obj} down {since:.2f} s ago: a repeat")
        others = self.world.held_by(actor)
        if others:
            return verdict(REJECTED, f"{actor} holds {', '.join(others)}, not {obj}: a misnamed object")
        return self._repair(
            t, actor, answer, f"{obj} lay free: its grasp by {actor} was missed, the place_down implies it"
        )


@dataclass
class EventLog:
    """The events of grounded answers with every correction applied, handed out once no later
    answer can change them: a placement may still be corrected for ``correction_s``; every
    event waits ``hold_s`` (``max(correction_s, carry_s)``), so they come out in time order.

    ``add`` each decision in answer order; ``settle(now)`` returns the settled events as
    groups of one person at one time (one dataset-format file each), in time order;
    ``settle()`` at the end returns the rest.
    """

    hold_s: float = max(GroundingRules.correction_s, GroundingRules.carry_s)
    pending: list[TimedTriplet] = field(default_factory=list)

    @classmethod
    def of(cls, rules: GroundingRules) -> EventLog:
        return cls(max(rules.correction_s, rules.carry_s))

    def add(self, decision: Decision, meta: Mapping[str, Any]) -> None:
        if decision.corrects is not None:
            t0, placed = decision.corrects
            for i, e in enumerate(self.pending):
                if e.t == t0 and e.triplet.object == placed.object and _action(e.triplet) is Action.PLACE_DOWN:
                    self.pending[i] = replace(
                        e, triplet=placed, meta={**e.meta, "grounding": CORRECTED, "corrected_at": decision.t}
                    )
            return
        meta = {**meta, "grounding": decision.decision}
        self.pending += [TimedTriplet(t=w, actor=decision.actor, triplet=e, meta=meta) for w, e in decision.timed()]

    def settle(self, now: float | None = None) -> list[list[TimedTriplet]]:
        # Every event waits as long, so the stream stays in time order: a missed grasp is dated
        # at most GroundingRules.carry_s back, less than the wait.
        done = [e for e in self.pending if now is None or e.t <= now - self.hold_s]
        self.pending = [e for e in self.pending if not (now is None or e.t <= now - self.hold_s)]
        groups: dict[tuple[float, str], list[TimedTriplet]] = {}
        for e in sorted(done, key=lambda e: (e.t, e.actor)):  # stable: a file's order is kept
            groups.setdefault((e.t, e.actor), []).append(e)
        return list(groups.values())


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
    log = EventLog.of(grounder.rules)
    decisions: list[Decision] = []
    for row in sorted(answers, key=lambda r: (r.t, r.actor)):
        decision = grounder.ground(row.t, row.actor, row.triplet)
        decisions.append(decision)
        log.add(decision, row.meta)
    return GroundingResult([e for group in log.settle() for e in group], decisions)


def ground_scene(scene: Any, answers: list[TimedTriplet]) -> list[TimedTriplet]:
    """The events of a run folder's answers grounded in its scene (a report ``variants`` transform)."""
    return ground_answers(answers, objects=scene.object_ids()).events


def answer_changes(answers: Iterable[TimedTriplet]) -> list[TimedTriplet]:
    """The paper's write rule over every answer of a run: a person's answer is written when it
    differs from their previous one and is not idle (the stream TSR scores)."""
    previous: dict[str, Triplet] = {}
    out: list[TimedTriplet] = []
    for row in sorted(answers, key=lambda r: (r.t, r.actor)):
        changed = row.triplet != previous.get(row.actor)
        previous[row.actor] = row.triplet
        if changed and not row.triplet.is_idle:
            out.append(row)
    return out


def journal_answers(path: Path) -> list[TimedTriplet]:
    """Every answer a run's journal (``OUT/prompts.jsonl``) holds, with its prompt and confidence."""
    from carma.untrusted import json_lines

    out: list[TimedTriplet] = []
    for n, entry in json_lines(Path(path)):  # a folder someone sent: bounded, typed, one line per problem
        if entry is None:
            continue  # a last line cut short by a crash: that prompt was never answered for good
        try:
            if entry.get("error") or not entry.get("answer"):
                continue  # a failed prompt, or one the reasoner left unanswered
            triplet = Triplet.from_dict(entry["answer"])
            meta = {"prompt": entry.get("key", ""), "confidence": entry.get("confidence")}
            out.append(TimedTriplet(t=float(entry["t"]), actor=str(entry["person"]), triplet=triplet, meta=meta))
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise ConfigError(f"{path} line {n}: not a journal entry ({e})") from None
    return out


def ground_run_folder(run_dir: Path, scene: Any, out: Path, overwrite: bool = False) -> GroundingResult:
    """Ground an existing run folder (a published run, carma's, another tool's) into ``out``
    with the layout of a new run (docs/output-folder.md): the answer stream in ``answers/``,
    the events as the top-level triplet files and ``triplets.jsonl``/``.csv``, and
    ``grounding.jsonl``: every answer rejected, repaired or corrected, and why.

    A carma run folder is grounded from its journal (``prompts.jsonl``: every answer, as a
    new run grounds them), so the result is what a new run of the same answers writes; any
    other folder from its triplet files (the answer stream). ``out`` must not hold triplet
    files already unless ``overwrite``. A run's ``processing_time.json`` is copied along, so
    the grounded run reports the same time.
    """
    import json

    from carma.datasets.carma import read_result_folder
    from carma.runfolder import (
        ANSWERS_DIR,
        GROUNDING_FILE,
        JOURNAL,
        MANIFEST,
        OutputFolder,
        is_result_name,
        result_name,
        triplet_tables,
    )
    from carma.untrusted import read_untrusted

    run_dir, out = Path(run_dir), Path(out)
    if out.resolve() == run_dir.resolve():
        raise ConfigError(f"{out}: --out must not be the run folder itself")
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: --out exists and is not a folder")
    if (run_dir / JOURNAL).is_file():
        answers = journal_answers(run_dir / JOURNAL)
        stream = answer_changes(answers)
    else:
        answers = stream = read_result_folder(run_dir)
    held = out.is_dir() and ((out / MANIFEST).exists() or any(is_result_name(p.name) for p in out.iterdir()))
    if held and not overwrite:
        raise ConfigError(f"{out}: already holds triplet files; pass --overwrite to replace them")
    result = ground_answers(answers, objects=scene.object_ids())

    def files_of(rows: Iterable[TimedTriplet]) -> dict[str, str]:
        files: dict[tuple[float, str], list[dict[str, Any]]] = {}
        for row in rows:
            files.setdefault((row.t, row.actor), []).append(row.triplet.to_dict())
        return {result_name(t, actor): json.dumps(entries, indent=4) for (t, actor), entries in files.items()}

    # The output folder's manifest: --overwrite removes the files an earlier `carma ground`
    # wrote, and a triplet file it never wrote makes it stop rather than delete or mix with it.
    with OutputFolder(out, overwrite=overwrite, journal=False) as folder:
        if held:
            ours = folder.written()
            foreign = sorted(
                f"{sub}{p.name}"
                for sub in ("", f"{ANSWERS_DIR}/")
                if (out / sub).is_dir()
                for p in (out / sub).iterdir()
                if is_result_name(p.name) and f"{sub}{p.name}" not in ours
            )
            if foreign:  # checked before anything is removed: nothing is lost
                raise ConfigError(
                    f"{out}: holds {len(foreign)} triplet files carma did not write (first: {foreign[0]}); "
                    "move them away or choose another --out"
                )
        folder.open("ground")
        for name, text in files_of(stream).items():
            folder.write(f"{ANSWERS_DIR}/{name}", text)
        for name, text in files_of(result.events).items():
            folder.write(name, text)
        for name, text in triplet_tables(result.events).items():
            folder.write(name, text)
        lines = [json.dumps(d.to_json()) for d in result.changed]
        folder.write(GROUNDING_FILE, "".join(line + "\n" for line in lines))
        timing = run_dir / "processing_time.json"
        if timing.exists():
            folder.write(timing.name, read_untrusted(timing))
    return result


__all__ = [
    "ACCEPTED",
    "ANSWER_CHANGES",
    "CORRECTED",
    "GROUNDED",
    "REJECTED",
    "REPAIRED",
    "WRITE_RULES",
    "Decision",
    "EventLog",
    "Grounder",
    "GroundingResult",
    "GroundingRules",
    "answer_changes",
    "ground_answers",
    "ground_run_folder",
    "ground_scene",
    "journal_answers",
    "parse_write_rule",
]
