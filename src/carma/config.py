"""The paper's four configurations as named values, and the one config object of a run."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Any

from carma.errors import ConfigError
from carma.memory.grounding import parse_write_rule
from carma.reasoner.base import ReasonerSpec, parse_spec
from carma.redaction import redact_url
from carma.runfolder import default_memory_url
from carma.types import Configuration

if TYPE_CHECKING:
    from carma.perception.sources import Input

__all__ = ["Configuration", "MemoryConfig", "ReasonerConfig", "RunConfig"]

#: Longest ``--timeout`` (one request's deadline): an hour; ``inf`` or ``nan`` is refused.
MAX_TIMEOUT_S = 3600.0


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
    def parsed(self) -> ReasonerSpec:
        """The spec parsed once (:func:`carma.reasoner.base.parse_spec`): name, argument, traits."""
        return parse_spec(self.spec)

    @property
    def name(self) -> str:
        """The backend: ``openai`` of ``openai:gpt-4o``."""
        return self.parsed.name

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
        return self.url or default_memory_url(out)


@dataclass(frozen=True)
class RunConfig:
    """Everything that determines one pipeline run; saved into ``run.json``.

    Attributes:
        scene: the input as given (a dataset scene folder, a video, ``camera:0``, a URL, …), or
            resolved (:attr:`input`; the pipeline resolves it once and carries the result).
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

    scene: Path | str | Input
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
        parse_write_rule(self.write_rule)

    @property
    def input(self) -> Input:
        """The scene as a typed :class:`~carma.perception.sources.Input`: its kind (video,
        camera, bag, dataset scene…), what that kind is (live, depth, raw) and its checked
        source options. The pipeline resolves it once and carries it as ``scene``
        (``replace(config, scene=config.input)``): nothing downstream parses the string again."""
        from carma.perception.sources import Input, resolve_input

        if isinstance(self.scene, Input):
            return self.scene
        return resolve_input(self.scene, **self.source_options)

    @property
    def memory_url(self) -> str:
        return self.memory.url_for(self.out)

    def to_json(self) -> dict[str, Any]:
        """``run.json``'s ``config``: the reasoner's settings nested, the Memory as its (redacted) URL."""
        data: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            data[f.name] = _jsonable(value)
        data["scene"] = str(self.scene)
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
