"""carma's own retry loop around one HTTP request to a model server.

Why our own and not the SDK's: the SDK's retries are invisible to us (we could not count
attempts, cap the total wait across them, make the jitter reproducible or test the loop
without sleeping). So the SDK runs with ``max_retries=0`` and every attempt passes through
:meth:`Transport.call`, which

* retries rate limits (429), server errors (5xx, 408, 409), timeouts and connection errors
  with exponential backoff and jitter drawn from a seedable RNG,
* honours ``Retry-After`` (seconds or an HTTP date) and ``retry-after-ms`` when the server
  sends them,
* caps the total time spent waiting (``max_total_wait_s``), so a storm of 429s cannot
  stall a run for an hour,
* never retries what retrying cannot fix (400, 401, 403, 404, 422, other 4xx): those raise
  :class:`TransportError` at once, with a one-line message and the status code,
* redacts secrets (the API key, bearer tokens, ``sk-…`` strings) from every message it
  logs or raises, even when a server echoes them back in an error body.

Time is injected (``sleep``, ``clock``, ``wall``) so tests exercise the loop against a real
HTTP server without really sleeping.
"""

from __future__ import annotations

import contextlib
import email.utils
import ipaddress
import logging
import math
import random
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar
from urllib.parse import urlsplit

from carma.errors import ConfigError, ReasonerError
from carma.reasoner.limits import Budget
from carma.redaction import redact

logger = logging.getLogger(__name__)

T = TypeVar("T")

#: Most retries of one request (``max_retries``): a server that never answers costs a bounded time.
MAX_RETRIES = 20

#: Statuses worth another try: request timeout, conflict (OpenAI's lock timeouts), rate limit.
RETRY_STATUSES = frozenset({408, 409, 429})

#: When false, only loopback servers may be contacted. Tests set it false (see
#: ``tests/reasoner/conftest.py``) so that no test can ever reach a real API, whatever
#: the environment holds; the idea is pydantic-ai's ``ALLOW_MODEL_REQUESTS``.
ALLOW_REMOTE_REQUESTS = True


class TransportError(ReasonerError):
    """The server could not be reached, refused the request, or kept failing.

    ``status`` is the last HTTP status (``None`` for timeouts and connection errors),
    ``attempts`` the requests made, ``retriable`` whether the last failure was transient
    (the retries or the wait budget ran out) rather than final.
    """

    def __init__(self, message: str, *, status: int | None = None, attempts: int = 0, retriable: bool = False) -> None:
        super().__init__(message)
        self.status = status
        self.attempts = attempts
        self.retriable = retriable


class EndpointUnavailable(TransportError):
    """The circuit breaker is open: the endpoint failed too many requests in a row (connection
    errors, timeouts, 5xx, broken bodies), so no further request is made. A run stops on it."""


class CircuitBreaker:
    """Counts failed requests in a row over every call of a backend (all its threads); at
    ``threshold`` it opens and every call fails at once with :class:`EndpointUnavailable`.

    A reachable but failing endpoint otherwise costs each prompt its full retries with
    backoff, for as many prompts as the recording has. A success closes it again. Rate
    limits (429) are the server working as meant and do not count; nor do final errors
    (400, 401), which fail their prompt at once anyway.
    """

    def __init__(self, threshold: int = 8) -> None:
        if threshold < 1:
            raise ConfigError(f"circuit breaker threshold must be >= 1, got {threshold}")
        self.threshold = threshold
        self._lock = threading.Lock()
        self._failures = 0
        self._last = ""

    @property
    def is_open(self) -> bool:
        with self._lock:
            return self._failures >= self.threshold

    def success(self) -> None:
        with self._lock:
            self._failures = 0

    def failure(self, message: str) -> bool:
        """Record one failed request; whether the breaker is open now."""
        with self._lock:
            self._failures += 1
            self._last = message
            return self._failures >= self.threshold

    def error(self) -> EndpointUnavailable:
        with self._lock:
            n, last = self._failures, self._last
        return EndpointUnavailable(
            f"{last}: endpoint failing, {n} requests in a row failed",
            retriable=True,
        )


