"""A content-addressed cache of model answers, one JSON file per answer.

Why files and this exact layout: a re-run of the same scene with the same backend must
not pay for (or wait on) the same request twice, and the ``replay:`` backend reads these
files back, by person and timestamp, to reproduce a run offline. So the format is a
contract::

    <root>/<key[:2]>/<key>.json
    {"spec": "openai:gpt-4o", "model": "gpt-4o", "person": "1", "t": 1712345678.123,
     "text": "<raw answer>", "tokens_in": 1234, "tokens_out": 21, "created": "2026-…Z"}

with ``key = sha256(spec + model + prompt.content_key())`` (plain concatenation, UTF-8), or,
for a backend that names its endpoint (base URL, credentials redacted), ``sha256(spec + model
+ "\n" + endpoint + "\n" + prompt.content_key())``: the same model name on another server is
another model. The entry records the ``endpoint`` it came from.
Only answers that parsed are stored (the backends call :meth:`ResponseCache.put` after
validation), so a hit never needs a network round trip. Writes are atomic (a temporary
file in the same folder, then ``os.replace``): concurrent writers of one key, or a run
killed mid-write, leave either no file or a whole one.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from carma.errors import CarmaError, ConfigError
from carma.reasoner.prompt import Prompt
from carma.untrusted import load_json_file

logger = logging.getLogger(__name__)


def cache_key(spec: str, model: str, prompt: Prompt, endpoint: str = "") -> str:
    """The entry's key: sha256 of spec, model, endpoint and everything the model sees."""
    where = f"\n{endpoint}\n" if endpoint else ""
    return hashlib.sha256((spec + model + where + prompt.content_key()).encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class CacheEntry:
    """One stored answer (the file's fields)."""

    spec: str
    model: str
    person: str
    t: float
    text: str
    tokens_in: int = 0
    tokens_out: int = 0
    created: str = ""
    endpoint: str = ""

    def to_json(self) -> dict[str, Any]:
        return {
            "spec": self.spec,
            "model": self.model,
            "person": self.person,
            "t": self.t,
            "text": self.text,
            "tokens_in": self.tokens_in,
            "tokens_out": self.tokens_out,
            "created": self.created,
            **({"endpoint": self.endpoint} if self.endpoint else {}),
        }

    @classmethod
    def from_json(cls, data: Any) -> CacheEntry:
        """Parse a file's content; raises ``ValueError`` on a wrong shape."""
        if not isinstance(data, dict):
            raise ValueError(f"expected a JSON object, got {type(data).__name__}")
        text = data.get("text")
        if not isinstance(text, str):
            raise ValueError("'text' must be a string")
        t = data.get("t")
        if not isinstance(t, int | float) or isinstance(t, bool):
            raise ValueError("'t' must be a number")
        return cls(
            spec=str(data.get("spec", "")),
            model=str(data.get("model", "")),
            person=str(data.get("person", "")),
            t=float(t),
            text=text,
            tokens_in=int(data.get("tokens_in") or 0),
            tokens_out=int(data.get("tokens_out") or 0),
            created=str(data.get("created", "")),
            endpoint=str(data.get("endpoint", "")),
        )


class ResponseCache:
    """Answers on disk under ``root``, addressed by :func:`cache_key`. Thread-safe."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise ConfigError(f"cache_dir {str(self.root)!r} exists and is not a folder")

    def __repr__(self) -> str:
        return f"ResponseCache({str(self.root)!r})"

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.json"

    def get(self, spec: str, model: str, prompt: Prompt, endpoint: str = "") -> CacheEntry | None:
        """The stored answer for this prompt, or ``None`` (missing or unreadable: a miss)."""
        path = self.path(cache_key(spec, model, prompt, endpoint))
        if not path.exists():
            return None
        try:  # OUT/cache may come from anyone: a FIFO, a huge or deep file is a miss, not a hang
            return CacheEntry.from_json(load_json_file(path, follow=False))
        except (CarmaError, ValueError, TypeError) as e:
            logger.warning("cache: ignoring unreadable entry %s (%s); asking the model", path, e)
            return None

    def put(
        self,
        spec: str,
        model: str,
        prompt: Prompt,
        text: str,
        *,
        tokens_in: int = 0,
        tokens_out: int = 0,
        endpoint: str = "",
    ) -> Path:
        """Store an answer atomically and return its file."""
        entry = CacheEntry(
            spec=spec,
            model=model,
            person=prompt.person_id,
            t=prompt.timestamp,
            text=text,
            tokens_in=tokens_in,
            tokens_out=tokens_out,
            created=datetime.now(timezone.utc).isoformat(timespec="seconds").replace("+00:00", "Z"),
            endpoint=endpoint,
        )
        path = self.path(cache_key(spec, model, prompt, endpoint))
        self.root.mkdir(mode=0o700, parents=True, exist_ok=True)  # answers name persons: private
        path.parent.mkdir(mode=0o700, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem[:16]}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(entry.to_json(), f, ensure_ascii=False, indent=1)
                f.write("\n")
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path
