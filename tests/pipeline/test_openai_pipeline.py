"""`carma run` with the OpenAI backend against a real OpenAI-compatible server on loopback.

The fake server speaks the wire protocol (it is the VLM we do not ship); faults are
injected into the first requests. The whole scene must complete with every prompt
answered exactly once and the answers written in frame order.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from carma.config import Configuration, RunConfig
from carma.pipeline import run_pipeline
from carma.reasoner import get_reasoner
from fakes.openai_server import FAKE_KEY, MODEL, Fail, FakeOpenAIServer, Raw, Reply, Stall


def _answer(obj: str, action: str = "hold", on: str = "") -> str:
    return json.dumps(
        {"action": action, "object": obj, "on": on, "relation": "on" if on else "", "robot_interaction": False}
    )


def test_scene_completes_through_faults(scene_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", FAKE_KEY)
    waits: list[float] = []
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.script(
            Fail(429, headers={"Retry-After": "1"}),
            Reply(_answer("object_2")),  # prompt 1: rate limited, then ok
            Fail(500),
            Reply(_answer("object_2", "place_down", "object_5")),  # prompt 2: server error
            Raw("<html>502 bad gateway</html>"),
            Reply(_answer("object_4")),  # prompt 3: garbage body
            Reply(_answer("object_9")),
            Reply(_answer("object_4", "place_down", "object_3")),  # 4: unknown id
            Stall(3.0, Reply(_answer("object_1"))),
            Reply(_answer("object_1")),  # 5: timeout, retried
            Reply("I cannot tell."),
            Reply(""),
            Reply("{}"),  # 6: invalid three times: recorded as a failure
        )
        reasoner = get_reasoner(f"openai:{MODEL}", base_url=server.base_url, timeout_s=1.0, sleep=waits.append)
        out = tmp_path / "run"
        # One prompt at a time: the script is consumed in request order (concurrency: test_concurrent_prompts).
        config = RunConfig(
            scene=scene_dir, configuration=Configuration.TRIGGER, reasoner=f"openai:{MODEL}", out=out, concurrency=1
        )
        result = run_pipeline(config, reasoner=reasoner)
        assert not server.problems, server.problems
        requests = len(server.requests)
    prompts = result.prompts
    assert len(prompts) == 32  # every trigger frame, once
    assert [p.outcome for p in prompts].count("failed") == 1
    failed = next(p for p in prompts if p.outcome == "failed")
    assert "invalid answer" in (failed.error or "") and failed.t == prompts[5].t
    # 32 prompts + 1 retry each for prompts 1-5 + 2 retries for prompt 6 (the stalled request counts too)
    assert requests == 32 + 5 + 2
    assert waits and waits[0] >= 1.0  # Retry-After was honoured
    written = [t.triplet.describe() for t in result.triplets]
    assert written[:4] == [
        "hold object_2",
        "place_down object_2 on object_5",
        "hold object_4",
        "place_down object_4 on object_3",
    ]
    assert written[4] == "hold object_1"
    # nothing doubled: one result file per written triplet, one journal line per prompt
    assert len(list(out.glob("*_id_*.json"))) == len(result.triplets)
    assert len((out / "prompts.jsonl").read_text().splitlines()) == 32
    run = json.loads((out / "run.json").read_text())
    assert run["counts"]["failed"] == 1
    assert sum(p["tokens_in"] for p in run["prompts"]) > 0
    assert FAKE_KEY not in (out / "run.json").read_text()