class ResponseTooLarge(Exception):
    """A response body over the backend's size limit, decompressed or not, or in an encoding
    carma does not decode (read no further, not retried)."""


class BadResponse(Exception):
    """A 2xx response that is not what the API promises (not JSON, not a completion).

    Raised by backends from inside the retried function: usually a proxy's error page or
    a server restarting, so it is retried like a 5xx.
    """


@dataclass(frozen=True)
class Failure:
    """How :func:`classify_openai_error` sees one failed attempt."""

    retriable: bool
    message: str
    status: int | None = None
    retry_after_s: float | None = None


@dataclass(frozen=True)
class RetryPolicy:
    """Backoff parameters.

    Delay before retry ``n`` (1-based) is ``min(max_delay_s, base_delay_s * 2**(n-1))``
    reduced by up to ``jitter`` (a fraction) at random, so that threads hit by the same 429
    do not come back in lockstep. A server's ``Retry-After`` replaces the computed delay.
    """

    max_retries: int = 4
    base_delay_s: float = 0.5
    max_delay_s: float = 30.0
    max_total_wait_s: float = 120.0
    jitter: float = 0.25
    seed: int | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.max_retries <= MAX_RETRIES:
            raise ConfigError(f"max_retries must be in 0..{MAX_RETRIES}, got {self.max_retries}")
        delays = (self.base_delay_s, self.max_delay_s, self.max_total_wait_s)
        if not all(math.isfinite(d) and d >= 0 for d in delays):
            raise ConfigError("retry delays must be finite and >= 0")
        if not 0 <= self.jitter <= 1:
            raise ConfigError(f"jitter must be in 0..1, got {self.jitter}")


@dataclass
class CallStats:
    """Accounting of one :meth:`Transport.call`: requests made, time spent, time waited."""

    attempts: int = 0
    latency_s: float = 0.0
    waited_s: float = 0.0
    statuses: list[int | None] = field(default_factory=list)


def parse_retry_after(headers: Mapping[str, str] | None, *, now: float | None = None) -> float | None:
    """Seconds the server asks us to wait, from ``retry-after-ms`` or ``Retry-After``.

    ``Retry-After`` may be a number of seconds or an HTTP date (RFC 9110 §10.2.3); a date
    in the past means "now" (0). Unparseable or negative values are ignored (``None``).
    ``now`` is the wall-clock time (epoch seconds) dates are measured from.
    """
    if not headers:
        return None
    lowered = {str(k).lower(): str(v) for k, v in headers.items()}
    for name, divisor in (("retry-after-ms", 1000.0), ("retry-after", 1.0)):
        value = lowered.get(name)
        if value is None:
            continue
        try:
            seconds = float(value.strip()) / divisor
        except ValueError:
            continue
        if math.isnan(seconds) or seconds < 0:
            return None
        return seconds
    value = lowered.get("retry-after")
    if value is None:
        return None
    try:
        when = email.utils.parsedate_to_datetime(value.strip())
    except (TypeError, ValueError, IndexError, OverflowError):
        return None
    if when.tzinfo is None:  # RFC 9110 dates are GMT; a zone-less one is taken as such
        return None
    reference = time.time() if now is None else now
    return max(0.0, when.timestamp() - reference)


def one_line(text: str, limit: int = 300) -> str:
    """Collapse whitespace and cut, so a server's HTML error page stays one log line."""
    flat = " ".join(str(text).split())
    return flat if len(flat) <= limit else flat[: limit - 1] + "…"


