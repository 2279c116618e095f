"""Shared fixtures: the real CARMA data (``CARMA_DATA``), PostgreSQL, the network guard, and
the marks that split the suite into tiers.

Tiers (see the README's Development section): ``make test`` runs ``-m "not slow"``, the default
tier; ``make test-all`` runs every test, on two xdist workers. Marks that say what a test needs
(``dataset``, ``postgres``, ``ray``, ``browser``, ``mediapipe``) are set here from the fixtures a
test uses (:data:`FIXTURE_MARKS`), so no one has to remember them; tests in one
``xdist_group`` (Ray, the browser, PostgreSQL) never run at the same time as each other.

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
from runs import LocalRun, local_run

SCENE_NAME = "scene_009_PsortO"

#: What a fixture (or any fixture it depends on) needs, as a mark on every test that uses it.
FIXTURE_MARKS: dict[str, tuple[str, ...]] = {
    "carma_data": ("dataset",),
    "pg_url": ("postgres",),
    "ray_local": ("ray",),
    "chromium": ("browser",),
    "pose_model": ("mediapipe",),
    "local_demo_run": ("mediapipe",),
}
#: A test parametrised with one of these values reaches PostgreSQL through ``request.getfixturevalue``
#: (the fixture closure cannot see that), e.g. ``memory_url[postgresql]``.
POSTGRES_PARAMS = frozenset({"postgresql", "postgres"})
#: Marks whose tests share one machine-wide resource: one xdist worker runs each group.
GROUPS = ("ray", "browser", "postgres")

try:  # few examples in the default tier, many in the full one (CARMA_TEST_TIER=all)
    from hypothesis import settings as _hsettings

    _hsettings.register_profile("fast", max_examples=30, deadline=None)
    _hsettings.register_profile("all", max_examples=400, deadline=None)
    _hsettings.load_profile("all" if os.environ.get("CARMA_TEST_TIER") == "all" else "fast")
except ImportError:  # pragma: no cover - hypothesis is in the dev extra
    pass


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        needs = {mark for fixture in getattr(item, "fixturenames", ()) for mark in FIXTURE_MARKS.get(fixture, ())}
        callspec = getattr(item, "callspec", None)
        if callspec is not None and POSTGRES_PARAMS & {v for v in callspec.params.values() if isinstance(v, str)}:
            needs.add("postgres")
        for mark in sorted(needs - {m.name for m in item.iter_markers()}):
            item.add_marker(getattr(pytest.mark, mark))
        group = next((g for g in GROUPS if item.get_closest_marker(g)), None)
        if group is not None and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(group))


_deselected: dict[str, int] = {}  # mark -> tests deselected; "" -> all of them


def pytest_deselected(items: list[pytest.Item]) -> None:
    for item in items:
        _deselected[""] = _deselected.get("", 0) + 1
        for name in {m.name for m in item.iter_markers()} - {"parametrize", "xdist_group", "usefixtures"}:
            _deselected[name] = _deselected.get(name, 0) + 1


def pytest_sessionfinish(session: pytest.Session) -> None:
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None:  # an xdist worker: deselection happens here, the controller reports
        workeroutput["carma_deselected"] = dict(_deselected)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node: Any, error: Any) -> None:
    """xdist's controller: every worker collects (and deselects) the same tests; keep one count."""
    counts = getattr(node, "workeroutput", {}).get("carma_deselected")
    if counts and not _deselected:
        _deselected.update(counts)


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
    """Say what a tier left out, by mark, so a green default tier is not mistaken for the whole suite."""
    if not _deselected:
        return
    counts = {k: v for k, v in _deselected.items() if k}
    marks = ", ".join(f"{n} {name}" for name, n in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))
    tier = "; make test-all runs them" if config.getoption("markexpr") == "not slow" else ""
    terminalreporter.write_line(f"deselected {_deselected['']} tests (marks among them: {marks}){tier}")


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


@pytest.fixture(scope="session")
def local_demo_run(scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> LocalRun:
    """Made once per session: the view tests read its folder, the local tests score its triplets."""
    return local_run(scene_dir, tmp_path_factory.mktemp("local-demo") / "demo")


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
