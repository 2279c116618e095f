"""A finished (or interrupted) ``carma run`` folder, read once for every view of it.

:func:`load_run` reads ``run.json`` (or, when the run did not finish, its journal
``prompts.jsonl``), the written ``<ts>_id_<person>.json`` triplets (as ``carma eval events
--pred`` reads them), the prompt mosaics under ``prompts/``, Memory's end state, and, where
the scene is found, its ground-truth timeline matched to the triplets as ``carma eval
events`` matches them (±5 s). What is missing is listed in :attr:`RunView.problems` so the
views can say so instead of failing; only a folder that is not a run at all is an error.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

from carma.datasets import CarmaScene, read_result_folder, resolve_scene
from carma.errors import CarmaError, DatasetError
from carma.evaluation.events import EventResult, events_only, flatten_timeline, score_events
from carma.evaluation.sequence import sequence_accuracy
from carma.perception.sources import is_live_input
from carma.runfolder import (
    GROUNDING_FILE,
    JOURNAL,
    MEMORY_DB,
    PROMPTS_DIR,
    RUN_FILE,
    PromptRecord,
    default_memory_url,
    is_result_name,
    mosaic_path,
    read_journal,
    read_run_record,
)
from carma.types import TimedTriplet
from carma.untrusted import check_record, json_lines

logger = logging.getLogger(__name__)

TOLERANCE_S = 5.0

Status = Literal["matched", "missed", "false", "unscored"]


@dataclass(frozen=True)
class MarkedEvent:
    """A triplet or ground-truth event with how event matching judged it."""

    event: TimedTriplet
    status: Status
    #: The time of the matched counterpart (prediction for GT, GT for a prediction).
    other_t: float | None = None
    #: Index into :attr:`RunView.prompts` of the prompt that wrote a triplet.
    prompt: int | None = None


@dataclass(frozen=True)
class ObjectEnd:
    """One object as Memory has it at the end of the run."""

    object_id: str
    holder: str | None
    support: str | None
    last: TimedTriplet | None
    crop_jpeg: bytes | None = field(default=None, repr=False)


@dataclass(frozen=True)
class MemoryEnd:
    url: str
    objects: tuple[ObjectEnd, ...]
    persons: tuple[str, ...]
    triplets: int

    def held_by(self, person: str) -> list[str]:
        return [o.object_id for o in self.objects if o.holder == person]


@dataclass(frozen=True)
class RunView:
    """Everything the report, the video, the timeline and the recording show of a run."""

    out: Path
    info: Mapping[str, Any]
    source: str  # "run.json" or "prompts.jsonl" (an unfinished run)
    prompts: tuple[PromptRecord, ...]
    triplets: tuple[MarkedEvent, ...]
    ground_truth: tuple[MarkedEvent, ...]
    events: EventResult | None
    sequence_accuracy: float | None
    memory: MemoryEnd | None
    scene: CarmaScene | None
    problems: tuple[str, ...]
    #: ``OUT/prompts/<ts>_id_<person>.jpg`` of each prompt (by index) that has one.
    mosaics: Mapping[int, Path] = field(default_factory=dict)
    #: Why Memory's world state did not make a prompt's answer an event (``grounding.jsonl``), by index.
    reasons: Mapping[int, str] = field(default_factory=dict)

    def mosaic(self, prompt: PromptRecord) -> Path | None:
        return self.mosaics.get(prompt.index)

    def grounding(self, prompt: PromptRecord) -> str | None:
        return self.reasons.get(prompt.index)

    # Cached: the report asks for both once per prompt (was quadratic in the prompts).
    @cached_property
    def persons(self) -> list[str]:
        names = {p.person for p in self.prompts} | {t.event.actor for t in self.triplets}
        names |= {g.event.actor for g in self.ground_truth}
        return sorted(names)

    @cached_property
    def time_range(self) -> tuple[float, float]:
        times = [p.t for p in self.prompts] + [m.event.t for m in (*self.triplets, *self.ground_truth)]
        if self.scene is not None and self.scene.frames:
            times += [self.scene.frames[0].timestamp, self.scene.frames[-1].timestamp]
        if not times:
            return (0.0, 1.0)
        lo, hi = min(times), max(times)
        return (lo, hi if hi > lo else lo + 1.0)

    @property
    def name(self) -> str:
        return str(self.info.get("run_id") or self.out.name)


def section(info: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    """``info[key]`` when it is an object, else empty (a run.json written by another version)."""
    value = info.get(key)
    return value if isinstance(value, Mapping) else {}


def load_run(
    out: str | Path, scene: str | Path | None = None, data: str | Path | None = None, memory: str | None = None
) -> RunView:
    """Read a run folder; ``scene`` overrides the scene ``run.json`` names (for ground truth
    and frames). Memory is the folder's own ``memory.db`` or the URL ``memory`` the caller
    gives, never the one ``run.json`` names: reading a folder someone sent you must not
    connect anywhere. Raises :class:`DatasetError` when ``out`` is not a carma run folder."""
    out = Path(out)
    if not out.exists():
        raise DatasetError(f"{out}: no such run folder")
    if not out.is_dir():
        raise DatasetError(f"{out}: not a folder (give the --out folder of a carma run)")
    problems: list[str] = []
    info, prompts, source = _read_records(out, problems)
    reasons = _grounding(out / GROUNDING_FILE, problems)
    mosaics = {p.index: path for p in prompts if (path := _mosaic(out, p)) is not None}
    if prompts and not (out / PROMPTS_DIR).is_dir():
        problems.append(
            f"no prompt images: {out / PROMPTS_DIR} does not exist (the run was made with --no-save-prompts)"
        )
    elif prompts:
        missing = [p for p in prompts if p.index not in mosaics]
        if missing:
            first = mosaic_path(out, missing[0].t, missing[0].person).name
            problems.append(
                f"{len(missing)} of {len(prompts)} prompt images missing from {out / PROMPTS_DIR} (first: {first})"
            )
    try:
        written = read_result_folder(out)
    except CarmaError as e:
        problems.append(f"triplet files unreadable: {e}")
        written = []
    scene_obj = _open_scene(out, info, scene, data, problems)
    marked, gt, events, seq = _match(written, prompts, scene_obj, problems)
    memory_end = _memory_end(out, info, problems, memory)
    return RunView(
        out=out,
        info=info,
        source=source,
        prompts=prompts,
        triplets=marked,
        ground_truth=gt,
        events=events,
        sequence_accuracy=seq,
        memory=memory_end,
        scene=scene_obj,
        problems=tuple(problems),
        mosaics=mosaics,
        reasons={p.index: r for p in prompts if (r := reasons.get((round(p.t, 6), p.person))) is not None},
    )


def _mosaic(out: Path, prompt: PromptRecord) -> Path | None:
    try:
        path = mosaic_path(out, prompt.t, prompt.person)
    except CarmaError:  # a person id that cannot be a file name: no mosaic was written
        return None
    return path if path.is_file() else None


def _read_records(out: Path, problems: list[str]) -> tuple[dict[str, Any], tuple[PromptRecord, ...], str]:
    record = read_run_record(out)
    if record is not None:
        info = record.to_json()
        info.pop("prompts")
        return info, record.prompts, RUN_FILE
    if not (out / JOURNAL).exists():
        if any(is_result_name(p.name) for p in out.iterdir()):
            # A published run (SCENE/runs/NAME) or another tool's output: triplets, nothing else.
            problems.append(f"no {RUN_FILE} or {JOURNAL}: only the triplet files are shown, no prompts")
            return {"run_id": out.name}, (), "triplet files"
        raise DatasetError(f"{out}: not a carma run folder (no {RUN_FILE}, no {JOURNAL}, no triplet files)")
    # An interrupted run has its journal but no run.json yet: show what it did so far.
    problems.append(f"{out / RUN_FILE} missing: the run did not finish; prompts are read from its journal {JOURNAL}")
    prompts, unread = read_journal(out)
    problems += unread
    return _info_from_memory(out, problems), tuple(prompts), JOURNAL


def _info_from_memory(out: Path, problems: list[str]) -> dict[str, Any]:
    """What Memory recorded when the run started (its scene, configuration, backend)."""
    from carma.memory import open_memory

    local = out / MEMORY_DB
    if not local.exists():
        return {"run_id": out.name}
    url = default_memory_url(out)
    try:
        with open_memory(url, create=False) as store:
            runs = store.runs()
    except CarmaError as e:
        problems.append(f"Memory not readable ({e})")
        return {"run_id": out.name}
    mine = [r for r in runs if r.meta.get("out") == str(out)] or runs
    if not mine:
        return {"run_id": out.name}
    run = mine[-1]
    return {
        "run_id": run.id,
        "scene": run.meta.get("scene"),
        "backend": run.backend,
        "detector": run.meta.get("detector"),
        "config": {"configuration": run.configuration, "reasoner": run.backend, "memory": url},
    }


def _grounding(path: Path, problems: list[str]) -> dict[tuple[float, str], str]:
    """``(t, person) -> reason`` of every answer the grounding rule did not accept."""
    if not path.exists():
        return {}
    reasons: dict[tuple[float, str], str] = {}
    try:
        for n, row in json_lines(path):
            try:
                check_record(row, _GROUNDING_FIELDS, set(_GROUNDING_FIELDS), f"{path} line {n}")
            except DatasetError:
                problems.append(f"{path}: line {n} is not a grounding decision; skipped")
                continue
            reasons[(round(float(row["t"]), 6), str(row["actor"]))] = f"{row['decision']}: {row['reason']}"
    except DatasetError as e:
        problems.append(f"{e}; grounding reasons are read up to there")
    return reasons


#: The fields of a ``grounding.jsonl`` line the report shows.
_GROUNDING_FIELDS: dict[str, tuple[type | None, ...]] = {
    "t": (float,),
    "actor": (str,),
    "decision": (str,),
    "reason": (str,),
}


def _open_scene(
    out: Path, info: Mapping[str, Any], scene: str | Path | None, data: str | Path | None, problems: list[str]
) -> CarmaScene | None:
    candidates: list[str | Path] = []
    if scene is not None:
        candidates.append(scene)
    else:
        config = section(info, "config")
        if config.get("scene"):
            candidates.append(str(config["scene"]))
        if info.get("scene"):
            candidates.append(str(info["scene"]))
        if out.parent.name == "runs":
            candidates.append(out.parent.parent)  # SCENE/runs/NAME
    for candidate in candidates:
        path = Path(candidate)
        try:
            root = path if path.is_dir() else resolve_scene(candidate, data)
            return CarmaScene.open(root, need_frames=False)
        except CarmaError as e:
            if scene is not None:
                raise  # the user named it: a wrong --scene is their mistake to hear about
            logger.debug("scene %s not usable: %s", candidate, e)
    raw = next((c for c in candidates if Path(c).exists() or is_live_input(c)), None)
    if raw is not None:
        problems.append(
            f"the run's input {raw} is not a dataset scene: no ground truth shown (score it with carma eval events "
            "SCENE --pred OUT --match-actors; --video reads its frames again)"
        )
    elif candidates:
        problems.append(f"scene {candidates[-1]} not found (pass --scene): no ground truth or frames shown")
    else:
        problems.append("the run names no scene (pass --scene): no ground truth or frames shown")
    return None


def _match(
    written: Sequence[TimedTriplet],
    prompts: Sequence[PromptRecord],
    scene: CarmaScene | None,
    problems: list[str],
) -> tuple[tuple[MarkedEvent, ...], tuple[MarkedEvent, ...], EventResult | None, float | None]:
    by_time = {(round(p.t, 6), p.person): p.index for p in prompts if p.outcome == "written"}

    def prompt_of(tt: TimedTriplet) -> int | None:
        return by_time.get((round(tt.t, 6), tt.actor))

    gt: list[TimedTriplet] = []
    if scene is not None:
        if (scene.root / "ground_truth.json").exists():
            try:
                gt = events_only(flatten_timeline(scene.timeline))
            except CarmaError as e:
                problems.append(f"ground truth unreadable: {e}")
        else:
            problems.append(f"{scene.root / 'ground_truth.json'} missing: triplets are not scored")
    if not gt:
        marked = tuple(MarkedEvent(t, "unscored", None, prompt_of(t)) for t in written)
        return marked, (), None, None
    result = score_events(gt, written, TOLERANCE_S)
    matched_pred = {id(m.pred): m.gt.t for m in result.matches if m.pred is not None}
    marked = tuple(
        MarkedEvent(
            t,
            "matched" if id(t) in matched_pred else ("unscored" if t.triplet.is_idle else "false"),
            matched_pred.get(id(t)),
            prompt_of(t),
        )
        for t in written
    )
    gt_marked = tuple(
        MarkedEvent(m.gt, "matched" if m.pred is not None else "missed", m.pred.t if m.pred else None)
        for m in result.matches
    )
    seq = sequence_accuracy(gt, written).accuracy
    return marked, tuple(sorted(gt_marked, key=lambda m: (m.event.t, m.event.actor))), result, seq


def _memory_end(out: Path, info: Mapping[str, Any], problems: list[str], given: str | None) -> MemoryEnd | None:
    from carma.memory import open_memory
    from carma.redaction import redact_url

    config = section(info, "config")
    named = str(config.get("memory") or "")
    local = out / MEMORY_DB
    own = config.get("out") and named == default_memory_url(str(config["out"]))
    if given:
        url = given
    elif own or local.exists():
        url = default_memory_url(out)  # the run's own default Memory, wherever the folder is now
        if named and not own:
            problems.append(
                f"run.json names Memory {redact_url(named)}; shown: {local} (pass --memory to read another)"
            )
    else:
        where = f"run.json names {redact_url(named)} (not opened)" if named else "run.json names none"
        problems.append(f"no Memory: {where} and there is no memory.db; pass --memory URL to read one")
        return None
    run_id = str(info.get("run_id") or "")
    try:
        with open_memory(url, create=False) as store:
            known_run = any(r.id == run_id for r in store.runs())
            rid = run_id if known_run else None
            if not known_run:
                problems.append(f"Memory at {url} does not hold run {run_id!r}: its whole record is shown")
            objects = []
            for inst in store.instances(kind="object"):
                state = store.object_state(inst.id, run_id=rid)
                obs = store.observations(inst.id, limit=1)
                crop = next((o.crop_jpeg for o in obs if o.crop_jpeg), None)
                objects.append(ObjectEnd(inst.id, state.holder, state.support, state.last_triplet, crop))
            persons = tuple(i.id for i in store.instances(kind="person"))
            count = store.count_triplets(rid)
    except CarmaError as e:
        problems.append(f"Memory not readable ({e}): its end state is not shown")
        return None
    return MemoryEnd(url=url, objects=tuple(objects), persons=persons, triplets=count)