def is_loopback_url(url: str) -> bool:
    """Whether ``url`` points at this machine (``localhost``, ``127.0.0.0/8``, ``::1``)."""
    host = (urlsplit(url).hostname or "").strip("[]").lower()
    if host == "localhost" or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_request_allowed(url: str) -> None:
    """Raise if remote requests are disabled (tests) and ``url`` is not loopback."""
    if not ALLOW_REMOTE_REQUESTS and not is_loopback_url(url):
        raise ReasonerError(f"remote model requests are disabled (ALLOW_REMOTE_REQUESTS=False); refused {url}")


def _error_message_from_body(body: object) -> str:
    """The human part of an OpenAI-style error body (``{"error": {"message": …}}``)."""
    if isinstance(body, Mapping):
        inner = body.get("error", body)
        if isinstance(inner, Mapping):
            message = inner.get("message")
            if isinstance(message, str) and message:
                return message
        elif isinstance(inner, str) and inner:
            return inner
        message = body.get("message")
        if isinstance(message, str) and message:
            return message
    if isinstance(body, str):
        return body
    return ""


def classify_openai_error(exc: BaseException, *, now: float | None = None) -> Failure | None:
    """Map an ``openai`` SDK exception to a :class:`Failure`; ``None`` if it is not one.

    Unknown exceptions are not ours to retry (``None``): they propagate unchanged, since
    they are bugs rather than transport trouble.
    """
    import openai

    if isinstance(exc, BadResponse):
        return Failure(True, one_line(str(exc)))
    cause = exc.__cause__ or exc.__context__
    if isinstance(exc, ResponseTooLarge) or isinstance(cause, ResponseTooLarge):
        return Failure(False, one_line(str(exc if isinstance(exc, ResponseTooLarge) else cause)))
    if isinstance(exc, openai.APITimeoutError):
        return Failure(True, "request timed out")
    if isinstance(exc, openai.APIConnectionError):
        detail = f" ({type(cause).__name__})" if cause is not None else ""
        return Failure(True, f"connection error{detail}")
    if isinstance(exc, openai.APIStatusError):
        status = exc.status_code
        headers = dict(exc.response.headers) if exc.response is not None else {}
        detail = _error_message_from_body(exc.body) or (exc.response.reason_phrase if exc.response is not None else "")
        retriable = status in RETRY_STATUSES or status >= 500
        return Failure(retriable, one_line(detail), status, parse_retry_after(headers, now=now))
    if isinstance(exc, openai.APIResponseValidationError):
        # A 2xx whose body is not a chat completion: a proxy's error page or a broken server.
        return Failure(True, "response is not a chat completion", getattr(exc, "status_code", None))
    return None


#: The deadline of the request the current thread is sending (monotonic seconds), read by
#: every socket operation of a bounded client's connections.
_request_deadline = threading.local()


def _remaining(timeout: float | None) -> float | None:
    """The socket timeout for one read/write: the smaller of ``timeout`` and what is left
    of the current request's deadline (raising once nothing is left)."""
    import httpcore

    end = getattr(_request_deadline, "at", None)
    if end is None:
        return timeout
    left = end - time.monotonic()
    if left <= 0:
        raise httpcore.ReadTimeout("request not complete within its deadline")
    return left if timeout is None else min(timeout, left)


def _deadline_backend(inner: Any) -> Any:
    """A network backend whose sockets never wait past the current request's deadline: a
    server that drips its status line or headers byte by byte times out like one that stalls."""
    import httpcore

    class Stream(httpcore.NetworkStream):
        def __init__(self, stream: Any) -> None:
            self._stream = stream

        def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
            return bytes(self._stream.read(max_bytes, _remaining(timeout)))

        def write(self, buffer: bytes, timeout: float | None = None) -> None:
            self._stream.write(buffer, _remaining(timeout))

        def close(self) -> None:
            self._stream.close()

        def start_tls(self, ssl_context: Any, server_hostname: str | None = None, timeout: float | None = None) -> Any:
            return Stream(self._stream.start_tls(ssl_context, server_hostname, _remaining(timeout)))

        def get_extra_info(self, info: str) -> Any:
            return self._stream.get_extra_info(info)

    class Backend(httpcore.NetworkBackend):
        def connect_tcp(
            self,
            host: str,
            port: int,
            timeout: float | None = None,
            local_address: str | None = None,
            socket_options: Any = None,
        ) -> Any:
            return Stream(inner.connect_tcp(host, port, _remaining(timeout), local_address, socket_options))

        def connect_unix_socket(self, path: str, timeout: float | None = None, socket_options: Any = None) -> Any:
            return Stream(inner.connect_unix_socket(path, _remaining(timeout), socket_options))

        def sleep(self, seconds: float) -> None:
            inner.sleep(seconds)

    return Backend()


