"""The paper's four configurations as named values, and the one config object of a run."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from enum import Enum
from pathlib import Path
from typing import Any

from carma.errors import ConfigError

#: Longest ``--timeout`` (one request's deadline): an hour; ``inf`` or ``nan`` is refused.
MAX_TIMEOUT_S = 3600.0


class Configuration(str, Enum):
    """When the reasoner is asked and what its prompt gets (paper, end of section III)."""

    SAMPLING_PREV = "sampling-prev"
    TRIGGER_PREV = "trigger-prev"
    TRIGGER = "trigger"
    TRIGGER_LABEL_PREV = "trigger-label-prev"

    @property
    def number(self) -> int:
        """The paper's numbering, 1-4."""
        return list(Configuration).index(self) + 1

    @property
    def use_trigger(self) -> bool:
        return self is not Configuration.SAMPLING_PREV

    @property
    def use_label(self) -> bool:
        return self is Configuration.TRIGGER_LABEL_PREV

    @property
    def use_previous(self) -> bool:
        return self is not Configuration.TRIGGER

    @property
    def folder(self) -> str:
        """The dataset's folder name: ``use_label-use_trigger-use_previous_triplet``."""
        return f"{self.use_label}-{self.use_trigger}-{self.use_previous}"

    @property
    def description(self) -> str:
        return {
            Configuration.SAMPLING_PREV: "discrete sampling + previous triplet",
            Configuration.TRIGGER_PREV: "action trigger + previous triplet",
            Configuration.TRIGGER: "action trigger",
            Configuration.TRIGGER_LABEL_PREV: "action trigger + action label + previous triplet",
        }[self]

    @classmethod
    def parse(cls, value: str | int | Configuration) -> Configuration:
        """Accept a name (``trigger-prev``), a paper number (``2``) or a folder name."""
        if isinstance(value, Configuration):
            return value
        text = str(value).strip()
        for member in cls:
            if text in (member.value, str(member.number), member.folder):
                return member
        names = ", ".join(f"{m.value} ({m.number})" for m in cls)
        raise ConfigError(f"unknown configuration {value!r}; expected one of {names}")


