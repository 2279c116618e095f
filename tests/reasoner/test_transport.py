"""carma's retry loop on its own: Retry-After parsing, backoff, budget, redaction."""

from __future__ import annotations

import email.utils
from collections.abc import Callable

import pytest

from carma.errors import ConfigError, ReasonerError
from carma.reasoner import transport as transport_module
from carma.reasoner.transport import (
    Failure,
    RetryPolicy,
    Transport,
    TransportError,
    check_request_allowed,
    is_loopback_url,
    parse_retry_after,
)
from carma.redaction import redact

NOW = 1_800_000_000.0  # a fixed wall clock for HTTP dates


@pytest.mark.parametrize(
    ("headers", "expected"),
    [
        ({"Retry-After": "1"}, 1.0),  # plain seconds
        ({"retry-after": "2.5"}, 2.5),  # non-standard float, header name in any case
        ({"Retry-After": "0"}, 0.0),  # "retry now"
        ({"retry-after-ms": "250"}, 0.25),  # OpenAI's millisecond header wins
        ({"retry-after-ms": "250", "Retry-After": "9"}, 0.25),  # ... over Retry-After
        ({"Retry-After": email.utils.formatdate(NOW + 30, usegmt=True)}, 30.0),  # an HTTP date 30 s ahead
        ({"Retry-After": email.utils.formatdate(NOW - 30, usegmt=True)}, 0.0),  # a date in the past: now
        ({"Retry-After": "soon"}, None),  # garbage is ignored
        ({"Retry-After": "-5"}, None),  # negative is ignored
        ({"Retry-After": "nan"}, None),  # NaN is ignored
        ({}, None),  # no header
        (None, None),  # no headers at all
    ],
)
def test_parse_retry_after(headers: dict[str, str] | None, expected: float | None) -> None:
    got = parse_retry_after(headers, now=NOW)
    assert got == (pytest.approx(expected) if expected is not None else None)


@pytest.mark.parametrize(
    ("url", "loopback"),
    [
        ("http://127.0.0.1:8000/v1", True),  # IPv4 loopback
        ("http://127.5.5.5/v1", True),  # all of 127/8
        ("http://[::1]:8080/v1", True),  # IPv6 loopback
        ("http://localhost:11434/v1", True),  # Ollama's default
        ("https://api.openai.com/v1", False),  # the real thing
        ("http://10.0.0.5:8000/v1", False),  # a LAN server is not loopback
        ("http://127.0.0.1.evil.com/v1", False),  # a hostname that merely starts like one
    ],
)
def test_is_loopback_url(url: str, loopback: bool) -> None:
    assert is_loopback_url(url) is loopback


def test_guard_refuses_remote_urls_in_tests() -> None:
    # The autouse fixture turned the switch off; a remote URL must be refused, loopback not.
    assert transport_module.ALLOW_REMOTE_REQUESTS is False
    check_request_allowed("http://127.0.0.1:1/v1")
    with pytest.raises(ReasonerError, match="remote model requests are disabled"):
        check_request_allowed("https://api.openai.com/v1")


@pytest.mark.parametrize(
    ("text", "secrets", "absent"),
    [
        ("Incorrect API key provided: sk-abcdef123456.", (), "sk-abcdef123456"),  # OpenAI echoes keys
        ("Authorization: Bearer tok_123456789", (), "tok_123456789"),  # bearer tokens
        ("GET /v1beta/models?key=AIzaSyA-1234567890abcdef", (), "AIzaSyA"),  # Google keys in URLs
        ("the key is hunter2-long-secret", ("hunter2-long-secret",), "hunter2"),  # an explicit secret
    ],
)
def test_redact(text: str, secrets: tuple[str, ...], absent: str) -> None:
    out = redact(text, secrets)
    assert absent not in out
    assert "***" in out


def test_backoff_is_exponential_capped_and_seeded() -> None:
    policy = RetryPolicy(base_delay_s=0.5, max_delay_s=4.0, jitter=0.25, seed=7)
    a, b = Transport(policy), Transport(policy)
    delays = [a.backoff(n) for n in range(1, 7)]
    assert delays == [b.backoff(n) for n in range(1, 7)]  # same seed, same delays
    nominal = [0.5, 1.0, 2.0, 4.0, 4.0, 4.0]
    for got, cap in zip(delays, nominal, strict=True):
        assert cap * 0.75 <= got <= cap  # jitter only ever shortens, by at most 25 %
    no_jitter = Transport(RetryPolicy(base_delay_s=1.0, max_delay_s=100.0, jitter=0.0))
    assert [no_jitter.backoff(n) for n in (1, 2, 3)] == [1.0, 2.0, 4.0]