#: Content encodings carma decodes itself (bounded); zlib's ``wbits`` for each.
_ENCODINGS = {"gzip": 16 + zlib.MAX_WBITS, "x-gzip": 16 + zlib.MAX_WBITS, "deflate": zlib.MAX_WBITS}

#: Redirects followed within one origin (scheme, host, port) before giving up.
MAX_REDIRECTS = 5


def _inflate(chunks: Iterable[bytes], encoding: str, max_bytes: int) -> Iterable[bytes]:
    """``chunks`` decoded from ``encoding``, refused as soon as the output passes
    ``max_bytes``: a few KB of nested gzip never become gigabytes in memory."""
    inflater = zlib.decompressobj(_ENCODINGS[encoding])
    size = 0
    for chunk in chunks:
        data = chunk
        while data:
            try:
                out = inflater.decompress(data, max_bytes - size + 1)
            except zlib.error as e:
                raise ResponseTooLarge(f"response body not valid {encoding} ({e})") from e
            size += len(out)
            if size > max_bytes:
                raise ResponseTooLarge(f"decompressed response body over the limit of {max_bytes} bytes")
            if out:
                yield out
            data = inflater.unconsumed_tail
    out = inflater.flush(max_bytes - size + 1)
    if size + len(out) > max_bytes:
        raise ResponseTooLarge(f"decompressed response body over the limit of {max_bytes} bytes")
    if out:
        yield out


def _origin(url: Any) -> tuple[str, str, int | None]:
    return (url.scheme, url.host, url.port)


