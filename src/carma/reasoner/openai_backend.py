"""``openai:MODEL``: the Action Reasoner through the official ``openai`` SDK.

The same backend talks to any OpenAI-compatible server (vLLM, Ollama, llama.cpp server,
LM Studio) when given ``base_url``; :mod:`carma.reasoner.gemini` is this backend pointed at
Google's compatibility endpoint. Example::

    from carma.reasoner import get_reasoner
    reasoner = get_reasoner("openai:gpt-4o", cache_dir="out/cache")           # OPENAI_API_KEY
    local = get_reasoner("openai:qwen2.5-vl", base_url="http://127.0.0.1:8000/v1")

Design points, and why:

* The API key comes only from the environment (``OPENAI_API_KEY``, or the variable named by
  ``api_key_env``) and is never logged, stored, shown in a repr or echoed in an error: a
  server's error body is redacted before it becomes a message.
* Structured output: the request asks for ``ANSWER_SCHEMA`` as a strict ``json_schema``;
  servers differ, so a 400/422 steps down to ``json_object`` and then to no
  ``response_format`` (the prompt asks for JSON anyway). The level that worked is
  remembered for the backend's lifetime, so only the first call pays for the probe.
* Retries are carma's (:mod:`carma.reasoner.transport`), the SDK's are off.
* One SDK client is shared by the threads of a run (the SDK's HTTP client is thread-safe);
  the little mutable state here (format level, usage totals) sits behind a lock.
* The response cache (:mod:`carma.reasoner.cache`) stores only answers that validated.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from typing_extensions import Self  # typing.Self is 3.11+
from carma.errors import ConfigError, ReasonerError
from carma.reasoner.base import Completion, ReasonerAnswer, ReasonerTraits, TextReasoner, register_backend
from carma.reasoner.cache import ResponseCache
from carma.reasoner.limits import Budget, current_budget
from carma.reasoner.prompt import ANSWER_SCHEMA, Prompt
from carma.reasoner.transport import (
    BadResponse,
    CallStats,
    CircuitBreaker,
    RetryPolicy,
    Transport,
    TransportError,
    bounded_http_client,
    check_request_allowed,
    classify_openai_error,
)
from carma.redaction import redact, redact_url, url_secrets
from carma.registry import as_kwargs

logger = logging.getLogger(__name__)

#: ``response_format`` levels, most to least structured.
RESPONSE_FORMATS = ("json_schema", "json_object", "none")

#: Largest response body accepted (a chat completion with one answer is ~1 kB).
MAX_RESPONSE_BYTES = 1_000_000

#: Deadline of the check before the first frame (``preflight``): reachable servers answer at once.
PREFLIGHT_TIMEOUT_S = 5.0

#: Sent as the key to servers that want none (most local servers ignore it).
PLACEHOLDER_KEY = "not-needed"


@dataclass(frozen=True)
class Usage:
    """Running totals of one backend: what a run cost and how often the network failed.

    ``requests`` counts HTTP requests (retries and format probes included), ``calls``
    answered prompts, ``cache_hits`` prompts answered from the cache with no request.
    """

    calls: int = 0
    requests: int = 0
    cache_hits: int = 0
    tokens_in: int = 0
    tokens_out: int = 0
    images: int = 0
    waited_s: float = 0.0
    failures: int = 0


def _response_format(level: str) -> dict[str, Any] | None:
    if level == "json_schema":
        return {
            "type": "json_schema",
            "json_schema": {"name": "carma_answer", "schema": ANSWER_SCHEMA, "strict": True},
        }
    if level == "json_object":
        return {"type": "json_object"}
    return None


class OpenAIBackend(TextReasoner):
    """Chat completions with the prompt's images, against OpenAI or a compatible server.

    Args:
        model: the model name the server knows (``gpt-4o``, ``qwen2.5-vl-7b``).
        base_url: an OpenAI-compatible server (``http://127.0.0.1:8000/v1``); with it the
            key is optional. Default: ``OPENAI_BASE_URL`` or OpenAI's API.
        api_key_env: environment variable(s) holding the key, first non-empty wins.
        timeout_s: per-request deadline: connect, headers and the whole body.
        max_retries: transport retries after the first attempt (429, 5xx, timeouts).
        temperature: sampling temperature; ``None`` leaves it to the server (models that
            accept only their default).
        max_tokens: cap on the answer's tokens, ``None`` for the server's default.
        cache_dir: folder of the response cache; ``None`` disables it.
        response_format: the first structured-output level to try (see module docs).
        invalid_retries: re-asks when an answer does not validate.
        max_response_bytes: larger response bodies are refused unread (not retried).
        retry_policy: backoff parameters (overrides ``max_retries`` when given).
        budget: the endpoint's requests-per-minute and in-flight budget shared with other
            workers (:mod:`carma.reasoner.limits`); default: the one installed in this process.
        sleep, clock: injectable time, for tests.
        breaker_threshold: failed requests in a row (all threads) after which every call
            fails at once (:class:`~carma.reasoner.transport.CircuitBreaker`); more than one
            prompt's retries, so one unlucky prompt does not stop a run.
    """

    provider: ClassVar[str] = "openai"
    key_env: ClassVar[tuple[str, ...]] = ("OPENAI_API_KEY",)
    base_url_env: ClassVar[str | None] = "OPENAI_BASE_URL"
    default_base_url: ClassVar[str] = "https://api.openai.com/v1"

    def __init__(
        self,
        model: str,
        *,
        base_url: str | None = None,
        api_key_env: str | tuple[str, ...] | None = None,
        timeout_s: float = 60.0,
        max_retries: int = 4,
        temperature: float | None = 0.0,
        max_tokens: int | None = None,
        cache_dir: str | os.PathLike[str] | None = None,
        response_format: str = "json_schema",
        invalid_retries: int = 2,
        max_response_bytes: int = MAX_RESPONSE_BYTES,
        retry_policy: RetryPolicy | None = None,
        budget: Budget | None = None,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
        breaker_threshold: int = 8,
    ) -> None:
        super().__init__(invalid_retries=invalid_retries)
        model = (model or "").strip()
        if not model:
            raise ConfigError(f"{self.provider}: needs a model name, e.g. {self.provider}:{self._example_model()}")
        if timeout_s is None or not timeout_s > 0:
            raise ConfigError(f"timeout_s must be > 0, got {timeout_s!r}")
        if response_format not in RESPONSE_FORMATS:
            raise ConfigError(f"response_format must be one of {', '.join(RESPONSE_FORMATS)}, got {response_format!r}")
        if invalid_retries < 0:
            raise ConfigError(f"invalid_retries must be >= 0, got {invalid_retries}")
        self.model = model
        self.spec = f"{self.provider}:{model}"
        explicit_url = base_url or (os.environ.get(self.base_url_env) if self.base_url_env else None)
        self.base_url = (explicit_url or self.default_base_url).rstrip("/")
        if not self.base_url.startswith(("http://", "https://")):
            raise ConfigError(f"base_url must start with http:// or https://, got {redact_url(self.base_url)!r}")
        envs = (api_key_env,) if isinstance(api_key_env, str) else (api_key_env or self.key_env)
        key = next((os.environ[name] for name in envs if os.environ.get(name, "").strip()), "").strip()
        if not key:
            if not explicit_url:
                raise ConfigError(
                    f"{self.spec} needs an API key: set {' or '.join(envs)} "
                    f"(or give base_url for a local OpenAI-compatible server)"
                )
            key = PLACEHOLDER_KEY
        #: Where answers come from, as the cache records it (credentials redacted).
        self.endpoint = redact_url(self.base_url)
        self.timeout_s = float(timeout_s)
        if max_response_bytes < 1:
            raise ConfigError(f"max_response_bytes must be >= 1, got {max_response_bytes}")
        self.max_response_bytes = int(max_response_bytes)
        self.temperature = temperature
        self.max_tokens = max_tokens
        self.cache = ResponseCache(cache_dir) if cache_dir is not None else None
        policy = retry_policy or RetryPolicy(max_retries=max_retries)
        self._secrets = ((key,) if key != PLACEHOLDER_KEY else ()) + url_secrets(self.base_url)
        self.secrets = self._secrets
        self.transport = Transport(
            policy,
            sleep=sleep,
            clock=clock,
            secrets=self._secrets,
            breaker=CircuitBreaker(breaker_threshold),
            budget=budget or current_budget(),
            endpoint=self.endpoint,
        )
        self._format = response_format
        self._lock = threading.Lock()
        self._usage = Usage()
        self._client = self._make_client(key)

    @classmethod
    def _example_model(cls) -> str:
        return "gpt-4o"

    def _make_client(self, key: str) -> Any:
        # Redirects: followed within the server's origin only (bounded_http_client).
        http = bounded_http_client(self.timeout_s, self.max_response_bytes, timeout=self.timeout_s)
        client = self._new_client(key, http)
        # Touch the lazily built resources once here, so threads never race to build them.
        _ = client.chat.completions
        return client

    def _new_client(self, key: str, http: Any) -> Any:
        """The SDK's client for this server (a preset with its own URL scheme overrides it)."""
        import openai

        return openai.OpenAI(
            api_key=key, base_url=self.base_url, timeout=self.timeout_s, max_retries=0, http_client=http
        )

    def __enter__(self) -> Self:  # narrows the base class's return type for ``with`` users
        return self

    def __repr__(self) -> str:
        cache = str(self.cache.root) if self.cache else None
        return (
            f"{type(self).__name__}(spec={self.spec!r}, base_url={redact_url(self.base_url)!r}, "
            f"timeout_s={self.timeout_s}, max_retries={self.transport.policy.max_retries}, "
            f"temperature={self.temperature}, response_format={self._format!r}, cache_dir={cache!r})"
        )

    # -- accounting -----------------------------------------------------------------
    def usage(self) -> Usage:
        """A snapshot of the running totals."""
        with self._lock:
            return self._usage

    def _add_usage(self, **delta: float) -> None:
        with self._lock:
            current = self._usage
            self._usage = replace(current, **{k: getattr(current, k) + v for k, v in delta.items()})

    @property
    def response_format(self) -> str:
        """The structured-output level in use (may have stepped down after a 400)."""
        with self._lock:
            return self._format

    def preflight(self) -> None:
        """One ``GET /models`` with a short deadline, no retries: an unreachable server, a
        refused key or a failing server stops the run here, before the first frame. A server
        without that route (404, 405, or 501 as Python's ``http.server`` answers a method it
        lacks) answered, which is all this asks."""
        check_request_allowed(self.base_url)
        failure: Any = None
        try:
            self._client.with_options(timeout=min(self.timeout_s, PREFLIGHT_TIMEOUT_S)).models.list()
        except Exception as exc:
            failure = classify_openai_error(exc)
            if failure is None:
                raise
        if failure is None or failure.status in (404, 405, 501):
            return
        code = f"HTTP {failure.status}: " if failure.status is not None else ""
        what = (
            "key refused" if failure.status in (401, 403) else "cannot reach" if failure.status is None else "failing"
        )
        raise ReasonerError(
            redact(f"{self.spec}: {what} {self.endpoint}: {code}{failure.message} (checked before the first frame)",
                   self._secrets)
        )  # fmt: skip

    # -- the request ------------------------------------------------------------------
    def answer(self, prompt: Prompt) -> ReasonerAnswer:
        """Answer from the cache if it holds this prompt, else ask the model; cache valid answers."""
        try:
            result = super().answer(prompt)
        except Exception:
            self._add_usage(failures=1)
            raise
        if result.cached:
            self._add_usage(calls=1, cache_hits=1)
            return result
        self._add_usage(calls=1, tokens_in=result.tokens_in, tokens_out=result.tokens_out, images=result.images)
        if self.cache is not None:
            try:
                self.cache.put(
                    self.spec,
                    self.model,
                    prompt,
                    result.raw,
                    tokens_in=result.tokens_in,
                    tokens_out=result.tokens_out,
                    endpoint=self.endpoint,
                )
            except OSError as e:  # a full disk must not fail the run: the answer is good
                logger.warning("%s: cannot write the response cache (%s)", self.spec, e.strerror or e)
        return result

    def complete(self, prompt: Prompt, attempt: int) -> Completion:
        """One answer text: the cached one on the first try if there is one, else a request."""
        if attempt == 0 and self.cache is not None:
            entry = self.cache.get(self.spec, self.model, prompt, self.endpoint)
            if entry is not None:
                logger.debug("%s: cache hit for %s at %.3f", self.spec, prompt.person_id, prompt.timestamp)
                return Completion(text=entry.text, cached=True, attempts=0, model=self.model)
        return self._request(prompt)

    def _request(self, prompt: Prompt) -> Completion:
        check_request_allowed(self.base_url)
        messages = prompt.openai_messages()
        stats = CallStats()
        level = self.response_format
        try:
            while True:
                try:
                    response = self.transport.call(
                        functools.partial(self._create, messages, level),
                        what=self.spec,
                        stats=stats,
                    )
                except TransportError as e:
                    lower = self._lower_format(level)
                    if e.status in (400, 422) and lower is not None:
                        logger.warning(
                            "%s: server rejected response_format %s (HTTP %s); trying %s",
                            self.spec,
                            level,
                            e.status,
                            lower,
                        )
                        level = lower
                        continue
                    raise
                break
        finally:
            self._add_usage(requests=stats.attempts, waited_s=stats.waited_s)
        with self._lock:
            if RESPONSE_FORMATS.index(level) > RESPONSE_FORMATS.index(self._format):
                logger.info("%s: using response_format %s from now on", self.spec, level)
                self._format = level
        return self._completion(response, stats)

    @staticmethod
    def _lower_format(level: str) -> str | None:
        i = RESPONSE_FORMATS.index(level)
        return RESPONSE_FORMATS[i + 1] if i + 1 < len(RESPONSE_FORMATS) else None

    def _create(self, messages: list[dict[str, Any]], level: str) -> Any:
        kwargs: dict[str, Any] = {"model": self.model, "messages": messages}
        fmt = _response_format(level)
        if fmt is not None:
            kwargs["response_format"] = fmt
        if self.temperature is not None:
            kwargs["temperature"] = self.temperature
        if self.max_tokens is not None:
            kwargs["max_tokens"] = self.max_tokens
        try:
            response = self._client.chat.completions.create(**kwargs)
        except json.JSONDecodeError as e:
            raise BadResponse(f"response body is not JSON ({e.msg} at {e.pos})") from None
        if not hasattr(response, "choices"):
            raise BadResponse(f"response is a {type(response).__name__}, not a chat completion")
        return response

    def _completion(self, response: Any, stats: CallStats) -> Completion:
        choices = getattr(response, "choices", None) or []
        if not choices:
            logger.info("%s: response without choices", self.spec)
            text = ""
        else:
            choice = choices[0]
            message = getattr(choice, "message", None)
            text = (getattr(message, "content", None) or "") if message is not None else ""
            refusal = getattr(message, "refusal", None)
            if refusal:
                logger.info("%s: model refused: %s", self.spec, redact(str(refusal), self._secrets)[:200])
            if getattr(choice, "finish_reason", None) == "length":
                logger.info("%s: answer cut at max tokens", self.spec)
        usage = getattr(response, "usage", None)
        tokens_in = int(getattr(usage, "prompt_tokens", 0) or 0) if usage is not None else 0
        tokens_out = int(getattr(usage, "completion_tokens", 0) or 0) if usage is not None else 0
        return Completion(
            text=text,
            tokens_in=tokens_in,
            tokens_out=tokens_out,
            attempts=stats.attempts,
            model=str(getattr(response, "model", "") or self.model),
        )

    def close(self) -> None:
        self._client.close()


_INTERNAL = {"internal": True}


@dataclass(frozen=True)
class OpenAIOptions:
    """The options of the ``openai`` and ``gemini`` backends (see :class:`OpenAIBackend`);
    ``None`` is the backend's default."""

    base_url: str | None = None
    api_key_env: str | None = None
    timeout_s: float | None = None
    max_retries: int | None = None
    temperature: float | None = None
    max_tokens: int | None = None
    cache_dir: Path | None = None
    response_format: str | None = None
    invalid_retries: int | None = None
    max_response_bytes: int | None = None
    breaker_threshold: int | None = None
    # For tests and the batch engine, not the command line:
    retry_policy: RetryPolicy | None = field(default=None, metadata=_INTERNAL)
    budget: Budget | None = field(default=None, metadata=_INTERNAL)
    sleep: Callable[[float], None] | None = field(default=None, metadata=_INTERNAL)
    clock: Callable[[], float] | None = field(default=None, metadata=_INTERNAL)


@register_backend(
    "openai",
    options=OpenAIOptions,
    traits=ReasonerTraits(remote=True, arg="model name", arg_required=True, example="openai:gpt-4o"),
)
def _factory(arg: str, options: OpenAIOptions) -> OpenAIBackend:
    return OpenAIBackend(arg, **as_kwargs(options))
