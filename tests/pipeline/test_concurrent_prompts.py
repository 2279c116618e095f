"""Overlapping VLM calls within one run (``carma.pipeline.dispatch``) write what a sequential run writes.

The VLM is the loopback OpenAI-compatible fake. Its answers are a function of the prompt
(the last person image's bytes and the caption carrying the previous triplet), and each
takes a different time, so answers arrive out of order: any prompt built with the wrong
previous triplet, or any answer applied out of order, changes the files.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import pytest

from carma.config import Configuration, ReasonerConfig, RunConfig
from carma.memory import open_memory
from carma.pipeline import run_pipeline
from fakes.openai_server import MODEL, FakeOpenAIServer, RecordedRequest, Reply
from fakes.scenes import two_person_scene

#: Fields of a prompt record that measure time, not what was asked or answered.
_TIMING = {"latency_s"}


def scripted_answer(request: RecordedRequest) -> Reply:
    """A deterministic answer per prompt, after a delay of 0-40 ms that depends on it too."""
    h = int(hashlib.sha256(request.prompt_digest.encode()).hexdigest()[:8], 16)
    time.sleep(0.01 * (h % 5))
    objects = request.object_ids
    last = request.captions[-1] if request.captions else ""
    if "previous action was hold" in last:
        # Follows the previous triplet: a prompt that was given the wrong one answers differently.
        held = last.split("previous action was hold ", 1)[1].split()[0]
        answer = {"action": "place_down", "object": held, "on": objects[-1], "relation": "on"}
    else:
        answer = {"action": ("hold", "idle", "grasp")[h % 3], "object": objects[h % len(objects)], "on": ""}
        answer["relation"] = ""
    return Reply(json.dumps({**answer, "robot_interaction": False}))


def _run(scene: Path, out: Path, cfg: Configuration, base_url: str, concurrency: int) -> None:
    config = RunConfig(
        scene=scene,
        configuration=cfg,
        reasoner=ReasonerConfig(f"openai:{MODEL}", base_url=base_url),
        out=out,
        concurrency=concurrency,
        write_rule="answer-changes",
    )
    run_pipeline(config)


def _written(out: Path) -> dict[str, str]:
    """Every result file and the journal, byte for byte (journal without timings)."""
    files = {p.name: p.read_text() for p in sorted(out.glob("*_id_*.json"))}
    journal = [json.loads(line) for line in (out / "prompts.jsonl").read_text().splitlines()]
    files["prompts.jsonl"] = json.dumps([{k: v for k, v in e.items() if k not in _TIMING} for e in journal])
    run = json.loads((out / "run.json").read_text())
    files["run.json prompts"] = json.dumps([{k: v for k, v in p.items() if k not in _TIMING} for p in run["prompts"]])
    files["run.json counts"] = json.dumps(run["counts"])
    with open_memory(f"sqlite:///{out / 'memory.db'}") as memory:
        (run_record,) = memory.runs()
        triplets = memory.triplets(run_id=run_record.id)
    files["memory"] = json.dumps([(t.t, t.actor, t.triplet.to_dict()) for t in triplets])
    return files


@pytest.mark.parametrize(
    ("cfg", "overlap"),
    [
        (Configuration.TRIGGER, True),  # no previous triplet: every prompt is independent
        # one person, each prompt waits for the previous answer (the full tier)
        pytest.param(Configuration.TRIGGER_PREV, False, marks=pytest.mark.slow),
        pytest.param(Configuration.TRIGGER_LABEL_PREV, False, marks=pytest.mark.slow),
        pytest.param(Configuration.SAMPLING_PREV, False, marks=pytest.mark.slow),
    ],
)
def test_concurrent_run_writes_what_a_sequential_run_writes(
    scene_dir: Path, tmp_path: Path, cfg: Configuration, overlap: bool
) -> None:
    written = {}
    in_flight = {}
    for concurrency in (1, 8):
        with FakeOpenAIServer(expected_model=MODEL) as server:
            server.default = scripted_answer
            _run(scene_dir, tmp_path / str(concurrency), cfg, server.base_url, concurrency)
            assert not server.problems, server.problems
            in_flight[concurrency] = server.max_in_flight
        written[concurrency] = _written(tmp_path / str(concurrency))
    assert written[8] == written[1]
    assert len(written[1]) > 5  # the answers did write triplets
    assert in_flight[1] == 1
    assert (in_flight[8] > 1) is overlap, in_flight


def test_persons_are_asked_ahead_independently_of_each_other(tmp_path: Path) -> None:
    scene = two_person_scene(tmp_path)
    written = {}
    in_flight = {}
    for concurrency in (1, 8):
        with FakeOpenAIServer(expected_model=MODEL) as server:
            server.default = scripted_answer
            _run(scene, tmp_path / str(concurrency), Configuration.TRIGGER_PREV, server.base_url, concurrency)
            assert not server.problems, server.problems
            in_flight[concurrency] = server.max_in_flight
        written[concurrency] = _written(tmp_path / str(concurrency))
    assert written[8] == written[1]
    # each person's prompts one after the other, the two persons side by side
    assert in_flight == {1: 1, 8: 2}
