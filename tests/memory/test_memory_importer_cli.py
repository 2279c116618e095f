"""The dataset importer on the real scene, and ``carma memory …`` through the CLI."""

from __future__ import annotations

import argparse
import hashlib
import json
from datetime import datetime, timezone
from pathlib import Path

import pytest

from carma.datasets import CarmaScene
from carma.memory import open_memory
from carma.memory.importer import import_run, import_scene

PERSON = "67bc6c24b50c035c485bbf56"
RUN = "False-True-False"


@pytest.fixture(scope="module")
def scene(scene_dir: Path) -> CarmaScene:
    return CarmaScene.open(scene_dir)


def test_import_scene_and_run(scene: CarmaScene, tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'm.db'}"
    with open_memory(url) as store:
        assert import_scene(store, scene) == 6
        assert import_scene(store, scene) == 6  # idempotent
        assert [i.id for i in store.instances("object")] == [f"object_{i}" for i in range(1, 6)]
        assert [i.id for i in store.instances("person")] == [PERSON]
        ref = (scene.root / "object_images" / "object_2.jpg").read_bytes()
        (obs,) = store.observations("object_2")
        assert obs.crop_sha256 == hashlib.sha256(ref).hexdigest() and store.crop(obs.crop_sha256) == ref
        assert store.count_observations() == 6  # 5 reference crops + the person's first crop
        run_id = import_run(store, scene, RUN)
        assert import_run(store, scene, RUN) == run_id
        published = scene.run(RUN).results
        stored = store.triplets(run_id=run_id)
        assert [(t.t, t.actor, t.triplet) for t in stored] == [(r.t, r.actor, r.triplet) for r in published]
        assert store.get_run(run_id).configuration == "trigger"
        assert stored[0].meta["reasoner"] == f"published:{RUN}"
        # the last thing the published run says about object_2: placed on the plate
        last = [r for r in published if r.triplet.object == "object_2"][-1]
        state = store.object_state("object_2", run_id=run_id)
        assert state.last_triplet is not None and state.last_triplet.t == last.t
        assert state.support == (last.triplet.on or None) and state.holder is None


def _cli(argv: list[str]) -> int:
    try:
        from carma.cli.main import cli
    except ImportError:  # main CLI not there: drive the subcommand parser directly
        from carma.cli import memory

        parser = argparse.ArgumentParser(prog="carma")
        memory.add_parser(parser.add_subparsers(dest="command"))
        args = parser.parse_args(argv)
        return int(args.func(args))
    return cli(argv)


def test_cli_import_show_state_history_runs_export(
    scene: CarmaScene, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url = f"sqlite:///{tmp_path / 'm.db'}"
    assert _cli(["memory", "import", url, str(scene.root), "--run", RUN]) == 0
    capsys.readouterr()
    run_id = f"{scene.name}/{RUN}"

    assert _cli(["memory", "show", url, "--run", run_id, "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert len(shown["instances"]) == 6
    assert len(shown["triplets"]) == len(scene.run(RUN).results)
    assert set(shown["triplets"][0]) >= {"t", "actor", "action", "object", "on", "robot_interaction"}

    assert _cli(["memory", "state", url, "object_2", "--run", run_id, "--json"]) == 0
    state = json.loads(capsys.readouterr().out)
    assert state["object_id"] == "object_2" and state["last_triplet"]["object"] == "object_2"

    assert _cli(["memory", "history", url, "object_2", "--json"]) == 0
    hist = json.loads(capsys.readouterr().out)
    assert hist["triplets"] and all("object_2" in (t["object"], t["on"]) for t in hist["triplets"])

    assert _cli(["memory", "runs", url]) == 0
    assert run_id in capsys.readouterr().out
    assert _cli(["memory", "show", url]) == 0  # rich tables
    assert "object_5" in capsys.readouterr().out
    assert _cli(["memory", "state", url, "object_4"]) == 0
    assert "held by" in capsys.readouterr().out

    out = tmp_path / "export.json"
    assert _cli(["memory", "export", url, run_id, "-o", str(out)]) == 0
    assert "written to" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["run"]["id"] == run_id and len(data["triplets"]) == len(shown["triplets"])
    assert _cli(["memory", "export", url, run_id]) == 0
    assert json.loads(capsys.readouterr().out)["run"]["id"] == run_id


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["memory", "show", "redis://x"], "unsupported memory URL scheme"),  # wrong scheme
        (["memory", "show", "sqlite:///{tmp}/none.db"], "no such memory file"),  # missing file is not created
        (["memory", "state", "sqlite:///{tmp}/m.db", "object_9"], "unknown instance 'object_9'"),  # unknown id
        (["memory", "export", "sqlite:///{tmp}/m.db", "nope"], "unknown run 'nope'"),  # unknown run
        (["memory", "runs", "postgresql://carma:pw@127.0.0.1:1/x"], "cannot connect"),  # unreachable server
    ],
)
def test_cli_errors_are_one_line(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("carma.cli.main")
    from carma.cli.main import cli

    open_memory(f"sqlite:///{tmp_path / 'm.db'}").close()
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert cli(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("carma: error: ") and message in err and err.count("\n") == 1
    assert ":pw@" not in err
    assert not (tmp_path / "none.db").exists()


def test_piped_tables_keep_ids_and_times_whole_and_prefixes_are_taken(
    scene: CarmaScene, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Piped (capsys is no terminal): every id and time whole; an id's unique prefix is taken
    wherever an id is, as git takes a commit's; an ambiguous one names the candidates."""
    url = f"sqlite:///{tmp_path / 'm.db'}"
    assert _cli(["memory", "import", url, str(scene.root), "--run", RUN]) == 0
    capsys.readouterr()
    run_id = f"{scene.name}/{RUN}"
    first = scene.run(RUN).results[0]
    when = datetime.fromtimestamp(first.t, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]

    assert _cli(["memory", "show", url]) == 0
    shown = capsys.readouterr().out
    assert PERSON in shown and run_id in shown and when in shown and "…" not in shown
    assert _cli(["memory", "runs", url]) == 0
    listed = capsys.readouterr().out
    assert run_id in listed and "…" not in listed

    assert _cli(["memory", "history", url, PERSON[:8], "--run", scene.name[:9], "--json"]) == 0
    hist = json.loads(capsys.readouterr().out)
    assert hist["instance_id"] == PERSON and len(hist["triplets"]) == len(scene.run(RUN).results)
    assert _cli(["memory", "history", url, PERSON[:8]]) == 0
    assert PERSON in capsys.readouterr().out
    assert _cli(["memory", "export", url, scene.name[:9]]) == 0
    assert json.loads(capsys.readouterr().out)["run"]["id"] == run_id

    assert _cli(["memory", "state", url, "object_"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'object_' is ambiguous: object_1, object_2, object_3, object_4, object_5" in err

    # `show`'s "last seen" of an object is the one `state` gives
    assert _cli(["memory", "state", url, "object_2", "--json"]) == 0
    seen = json.loads(capsys.readouterr().out)["last_seen"]
    row = next(line for line in shown.splitlines() if line.startswith("object_2 "))
    stamp = datetime.fromtimestamp(seen, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
    assert row.rstrip().endswith(stamp)
