"""The batch's grid: folder names, the spec each cell's run gets, what counts as complete."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from carma.batch import BatchConfig, Cell
from carma.batch.grid import finished_run, reasoner_slug
from carma.config import Configuration
from carma.errors import ConfigError

SCENE = Path("/data/scene_009_PsortO")


@pytest.mark.parametrize(
    ("cell", "folder", "spec", "family"),
    [
        # the plain cell of carma run --reasoner local
        (Cell(SCENE, Configuration.TRIGGER, "local"), "scene_009_PsortO/trigger/local", "local", "trigger/local"),
        # bare replay: the published run of the cell's configuration
        (
            Cell(SCENE, Configuration.TRIGGER_PREV, "replay"),
            "scene_009_PsortO/trigger-prev/replay",
            "replay:/data/scene_009_PsortO/runs/False-True-True",
            "trigger-prev/replay",
        ),
        # a model spec becomes a folder name; repeats get -k and sum up as one family
        (
            Cell(SCENE, Configuration.SAMPLING_PREV, "openai:gpt-5", 1),
            "scene_009_PsortO/sampling-prev/openai-gpt-5-1",
            "openai:gpt-5",
            "sampling-prev/openai-gpt-5*",
        ),
        # a replay folder given as a path
        (
            Cell(SCENE, Configuration.TRIGGER, "replay:out/my run/cache"),
            "scene_009_PsortO/trigger/replay-out-my-run-cache",
            "replay:out/my run/cache",
            "trigger/replay-out-my-run-cache",
        ),
    ],
)
def test_cell_folder_spec_family(cell: Cell, folder: str, spec: str, family: str) -> None:
    assert cell.folder.as_posix() == folder
    assert cell.spec == spec
    assert cell.family == family


def test_cells_with_repeats_are_scene_major() -> None:
    config = BatchConfig(
        scenes=(SCENE, Path("/data/other")),
        configurations=(Configuration.TRIGGER, Configuration.TRIGGER_PREV),
        reasoners=("local",),
        out=Path("out"),
        repeat=2,
    )
    names = [c.name for c in config.cells()]
    assert names == [
        "scene_009_PsortO/trigger/local-0",
        "scene_009_PsortO/trigger/local-1",
        "scene_009_PsortO/trigger-prev/local-0",
        "scene_009_PsortO/trigger-prev/local-1",
        "other/trigger/local-0",
        "other/trigger/local-1",
        "other/trigger-prev/local-0",
        "other/trigger-prev/local-1",
    ]


@pytest.mark.parametrize(
    ("kwargs", "error"),
    [
        ({"repeat": 0}, "--repeat must be >= 1"),
        ({"workers": 0}, "--workers must be >= 1"),
        ({"engine": "spark"}, "unknown engine 'spark'"),
        ({"address": "127.0.0.1:6379"}, "--address is for --engine ray"),
        ({"run_options": {"out": "x"}}, "set per cell"),
        ({"reasoners": ()}, "no reasoner given"),
    ],
)
def test_bad_batch_config(kwargs: dict[str, object], error: str) -> None:
    base: dict[str, object] = {
        "scenes": (SCENE,),
        "configurations": (Configuration.TRIGGER,),
        "reasoners": ("local",),
        "out": Path("out"),
    }
    with pytest.raises(ConfigError, match=error):
        BatchConfig(**{**base, **kwargs})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("run_json", "complete"),
    [
        ({"finished": 1.0, "config": {"configuration": "trigger"}, "backend": "local"}, True),  # the cell's own run
        ({"config": {"configuration": "trigger"}, "backend": "local"}, False),  # never finished
        ({"finished": 1.0, "config": {"configuration": "trigger-prev"}, "backend": "local"}, False),  # another config
        ({"finished": 1.0, "config": {"configuration": "trigger"}, "backend": "openai:x"}, False),  # another backend
        ("not json {", False),  # torn
        (None, False),  # no run.json: crashed before the end
    ],
)
def test_finished_run(tmp_path: Path, run_json: object, complete: bool) -> None:
    if isinstance(run_json, dict):
        (tmp_path / "run.json").write_text(json.dumps(run_json))
    elif isinstance(run_json, str):
        (tmp_path / "run.json").write_text(run_json)
    assert finished_run(tmp_path, Cell(SCENE, Configuration.TRIGGER, "local")) is complete


def test_reasoner_slug_is_a_plain_folder_name() -> None:
    assert reasoner_slug("gemini:gemini-2.5-flash") == "gemini-gemini-2.5-flash"
    assert reasoner_slug("../../etc") == "etc"


def _mixed_grid(tmp_path: Path, reasoners: tuple[str, ...], **run_options: object) -> BatchConfig:
    scene = tmp_path / "scene_x"
    (scene / "person_actions").mkdir(parents=True, exist_ok=True)
    return BatchConfig(
        scenes=(scene,),
        configurations=(Configuration.TRIGGER,),
        reasoners=reasoners,
        out=tmp_path / "out",
        run_options=run_options,
    )


def test_reasoner_settings_reach_only_the_backends_that_take_them(tmp_path: Path) -> None:
    from carma.batch.grid import validate

    config = _mixed_grid(tmp_path, ("local", "openai:m"), base_url="http://127.0.0.1:9/v1", timeout_s=7.0)
    cells = validate(config)
    local, remote = (config.run_config(c).reasoner for c in cells)
    assert local.base_url is None and remote.base_url == "http://127.0.0.1:9/v1"
    assert remote.backend_options() == {"timeout_s": 7.0, "max_retries": 4, "base_url": "http://127.0.0.1:9/v1"}


def test_a_backend_option_one_cell_does_not_take_fails_before_any_run(tmp_path: Path) -> None:
    from carma.batch.grid import validate

    assert validate(_mixed_grid(tmp_path, ("openai:m",), options={"temperature": "0.2"}))
    with pytest.raises(ConfigError, match="reasoner local: unknown option 'temperature'"):
        validate(_mixed_grid(tmp_path, ("openai:m", "local"), options={"temperature": "0.2"}))
