"""Sequence accuracy: does a run tell the same story, in the same order, as the timeline?

Per person, the ordered non-idle triplets of the prediction and of the ground truth are
reduced to their scoring keys (action class, object, on, robot) with immediate repeats
merged (``grasp x`` then ``hold x`` is one "hold x" step), aligned by edit distance, and
scored as matched steps / length of the longer sequence. Micro-aggregated over persons.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

from carma.evaluation.events import events_only
from carma.types import TimedTriplet


def steps(rows: Sequence[TimedTriplet]) -> list[tuple[Any, ...]]:
    """The ordered, de-duplicated non-idle keys of one person's triplets."""
    out: list[tuple[Any, ...]] = []
    for row in sorted(events_only(rows), key=lambda r: r.t):
        key = row.triplet.key()
        if not out or out[-1] != key:
            out.append(key)
    return out


def aligned_matches(a: Sequence[Hashable], b: Sequence[Hashable]) -> int:
    """Matched positions of a minimum edit-distance alignment (ties: more matches)."""
    n, m = len(a), len(b)
    # cost[i][j] = (edit distance, -matches) of a[:i] vs b[:j]
    cost = [[(0, 0)] * (m + 1) for _ in range(n + 1)]
    for i in range(1, n + 1):
        cost[i][0] = (i, 0)
    for j in range(1, m + 1):
        cost[0][j] = (j, 0)
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            d, neg = cost[i - 1][j - 1]
            diag = (d, neg - 1) if a[i - 1] == b[j - 1] else (d + 1, neg)
            up = (cost[i - 1][j][0] + 1, cost[i - 1][j][1])
            left = (cost[i][j - 1][0] + 1, cost[i][j - 1][1])
            cost[i][j] = min(diag, up, left)
    return -cost[n][m][1]


@dataclass(frozen=True)
class SequenceResult:
    accuracy: float
    matched: int
    length: int
    per_person: dict[str, float]

    def to_json(self) -> dict[str, Any]:
        return {
            "accuracy": self.accuracy,
            "matched": self.matched,
            "length": self.length,
            "per_person": self.per_person,
        }


def sequence_accuracy(gt: Sequence[TimedTriplet], pred: Sequence[TimedTriplet]) -> SequenceResult:
    by_gt: dict[str, list[TimedTriplet]] = defaultdict(list)
    by_pred: dict[str, list[TimedTriplet]] = defaultdict(list)
    for row in gt:
        by_gt[row.actor].append(row)
    for row in pred:
        by_pred[row.actor].append(row)
    matched = length = 0
    per_person: dict[str, float] = {}
    for person in sorted(set(by_gt) | set(by_pred)):
        a, b = steps(by_pred.get(person, [])), steps(by_gt.get(person, []))
        k, n = aligned_matches(a, b), max(len(a), len(b))
        matched += k
        length += n
        per_person[person] = k / n if n else 1.0
    return SequenceResult(matched / length if length else 1.0, matched, length, per_person)
