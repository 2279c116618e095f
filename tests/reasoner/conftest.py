"""Fixtures of the reasoner tests, and the guard that keeps them off real APIs.

The guard (autouse, every test here): API keys and OpenAI environment variables are
removed, carma's own switch :data:`carma.reasoner.transport.ALLOW_REMOTE_REQUESTS` is off,
and sockets refuse to resolve or connect to anything but loopback. So a test that forgets
``base_url`` fails loudly instead of calling (and paying) a real API.
"""

from __future__ import annotations

import ipaddress
import socket
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

_TESTS = str(Path(__file__).resolve().parents[1])
if _TESTS not in sys.path:  # ``fakes`` lives in tests/; make it importable however pytest is run
    sys.path.insert(0, _TESTS)

from carma.reasoner import Prompt  # noqa: E402
from carma.reasoner import transport as transport_module  # noqa: E402
from fakes.clock import Sleeps  # noqa: E402
from fakes.openai_server import FAKE_KEY, MODEL, FakeOpenAIServer  # noqa: E402
from fakes.prompts import make_prompt  # noqa: E402

_ENV_VARS = (
    "OPENAI_API_KEY",
    "OPENAI_ADMIN_KEY",
    "OPENAI_BASE_URL",
    "OPENAI_ORG_ID",
    "OPENAI_PROJECT_ID",
    "OPENAI_CUSTOM_HEADERS",
    "OPENAI_WEBHOOK_SECRET",
    "OPENAI_LOG",
    "GEMINI_API_KEY",
    "GOOGLE_API_KEY",
)


def _loopback_host(host: Any) -> bool:
    if host is None:
        return True
    if isinstance(host, bytes):
        host = host.decode(errors="replace")
    host = str(host).strip("[]").lower()
    if host in ("localhost", "") or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host.split("%")[0]).is_loopback
    except ValueError:
        return False


@pytest.fixture(autouse=True)
def _no_real_requests(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in _ENV_VARS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(transport_module, "ALLOW_REMOTE_REQUESTS", False)

    real_connect = socket.socket.connect
    real_getaddrinfo = socket.getaddrinfo

    def guarded_connect(self: socket.socket, address: Any) -> Any:
        if self.family in (socket.AF_INET, socket.AF_INET6) and not _loopback_host(address[0]):
            raise RuntimeError(f"test tried to connect to {address[0]!r}: only loopback is allowed in tests")
        return real_connect(self, address)

    def guarded_getaddrinfo(host: Any, *args: Any, **kwargs: Any) -> Any:
        if not _loopback_host(host):
            raise RuntimeError(f"test tried to resolve {host!r}: only loopback is allowed in tests")
        return real_getaddrinfo(host, *args, **kwargs)

    monkeypatch.setattr(socket.socket, "connect", guarded_connect)
    monkeypatch.setattr(socket, "getaddrinfo", guarded_getaddrinfo)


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
