"""The authors' whole-dataset table: event F1 per task group and overall, per run family.

The dataset README groups the 16 public scenes by task ([009], [020, 021, 022], [026, 027],
[029, 0290], [030, 032], [033, 034], [041, 042], [043, 044]) and reports, per run family,
the event F1 of each group and over all (counts micro-aggregated over every scene and run
folder), F1 per role, and the processing time per image: ``processing_time / images`` from
each run's ``processing_time.json``, plus 0.2 s per image for the action detector in
``trigger*`` runs.

Every (scene, run folder) pair is scored once per tolerance; groups and the overall figure
are sums of those counts, so the whole dataset (16 scenes x 9 runs) takes about a second.

Example::

    from carma.datasets import CarmaScene, find_scenes
    from carma.evaluation.report import score_dataset

    scenes = [CarmaScene.open(p, need_frames=False) for p in find_scenes(root)]
    at5, at1 = score_dataset(scenes, tolerances=(5.0, 1.0))
    print(at5.overall["trigger-label-gpt-4o*"].result.counts.f1)
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from carma.datasets.carma import CarmaScene, read_json, read_result_folder
from carma.errors import DatasetError
from carma.evaluation.events import ROLES, EventResult, flatten_timeline, score_events
from carma.evaluation.sequence import sequence_accuracy
from carma.evaluation.tables import Table
from carma.runfolder import read_run_record
from carma.types import TimedTriplet

#: The authors' task groups (dataset README), by scene number.
TASK_GROUPS: tuple[tuple[str, ...], ...] = (
    ("009",),
    ("020", "021", "022"),
    ("026", "027"),
    ("029", "0290"),
    ("030", "032"),
    ("033", "034"),
    ("041", "042"),
    ("043", "044"),
)

#: Seconds per image the authors add for their action detector in ``trigger*`` runs.
DETECTOR_S_PER_IMAGE = 0.2

_SCENE_NUMBER = re.compile(r"^scene_(\d+)")
_ITERATION = re.compile(r"-\d+$")

#: Turns one run folder's answers into another version of them (e.g. grounded), given its scene.
Transform = Callable[[CarmaScene, list[TimedTriplet]], list[TimedTriplet]]


def scene_number(name: str) -> str | None:
    """``scene_0290_sf2P1R`` → ``0290``."""
    match = _SCENE_NUMBER.match(name)
    return match[1] if match else None


def task_groups(scenes: Sequence[CarmaScene]) -> list[list[CarmaScene]]:
    """The scenes in the authors' groups (in their order); a scene of no group is a group of its own."""
    by_number = {scene_number(s.name): s for s in scenes}
    groups: list[list[CarmaScene]] = []
    placed: set[str] = set()
    for numbers in TASK_GROUPS:
        members = [by_number[n] for n in numbers if n in by_number]
        if members:
            groups.append(members)
            placed.update(s.name for s in members)
    groups += [[s] for s in scenes if s.name not in placed]
    return groups


def run_family(name: str) -> str:
    """A run folder's family: iterations ``NAME-0``, ``NAME-1`` … are one family ``NAME*``."""
    return _ITERATION.sub("*", name)


@dataclass(frozen=True)
class RunFolderRef:
    """One run folder to score: its family, its scene, and its processing time where known."""

    family: str
    scene: str
    path: Path
    seconds: float | None = None
    images: int = 0
    #: (predicted, annotated) actor names to rename the folder's answers by (``--match-actors``).
    actors: tuple[tuple[str, str], ...] = ()


def folder_timing(path: Path, family: str) -> tuple[float | None, int]:
    """(seconds, images) of a run folder, the authors' way.

    A published run's ``processing_time.json`` gives ``processing_time`` and ``images``
    (ignored when either is not positive, as their evaluator does); ``trigger*`` runs add
    :data:`DETECTOR_S_PER_IMAGE` per image. A carma run's ``run.json`` gives its measured
    total time (action detection included) and frames.
    """
    timing = path / "processing_time.json"
    if timing.exists():
        data = read_json(timing)
        if isinstance(data, dict):
            seconds, images = data.get("processing_time"), data.get("images")
            if isinstance(seconds, (int, float)) and isinstance(images, (int, float)) and seconds > 0 and images > 0:
                extra = DETECTOR_S_PER_IMAGE * images if family.startswith("trigger") else 0.0
                return float(seconds) + extra, int(images)
        return None, 0
    record = read_run_record(path)
    if record is not None:
        total, frames = record.timings.get("total_s"), record.counts.get("frames")
        if total is not None and frames is not None and frames > 0:
            return total, frames
    return None, 0