@dataclass(frozen=True)
class ReasonerConfig:
    """Which reasoner a run asks and how.

    Attributes:
        spec: backend spec, e.g. ``local``, ``openai:gpt-4o``, ``replay:DIR``, ``test:FILE``.
        base_url: OpenAI-compatible server for ``openai:`` backends (an error for a backend
            without one).
        timeout_s: seconds per request, for backends that make requests.
        max_retries: retries of a failed request, for backends that make requests.
        options: the backend's own options (``temperature``, ``max_tokens``, …; the fields of
            its options dataclass, :mod:`carma.registry`): an unknown one is an error.
    """

    spec: str = "local"
    base_url: str | None = None
    timeout_s: float = 60.0
    max_retries: int = 4
    options: Mapping[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """The backend: ``openai`` of ``openai:gpt-4o``."""
        return self.spec.partition(":")[0].strip().lower()

    def backend_options(self) -> dict[str, Any]:
        """The options the backend is built with: the request settings where it takes them
        (a ``base_url`` given to one that does not is refused), then :attr:`options`."""
        from carma.reasoner.base import REASONERS

        given: dict[str, Any] = {}
        for key in ("timeout_s", "max_retries"):
            if REASONERS.accepts(self.name, key):
                given[key] = getattr(self, key)
        if self.base_url is not None:
            if not REASONERS.accepts(self.name, "base_url"):
                raise ConfigError(f"--base-url {redact_url(self.base_url)}: reasoner {self.name} takes no server URL")
            given["base_url"] = self.base_url
        return {**given, **self.options}

    def build(self, **context: Any) -> Any:
        """The backend, with ``context`` (``scene``, ``cache_dir``) where its options declare it."""
        from carma.reasoner.base import get_reasoner

        return get_reasoner(self.spec, context=context, **self.backend_options())

    def to_json(self) -> dict[str, Any]:
        return {
            "spec": self.spec,
            "base_url": redact_url(self.base_url) if self.base_url else None,
            "timeout_s": self.timeout_s,
            "max_retries": self.max_retries,
            "options": {k: _jsonable(v) for k, v in self.options.items()},
        }


@dataclass(frozen=True)
class MemoryConfig:
    """Where a run's Memory is: ``url`` (``sqlite:///…``, ``postgresql://…``, ``mongodb://…``);
    ``None`` is ``sqlite:///<out>/memory.db``."""

    url: str | None = None

    def url_for(self, out: Path) -> str:
        return self.url or f"sqlite:///{(Path(out) / 'memory.db').as_posix()}"


@dataclass(frozen=True)
class RunConfig:
    """Everything that determines one pipeline run; saved into ``run.json``.

    Attributes:
        scene: the scene folder (a dataset scene or a raw-input source).
        configuration: one of the paper's four configurations.
        reasoner: the reasoner and its settings (a spec string is taken as ``ReasonerConfig(spec)``).
        out: output folder for the triplet files and ``run.json``.
        memory: the Memory (a URL string is taken as ``MemoryConfig(url)``).
        detector: action detector name (``recorded`` or ``pose``); ``None``: ``pose`` for raw
            input, ``recorded`` for a dataset scene (the pipeline resolves it).
        sampling_interval: every how many frames configuration 1 asks the reasoner.
        window: person crops per prompt (paper: 4).
        image_width: width the prompt's images are downscaled to.
        resume: continue a run whose ``out`` folder already exists.
        overwrite: remove what carma wrote into ``out`` before (only that) and start afresh.
        keep_cache: with ``overwrite``, keep the VLM response cache in ``out/cache``.
        concurrency: reasoner calls in flight: persons of one frame, and (for backends whose answer
            depends only on the prompt) prompts of later frames the configuration lets be asked
            ahead (:mod:`carma.pipeline.dispatch`).
        write_rule: what the top-level triplet files and Memory hold: ``grounded`` (the events
            Memory's world state lets through, :mod:`carma.memory.grounding`) or
            ``answer-changes`` (the paper's answer stream: an answer that differs from the
            person's previous one and is not idle). Every run also writes the answer stream
            to ``out/answers/`` whatever this says: that is what TSR scores.
        objects: reference crops ``object_x.jpg`` of the known objects for raw input
            (default: ``object_images/`` beside it).
        save_prompts: also write each prompt as an image mosaic to ``out/prompts/`` (so that
            ``carma view`` shows what the reasoner saw; at most
            :data:`carma.pipeline.run.MOSAIC_BUDGET_BYTES` per run folder).
        source_options: the frame source's options for raw input (``fps``, ``start_time``,
            ``topic``, …; checked by the source chosen, :func:`carma.perception.sources.open_source`).
    """

    scene: Path
    configuration: Configuration
    reasoner: ReasonerConfig = field(default_factory=ReasonerConfig)
    out: Path = Path("out")
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    detector: str | None = None
    sampling_interval: int = 4
    window: int = 4
    image_width: int = 256
    resume: bool = False
    overwrite: bool = False
    keep_cache: bool = False
    concurrency: int = 4
    write_rule: str = "grounded"
    objects: Path | None = None
    save_prompts: bool = True
    source_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # A spec or a URL alone is the common case (``RunConfig(scene, cfg, reasoner="local")``).
        if isinstance(self.reasoner, str):
            object.__setattr__(self, "reasoner", ReasonerConfig(self.reasoner))
        if self.memory is None or isinstance(self.memory, str):
            object.__setattr__(self, "memory", MemoryConfig(self.memory))
        object.__setattr__(self, "source_options", {k: v for k, v in self.source_options.items() if v is not None})
        if self.sampling_interval < 1:
            raise ConfigError(f"sampling_interval must be >= 1, got {self.sampling_interval}")
        if self.window < 1:
            raise ConfigError(f"window must be >= 1, got {self.window}")
        if not 32 <= self.image_width <= 4096:
            raise ConfigError(f"image_width must be in 32..4096, got {self.image_width}")
        if self.concurrency < 1:
            raise ConfigError(f"concurrency must be >= 1, got {self.concurrency}")
        if not 0 < self.reasoner.timeout_s <= MAX_TIMEOUT_S:
            raise ConfigError(f"timeout must be > 0 and at most {MAX_TIMEOUT_S:g} s, got {self.reasoner.timeout_s}")
        if self.resume and self.overwrite:
            raise ConfigError("resume and overwrite exclude each other")
        from carma.memory.grounding import parse_write_rule  # not at import time: memory imports config

        parse_write_rule(self.write_rule)

    @property
    def memory_url(self) -> str:
        return self.memory.url_for(self.out)

    def to_json(self) -> dict[str, Any]:
        """``run.json``'s ``config``: the reasoner's settings nested, the Memory as its (redacted) URL."""
        data: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            data[f.name] = _jsonable(value)
        data["configuration"] = self.configuration.value
        data["configuration_number"] = self.configuration.number
        data["configuration_folder"] = self.configuration.folder
        data["reasoner"] = self.reasoner.to_json()
        data["memory"] = redact_url(self.memory_url)
        data["source_options"] = {k: _jsonable(v) for k, v in self.source_options.items()}
        return data

    def dumps(self) -> str:
        return json.dumps(self.to_json(), indent=2)


def _jsonable(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return repr(value)  # a callable or an object given in code: named, not serialised


#: Query parameters whose values are secrets (``?api_key=…``, ``&token=…``).
_SECRET_QUERY = re.compile(
    r"(?i)([?&;](?:[a-z0-9_\-]*(?:key|token|secret|password|passwd|pwd|signature|sig|auth)[a-z0-9_\-]*)=)[^&;#]*"
)


def redact_url(url: str) -> str:
    """Hide the secrets of a URL before it is logged or written: a password (``user:***@``),
    a token given as the user of an ``http(s)`` URL (``***@``), and query values of
    parameters named like secrets (``?api_key=***``)."""
    if "://" in url:
        scheme, rest = url.split("://", 1)
        authority, sep, path = rest.partition("/")
        if "@" in authority:
            creds, host = authority.rsplit("@", 1)
            user, has_password, _ = creds.partition(":")
            if has_password:
                authority = f"{user}:***@{host}"
            elif scheme.lower() in ("http", "https"):
                authority = f"***@{host}"
        url = f"{scheme}://{authority}{sep}{path}"
    return _SECRET_QUERY.sub(lambda m: m.group(1) + "***", url)


def url_secrets(url: str) -> tuple[str, ...]:
    """The secret parts of a URL (password, token user, secret query values), to redact
    wherever they might be echoed."""
    found: list[str] = []
    if "://" in url:
        authority = url.split("://", 1)[1].partition("/")[0]
        if "@" in authority:
            creds = authority.rsplit("@", 1)[0]
            user, has_password, password = creds.partition(":")
            found.append(password if has_password else user)
    for match in _SECRET_QUERY.finditer(url):
        value = url[match.end(1) : match.end()]
        found.append(value)
    return tuple(s for s in found if len(s) >= 4)
