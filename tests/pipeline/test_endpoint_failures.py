"""An unreachable or failing VLM endpoint stops the run with one line; --resume continues it.

The endpoint is a real socket: a closed port (nothing listens) or the loopback
OpenAI-compatible fake answering 503.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest
from raw_clips import run_carma

from carma.cli import cli
from carma.config import Configuration, RunConfig
from carma.pipeline import run_pipeline
from carma.reasoner import get_reasoner
from carma.reasoner.transport import EndpointUnavailable
from fakes.openai_server import MODEL, Fail, FakeOpenAIServer


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_endpoint_stops_before_the_first_frame(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    url = f"http://127.0.0.1:{_closed_port()}/v1"
    done = run_carma("run", str(scene_dir), "--reasoner", f"openai:{MODEL}", "--base-url", url, "--out", str(out))
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1, done.stderr
    assert "cannot reach" in done.stderr and f"{url}" in done.stderr and "before the first frame" in done.stderr
    assert not (out / "prompts.jsonl").exists() or not (out / "prompts.jsonl").read_text()


def _journal(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "prompts.jsonl").read_text().splitlines()]


def test_endpoint_failing_mid_run_trips_the_breaker_and_resume_continues(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    # One prompt at a time, so the requests counted below are those of one prompt after the other
    # (with more in flight, the prompts asked ahead fail too before the breaker trips).
    config = RunConfig(
        scene=scene_dir, configuration=Configuration.TRIGGER, reasoner=f"openai:{MODEL}", out=out, concurrency=1
    )
    with FakeOpenAIServer() as server:
        answer = server.default
        served = []

        def first_five_then_down(request):
            served.append(request)
            return answer(request) if len(served) <= 5 else Fail(503, "overloaded")

        server.default = first_five_then_down
        reasoner = get_reasoner(f"openai:{MODEL}", base_url=server.base_url, sleep=lambda s: None)
        with pytest.raises(EndpointUnavailable, match="8 requests in a row failed"):
            run_pipeline(config, reasoner=reasoner)
        # 5 answered, then one prompt's 5 attempts and 3 of the next: no request after that
        assert len(server.requests) == 5 + 8
        kept = _journal(out)
        assert [e["outcome"] != "failed" for e in kept] == [True] * 5 + [False]

        server.default = answer  # the endpoint is back
        reasoner = get_reasoner(f"openai:{MODEL}", base_url=server.base_url, sleep=lambda s: None)
        result = run_pipeline(RunConfig(**{**config.__dict__, "resume": True}), reasoner=reasoner)
        assert len(server.requests) == 5 + 8 + (32 - 5)  # the 5 done are not asked again
    assert len(result.prompts) == 32 and result.counts["failed"] == 0
    asked = [(e["t"], e["person"]) for e in _journal(out) if e["outcome"] != "failed"]
    assert len(asked) == len(set(asked)) == 32


def test_failing_endpoint_is_one_line_on_the_command_line(scene_dir: Path, tmp_path: Path, capsys) -> None:
    with FakeOpenAIServer() as server:
        server.default = lambda request: Fail(500, "internal error")
        argv = ["run", str(scene_dir), "--reasoner", f"openai:{MODEL}", "--base-url", server.base_url]
        argv += ["--concurrency", "1"]  # the count below is of one prompt at a time
        assert cli([*argv, "--out", str(tmp_path / "o")]) == 2
        assert len(server.requests) == 8  # then the breaker stopped asking
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("carma: error:") and "endpoint failing" in err[-1] and "HTTP 500" in err[-1]