def published_folders(scene: CarmaScene) -> list[RunFolderRef]:
    """Every ``runs/<name>`` folder of a scene (published runs and runs carma wrote there)."""
    out = []
    for run in scene.runs():
        family = run_family(run.name)
        seconds, images = folder_timing(run.path, family)
        out.append(RunFolderRef(family, scene.name, run.path, seconds, images))
    return out


def user_folders(name: str, folder: Path, scenes: Sequence[CarmaScene]) -> list[RunFolderRef]:
    """A user's run ``NAME=DIR`` for the report.

    ``DIR`` holds either the result files of one scene (which one: ``run.json``'s ``scene``,
    or the only scene of the report), or one sub-folder per scene named as the scene.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: --pred {name}=DIR: no such folder")
    names = {s.name for s in scenes}
    per_scene = [p for p in sorted(folder.iterdir()) if p.is_dir() and p.name in names]
    if per_scene:
        pairs = [(p.name, p) for p in per_scene]
    else:
        scene = _scene_of(folder, scenes)
        if scene is None:
            raise DatasetError(
                f"{folder}: --pred {name}=DIR: cannot tell which scene this run is of (no run.json naming one "
                f"of the report's scenes, no sub-folder per scene)"
            )
        pairs = [(scene, folder)]
    out = []
    for scene_name, path in pairs:
        seconds, images = folder_timing(path, name)
        out.append(RunFolderRef(name, scene_name, path, seconds, images))
    return out


def _scene_of(folder: Path, scenes: Sequence[CarmaScene]) -> str | None:
    record = read_run_record(folder)
    if record is not None and record.scene in {s.name for s in scenes}:
        return record.scene
    return scenes[0].name if len(scenes) == 1 else None


@dataclass
class FamilyScore:
    """One run family's event scores over some scenes, with its processing time."""

    result: EventResult
    folders: int = 0
    seconds: float = 0.0
    images: int = 0
    seq_matched: int = 0
    seq_length: int = 0

    def add(self, other: FamilyScore) -> None:
        self.result.add(other.result)
        self.folders += other.folders
        self.seconds += other.seconds
        self.images += other.images
        self.seq_matched += other.seq_matched
        self.seq_length += other.seq_length

    @property
    def seconds_per_image(self) -> float | None:
        return self.seconds / self.images if self.images else None

    @property
    def sequence_accuracy(self) -> float | None:
        return self.seq_matched / self.seq_length if self.seq_length else None

    def to_json(self) -> dict[str, Any]:
        c = self.result.counts
        return {
            "tp": c.tp,
            "fp": c.fp,
            "fn": c.fn,
            "precision": c.precision,
            "recall": c.recall,
            "f1": c.f1,
            "seconds_per_image": self.seconds_per_image,
            "per_role": {role: rc.f1 for role, rc in self.result.per_role.items()},
            "per_role_counts": {r: {"tp": rc.tp, "fp": rc.fp, "fn": rc.fn} for r, rc in self.result.per_role.items()},
            "sequence_accuracy": self.sequence_accuracy,
            "folders": self.folders,
        }


def _empty(tolerance: float) -> FamilyScore:
    return FamilyScore(EventResult(tolerance=tolerance))


@dataclass
class GroupScore:
    scenes: list[str]
    runs: dict[str, FamilyScore] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"scenes": self.scenes, "runs": {name: s.to_json() for name, s in self.runs.items()}}


@dataclass
class DatasetReport:
    """Scores per task group and overall at one tolerance; ``families`` in display order."""

    tolerance: float
    families: list[str]
    groups: list[GroupScore]
    overall: dict[str, FamilyScore]

    def to_json(self) -> dict[str, Any]:
        return {
            "tolerance": self.tolerance,
            "overall": {name: self.overall[name].to_json() for name in self.families},
            "groups": [g.to_json() for g in self.groups],
        }

    def f1_table(self) -> Table:
        """Event F1 per task group and over all, and seconds per image (the authors' Table)."""
        header = ["run", *(",".join(scene_number(s) or s for s in g.scenes) for g in self.groups), "all", "s/image"]
        rows = []
        for name in self.families:
            row: list[Any] = [name]
            row += [g.runs[name].result.counts.f1 if name in g.runs else None for g in self.groups]
            row += [self.overall[name].result.counts.f1, _seconds(self.overall[name].seconds_per_image)]
            rows.append(row)
        return Table(f"Event F1 per task group (±{self.tolerance:g} s)", header, rows)

    def counts_table(self) -> Table:
        """Over all scenes: counts, precision, recall, F1, F1 per role, sequence accuracy."""
        header = ["run", "folders", "tp", "fp", "fn", "precision", "recall", "F1", *ROLES, "seq. acc."]
        rows = []
        for name in self.families:
            s = self.overall[name]
            c = s.result.counts
            row: list[Any] = [name, s.folders, c.tp, c.fp, c.fn, c.precision, c.recall, c.f1]
            row += [s.result.per_role[r].f1 for r in ROLES]
            rows.append([*row, s.sequence_accuracy])
        return Table(f"Events over all scenes, F1 per role (±{self.tolerance:g} s)", header, rows)


