"""The names in a run folder, and the triplet file names of the dataset's format that carma writes.

One owner for every fixed name in ``OUT/`` (the layout is in :mod:`carma.runfolder`), for
``<ts>_id_<person>.json`` (the dataset's result file names, which carma writes too), and for
the run's one triplet table (``triplets.jsonl``/``.csv``).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from carma.errors import DatasetError

JOURNAL = "prompts.jsonl"
RUN_FILE = "run.json"
GROUNDING_FILE = "grounding.jsonl"
TRIPLETS_JSONL = "triplets.jsonl"
TRIPLETS_CSV = "triplets.csv"
ANSWERS_DIR = "answers"
CACHE_DIR = "cache"
MEMORY_DB = "memory.db"
PROMPTS_DIR = "prompts"
STATE_DIR = ".carma"
LOCK_FILE = f"{STATE_DIR}/lock"
MANIFEST = f"{STATE_DIR}/files"

#: Files with fixed names that only carma writes into an output folder.
OWN_FILES = (JOURNAL, RUN_FILE, GROUNDING_FILE, TRIPLETS_JSONL, TRIPLETS_CSV)

#: Everything carma opens by a fixed name inside ``OUT``: none of them may be a symlink.
FIXED_NAMES = (
    *OWN_FILES,
    *(f"{MEMORY_DB}{suffix}" for suffix in ("", "-wal", "-shm", "-journal")),  # SQLite opens all four
    ANSWERS_DIR,
    CACHE_DIR,
    PROMPTS_DIR,
    STATE_DIR,
    LOCK_FILE,
    MANIFEST,
)

#: A response cache entry (``cache/<key[:2]>/<key>.json``): all ``--overwrite`` removes there.
CACHE_ENTRY = re.compile(r"[0-9a-f]{64}\.json")

RESULT_NAME = re.compile(r"^(?P<ts>\d+(?:\.\d+)?)_id_(?P<person>[^/\\]+)\.(?P<ext>json|pkl|jpg)$")


#: Plausible timestamps (seconds since 1970): after the epoch, before the year 5138.
MAX_TIMESTAMP = 1e11

#: Longest person id (it becomes part of file names).
MAX_ID_LENGTH = 128


def check_timestamp(t: float, where: object) -> float:
    """``t`` if it is a finite, plausible time in seconds (0 <= t < 1e11); else a :class:`DatasetError`."""
    if not (math.isfinite(t) and 0 <= t < MAX_TIMESTAMP):
        raise DatasetError(f"{where}: implausible timestamp {t!r:.40} (expected seconds, 0 <= t < {MAX_TIMESTAMP:.0e})")
    return t


def check_person_id(person: str, where: object) -> str:
    """``person`` if it can be part of a file name; else a :class:`DatasetError` naming it."""
    problem = None
    if not person:
        problem = "is empty"
    elif len(person) > MAX_ID_LENGTH:
        problem = f"is longer than {MAX_ID_LENGTH} characters"
    elif any(c in person for c in "/\\\0") or person in (".", "..") or ".." in person:
        problem = "contains a path separator, NUL or '..'"
    elif any(ord(c) < 32 or ord(c) == 127 for c in person):
        problem = "contains a control character"
    else:
        try:
            person.encode("utf-8")
        except UnicodeEncodeError:
            problem = "is not valid Unicode (a lone surrogate)"
    if problem:
        shown = person.encode("utf-8", "backslashreplace").decode("ascii", "backslashreplace")
        raise DatasetError(f"{where}: person id {shown[:40]!r} {problem}")
    return person


def result_name(t: float, person: str, ext: str = "json") -> str:
    """The dataset's file name for a result of ``person`` at ``t`` (``repr`` keeps all digits).

    A person id that cannot be part of a file name (``/``, ``..``, NUL, …) is a
    :class:`DatasetError`: nothing is ever written outside the folder it is joined to.
    """
    return f"{check_timestamp(t, 'result time')!r}_id_{check_person_id(person, 'result file')}.{ext}"


def is_result_name(name: str) -> bool:
    """Whether ``name`` is a ``<ts>_id_<person>.json`` triplet file name."""
    match = RESULT_NAME.match(name)
    return match is not None and match["ext"] == "json"


def parse_result_name(name: str) -> tuple[float, str]:
    """``1742756710.40_id_67bc….json`` → ``(1742756710.40, "67bc…")``."""
    match = RESULT_NAME.match(name)
    if not match:
        raise DatasetError(f"{name}: not a '<timestamp>_id_<person>' file name")
    return check_timestamp(float(match["ts"]), name), check_person_id(match["person"], name)


def default_memory_url(out: str | Path) -> str:
    """A run's own Memory: ``sqlite:///OUT/memory.db`` (used when no ``--memory`` is given)."""
    return f"sqlite:///{(Path(out) / MEMORY_DB).as_posix()}"


def mosaic_path(out: str | Path, t: float, person: str) -> Path:
    """Where a prompt's mosaic is written (``OUT/prompts/<ts>_id_<person>.jpg``)."""
    return Path(out) / PROMPTS_DIR / result_name(t, person, "jpg")


# -- the run's triplet table ------------------------------------------------------------

#: The columns of ``triplets.jsonl`` / ``triplets.csv`` (docs/output-folder.md).
TRIPLET_COLUMNS = (
    "t",
    "actor",
    "action",
    "object",
    "on",
    "relation",
    "receiver",
    "robot",
    "confidence",
    "prompt",
    "grounding",
)


def triplet_rows(events: Iterable[Any]) -> list[dict[str, Any]]:
    """One row per event (a ``TimedTriplet``), in time order: the run's one table."""
    rows = []
    for e in sorted(events, key=lambda e: (e.t, e.actor)):  # stable: a file's order is kept
        tr = e.triplet
        rows.append(
            {
                "t": e.t,
                "actor": e.actor,
                "action": tr.action,
                "object": tr.object,
                "on": tr.on,
                "relation": tr.relation,
                "receiver": tr.receiver,
                "robot": tr.robot_interaction,
                "confidence": e.meta.get("confidence"),
                "prompt": e.meta.get("prompt") or None,
                "grounding": e.meta.get("grounding"),
            }
        )
    return rows


def triplet_tables(events: Iterable[Any]) -> dict[str, str]:
    """``{TRIPLETS_JSONL: text, TRIPLETS_CSV: text}`` of the events."""
    import csv
    import io

    rows = triplet_rows(events)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=TRIPLET_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: "" if v is None else v for k, v in row.items()} for row in rows)
    return {TRIPLETS_JSONL: "".join(json.dumps(row) + "\n" for row in rows), TRIPLETS_CSV: buf.getvalue()}