def bounded_http_client(total_s: float, max_bytes: int, **kwargs: Any) -> Any:
    """An ``httpx.Client`` whose every request has one total deadline of ``total_s`` (connect,
    status line, headers, redirects and the whole body: a server that drips its answer byte
    by byte, or redirects to itself, times out like one that stalls) and whose response
    bodies over ``max_bytes``, compressed or decompressed, are refused
    (:class:`ResponseTooLarge`) without reading further.

    Redirects are followed only within the request's origin (at most :data:`MAX_REDIRECTS`):
    a 307 to another host or port would carry the prompt's person crops there, so it is
    returned as it is (a failed request) with one log line."""
    import httpx

    kwargs["follow_redirects"] = False  # our own loop below, same origin only

    class _Body(httpx.SyncByteStream):
        def __init__(self, inner: Any, deadline: float, encodings: list[str]) -> None:
            self._inner, self._deadline, self._encodings = inner, deadline, encodings

        def __iter__(self) -> Any:
            _request_deadline.at = self._deadline  # the body may be read after handle_request returned
            chunks: Iterable[bytes] = self._raw()
            for encoding in reversed(self._encodings):  # the last applied is undone first
                chunks = _inflate(chunks, encoding, max_bytes)
            for chunk in chunks:
                if time.monotonic() > self._deadline:
                    raise httpx.ReadTimeout(f"response not complete within the {total_s:g} s deadline")
                yield chunk

        def _raw(self) -> Any:
            size = 0
            for chunk in self._inner:
                size += len(chunk)
                if size > max_bytes:
                    raise ResponseTooLarge(f"response body over the limit of {max_bytes} bytes")
                if time.monotonic() > self._deadline:
                    raise httpx.ReadTimeout(f"response not complete within the {total_s:g} s deadline")
                yield chunk

        def close(self) -> None:
            self._inner.close()

    class _Deadline(httpx.HTTPTransport):
        def __init__(self) -> None:
            super().__init__()
            # httpx has no parameter for it; httpcore's pool takes any NetworkBackend.
            self._pool._network_backend = _deadline_backend(self._pool._network_backend)

        def handle_request(self, request: httpx.Request) -> httpx.Response:
            # One deadline for the whole request, set by _Client.send before the first hop.
            deadline = getattr(_request_deadline, "request", None) or time.monotonic() + total_s
            _request_deadline.at = deadline
            request.headers["Accept-Encoding"] = ", ".join(_ENCODINGS)
            response = super().handle_request(request)
            length = response.headers.get("content-length", "")
            if length.isdigit() and int(length) > max_bytes:
                response.close()
                raise ResponseTooLarge(f"response body of {length} bytes is over the limit of {max_bytes}")
            headers = response.headers.copy()
            encodings = [e.strip().lower() for e in headers.get("content-encoding", "").split(",") if e.strip()]
            encodings = [e for e in encodings if e != "identity"]
            unknown = [e for e in encodings if e not in _ENCODINGS]
            if unknown:
                response.close()
                raise ResponseTooLarge(f"response Content-Encoding {unknown[0][:40]!r} is not one carma decodes")
            if encodings:  # decoded by _Body, bounded; httpx must not decode again
                del headers["content-encoding"]
                headers.pop("content-length", None)
            return httpx.Response(
                status_code=response.status_code,
                headers=headers,
                stream=_Body(response.stream, deadline, encodings),
                extensions=response.extensions,
            )

    class _Client(httpx.Client):
        def send(self, request: httpx.Request, **options: Any) -> httpx.Response:
            options["follow_redirects"] = False
            _request_deadline.request = time.monotonic() + total_s
            try:
                response = super().send(request, **options)
                for _ in range(MAX_REDIRECTS):
                    target = response.next_request
                    if target is None:
                        break
                    if _origin(target.url) != _origin(request.url):
                        logger.warning(
                            "%s: not following the redirect (HTTP %d) to another origin %s://%s:%s",
                            redact(str(request.url.copy_with(query=None, userinfo=b""))),
                            response.status_code,
                            *(str(part) for part in _origin(target.url)),
                        )
                        break
                    response.close()
                    response = super().send(target, **options)
                return response
            finally:
                _request_deadline.request = None

        # Like the SDK's own default client: a backend never closed still frees its sockets.
        def __del__(self) -> None:
            with contextlib.suppress(Exception):  # interpreter shutdown
                self.close()

    return _Client(transport=_Deadline(), **kwargs)


