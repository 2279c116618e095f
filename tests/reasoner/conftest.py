"""Fixtures of the reasoner tests (the network guard is in ``tests/conftest.py``)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from carma.reasoner import Prompt
from fakes.clock import Sleeps
from fakes.openai_server import FAKE_KEY, MODEL, FakeOpenAIServer
from fakes.prompts import make_prompt


@pytest.fixture
def server() -> Iterator[FakeOpenAIServer]:
    """A strict fake server that wants :data:`FAKE_KEY` and :data:`MODEL`."""
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as fake:
        yield fake


@pytest.fixture
def openai_key(monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv("OPENAI_API_KEY", FAKE_KEY)
    return FAKE_KEY


@pytest.fixture
def sleeps() -> Sleeps:
    return Sleeps()


@pytest.fixture
def prompt_factory() -> Callable[..., Prompt]:
    return make_prompt