def _seconds(value: float | None) -> str | None:
    return f"{value:.2f}" if value is not None else None


def score_folder(
    scene: CarmaScene, rows: list[TimedTriplet], tolerance: float, ref: RunFolderRef | None = None
) -> FamilyScore:
    """One run folder's answers scored against its scene's timeline."""
    gt = flatten_timeline(scene.timeline)
    seq = sequence_accuracy(gt, rows)
    score = FamilyScore(score_events(gt, rows, tolerance), folders=1, seq_matched=seq.matched, seq_length=seq.length)
    if ref is not None and ref.seconds is not None:
        score.seconds, score.images = ref.seconds, ref.images
    return score


def score_dataset(
    scenes: Sequence[CarmaScene],
    tolerances: Sequence[float] = (5.0,),
    extra: Sequence[RunFolderRef] = (),
    variants: Mapping[str, Transform] | None = None,
) -> list[DatasetReport]:
    """Score every run folder of the scenes (and ``extra`` folders) per task group and over all,
    one :class:`DatasetReport` per tolerance (each folder is read once).

    ``variants`` adds, for every family, a row ``<family> <suffix>`` scoring the folder's
    answers after ``transform(scene, answers)`` (e.g. ``{"grounded": ground}``), right below it.
    """
    if not scenes:
        raise DatasetError("no scene to report on")
    by_name = {s.name: s for s in scenes}
    folders = [ref for s in scenes for ref in published_folders(s)] + list(extra)
    families: list[str] = []
    for name in sorted({ref.family for ref in folders}, key=_family_order):
        families.append(name)
        families += [f"{name} {suffix}" for suffix in variants or {}]
    # (scene, family) -> score per tolerance
    per_scene: dict[str, dict[str, list[FamilyScore]]] = {s.name: {} for s in scenes}
    for ref in folders:
        scene = by_name.get(ref.scene)
        if scene is None:
            continue
        rows = read_result_folder(ref.path)
        if ref.actors:
            names = dict(ref.actors)
            rows = [replace(r, actor=names.get(r.actor, r.actor)) for r in rows]
        versions = [(ref.family, rows)]
        versions += [(f"{ref.family} {suffix}", fn(scene, rows)) for suffix, fn in (variants or {}).items()]
        for name, version in versions:
            scores = per_scene[scene.name].setdefault(name, [_empty(t) for t in tolerances])
            for score, tolerance in zip(scores, tolerances, strict=True):
                score.add(score_folder(scene, version, tolerance, ref))
    reports = []
    for i, tolerance in enumerate(tolerances):
        groups: list[GroupScore] = []
        overall = {name: _empty(tolerance) for name in families}
        for members in task_groups(scenes):
            group = GroupScore([s.name for s in members])
            for scene in members:
                for name, scores in per_scene[scene.name].items():
                    group.runs.setdefault(name, _empty(tolerance)).add(scores[i])
                    overall[name].add(scores[i])
            groups.append(group)
        reports.append(DatasetReport(tolerance, families, groups, overall))
    return reports


def _family_order(name: str) -> tuple[int, str]:
    """Published CARMA runs first (trigger-label-*, then trigger-label-full-*), then baselines, then the rest;
    a grid's ``<configuration>/<reasoner>`` rows (carma batch) last, together."""
    if "/" in name:
        return (5, name)
    if name.startswith("trigger-label-full-"):
        return (1, name)
    if name.startswith("trigger-label-"):
        return (0, name)
    if re.match(r"^(gpt|gemini)", name):
        return (2, name)
    if re.match(r"^(True|False)-", name):
        return (3, name)
    return (4, name)


__all__ = [
    "DETECTOR_S_PER_IMAGE",
    "TASK_GROUPS",
    "DatasetReport",
    "FamilyScore",
    "GroupScore",
    "RunFolderRef",
    "folder_timing",
    "published_folders",
    "run_family",
    "scene_number",
    "score_dataset",
    "score_folder",
    "task_groups",
    "user_folders",
]
