"""``replay:DIR``: answer from recorded results instead of a model.

``DIR`` is a published ``runs/<cfg>`` folder (or any folder of ``<ts>_id_<person>.json``
results, such as a carma ``--out`` folder) or a carma response cache (``<xx>/<key>.json``
files holding ``person``, ``t`` and the raw ``text``). Answers are keyed by person and
frame timestamp; a prompt that was not recorded answers "no change" (``triplet=None``),
which is what the published runs mean by not writing a file. Replay makes runs
reproducible offline and re-derives the paper's numbers through carma's own pipeline.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

from carma.datasets.carma import read_result_folder
from carma.datasets.paths import data_root
from carma.errors import CarmaError, ConfigError, DatasetError, VLMResponseError
from carma.reasoner.base import Reasoner, ReasonerAnswer, ReasonerTraits, register_backend
from carma.reasoner.cache import CacheEntry
from carma.reasoner.parse import parse_answer
from carma.reasoner.prompt import Prompt
from carma.types import Triplet

logger = logging.getLogger(__name__)

#: Timestamps are matched to this precision (file names keep ~1 µs).
_TIME_EPS = 1e-4


def _resolve(arg: str, scene: Path | None) -> Path:
    candidates = [Path(arg)]
    if scene is not None:
        candidates += [Path(scene).parent / arg, Path(scene) / arg, Path(scene) / "runs" / arg]
    with contextlib.suppress(DatasetError):
        candidates.append(data_root(None) / arg)
    for candidate in candidates:
        if candidate.is_dir():
            return candidate
    raise ConfigError(f"replay:{arg}: no such folder (looked in {', '.join(str(c) for c in candidates)})")


class ReplayReasoner(Reasoner):
    """Answers recorded for (person, timestamp); everything else is "no change"."""

    #: Keyed by person and time only.
    order_independent = True

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._answers: dict[str, list[tuple[float, str]]] = {}
        results = read_result_folder(folder)
        for row in results:
            text = json.dumps(row.triplet.to_dict())
            self._answers.setdefault(row.actor, []).append((row.t, text))
        if not results:
            for path in sorted(folder.glob("*/*.json")):
                entry = self._cache_entry(path)
                if entry:
                    self._answers.setdefault(entry[0], []).append((entry[1], entry[2]))
        if not self._answers:
            raise DatasetError(f"{folder}: nothing to replay (no <ts>_id_<person>.json results, no cache entries)")
        logger.info("replay: %d recorded answers from %s", sum(map(len, self._answers.values())), folder)

    @staticmethod
    def _cache_entry(path: Path) -> tuple[str, float, str] | None:
        from carma.untrusted import load_json_file

        try:  # a FIFO, a huge, deep or non-finite file is skipped, not waited on or parsed
            data = load_json_file(path)
        except CarmaError as e:
            logger.warning("replay: skipping unreadable cache file %s (%s)", path, e)
            return None
        if not isinstance(data, dict) or not {"person", "t", "text"} <= set(data):
            return None
        try:
            entry = CacheEntry.from_json(data)
        except (ValueError, TypeError) as e:
            logger.warning("replay: skipping malformed cache file %s (%s)", path, e)
            return None
        if not math.isfinite(entry.t):
            logger.warning("replay: skipping cache file %s (timestamp %r)", path, entry.t)
            return None
        return entry.person, entry.t, entry.text

    def lookup(self, person: str, t: float) -> str | None:
        for recorded_t, text in self._answers.get(person, []):
            if abs(recorded_t - t) < _TIME_EPS:
                return text
        return None

    def answer(self, prompt: Prompt) -> ReasonerAnswer:
        start = time.perf_counter()
        text = self.lookup(prompt.person_id, prompt.timestamp)
        if text is None:
            return ReasonerAnswer(triplet=None, latency_s=time.perf_counter() - start)
        triplet: Triplet = parse_answer(text, prompt.object_ids)  # grounding applies to replays too
        return ReasonerAnswer(
            triplet=triplet,
            raw=text,
            latency_s=time.perf_counter() - start,
            images=len(prompt.objects) + len(prompt.person_images),
            cached=True,
        )


@dataclass(frozen=True)
class ReplayOptions:
    """``scene``: the scene a relative ``replay:DIR`` is resolved in (the run's context)."""

    scene: Path | None = None


@register_backend("replay", options=ReplayOptions, traits=ReasonerTraits(arg="folder"))
def _factory(arg: str, options: ReplayOptions) -> Reasoner:
    if not arg:
        raise ConfigError("replay needs a folder: replay:DIR")
    return ReplayReasoner(_resolve(arg, options.scene))


__all__ = ["ReplayReasoner", "VLMResponseError"]
