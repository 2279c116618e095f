"""Shared fixtures: the real CARMA data (``CARMA_DATA``), PostgreSQL, and the network guard.

The guard (autouse, every test): API keys and OpenAI environment variables are removed,
carma's own switch :data:`carma.reasoner.transport.ALLOW_REMOTE_REQUESTS` is off, and
sockets refuse to resolve or connect to anything but loopback. So a test that forgets
``base_url`` fails loudly instead of calling (and paying) a real API.
"""

from __future__ import annotations

import ipaddress
import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from carma.reasoner import transport as transport_module

SCENE_NAME = "scene_009_PsortO"


def data_root() -> Path | None:
    value = os.environ.get("CARMA_DATA")
    return Path(value) if value and Path(value).is_dir() else None


@pytest.fixture(scope="session")
def carma_data() -> Path:
    root = data_root()
    if root is None:
        pytest.skip("CARMA_DATA is not set to the CARMA dataset folder")
    return root


@pytest.fixture(scope="session")
def scene_dir(carma_data: Path) -> Path:
    path = carma_data / SCENE_NAME
    if not path.is_dir():
        pytest.skip(f"{path} missing")
    return path


PG_ENV = "CARMA_TEST_POSTGRES_URL"


def postgres_base() -> str | None:
    return os.environ.get(PG_ENV) or None


def with_query(url: str, extra: str) -> str:
    return url + ("&" if "?" in url else "?") + extra


def _drop_pg_schema(base: str, schema: str) -> None:
    import psycopg

    with psycopg.connect(base, autocommit=True, connect_timeout=5) as conn:
        conn.execute(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE')


@pytest.fixture
def pg_url() -> Iterator[str]:
    """A PostgreSQL memory URL on a fresh schema (skipped without a server)."""
    base = postgres_base()
    if base is None:
        pytest.skip(f'{PG_ENV} not set (start one with: eval "$(bash .ci/postgres.sh)")')
    schema = f"t_{uuid.uuid4().hex[:12]}"
    yield with_query(base, f"schema={schema}")
    _drop_pg_schema(base, schema)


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
