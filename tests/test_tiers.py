"""The suite's own tiers: marks come from the fixtures a test uses (tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest


def test_a_test_that_reads_the_dataset_is_marked_dataset(scene_dir: Path, request: pytest.FixtureRequest) -> None:
    # no @pytest.mark.dataset here: the hook saw ``scene_dir`` -> ``carma_data`` in the closure
    assert request.node.get_closest_marker("dataset") is not None
    assert request.node.get_closest_marker("slow") is None  # what a test needs is not what it costs


@pytest.mark.parametrize("kind", ["sqlite", "postgresql"])
def test_a_postgresql_parameter_is_marked_postgres_and_grouped(kind: str, request: pytest.FixtureRequest) -> None:
    marked = request.node.get_closest_marker("postgres") is not None
    assert marked == (kind == "postgresql")
    group = request.node.get_closest_marker("xdist_group")
    assert (group.args if group else None) == (("postgres",) if marked else None)


def test_a_test_without_heavy_fixtures_gets_no_mark(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    names = {m.name for m in request.node.iter_markers()}
    assert not names & {"dataset", "postgres", "ray", "browser", "mediapipe", "slow", "xdist_group"}


def test_every_fixture_mark_is_registered(pytestconfig: pytest.Config) -> None:
    fixture_marks = next(
        plugin.FIXTURE_MARKS for plugin in pytestconfig.pluginmanager.get_plugins() if hasattr(plugin, "FIXTURE_MARKS")
    )
    registered = {line.split(":")[0] for line in pytestconfig.getini("markers")}
    assert {m for marks in fixture_marks.values() for m in marks} <= registered
