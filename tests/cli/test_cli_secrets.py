"""A secret never reaches disk or the terminal (issue 15): a server on loopback that echoes
the API key in every field it controls, and URLs carrying credentials."""

from __future__ import annotations

import base64
import json
import subprocess
from pathlib import Path
from typing import Any

import pytest

from carma.config import Configuration, ReasonerConfig, RunConfig
from carma.redaction import redact_url, url_secrets
from fakes.hostile import make_scene, run_cli
from fakes.openai_server import FAKE_KEY, MODEL, Fail, FakeOpenAIServer, Raw, Reply


def _files_holding(root: Path, secret: str) -> list[str]:
    return [str(p) for p in root.rglob("*") if p.is_file() and secret.encode() in p.read_bytes()]


def _run_openai(scene: Path, out: Path, server: FakeOpenAIServer, *extra: str) -> subprocess.CompletedProcess[str]:
    """``carma -vv run`` with the openai backend against ``server``, the key in the environment."""
    args = ("--reasoner", f"openai:{MODEL}", "--base-url", server.base_url, "--no-eval", *extra)
    return run_cli(scene, out, *args, env={"OPENAI_API_KEY": FAKE_KEY}, verbose=True)


def test_a_key_echoed_by_the_server_is_never_stored_or_shown(tmp_path: Path) -> None:
    scene = make_scene(tmp_path)
    out = tmp_path / "out"
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.script(
            Fail(500, message=f"internal error for key {FAKE_KEY}"),  # an error body (retried)
            Reply(json.dumps({"action": "grasp", "object": FAKE_KEY})),  # the key as the object id
            Reply(json.dumps({"action": FAKE_KEY, "object": "object_1"})),  # ... as the action
            Reply(f"I am {FAKE_KEY} and cannot say"),  # ... in prose
        )
        proc = _run_openai(scene, out, server, "--json")
        assert not server.problems, server.problems
        assert len(server.requests) == 4
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = json.loads((out / "run.json").read_text())
    assert run["counts"]["failed"] == 1 and "still invalid" in run["prompts"][0]["error"]
    assert "unknown object '***'" in proc.stderr  # the key was there, redacted
    assert FAKE_KEY not in proc.stdout and FAKE_KEY not in proc.stderr
    assert _files_holding(out, FAKE_KEY) == []
    assert _files_holding(out, "sk-carma-FAKE") == []


def test_a_valid_answer_carrying_the_key_is_stored_redacted(tmp_path: Path) -> None:
    scene = make_scene(tmp_path)
    out = tmp_path / "out"
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.script(Reply(json.dumps({"action": "grasp", "object": "object_1", "note": FAKE_KEY})))
        proc = _run_openai(scene, out, server)
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = json.loads((out / "run.json").read_text())
    assert run["prompts"][0]["outcome"] == "written"
    assert FAKE_KEY not in proc.stdout + proc.stderr
    assert _files_holding(out, FAKE_KEY) == []


@pytest.mark.parametrize(
    ("url", "redacted", "secrets"),
    [
        ("http://user:hunter2pw@127.0.0.1:8000/v1", "http://user:***@127.0.0.1:8000/v1", ("hunter2pw",)),
        ("https://tok3nvalue@example.org/v1", "https://***@example.org/v1", ("tok3nvalue",)),
        ("http://h:1/v1?api_key=s3cr3tval&x=1", "http://h:1/v1?api_key=***&x=1", ("s3cr3tval",)),
        ("http://h/v1?x=1&access_token=abcdef#f", "http://h/v1?x=1&access_token=***#f", ("abcdef",)),
        ("postgresql://carma:pw99@db/carma", "postgresql://carma:***@db/carma", ("pw99",)),
        ("http://127.0.0.1:8000/v1", "http://127.0.0.1:8000/v1", ()),  # nothing to hide
    ],
)
def test_url_credentials_are_redacted(url: str, redacted: str, secrets: tuple[str, ...]) -> None:
    assert redact_url(url) == redacted
    assert url_secrets(url) == secrets