@pytest.mark.parametrize(
    ("kwargs", "error"),
    [
        ({"max_retries": -1}, ConfigError),  # negative retries
        ({"jitter": 1.5}, ConfigError),  # jitter is a fraction
        ({"base_delay_s": -1.0}, ConfigError),  # negative delay
        ({"max_retries": 0}, None),  # no retries is fine
    ],
)
def test_retry_policy_validation(kwargs: dict[str, float], error: type[Exception] | None) -> None:
    if error is None:
        RetryPolicy(**kwargs)  # type: ignore[arg-type]
    else:
        with pytest.raises(error):
            RetryPolicy(**kwargs)  # type: ignore[arg-type]


class Boom(Exception):
    """A scripted failure for the generic loop."""

    def __init__(self, failure: Failure) -> None:
        super().__init__(failure.message)
        self.failure = failure


def _classify(exc: BaseException) -> Failure | None:
    return exc.failure if isinstance(exc, Boom) else None


def _scripted(*outcomes: Failure | str) -> tuple[Callable[[], str], list[int]]:
    calls: list[int] = []
    queue = list(outcomes)

    def fn() -> str:
        calls.append(1)
        item = queue.pop(0)
        if isinstance(item, Failure):
            raise Boom(item)
        return item

    return fn, calls


def test_call_retries_transient_then_succeeds() -> None:
    sleeps: list[float] = []
    t = Transport(RetryPolicy(max_retries=3, base_delay_s=1.0, jitter=0.0), classify=_classify, sleep=sleeps.append)
    fn, calls = _scripted(Failure(True, "busy", 503), Failure(True, "slow", 429, retry_after_s=7.0), "ok")
    stats = transport_module.CallStats()
    assert t.call(fn, what="x", stats=stats) == "ok"
    assert len(calls) == 3
    assert sleeps == [1.0, 7.0]  # backoff for the 503, the server's Retry-After for the 429
    assert stats.attempts == 3
    assert stats.waited_s == 8.0
    assert stats.statuses == [503, 429, 200]


def test_call_does_not_retry_final_errors() -> None:
    sleeps: list[float] = []
    t = Transport(RetryPolicy(max_retries=5), classify=_classify, sleep=sleeps.append)
    fn, calls = _scripted(Failure(False, "bad key", 401))
    with pytest.raises(TransportError) as info:
        t.call(fn, what="openai:gpt-4o")
    assert len(calls) == 1 and sleeps == []
    assert info.value.status == 401 and info.value.attempts == 1 and not info.value.retriable
    assert "\n" not in str(info.value) and "HTTP 401" in str(info.value)


def test_call_gives_up_after_max_retries() -> None:
    t = Transport(RetryPolicy(max_retries=2, base_delay_s=0.0), classify=_classify, sleep=lambda s: None)
    fn, calls = _scripted(*[Failure(True, "down", 500)] * 5)
    with pytest.raises(TransportError, match=r"gave up after 3 attempt\(s\)") as info:
        t.call(fn, what="x")
    assert len(calls) == 3 and info.value.retriable and info.value.status == 500


def test_call_caps_total_wait() -> None:
    sleeps: list[float] = []
    policy = RetryPolicy(max_retries=10, base_delay_s=1.0, max_total_wait_s=5.0, jitter=0.0)
    t = Transport(policy, classify=_classify, sleep=sleeps.append)
    fn, calls = _scripted(*[Failure(True, "down", 503)] * 10)
    with pytest.raises(TransportError, match="wait budget"):
        t.call(fn, what="x")
    assert sleeps == [1.0, 2.0]  # the next wait (4 s) would exceed the 5 s budget
    assert len(calls) == 3


def test_call_refuses_a_retry_after_beyond_the_budget() -> None:
    sleeps: list[float] = []
    t = Transport(RetryPolicy(max_total_wait_s=60.0), classify=_classify, sleep=sleeps.append)
    fn, _ = _scripted(Failure(True, "quota", 429, retry_after_s=3600.0))
    with pytest.raises(TransportError, match=r"3600\.0 s exceeds"):
        t.call(fn, what="x")
    assert sleeps == []  # gives up at once instead of sleeping an hour


def test_unknown_exceptions_propagate_unchanged() -> None:
    t = Transport(classify=_classify, sleep=lambda s: None)

    def fn() -> str:
        raise KeyError("a bug, not a network problem")

    with pytest.raises(KeyError):
        t.call(fn, what="x")


def test_messages_are_redacted() -> None:
    t = Transport(RetryPolicy(max_retries=0), classify=_classify, secrets=("s3cr3t-value",))
    fn, _ = _scripted(Failure(False, "you sent s3cr3t-value and Bearer abcdefghijkl", 401))
    with pytest.raises(TransportError) as info:
        t.call(fn, what="x")
    assert "s3cr3t-value" not in str(info.value) and "abcdefghijkl" not in str(info.value)
