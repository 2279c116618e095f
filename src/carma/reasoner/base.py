"""The reasoner interface: one prompt in, one grounded answer out.

Every backend (``openai:``, ``gemini:``, ``replay:``, ``local``) implements
:meth:`Reasoner.answer`. Backends that talk to a model subclass :class:`TextReasoner`, which
turns raw answer text into a validated triplet and retries invalid answers, so that the
grounding rules live in one place.
"""

from __future__ import annotations

import logging
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

from carma.errors import ConfigError, VLMResponseError
from carma.reasoner.parse import parse_answer
from carma.reasoner.prompt import Prompt
from carma.registry import NoOptions, Registry
from carma.types import Triplet

F = TypeVar("F", bound=Callable[..., Any])

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Completion:
    """What a model returned for one request, with its accounting."""

    text: str
    tokens_in: int = 0
    tokens_out: int = 0
    cached: bool = False
    attempts: int = 1
    model: str = ""


@dataclass(frozen=True)
class ReasonerAnswer:
    """The outcome of one reasoner call.

    ``triplet`` is ``None`` when the backend has nothing new to say ("no change": a replay
    of a prompt that was not recorded). ``evidence`` explains a computed answer (the local
    reasoner's hands, distances, motion); ``raw`` is the model's text.
    """

    triplet: Triplet | None
    raw: str = ""
    latency_s: float = 0.0
    tokens_in: int = 0
    tokens_out: int = 0
    images: int = 0
    cached: bool = False
    attempts: int = 1
    confidence: float | None = None
    evidence: dict[str, Any] = field(default_factory=dict)


class Reasoner(ABC):
    """A backend that answers :class:`Prompt` s. Thread-safe: calls for different persons
    of one frame may run concurrently."""

    #: The spec string that selected this backend (``openai:gpt-4o``); shown in run.json.
    spec: str = ""

    #: Secrets this backend holds (API key, URL credentials): redacted from every answer,
    #: error and log line before anything stores or shows them (:meth:`redact`).
    secrets: tuple[str, ...] = ()

    #: Whether answers depend on the prompts asked before (state kept between calls). A
    #: resumed run asks a stateful backend the journal's prompts again to rebuild that state.
    stateful: bool = False

    #: The answer depends on nothing but the prompt's content (images, captions, label,
    #: previous triplet): not on ``Prompt.context`` nor on which prompts came before. The
    #: pipeline then asks prompts of later frames before earlier ones are answered
    #: (:mod:`carma.pipeline.dispatch`). A ``stateful`` backend leaves it off.
    order_independent: bool = False

    def redact(self, text: str) -> str:
        """``text`` without this backend's secrets (and anything shaped like a key)."""
        from carma.redaction import redact

        return redact(text, self.secrets)

    @abstractmethod
    def answer(self, prompt: Prompt) -> ReasonerAnswer:
        """Answer one prompt.

        Raises:
            VLMResponseError: the answer stayed invalid after the retries.
            ReasonerError: the backend could not be reached (after its retries).
        """

    def preflight(self) -> None:  # noqa: B027 - optional hook
        """Check, before the first frame, that the backend can answer at all (server
        reachable, key accepted); raises :class:`~carma.errors.ReasonerError` with one line
        saying what failed. The default (no server) has nothing to check."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release connections; the default has none."""

    def __enter__(self) -> Reasoner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


#: Most re-asks of one prompt whose answers do not validate (``invalid_retries``).
MAX_INVALID_RETRIES = 10


class TextReasoner(Reasoner):
    """A reasoner backed by a model that answers in text: parsing, grounding, retries.

    Subclasses implement :meth:`complete`; transport retries (429, 5xx, timeouts) belong
    there. Here an answer that does not validate (not JSON, unknown object id, unknown
    action) is asked again up to ``invalid_retries`` times, then raised.
    """

    #: A model sees only the prompt's content.
    order_independent = True

    def __init__(self, invalid_retries: int = 2) -> None:
        if not 0 <= invalid_retries <= MAX_INVALID_RETRIES:
            raise ConfigError(f"invalid_retries must be in 0..{MAX_INVALID_RETRIES}, got {invalid_retries}")
        self.invalid_retries = invalid_retries

    @abstractmethod
    def complete(self, prompt: Prompt, attempt: int) -> Completion:
        """Send the prompt and return the raw answer (``attempt`` counts invalid retries)."""

    def answer(self, prompt: Prompt) -> ReasonerAnswer:
        start = time.perf_counter()
        tokens_in = tokens_out = attempts = 0
        last_error: VLMResponseError | None = None
        for attempt in range(self.invalid_retries + 1):
            completion = self.complete(prompt, attempt)
            if completion.text:
                # A server may echo the key in the answer: gone before parsing, so no
                # error, log line, cache entry or run record can carry it on.
                completion = replace(completion, text=self.redact(completion.text))
            tokens_in += completion.tokens_in
            tokens_out += completion.tokens_out
            attempts += completion.attempts
            try:
                triplet = parse_answer(completion.text, prompt.object_ids)
            except VLMResponseError as e:
                last_error = e
                logger.info("%s: invalid answer for %s at %.3f (%s)", self.spec, prompt.person_id, prompt.timestamp, e)
                continue
            return ReasonerAnswer(
                triplet=triplet,
                raw=completion.text,
                latency_s=time.perf_counter() - start,
                tokens_in=tokens_in,
                tokens_out=tokens_out,
                images=len(prompt.objects) + len(prompt.person_images),
                cached=completion.cached,
                attempts=attempts,
            )
        assert last_error is not None  # the loop ran at least once
        raise VLMResponseError(
            f"{self.spec}: answer still invalid after {self.invalid_retries + 1} tries: {last_error}",
            body=last_error.body,
        )