def test_base_url_is_stored_redacted(tmp_path: Path) -> None:
    config = RunConfig(
        scene=tmp_path,
        configuration=Configuration.TRIGGER,
        reasoner=ReasonerConfig(
            f"openai:{MODEL}", base_url="http://user:hunter2pw@127.0.0.1:8000/v1?api_key=s3cr3tval"
        ),
        out=tmp_path / "out",
    )
    text = config.dumps()
    assert "hunter2pw" not in text and "s3cr3tval" not in text
    assert json.loads(text)["reasoner"]["base_url"] == "http://user:***@127.0.0.1:8000/v1?api_key=***"


def test_url_credentials_are_redacted_from_answers(monkeypatch: pytest.MonkeyPatch) -> None:
    from carma.reasoner import get_reasoner

    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    backend = get_reasoner(f"openai:{MODEL}", base_url="http://user:hunter2pw@127.0.0.1:9/v1")
    assert "hunter2pw" in backend.secrets
    assert backend.redact('{"object": "hunter2pw"}') == '{"object": "***"}'
    assert "hunter2pw" not in repr(backend)


def _spellings(secret: str) -> list[str]:
    """The ways a server can echo a secret: as is, JSON-escaped, URL-encoded, base64."""
    import base64
    from urllib.parse import quote

    return [
        secret,
        "".join(f"\\u{ord(c):04x}" for c in secret),
        quote(secret, safe=""),
        "".join(f"%{ord(c):02X}" for c in secret),
        base64.b64encode(f"user:{secret}".encode()).decode(),
    ]


@pytest.mark.parametrize(
    "echo",
    [
        lambda key: Raw(json.dumps({"error": {"message": "bad key " + "".join(f"\\u{ord(c):04x}" for c in key)}})),
        lambda key: Raw('{"error": {"message": "bad key ' + "".join(f"\\u{ord(c):04x}" for c in key) + '"}}', 500),
        lambda key: Raw("<html>bad key " + "".join(f"%{ord(c):02x}" for c in key) + "</html>", 502, "text/html"),
        lambda key: Fail(500, message="Authorization: Basic " + base64.b64encode(f"u:{key}".encode()).decode()),
    ],
    ids=["json-escaped-in-200", "json-escaped-in-500", "url-encoded", "basic-auth"],
)
def test_a_key_echoed_in_any_spelling_is_never_shown(tmp_path: Path, echo: Any) -> None:
    scene = make_scene(tmp_path)
    out = tmp_path / "out"
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.default = lambda req: echo(FAKE_KEY)
        proc = _run_openai(scene, out, server, "--timeout", "5", "--reasoner-option", "max_retries=1")
    assert proc.returncode in (0, 2) and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    for spelling in _spellings(FAKE_KEY):
        assert spelling not in proc.stdout + proc.stderr, spelling
        assert _files_holding(out, spelling) == [], spelling


def test_httpx_request_lines_print_no_url_credentials(tmp_path: Path) -> None:
    scene = make_scene(tmp_path)
    out = tmp_path / "out"
    with FakeOpenAIServer(expected_model=MODEL) as server:
        base = server.base_url.replace("http://", "http://carma:hunter2pw@") + "?api_key=s3cr3tval"
        proc = run_cli(
            scene,
            out,
            *("--reasoner", f"openai:{MODEL}", "--base-url", base, "--no-eval"),
            env={"OPENAI_API_KEY": FAKE_KEY},
            verbose=True,
        )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "HTTP Request: POST" in proc.stderr  # httpx's INFO lines are there, redacted
    assert "hunter2pw" not in proc.stderr and "s3cr3tval" not in proc.stderr
    assert _files_holding(out, "hunter2pw") == [] and _files_holding(out, "s3cr3tval") == []
