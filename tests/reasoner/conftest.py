"""Fixtures of the reasoner tests (the network guard is in ``tests/conftest.py``)."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

_TESTS = str(Path(__file__).resolve().parents[1])
if _TESTS not in sys.path:  # ``fakes`` lives in tests/; make it importable however pytest is run
    sys.path.insert(0, _TESTS)

from carma.reasoner import Prompt  # noqa: E402
from fakes.clock import Sleeps  # noqa: E402
from fakes.openai_server import FAKE_KEY, MODEL, FakeOpenAIServer  # noqa: E402
from fakes.prompts import make_prompt  # noqa: E402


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
