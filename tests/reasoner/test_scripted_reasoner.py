"""The ``test`` reasoner of :mod:`carma.testing`: scripted answers through the real pipeline."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from carma.config import Configuration, RunConfig
from carma.errors import ConfigError
from carma.pipeline import run_pipeline
from carma.reasoner import get_reasoner
from carma.testing import ScriptedReasoner

GRASP = {"action": "grasp", "object": "object_2"}
PLACE = {"action": "place_down", "object": "object_2", "on": "object_5", "relation": "on"}


def config(scene_dir: Path, out: Path, reasoner: str = "test") -> RunConfig:
    return RunConfig(scene=scene_dir, configuration=Configuration.TRIGGER, reasoner=reasoner, out=out)


def test_a_sequence_script_is_given_out_in_order_and_recorded(scene_dir: Path, tmp_path: Path) -> None:
    reasoner = ScriptedReasoner([GRASP, None, PLACE])
    result = run_pipeline(config(scene_dir, tmp_path / "run"), reasoner=reasoner)
    assert len(reasoner.prompts) == len(result.prompts) == 32
    assert [t.triplet.describe() for t in result.triplets] == ["grasp object_2", "place_down object_2 on object_5"]
    assert result.triplets[0].t == reasoner.prompts[0].timestamp
    assert result.triplets[1].t == reasoner.prompts[2].timestamp
    assert [p.outcome for p in result.prompts[:4]] == ["written", "no-change", "written", "idle"]
    assert list(reasoner.prompts[0].object_ids[:2]) == ["object_1", "object_2"]


def test_a_function_script_sees_the_prompt(scene_dir: Path, tmp_path: Path) -> None:
    # stateless: it says "grasp" from frame 60 on; grounding writes the first one only
    reasoner = ScriptedReasoner(lambda p: GRASP if p.frame_index >= 60 else None)
    result = run_pipeline(config(scene_dir, tmp_path / "run"), reasoner=reasoner)
    first = next(p.timestamp for p in reasoner.prompts if p.frame_index >= 60)
    assert [(t.triplet.describe(), t.t) for t in result.triplets] == [("grasp object_2", first)]


def test_a_script_file_by_timestamp_through_the_cli(scene_dir: Path, tmp_path: Path) -> None:
    first = run_pipeline(config(scene_dir, tmp_path / "idle"))
    assert first.triplets == []  # `--reasoner test`: idle to everything
    t = first.prompts[5].t
    script = tmp_path / "script.json"
    script.write_text(json.dumps({str(t): GRASP}))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "carma", "run", str(scene_dir), "--config", "trigger"]
    proc = subprocess.run(
        [*cmd, "--reasoner", f"test:{script}", "--out", str(out), "--json"], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    written = [json.loads(p.read_text()) for p in out.glob("*_id_*.json")]
    assert len(written) == 1 and [(e["action"], e["object"]) for e in written[0]] == [("grasp", "object_2")]


def test_bad_scripts_are_one_line_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"not a time": {"action": "grasp"}}')
    with pytest.raises(ConfigError, match="maps timestamps"):
        get_reasoner(f"test:{bad}")
    with pytest.raises(ConfigError, match="bad scripted answer"):
        ScriptedReasoner([{"action": 7}])