class Transport:
    """Runs one request with carma's retry policy; shared by the threads of one backend.

    Thread-safe: the only shared state is the RNG (behind a lock); each :meth:`call` keeps
    its own counters.
    """

    def __init__(
        self,
        policy: RetryPolicy | None = None,
        *,
        classify: Callable[[BaseException], Failure | None] | None = None,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
        secrets: Iterable[str] = (),
        breaker: CircuitBreaker | None = None,
        budget: Budget | None = None,
        endpoint: str = "",
    ) -> None:
        self.policy = policy or RetryPolicy()
        self.breaker = breaker
        # A budget shared with other workers (carma.reasoner.limits): every attempt holds a
        # lease of it, and a 429 pauses the endpoint for all of them, not just this thread.
        self.budget = budget
        self.endpoint = endpoint
        self._classify = classify or (lambda e: classify_openai_error(e, now=self._wall()))
        self._sleep = sleep
        self._clock = clock
        self._wall = wall
        self._secrets = tuple(s for s in secrets if s)
        self._rng = random.Random(self.policy.seed)
        self._rng_lock = threading.Lock()

    def __repr__(self) -> str:
        return f"Transport({self.policy!r})"

    def backoff(self, retry: int) -> float:
        """The computed delay before retry number ``retry`` (1-based), jitter included."""
        p = self.policy
        delay = min(p.max_delay_s, p.base_delay_s * 2.0 ** min(retry - 1, 60))
        with self._rng_lock:
            u = self._rng.random()
        return delay * (1.0 - p.jitter * u)

    def _next_wait_or_error(self, failure: Failure, stats: CallStats, what: str) -> float | TransportError:
        """The wait before the next attempt, or the error to raise instead."""
        p = self.policy
        code = f"HTTP {failure.status}" if failure.status is not None else "error"
        message = redact(f"{what}: {code}: {failure.message}", self._secrets)
        if not failure.retriable:
            logger.info("%s (not retried)", message)
            return TransportError(message, status=failure.status, attempts=stats.attempts)
        retry = stats.attempts  # the number of the retry we are about to make
        if retry > p.max_retries:
            return TransportError(
                f"{message} (gave up after {stats.attempts} attempt(s))",
                status=failure.status,
                attempts=stats.attempts,
                retriable=True,
            )
        delay = failure.retry_after_s if failure.retry_after_s is not None else self.backoff(retry)
        remaining = p.max_total_wait_s - stats.waited_s
        if delay > remaining:
            return TransportError(
                f"{message} (next wait {delay:.1f} s exceeds the remaining wait budget "
                f"{max(remaining, 0.0):.1f} s; gave up after {stats.attempts} attempt(s))",
                status=failure.status,
                attempts=stats.attempts,
                retriable=True,
            )
        logger.info("%s; retry %d/%d in %.2f s", message, retry, p.max_retries, delay)
        return delay

    def _attempt(self, fn: Callable[[], T]) -> T:
        """One request, holding a lease of the shared budget when there is one."""
        if self.budget is None:
            return fn()
        with self.budget.slot(self.endpoint):
            try:
                return fn()
            except Exception as exc:
                failure = self._classify(exc)
                if failure is not None and failure.status == 429:
                    # Paused before the lease is released, so no other worker slips a request in between.
                    wait = failure.retry_after_s if failure.retry_after_s is not None else self.policy.base_delay_s
                    self.budget.pause(self.endpoint, wait)
                raise

    def call(self, fn: Callable[[], T], *, what: str, stats: CallStats | None = None) -> T:
        """Call ``fn`` until it succeeds, fails for good, or the retries/wait budget run out.

        ``what`` names the request in messages (``openai:gpt-4o``); ``stats`` (optional)
        receives attempts, latency and waiting time, also when the call fails.

        Raises:
            TransportError: a final error, or retries / wait budget exhausted.
        """
        stats = stats if stats is not None else CallStats()
        start = self._clock()
        breaker = self.breaker
        try:
            while True:
                if breaker is not None and breaker.is_open:
                    raise breaker.error()
                stats.attempts += 1
                try:
                    result = self._attempt(fn)
                except Exception as exc:
                    failure = self._classify(exc)
                    if failure is None:
                        raise
                    # Keep the SDK's exception as the cause only when it carries no server
                    # body (timeouts, connection errors): a body may quote the key back.
                    cause = exc if failure.status is None else None
                else:
                    stats.statuses.append(200)
                    if breaker is not None:
                        breaker.success()
                    return result
                # Out of the ``except`` block on purpose: what we raise gets no implicit
                # ``__context__`` holding the SDK's exception (and its unredacted body).
                stats.statuses.append(failure.status)
                if breaker is not None and failure.retriable and failure.status != 429:
                    code = f"HTTP {failure.status}: " if failure.status is not None else ""
                    if breaker.failure(redact(f"{what}: {code}{failure.message}", self._secrets)):
                        raise breaker.error() from cause
                error = self._next_wait_or_error(failure, stats, what)
                if isinstance(error, TransportError):
                    raise error from cause
                self._sleep(error)
                stats.waited_s += error
        finally:
            stats.latency_s = self._clock() - start
