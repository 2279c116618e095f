"""Event precision/recall/F1 against a scene's ``ground_truth.json`` timeline.

Definition (dataset README): idle events are dropped from the ground truth; per person,
each ground-truth event (in time order) is matched to the nearest unused predicted event
within a time tolerance whose normalised action, object, ``on`` and robot_interaction all
equal it. Predicted idle results state no event and are dropped too (published CARMA runs
never write idle; the whole-frame baselines do). Counts are micro-aggregated over every
(scene, run folder) pair given. ``per_role`` repeats the matching requiring only that
role to agree.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from carma.types import TimedTriplet, Triplet, eval_action

ROLES: dict[str, Callable[[Triplet], Any]] = {
    "action": lambda t: eval_action(t.action),
    "object": lambda t: t.object,
    "on": lambda t: t.scored_on,
    "robot": lambda t: t.robot_interaction,
}


def _full_key(t: Triplet) -> tuple[Any, ...]:
    return t.key()


@dataclass
class Counts:
    tp: int = 0
    fp: int = 0
    fn: int = 0

    def add(self, other: Counts) -> None:
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r else 0.0


@dataclass(frozen=True)
class Match:
    gt: TimedTriplet
    pred: TimedTriplet | None
    dt: float | None


@dataclass
class EventResult:
    """Micro-aggregated event scores."""

    counts: Counts = field(default_factory=Counts)
    per_role: dict[str, Counts] = field(default_factory=lambda: {r: Counts() for r in ROLES})
    matches: list[Match] = field(default_factory=list)
    runs: int = 0
    tolerance: float = 5.0

    def add(self, other: EventResult) -> None:
        self.counts.add(other.counts)
        for role, c in other.per_role.items():
            self.per_role[role].add(c)
        self.matches.extend(other.matches)
        self.runs += other.runs

    def to_json(self) -> dict[str, Any]:
        c = self.counts
        return {
            "precision": c.precision,
            "recall": c.recall,
            "f1": c.f1,
            "tp": c.tp,
            "fp": c.fp,
            "fn": c.fn,
            "per_role": {role: rc.f1 for role, rc in self.per_role.items()},
            "per_role_counts": {role: {"tp": rc.tp, "fp": rc.fp, "fn": rc.fn} for role, rc in self.per_role.items()},
            "runs": self.runs,
            "tolerance": self.tolerance,
            "matches": [
                {
                    "t_gt": m.gt.t,
                    "actor": m.gt.actor,
                    "gt": m.gt.triplet.describe(),
                    "t_pred": m.pred.t if m.pred else None,
                    "dt": m.dt,
                }
                for m in self.matches
            ],
        }


def events_only(rows: Iterable[TimedTriplet]) -> list[TimedTriplet]:
    """Drop idle statements: they describe no event."""
    return [r for r in rows if not r.triplet.is_idle]


def match_events(
    gt: Sequence[TimedTriplet],
    pred: Sequence[TimedTriplet],
    tolerance: float,
    key: Callable[[Triplet], Any] = _full_key,
) -> tuple[Counts, list[Match]]:
    """Greedy matching per person: each GT event, in time order, takes the nearest unused
    prediction within ``tolerance`` seconds (inclusive) with an equal ``key``."""
    by_person_gt: dict[str, list[TimedTriplet]] = defaultdict(list)
    by_person_pred: dict[str, list[TimedTriplet]] = defaultdict(list)
    for row in events_only(gt):
        by_person_gt[row.actor].append(row)
    for row in events_only(pred):
        by_person_pred[row.actor].append(row)
    counts = Counts()
    matches: list[Match] = []
    for person in sorted(set(by_person_gt) | set(by_person_pred)):
        events = sorted(by_person_gt.get(person, []), key=lambda r: r.t)
        preds = sorted(by_person_pred.get(person, []), key=lambda r: r.t)
        used = [False] * len(preds)
        for event in events:
            want = key(event.triplet)
            best: int | None = None
            best_dt = 0.0
            for i, p in enumerate(preds):
                dt = abs(p.t - event.t)
                if used[i] or dt > tolerance + 1e-9 or key(p.triplet) != want:
                    continue
                if best is None or dt < best_dt:
                    best, best_dt = i, dt
            if best is None:
                counts.fn += 1
                matches.append(Match(event, None, None))
            else:
                used[best] = True
                counts.tp += 1
                matches.append(Match(event, preds[best], best_dt))
        counts.fp += used.count(False)
    return counts, matches


def score_events(gt: Sequence[TimedTriplet], pred: Sequence[TimedTriplet], tolerance: float = 5.0) -> EventResult:
    """Score one prediction set against one timeline (all persons)."""
    counts, matches = match_events(gt, pred, tolerance)
    result = EventResult(counts=counts, matches=matches, runs=1, tolerance=tolerance)
    for role, role_key in ROLES.items():
        result.per_role[role], _ = match_events(gt, pred, tolerance, key=role_key)
    return result


def flatten_timeline(timeline: dict[str, list[TimedTriplet]]) -> list[TimedTriplet]:
    return sorted((row for rows in timeline.values() for row in rows), key=lambda r: (r.t, r.actor))
