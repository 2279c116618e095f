"""Which tracked person is which annotated one: ``--match-actors`` on your own recording.

A run on raw input (a video, an image folder, a bag) names its persons as the tracker found
them (``person_1``…); a scene's annotations name them by the dataset's ids (``67bc6c24…``).
Scored as they are, no event can match. :func:`match_actors` finds the one-to-one assignment
of predicted actors to annotated ones that matches the most events (the Hungarian method,
``scipy.optimize.linear_sum_assignment``, on the matrix of events matched by each pair), and
:meth:`ActorMapping.apply` renames the predictions by it. Pairs that match no event are left
unmapped: an assignment without evidence would be a guess.

Example::

    mapping = match_actors(gt, pred, tolerance=5.0)
    print(mapping.describe())           # person_1 -> 67bc6c24 (5 events)
    score_events(gt, mapping.apply(pred))
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from carma.evaluation.events import events_only, match_events
from carma.types import TimedTriplet


@dataclass(frozen=True)
class ActorMapping:
    """Predicted actor -> annotated actor, with the events each pair matched."""

    pairs: tuple[tuple[str, str, int], ...] = ()
    unmatched: tuple[str, ...] = ()  # predicted actors mapped to no annotated one

    @property
    def mapping(self) -> dict[str, str]:
        return {pred: gt for pred, gt, _ in self.pairs}

    def apply(self, rows: Sequence[TimedTriplet]) -> list[TimedTriplet]:
        """``rows`` with their actors renamed; an unmapped actor keeps its name."""
        names = self.mapping
        return [replace(r, actor=names[r.actor]) if r.actor in names else r for r in rows]

    def describe(self) -> str:
        """One line: ``actors matched: person_1 -> 67bc6c24 (5 events), person_2 unmatched``."""
        parts = [f"{pred} -> {gt[:8]} ({n} event{'s' if n != 1 else ''})" for pred, gt, n in self.pairs]
        parts += [f"{pred} unmatched" for pred in self.unmatched]
        return "actors matched: " + (", ".join(parts) if parts else "none")

    def to_json(self) -> dict[str, Any]:
        return {
            "mapping": self.mapping,
            "matched_events": {pred: n for pred, _, n in self.pairs},
            "unmatched": list(self.unmatched),
        }


def _actors(rows: Sequence[TimedTriplet]) -> list[str]:
    return sorted({r.actor for r in events_only(rows)})


def assign(pred_actors: Sequence[str], gt_actors: Sequence[str], weight: Callable[[str, str], int]) -> ActorMapping:
    """The one-to-one assignment of ``pred_actors`` to ``gt_actors`` with the largest total
    ``weight(pred, gt)`` (matches a pair makes); pairs of weight 0 stay unmapped."""
    import numpy as np
    from scipy.optimize import linear_sum_assignment

    if not pred_actors or not gt_actors:
        return ActorMapping(unmatched=tuple(pred_actors))
    scores = np.array([[weight(p, g) for g in gt_actors] for p in pred_actors], dtype=float)
    rows, cols = linear_sum_assignment(scores, maximize=True)
    pairs = tuple(
        (pred_actors[i], gt_actors[j], int(scores[i, j])) for i, j in zip(rows, cols, strict=True) if scores[i, j] > 0
    )
    mapped = {p for p, _, _ in pairs}
    return ActorMapping(pairs=pairs, unmatched=tuple(p for p in pred_actors if p not in mapped))


def match_actors(gt: Sequence[TimedTriplet], pred: Sequence[TimedTriplet], tolerance: float = 5.0) -> ActorMapping:
    """The assignment of ``pred``'s actors to ``gt``'s that matches the most events
    (:func:`~carma.evaluation.events.match_events` at ``tolerance``)."""
    return assign(_actors(pred), _actors(gt), _event_weight(gt, pred, tolerance))


def _event_weight(
    gt: Sequence[TimedTriplet], pred: Sequence[TimedTriplet], tolerance: float
) -> Callable[[str, str], int]:
    gt_by = {a: [r for r in gt if r.actor == a] for a in _actors(gt)}
    pred_by = {a: [r for r in pred if r.actor == a] for a in _actors(pred)}

    def weight(p: str, g: str) -> int:
        renamed = [replace(r, actor=g) for r in pred_by.get(p, [])]
        return match_events(gt_by.get(g, []), renamed, tolerance)[0].tp

    return weight


def match_tsr_actors(pred_dir: Path, gt_dir: Path) -> ActorMapping:
    """:func:`match_actors` for TSR: a pair's weight is the entries that would match (action,
    object, robot) if the predicted person's files carried the annotated person's name."""
    from carma.datasets.carma import read_triplet_file
    from carma.evaluation.tsr import same_action

    pred, gt = _files_by_person(pred_dir, "prediction"), _files_by_person(gt_dir, "ground-truth")

    def weight(p: str, g: str) -> int:
        n = 0
        for t in pred[p].keys() & gt[g].keys():
            for a, b in zip(read_triplet_file(pred[p][t]), read_triplet_file(gt[g][t]), strict=False):
                ok = same_action(a.action, b.action) and a.object == b.object
                n += ok and a.robot_interaction == b.robot_interaction
        return n

    return assign(sorted(pred), sorted(gt), weight)


def _files_by_person(folder: Path, side: str) -> dict[str, dict[float, Path]]:
    """A results folder's ``<ts>_id_<person>.json`` files (a run's answer stream, as TSR
    scores it): person -> time -> path."""
    from carma.evaluation.tsr import _result_files, answer_stream
    from carma.runfolder import parse_result_name

    out: dict[str, dict[float, Path]] = {}
    for name, path in _result_files(answer_stream(folder), side).items():
        t, person = parse_result_name(name)
        out.setdefault(person, {})[t] = path
    return out


def tsr_actors_note(pred_dir: Path, gt_dir: Path) -> str | None:
    """:func:`foreign_actors_note` for TSR's folders (actors from the file names)."""
    pred, gt = _files_by_person(pred_dir, "prediction"), _files_by_person(gt_dir, "ground-truth")
    return _note(sorted(pred), sorted(gt), str(pred_dir))


def foreign_actors_note(gt: Sequence[TimedTriplet], pred: Sequence[TimedTriplet], where: str = "") -> str | None:
    """One line when no predicted actor is an annotated one (a raw-input run scored as is),
    saying how to map them; ``None`` when some actor is shared or either side is empty."""
    return _note(_actors(pred), _actors(gt), where)


def _note(pred_actors: Sequence[str], gt_actors: Sequence[str], where: str) -> str | None:
    if not pred_actors or not gt_actors or set(pred_actors) & set(gt_actors):
        return None
    shown = ", ".join(a[:8] for a in gt_actors)
    return (
        f"{where + ': ' if where else ''}no predicted actor ({', '.join(pred_actors)}) appears in the annotations "
        f"({shown}): every event counts as missed; pass --match-actors to map tracked persons to annotated ones"
    )


__all__ = ["ActorMapping", "assign", "foreign_actors_note", "match_actors", "match_tsr_actors", "tsr_actors_note"]
