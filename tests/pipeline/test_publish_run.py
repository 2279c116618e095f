"""`carma run --publish`: every written triplet reaches rosbridge and the MCAP file, the run unharmed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from carma.cli import cli

pytest.importorskip("websockets")
pytest.importorskip("mcap")
from fakes.ros_recordings import read_mcap
from fakes.rosbridge_server import FakeRosbridge


def test_run_publishes_every_written_triplet(scene_dir: Path, tmp_path: Path, capsys) -> None:
    replay = f"replay:{scene_dir / 'runs' / 'False-True-False'}"
    mcap = tmp_path / "run.mcap"
    with FakeRosbridge() as bridge:
        argv = ["run", str(scene_dir), "--reasoner", replay, "--out", str(tmp_path / "o"), "--json",
                "--publish", bridge.url, "--publish", f"mcap://{mcap}"]  # fmt: skip
        assert cli(argv) == 0
        summary = json.loads(capsys.readouterr().out)
        assert not bridge.problems, bridge.problems
        received = bridge.published()
    written = summary["triplets"]
    assert len(written) >= 3
    assert received == [{k: v for k, v in t.items() if v != "" or k != "on"} for t in written]
    topics = read_mcap(mcap)
    assert [m for _, _, m in topics["/carma/triplets"]] == received
    assert len(topics["/carma/crops"]) == len(written)  # the actor's crop at each triplet
    assert summary["published"][bridge.url]["sent"] == len(written)


def test_run_with_bridge_down_completes(scene_dir: Path, tmp_path: Path, capsys) -> None:
    replay = f"replay:{scene_dir / 'runs' / 'False-True-False'}"
    bridge = FakeRosbridge().start()
    url = bridge.url
    bridge.stop()  # nobody listens on the port any more
    argv = ["run", str(scene_dir), "--reasoner", replay, "--out", str(tmp_path / "o"), "--json", "--publish", url]
    assert cli(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"]["triplets"] >= 3
    assert summary["published"][url]["sent"] == 0 and summary["published"][url]["unsent"] == len(summary["triplets"])
