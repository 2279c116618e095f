"""``gemini:`` is the OpenAI code path with Google's endpoint and key variables."""

from __future__ import annotations

import pytest

from carma.errors import ConfigError, ReasonerError
from carma.reasoner import get_reasoner
from carma.reasoner.gemini import GEMINI_BASE_URL, GeminiBackend
from fakes.openai_server import Fail, FakeOpenAIServer, Reply
from fakes.prompts import make_prompt

GEMINI_KEY = "AIzaFAKEgeminiKEY-0123456789abcdef"
ANSWER = '{"action": "pour", "object": "object_1", "on": "object_2", "relation": "in", "robot_interaction": false}'


@pytest.mark.parametrize(
    "variable",
    [
        "GEMINI_API_KEY",  # Google's documented name for the OpenAI-compatible endpoint
        "GOOGLE_API_KEY",  # the other name Google's tools read
    ],
)
def test_gemini_through_the_openai_path(monkeypatch: pytest.MonkeyPatch, variable: str) -> None:
    monkeypatch.setenv(variable, GEMINI_KEY)
    with FakeOpenAIServer(expected_key=GEMINI_KEY, expected_model="gemini-2.5-flash") as server:
        server.script(Fail(429, headers={"Retry-After": "0"}), Reply(ANSWER))
        with get_reasoner("gemini:gemini-2.5-flash", base_url=server.base_url, sleep=lambda s: None) as reasoner:
            assert isinstance(reasoner, GeminiBackend)
            answer = reasoner.answer(make_prompt())
        assert server.problems == [] and len(server.requests) == 2
        assert server.requests[-1].response_format == "json_schema"
    assert answer.triplet is not None and answer.triplet.describe() == "pour object_1 in object_2"
    assert reasoner.spec == "gemini:gemini-2.5-flash"


def test_gemini_key_wins_over_openai_key(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", "sk-openai-must-not-go-to-google")
    monkeypatch.setenv("GEMINI_API_KEY", GEMINI_KEY)
    with FakeOpenAIServer(expected_key=GEMINI_KEY) as server:
        with get_reasoner("gemini:gemini-2.5-flash", base_url=server.base_url) as reasoner:
            reasoner.answer(make_prompt())
        assert server.requests[0].authorization == f"Bearer {GEMINI_KEY}"


def test_default_endpoint_and_missing_key(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", "sk-openai-is-not-a-gemini-key")
    with pytest.raises(ConfigError) as info:
        get_reasoner("gemini:gemini-2.5-flash")
    assert "GEMINI_API_KEY" in str(info.value) and "\n" not in str(info.value)
    monkeypatch.setenv("GEMINI_API_KEY", GEMINI_KEY)
    with get_reasoner("gemini:gemini-2.5-flash") as reasoner:
        assert isinstance(reasoner, GeminiBackend)
        assert reasoner.base_url == GEMINI_BASE_URL
        assert GEMINI_KEY not in repr(reasoner)
        with pytest.raises(ReasonerError, match="disabled"):  # the test guard: never Google for real
            reasoner.answer(make_prompt())


def test_gemini_needs_a_model() -> None:
    with pytest.raises(ConfigError, match=r"gemini:gemini-2\.5-flash"):
        get_reasoner("gemini:")
