"""``azure:DEPLOYMENT``: the Azure OpenAI preset, against the loopback fake through the real SDK."""

from __future__ import annotations

import json
from urllib.parse import parse_qs, urlsplit

import pytest

from carma.errors import ConfigError
from carma.reasoner import get_reasoner
from carma.reasoner.azure import DEFAULT_API_VERSION, AzureOpenAIBackend
from carma.reasoner.base import parse_spec
from fakes.openai_server import FAKE_KEY, FakeOpenAIServer, Reply
from fakes.prompts import make_prompt

HOLD = json.dumps({"action": "hold", "object": "object_2", "on": "", "relation": "", "robot_interaction": False})


@pytest.fixture
def azure_key(monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv("AZURE_OPENAI_API_KEY", FAKE_KEY)
    monkeypatch.delenv("AZURE_OPENAI_ENDPOINT", raising=False)
    return FAKE_KEY


def test_requests_go_to_the_deployment_with_the_api_version_and_key_header(azure_key: str) -> None:
    with FakeOpenAIServer(expected_model="my-gpt4o") as server:
        server.script(Reply(HOLD))
        reasoner = get_reasoner(
            "azure:my-gpt4o", base_url=server.base_url.removesuffix("/v1"), api_version="2024-06-01"
        )
        assert isinstance(reasoner, AzureOpenAIBackend)
        with reasoner:
            reasoner.preflight()  # the fake has no /models: 404 answered
            answer = reasoner.answer(make_prompt("2", 1712345678.5))
    assert answer.triplet is not None and answer.triplet.describe() == "hold object_2"
    [request] = server.requests
    url = urlsplit(request.path)
    assert url.path == "/openai/deployments/my-gpt4o/chat/completions"
    assert parse_qs(url.query) == {"api-version": ["2024-06-01"]}
    assert request.headers["api-key"] == FAKE_KEY  # Azure's header, not a bearer token
    assert request.authorization is None
    assert server.problems == []


def test_the_endpoint_may_come_from_the_environment(azure_key: str, monkeypatch: pytest.MonkeyPatch) -> None:
    with FakeOpenAIServer() as server:
        server.script(Reply(HOLD))
        monkeypatch.setenv("AZURE_OPENAI_ENDPOINT", server.base_url.removesuffix("/v1"))
        with get_reasoner("azure:dep") as reasoner:
            reasoner.answer(make_prompt("2", 1712345678.5))
    assert parse_qs(urlsplit(server.requests[0].path).query) == {"api-version": [DEFAULT_API_VERSION]}


@pytest.mark.parametrize(
    ("spec", "options", "message"),
    [
        ("azure", {}, "needs a deployment name, e.g. azure:my-gpt-4o"),
        (
            "azure:dep",
            {},
            "needs the resource URL: --base-url https://RESOURCE.openai.azure.com or AZURE_OPENAI_ENDPOINT",
        ),
        ("azure:dep", {"base_url": "http://127.0.0.1:9", "api_version": " "}, "api_version must not be empty"),
        ("azure:dep", {"base_url": "http://127.0.0.1:9", "api_versoin": "x"}, "unknown option 'api_versoin'"),
    ],
)
def test_what_is_missing_is_one_line(azure_key: str, spec: str, options: dict[str, str], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        get_reasoner(spec, **options)


def test_the_preset_declares_what_it_is() -> None:
    spec = parse_spec("azure:my-gpt4o")
    assert (spec.name, spec.arg, spec.traits.remote, spec.traits.needs_mediapipe) == ("azure", "my-gpt4o", True, False)
