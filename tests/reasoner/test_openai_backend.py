"""``openai:`` against a real OpenAI-compatible HTTP server on 127.0.0.1, with faults.

Every test uses real prompts, real HTTP and the official SDK; only ``sleep`` is injected
so that rate-limit waits do not slow the suite down.
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from carma.errors import ConfigError, ReasonerError, VLMResponseError
from carma.reasoner import get_reasoner
from carma.reasoner.openai_backend import PLACEHOLDER_KEY, OpenAIBackend, Usage
from carma.reasoner.transport import TransportError
from fakes.clock import Sleeps
from fakes.openai_server import FAKE_KEY, MODEL, Drop, Fail, FakeOpenAIServer, Raw, Reply, Scripted, Stall
from fakes.prompts import make_prompt

VALID = json.dumps({"action": "hold", "object": "object_2", "on": "", "relation": "", "robot_interaction": False})
PLACE = json.dumps(
    {"action": "place_down", "object": "object_1", "on": "object_3", "relation": "on", "robot_interaction": False}
)
UNKNOWN_OBJECT = json.dumps(
    {"action": "grasp", "object": "object_9", "on": "", "relation": "", "robot_interaction": False}
)


def backend(server: FakeOpenAIServer, sleeps: Sleeps | None = None, **options: Any) -> OpenAIBackend:
    sleep = sleeps if sleeps is not None else Sleeps()
    reasoner = get_reasoner(f"openai:{MODEL}", base_url=server.base_url, sleep=sleep, **options)
    assert isinstance(reasoner, OpenAIBackend)
    return reasoner


def test_request_is_what_the_api_expects(server: FakeOpenAIServer, openai_key: str) -> None:
    server.script(Reply(PLACE, prompt_tokens=1234, completion_tokens=21))
    prompt = make_prompt("2", 1712345678.5, robot=True)
    with backend(server) as reasoner:
        answer = reasoner.answer(prompt)
    assert answer.triplet is not None
    assert answer.triplet.describe() == "place_down object_1 on object_3"
    assert (answer.tokens_in, answer.tokens_out, answer.images, answer.attempts) == (1234, 21, 8, 1)
    assert answer.raw == PLACE and not answer.cached and answer.latency_s > 0
    [request] = server.requests
    assert server.problems == []
    assert request.authorization == f"Bearer {FAKE_KEY}"
    assert request.model == MODEL
    assert request.response_format == "json_schema"
    assert request.captions[:4] == ["object_1", "object_2", "object_3", "robot_hand"]
    assert request.captions[4:7] == ["image_0", "image_1", "image_2"]
    assert request.captions[7].startswith("image_3: person currently holding")
    fmt = request.body["response_format"]
    assert fmt["json_schema"]["strict"] is True
    assert set(fmt["json_schema"]["schema"]["required"]) >= {"action", "object", "robot_interaction"}
    assert request.body["temperature"] == 0


def test_rate_limit_honours_retry_after(server: FakeOpenAIServer, openai_key: str, sleeps: Sleeps) -> None:
    server.script(Fail(429, "Rate limit reached", headers={"Retry-After": "1"}), Reply(VALID))
    with backend(server, sleeps) as reasoner:
        answer = reasoner.answer(make_prompt())
    assert answer.triplet is not None and answer.triplet.object == "object_2"
    assert sleeps == [1.0]  # exactly the server's Retry-After, not our backoff
    assert answer.attempts == 2 and len(server.requests) == 2


@pytest.mark.parametrize(
    ("faults", "expected_requests"),
    [
        ([Fail(500)], 2),  # an internal server error
        ([Fail(503, headers={"Retry-After": "0"})], 2),  # overloaded, retry at once
        ([Fail(502), Fail(504), Fail(500)], 4),  # a bad patch of gateway errors
        ([Raw("<html>upstream connect error</html>")], 2),  # a proxy's page with a 200
        ([Raw("not json at all", content_type="text/plain")], 2),  # garbage body, wrong type
        ([Drop()], 2),  # the connection closes without a response
        ([Fail(408)], 2),  # request timeout status
    ],
)
def test_transient_faults_are_retried(
    server: FakeOpenAIServer, openai_key: str, sleeps: Sleeps, faults: list[Any], expected_requests: int
) -> None:
    server.script(*faults, Reply(VALID))
    with backend(server, sleeps) as reasoner:
        answer = reasoner.answer(make_prompt())
    assert answer.triplet is not None and answer.triplet.object == "object_2"
    assert len(server.requests) == expected_requests
    assert answer.attempts == expected_requests
    assert len(sleeps) == expected_requests - 1
    assert server.pending == 0


def test_timeout_is_retried(server: FakeOpenAIServer, openai_key: str, sleeps: Sleeps) -> None:
    server.script(Stall(3.0, then=Reply(PLACE)), Reply(VALID))
    start = time.monotonic()
    with backend(server, sleeps, timeout_s=0.3) as reasoner:
        answer = reasoner.answer(make_prompt())
    assert time.monotonic() - start < 2.5  # did not wait for the stalled answer
    assert answer.raw == VALID  # the stalled reply never arrived; the retry's did
    assert len(server.requests) == 2 and len(sleeps) == 1


@pytest.mark.parametrize(
    ("bad", "why"),
    [
        (Reply("I think the person is holding the cup."), "prose without JSON"),
        (Reply(""), "an empty answer"),
        (Reply(None), "content null"),
        (Reply(UNKNOWN_OBJECT), "an object id that the prompt did not show"),
        (Reply('{"action": "juggle", "object": "object_1"}'), "an action outside the vocabulary"),
        (Reply('{"action": "hold", "obj', finish_reason="length"), "an answer cut at max tokens"),
    ],
)
def test_invalid_answers_are_asked_again(server: FakeOpenAIServer, openai_key: str, bad: Reply, why: str) -> None:
    server.script(bad, Reply(VALID, prompt_tokens=50, completion_tokens=5))
    with backend(server) as reasoner:
        answer = reasoner.answer(make_prompt())
    assert answer.triplet is not None and answer.triplet.object == "object_2", why
    assert len(server.requests) == 2
    assert answer.attempts == 2
    assert (answer.tokens_in, answer.tokens_out) == (bad.prompt_tokens + 50, bad.completion_tokens + 5)


def test_answers_that_stay_invalid_raise(server: FakeOpenAIServer, openai_key: str) -> None:
    server.default = lambda req: Reply(UNKNOWN_OBJECT)
    with backend(server, invalid_retries=2) as reasoner, pytest.raises(VLMResponseError) as info:
        reasoner.answer(make_prompt())
    assert "object_9" in str(info.value) and info.value.body == UNKNOWN_OBJECT
    assert len(server.requests) == 3
    assert reasoner.usage().failures == 1


def test_json_schema_rejected_falls_back_to_json_object(openai_key: str) -> None:
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL, reject_json_schema=True) as server:
        with backend(server) as reasoner:
            first = reasoner.answer(make_prompt("1"))
            second = reasoner.answer(make_prompt("2"))
            assert reasoner.response_format == "json_object"
        formats = [(r.response_format, r.response) for r in server.requests]
    assert first.triplet is not None and second.triplet is not None
    # One probe with json_schema, then json_object for good: the second call does not probe again.
    assert formats == [("json_schema", "400-json_schema"), ("json_object", "Reply"), ("json_object", "Reply")]
    assert first.attempts == 2 and second.attempts == 1


def test_no_structured_output_at_all_falls_back_to_plain(openai_key: str) -> None:
    with FakeOpenAIServer(
        expected_key=FAKE_KEY,
        expected_model=MODEL,
        reject_json_schema=True,
        reject_json_object=True,
        require_response_format=False,
    ) as server:
        with backend(server) as reasoner:
            answer = reasoner.answer(make_prompt())
            assert reasoner.response_format == "none"
        assert [r.response_format for r in server.requests] == ["json_schema", "json_object", None]
        assert "response_format" not in server.requests[-1].body
    assert answer.triplet is not None


def test_json_object_option_skips_the_probe(openai_key: str) -> None:
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL, reject_json_schema=True) as server:
        with backend(server, response_format="json_object") as reasoner:
            reasoner.answer(make_prompt())
        assert [r.response_format for r in server.requests] == ["json_object"]


def test_persistent_401_raises_quickly(server: FakeOpenAIServer, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", "sk-wrong-key-0000000000")
    sleeps = Sleeps()
    start = time.monotonic()
    with backend(server, sleeps) as reasoner, pytest.raises(ReasonerError) as info:
        reasoner.answer(make_prompt())
    assert time.monotonic() - start < 2.0
    assert isinstance(info.value, TransportError) and info.value.status == 401
    assert "HTTP 401" in str(info.value) and "\n" not in str(info.value)
    assert "sk-wrong-key-0000000000" not in str(info.value)  # the server echoed it; we did not
    assert len(server.requests) == 1 and sleeps == []  # not retried, not re-asked


@pytest.mark.parametrize(
    "status",
    [
        400,  # bad request (not about response_format: every level gets it, then it raises)
        403,  # forbidden
        404,  # unknown model / wrong path
    ],
)
def test_final_statuses_are_not_retried(server: FakeOpenAIServer, openai_key: str, status: int) -> None:
    server.default = lambda req: Fail(status, f"scripted {status}")
    sleeps = Sleeps()
    with backend(server, sleeps) as reasoner, pytest.raises(TransportError) as info:
        reasoner.answer(make_prompt())
    assert info.value.status == status and sleeps == []
    # A 400 walks down the response_format levels once (3 requests); others stop at once.
    assert len(server.requests) == (3 if status == 400 else 1)


def test_retries_exhausted(server: FakeOpenAIServer, openai_key: str, sleeps: Sleeps) -> None:
    server.default = lambda req: Fail(503, "overloaded")
    with backend(server, sleeps, max_retries=2) as reasoner, pytest.raises(TransportError) as info:
        reasoner.answer(make_prompt())
    assert info.value.retriable and info.value.attempts == 3
    assert len(server.requests) == 3 and len(sleeps) == 2
    assert reasoner.usage().requests == 3


def test_concurrent_calls_lose_and_duplicate_nothing(server: FakeOpenAIServer, openai_key: str) -> None:
    prompts = [make_prompt(str(p), 100.0 + p) for p in range(12)]
    faults: list[Scripted] = [Fail(429, headers={"Retry-After": "0"}), Fail(500), Fail(503), Drop(), Raw("garbage")]
    server.script(*faults)
    sleeps = Sleeps()
    with backend(server, sleeps, max_retries=6) as reasoner, ThreadPoolExecutor(max_workers=6) as pool:
        answers = list(pool.map(reasoner.answer, prompts))
        usage = reasoner.usage()
    assert all(a.triplet is not None and a.triplet.object == "object_1" for a in answers)
    assert len(server.requests) == len(prompts) + len(faults)
    answered = Counter(r.prompt_digest for r in server.requests if r.response == "Reply")
    assert sorted(answered.values()) == [1] * len(prompts)  # each prompt answered exactly once
    assert set(answered) == {_digest(p) for p in prompts}
    assert sum(a.attempts for a in answers) == len(server.requests)
    assert usage == Usage(
        calls=12,
        requests=17,
        cache_hits=0,
        tokens_in=12 * 100,
        tokens_out=12 * 12,
        images=12 * 7,
        waited_s=usage.waited_s,
        failures=0,
    )
    assert usage.waited_s == pytest.approx(sum(sleeps))
    assert server.problems == []


def _digest(prompt: Any) -> str:
    import hashlib

    return "|".join(hashlib.sha256(img.jpeg).hexdigest()[:16] for img in (*prompt.objects, *prompt.person_images))


def test_key_never_leaks(
    server: FakeOpenAIServer, openai_key: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)  # everything: ours, the SDK's, httpx's
    cache = tmp_path / "cache"
    # The server wants a different key and echoes the one it got, like real APIs do.
    server.expected_key = "sk-the-servers-key-1111111111"
    errors: list[str] = []
    with backend(server, cache_dir=cache) as reasoner:
        errors.append(repr(reasoner))
        with pytest.raises(ReasonerError) as info:
            reasoner.answer(make_prompt("1"))
        errors += [str(info.value), repr(info.value), repr(info.value.__cause__), repr(info.value.__context__)]
        server.expected_key = FAKE_KEY  # now accept it, and fail in other ways
        server.script(Fail(500, f"echo {FAKE_KEY}"), Reply(UNKNOWN_OBJECT), Reply(VALID))
        reasoner.answer(make_prompt("2"))
        server.default = lambda req: Fail(400, "bad request from Bearer " + FAKE_KEY)
        with pytest.raises(ReasonerError) as info2:
            reasoner.answer(make_prompt("3"))
        errors += [str(info2.value), repr(info2.value)]
    assert server.requests[0].response == "401"  # the key was really sent and refused
    assert FAKE_KEY in (server.requests[0].authorization or "")
    files = list(cache.rglob("*"))
    assert any(f.suffix == ".json" for f in files)  # the valid answer was cached ...
    for f in files:
        if f.is_file():
            assert FAKE_KEY not in f.read_text(), f  # ... without the key
    for text in [*errors, caplog.text, *(r.getMessage() for r in caplog.records)]:
        assert FAKE_KEY not in text


def test_missing_key_without_base_url_is_a_config_error() -> None:
    with pytest.raises(ConfigError) as info:
        get_reasoner("openai:gpt-4o")
    message = str(info.value)
    assert "OPENAI_API_KEY" in message and "\n" not in message


def test_local_server_needs_no_key() -> None:
    with FakeOpenAIServer(expected_key=PLACEHOLDER_KEY, expected_model="qwen2.5-vl") as server:
        reasoner = get_reasoner("openai:qwen2.5-vl", base_url=server.base_url)
        answer = reasoner.answer(make_prompt())
        reasoner.close()
        assert server.problems == []
    assert answer.triplet is not None


def test_api_key_env_names_another_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", "sk-must-not-go-to-the-local-server")
    monkeypatch.setenv("VLLM_API_KEY", "vllm-token-123456")
    with FakeOpenAIServer(expected_key="vllm-token-123456", expected_model=MODEL) as server:
        with backend(server, api_key_env="VLLM_API_KEY") as reasoner:
            assert reasoner.answer(make_prompt()).triplet is not None
        assert server.requests[0].authorization == "Bearer vllm-token-123456"


def test_remote_url_refused_by_the_test_guard(openai_key: str) -> None:
    # No base_url: the real API. The guard must refuse before any socket is opened.
    with get_reasoner("openai:gpt-4o") as reasoner, pytest.raises(ReasonerError, match="disabled"):
        reasoner.answer(make_prompt())


@pytest.mark.parametrize(
    ("spec", "options", "error"),
    [
        ("openai:", {}, ConfigError),  # no model name
        ("openai:gpt-4o", {"timeout_s": 0}, ConfigError),  # zero timeout
        ("openai:gpt-4o", {"timeout_s": "soon"}, ConfigError),  # not a number
        ("openai:gpt-4o", {"max_retries": -1}, ConfigError),  # negative retries
        ("openai:gpt-4o", {"response_format": "yaml"}, ConfigError),  # unknown level
        ("openai:gpt-4o", {"base_url": "ftp://host"}, ConfigError),  # not HTTP
        ("openai:gpt-4o", {"base_url": "http://127.0.0.1:9/v1", "scene": "x"}, ConfigError),  # not its option
        ("openai:gpt-4o", {"base_url": "http://127.0.0.1:9/v1", "temprature": 0.2}, ConfigError),  # a typo
        ("openai:gpt-4o", {"base_url": "http://127.0.0.1:9/v1", "temperature": "0.2"}, None),  # converted
    ],
)
def test_options_are_validated(spec: str, options: dict[str, Any], error: type[Exception] | None) -> None:
    if error is None:
        get_reasoner(spec, **options).close()
    else:
        with pytest.raises(error):
            get_reasoner(spec, **options)


def test_context_reaches_only_what_a_backend_declares(tmp_path: Path) -> None:
    """The run's context (scene, cache folder) is offered, not imposed: openai takes the cache
    folder and has no use for the scene; an option given by a user is checked strictly."""
    context = {"scene": tmp_path, "cache_dir": tmp_path / "cache"}
    with get_reasoner("openai:gpt-4o", context=context, base_url="http://127.0.0.1:9/v1") as reasoner:
        assert reasoner.cache is not None and reasoner.cache.root == tmp_path / "cache"


def test_repr_shows_config_not_secrets(openai_key: str) -> None:
    reasoner = get_reasoner("openai:gpt-4o", base_url="http://user:pw@127.0.0.1:9/v1", timeout_s=5)
    text = repr(reasoner)
    assert "openai:gpt-4o" in text and "timeout_s=5.0" in text
    assert FAKE_KEY not in text and ":pw@" not in text
    reasoner.close()


def test_a_server_without_get_has_answered_the_reachability_check(openai_key: str) -> None:
    # Python's own http.server answers 501 to a method its handler lacks: the server is there.
    with FakeOpenAIServer(serves_get=False) as server:
        server.script(Reply(VALID))
        with get_reasoner(f"openai:{MODEL}", base_url=server.base_url) as reasoner:
            reasoner.preflight()
            answer = reasoner.answer(make_prompt("2", 1712345678.5))
    assert answer.triplet is not None and answer.triplet.describe() == "hold object_2"
