"""The typed records of a run folder: one reasoner call (:class:`PromptRecord`, a journal line
and a ``run.json`` ``prompts`` row) and the whole run (:class:`RunRecord`, ``run.json``).

The pipeline writes them and ``carma view``, ``carma batch`` and ``carma ground`` read them
back through the same classes. Reading is tolerant: a folder may come from another carma
version or from anyone, so a field of the wrong type is read as its default, never as a
crash (the resume path checks journal lines strictly first, :data:`JOURNAL_FIELDS`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from carma.errors import DatasetError
from carma.runfolder.layout import JOURNAL, RUN_FILE
from carma.types import Triplet
from carma.untrusted import finite, json_lines, load_json_file

#: The fields of a journal line that the resume path checks (the others pass unchanged):
#: types, ``float`` finite.
JOURNAL_FIELDS: dict[str, tuple[type | None, ...]] = {
    "t": (float,),
    "person": (str,),
    "frame": (int,),
    "outcome": (str,),
    "latency_s": (float,),
    "tokens_in": (int,),
    "tokens_out": (int,),
    "images": (int,),
    "attempts": (int,),
    "cached": (bool,),
    "answer": (dict, None),
    "error": (str, None),
    "key": (str,),
    "evidence": (dict, None),
    "captions": (list, None),
}

#: Optional fields left out of the JSON when empty (as earlier versions wrote them).
_OPTIONAL = ("evidence", "captions", "confidence")


@dataclass(frozen=True)
class PromptRecord:
    """One reasoner call of a run.

    ``outcome`` is one of ``written``, ``corrected``, ``unchanged``, ``idle``, ``rejected``,
    ``no-change`` (no answer to apply) and ``failed`` (``error`` says why).
    """

    t: float
    person: str
    frame: int = 0
    outcome: str = "failed"
    latency_s: float = 0.0
    tokens_in: int = 0
    tokens_out: int = 0
    images: int = 0
    attempts: int = 0
    cached: bool = False
    answer: Triplet | None = None
    error: str | None = None
    #: The prompt's content key (:meth:`carma.reasoner.prompt.Prompt.content_key`).
    key: str = ""
    #: What the reasoner measured, when it says (``local``: the hand, the object's share, …).
    evidence: Mapping[str, Any] = field(default_factory=dict)
    #: The prompt's image captions, in order (what ``carma view`` shows of the question).
    captions: tuple[str, ...] = ()
    #: The reasoner's confidence in its answer, when it gives one (``local``).
    confidence: float | None = None
    #: Its place among the run's prompts (the report's "prompt #N"): given by the reader,
    #: not written, since it is the line's position.
    index: int = 0

    def to_json(self) -> dict[str, Any]:
        data: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "index"}
        data["answer"] = self.answer.to_dict() if self.answer is not None else None
        data["evidence"] = dict(self.evidence)
        data["captions"] = list(self.captions)
        for optional in _OPTIONAL:
            if data[optional] is None or data[optional] in ({}, []):
                data.pop(optional)
        return data

    @classmethod
    def from_json(cls, row: Mapping[str, Any], index: int = 0) -> PromptRecord:
        """A record from a journal line or a ``run.json`` row (the ``index``-th), each field
        of the wrong type read as its default (an answer that is not a triplet as none)."""
        answer = None
        if isinstance(row.get("answer"), Mapping):
            try:
                answer = Triplet.from_dict(row["answer"])
            except ValueError:
                answer = None
        evidence, captions, confidence = row.get("evidence"), row.get("captions"), row.get("confidence")
        return cls(
            t=_num(row.get("t"), float, 0.0),
            person=str(row.get("person", "")),
            frame=_num(row.get("frame"), int, 0),
            outcome=str(row.get("outcome", "")),
            latency_s=_num(row.get("latency_s"), float, 0.0),
            tokens_in=_num(row.get("tokens_in"), int, 0),
            tokens_out=_num(row.get("tokens_out"), int, 0),
            images=_num(row.get("images"), int, 0),
            attempts=_num(row.get("attempts"), int, 0),
            cached=row.get("cached") is True,
            answer=answer,
            error=str(row["error"]) if row.get("error") else None,
            key=str(row.get("key", "")),
            evidence=evidence if isinstance(evidence, Mapping) else {},
            captions=tuple(str(c) for c in captions) if isinstance(captions, list) else (),
            confidence=_num(confidence, float, None),
            index=index,
        )


@dataclass(frozen=True)
class RunRecord:
    """``run.json``: what a finished run was, did and took. Written last and atomically, so a
    folder with it holds a finished run."""

    run_id: str
    scene: str
    #: :meth:`carma.config.RunConfig.to_json` of the run.
    config: Mapping[str, Any]
    backend: str
    detector: str | None
    started: float
    finished: float
    counts: Mapping[str, int]
    timings: Mapping[str, float]
    prompts: tuple[PromptRecord, ...]
    carma_version: str = ""
    #: The live loop's own figures (``--live``): what it gave up and its latencies.
    live: Mapping[str, Any] | None = None

    @property
    def configuration(self) -> str | None:
        value = self.config.get("configuration")
        return value if isinstance(value, str) else None

    def to_json(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            "carma_version": self.carma_version,
            "run_id": self.run_id,
            "scene": self.scene,
            "config": dict(self.config),
            "backend": self.backend,
            "detector": self.detector,
            "started": self.started,
            "finished": self.finished,
            "counts": dict(self.counts),
            "timings": dict(self.timings),
            "prompts": [p.to_json() for p in self.prompts],
        }
        if self.live is not None:
            data["live"] = dict(self.live)
        return data

    def dumps(self) -> str:
        return json.dumps(finite(self.to_json()), indent=2)  # NaN would not read back

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RunRecord:
        """A record from a ``run.json`` object, each field of the wrong type as its default."""
        rows = data.get("prompts")
        live = data.get("live")
        return cls(
            run_id=str(data.get("run_id") or ""),
            scene=str(data.get("scene") or ""),
            config=_section(data, "config"),
            backend=str(data.get("backend") or ""),
            detector=str(data["detector"]) if isinstance(data.get("detector"), str) else None,
            started=_num(data.get("started"), float, 0.0),
            finished=_num(data.get("finished"), float, 0.0),
            counts={k: v for k, v in _section(data, "counts").items() if isinstance(v, int)},
            timings={k: float(v) for k, v in _section(data, "timings").items() if _is_number(v)},
            prompts=tuple(PromptRecord.from_json(r, i) for i, r in enumerate(r for r in rows if isinstance(r, Mapping)))
            if isinstance(rows, list)
            else (),
            carma_version=str(data.get("carma_version") or ""),
            live=dict(live) if isinstance(live, Mapping) else None,
        )


def read_run_record(folder: str | Path) -> RunRecord | None:
    """``FOLDER/run.json`` as a record, ``None`` when there is none (the run did not finish);
    one that is not a carma run record is a one-line :class:`DatasetError`."""
    path = Path(folder) / RUN_FILE
    if not path.exists():
        return None
    data = load_json_file(path, follow=False)
    if not isinstance(data, dict) or not isinstance(data.get("prompts", []), list):
        raise DatasetError(f"{path}: not a carma run.json (expected an object with a 'prompts' list)")
    return RunRecord.from_json(data)


def read_journal(folder: str | Path) -> tuple[list[PromptRecord], list[str]]:
    """The prompts a run's journal holds so far, and what could not be read (a line cut short,
    a hostile line: what came before it is kept)."""
    path = Path(folder) / JOURNAL
    records: list[PromptRecord] = []
    problems: list[str] = []
    try:
        for n, row in json_lines(path):
            if row is None:
                problems.append(f"{path}: line {n} is not JSON (a write cut short?); skipped")
            elif isinstance(row, Mapping):
                records.append(PromptRecord.from_json(row, len(records)))
    except DatasetError as e:
        problems.append(f"{e}; the journal is read up to there")
    return records, problems


def _section(data: Mapping[str, Any], key: str) -> dict[str, Any]:
    value = data.get(key)
    return dict(value) if isinstance(value, Mapping) else {}


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _num(value: Any, kind: type, default: Any) -> Any:
    """``value`` as ``kind`` where it is a number (not a bool), else ``default``."""
    return kind(value) if _is_number(value) else default