@dataclass(frozen=True)
class ReasonerTraits:
    """What a reasoner backend's name means, declared where it registers (:func:`register_backend`).

    Attributes:
        remote: it asks a model server (a batch's cells then share one request budget).
        arg: what the part after ``:`` is (``"model name"``, ``"folder"``); ``None``: it takes none.
        arg_required: a spec without it is refused (``openai`` alone names no model).
        needs_mediapipe: it measures crops with MediaPipe (the ``perception`` extra).
        example: a spec to show in messages.
    """

    remote: bool = False
    arg: str | None = None
    arg_required: bool = False
    needs_mediapipe: bool = False
    example: str = ""


@dataclass(frozen=True)
class ReasonerSpec:
    """A ``--reasoner`` spec parsed once (:func:`parse_spec`): the backend's name, its argument
    (the model, a folder) and the backend's :class:`ReasonerTraits`."""

    text: str
    name: str
    arg: str
    traits: ReasonerTraits = field(compare=False, repr=False)

    def __str__(self) -> str:
        return self.text


#: Every reasoner backend by name (the part of a spec before ``:``); built-ins imported on demand
#: so that an unused backend's dependencies are never imported.
REASONERS: Registry[Reasoner] = Registry(
    "reasoner",
    builtin={
        "openai": "carma.reasoner.openai_backend",
        "azure": "carma.reasoner.azure",
        "gemini": "carma.reasoner.gemini",
        "replay": "carma.reasoner.replay",
        "local": "carma.reasoner.local",
        "test": "carma.testing.reasoner",
    },
    usage={
        "openai": "openai:MODEL",
        "azure": "azure:DEPLOYMENT",
        "gemini": "gemini:MODEL",
        "replay": "replay:DIR",
        "test": "test[:FILE]",
    },
)


def register_backend(name: str, options: type = NoOptions, traits: ReasonerTraits | None = None) -> Callable[[F], F]:
    """Register a factory ``(arg, options) -> Reasoner`` for ``name``, taking dataclass
    ``options``, with its :class:`ReasonerTraits`."""
    return REASONERS.register(name, options, traits or ReasonerTraits())


def backend_names() -> tuple[str, ...]:
    """Every backend name a spec may start with: the built-ins and those registered."""
    return REASONERS.names()


def parse_spec(spec: str | ReasonerSpec) -> ReasonerSpec:
    """``openai:gpt-4o`` as a :class:`ReasonerSpec`; an unknown backend (the message lists the
    registered ones) or a missing model or folder is a one-line :class:`ConfigError`."""
    if isinstance(spec, ReasonerSpec):
        return spec
    head, sep, arg = spec.partition(":")
    name, arg = head.strip().lower(), arg.strip()
    traits = REASONERS.entry(name).traits or ReasonerTraits()
    if traits.arg_required and not arg:
        example = f", e.g. {traits.example}" if traits.example else ""
        raise ConfigError(f"reasoner {spec!r} needs a {traits.arg or 'argument'}{example}")
    if sep and not arg and traits.arg is not None:
        raise ConfigError(f"reasoner {spec!r} needs a {traits.arg} after ':' (or plain {name!r})")
    return ReasonerSpec(spec, name, arg, traits)


def get_reasoner(spec: str, context: Mapping[str, Any] | None = None, **options: Any) -> Reasoner:
    """Build the backend a spec names: ``local``, ``openai:gpt-4o``, ``gemini:…``, ``replay:DIR``.

    ``options`` are the backend's own (``base_url``, ``timeout_s``, ``temperature``, …; see
    its options dataclass): an unknown one is a :class:`ConfigError`. ``context`` (``scene``,
    ``cache_dir``) is what the caller knows of the run; a backend takes what its options declare.
    """
    parsed = parse_spec(spec)
    reasoner = REASONERS.create(parsed.name, parsed.arg, context=context, **options)
    reasoner.spec = parsed.text
    return reasoner
