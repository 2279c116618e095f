"""One registry shape for reasoners, Memory backends, action detectors and frame sources."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from carma.cli.main import build_parser
from carma.config import Configuration, ReasonerConfig, RunConfig
from carma.errors import ConfigError
from carma.memory import MEMORY_BACKENDS
from carma.perception.action import DETECTORS
from carma.perception.sources import SOURCES, open_source
from carma.reasoner.base import REASONERS, Reasoner, ReasonerAnswer, get_reasoner
from carma.registry import Registry, build_options, parse_option_pairs


@dataclass(frozen=True)
class _EchoOptions:
    temperature: float = 0.0
    verbose: bool = False
    limit: int | None = None
    folder: Path | None = None
    scene: Path | None = None  # a context value this backend declares


class _Echo(Reasoner):
    def __init__(self, options: _EchoOptions) -> None:
        self.options = options

    def answer(self, prompt: object) -> ReasonerAnswer:  # type: ignore[override]
        return ReasonerAnswer(triplet=None, raw="")


@pytest.fixture
def echo() -> object:
    REASONERS.register("echo", options=_EchoOptions)(lambda arg, options: _Echo(options))
    yield
    REASONERS._entries.pop("echo", None)


def test_every_kind_has_the_same_registry_shape() -> None:
    for registry, name in ((REASONERS, "local"), (MEMORY_BACKENDS, "sqlite"), (DETECTORS, "pose"), (SOURCES, "video")):
        assert isinstance(registry, Registry)
        assert name in registry.names()


def test_a_registered_backend_gets_typed_options(echo: object, tmp_path: Path) -> None:
    reasoner = get_reasoner("echo", temperature="0.25", verbose="yes", limit="3", folder=str(tmp_path))
    assert isinstance(reasoner, _Echo)
    assert reasoner.options == _EchoOptions(temperature=0.25, verbose=True, limit=3, folder=tmp_path)
    assert reasoner.spec == "echo"


def test_context_fills_only_the_fields_a_backend_declares(echo: object, tmp_path: Path) -> None:
    reasoner = get_reasoner("echo", context={"scene": tmp_path, "cache_dir": tmp_path / "cache"})
    assert isinstance(reasoner, _Echo) and reasoner.options.scene == tmp_path  # cache_dir not declared: not given


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"temprature": 0.2}, r"reasoner echo: unknown option 'temprature'; its options: temperature, verbose"),
        ({"temperature": "warm"}, r"reasoner echo: option temperature: expected float, got 'warm'"),
        ({"verbose": "maybe"}, r"option verbose: expected bool"),
        ({"limit": 2.5}, r"option limit: expected int"),
        ({"limit": True}, r"option limit: expected int"),
    ],
)
def test_bad_options_are_one_line_errors(echo: object, options: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as caught:
        get_reasoner("echo", **options)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    ("create", "message"),
    [
        (lambda: get_reasoner("magic"), "unknown reasoner 'magic'; expected one of .*local.*openai:MODEL"),
        (
            lambda: MEMORY_BACKENDS.create("redis", "redis://x"),
            "unknown memory backend 'redis'; expected one of mongodb",
        ),
        (lambda: DETECTORS.create("i3d"), "unknown action detector 'i3d'; expected one of pose, recorded"),
        (lambda: get_reasoner("local", cache_dir="x"), "reasoner local: unknown option 'cache_dir'; its options: none"),
        (lambda: DETECTORS.create("recorded", window=3), "action detector recorded: unknown option 'window'"),
    ],
)
def test_unknown_names_and_options_list_what_there_is(create: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        create()  # type: ignore[operator]


def test_a_source_refuses_options_it_does_not_take(tmp_path: Path) -> None:
    (tmp_path / "clip.mp4").write_bytes(b"")
    with pytest.raises(ConfigError, match=r"clip.mp4: depth_topic: not an option of a video; its options: fps"):
        open_source(tmp_path / "clip.mp4", depth_topic="/depth")


def test_base_url_for_a_backend_without_a_server_is_refused(tmp_path: Path) -> None:
    config = ReasonerConfig("local", base_url="http://127.0.0.1:8000/v1")
    with pytest.raises(ConfigError, match="reasoner local takes no server URL"):
        config.build(scene=tmp_path)
    # The request settings go only where they mean something: local takes neither.
    assert ReasonerConfig("local").backend_options() == {}
    assert ReasonerConfig("openai:m", timeout_s=5, options={"temperature": "0.1"}).backend_options() == {
        "timeout_s": 5,
        "max_retries": 4,
        "temperature": "0.1",
    }


def test_run_config_nests_the_reasoner_and_memory(tmp_path: Path) -> None:
    config = RunConfig(scene=tmp_path, configuration=Configuration.TRIGGER, reasoner="test", memory="sqlite:///m.db")
    assert config.reasoner == ReasonerConfig("test") and config.memory.url == "sqlite:///m.db"
    data = config.to_json()
    assert data["reasoner"]["spec"] == "test" and data["memory"] == "sqlite:///m.db"
    assert RunConfig(scene=tmp_path, configuration=Configuration.TRIGGER, out=tmp_path).memory_url.endswith(
        "/memory.db"
    )


def test_cli_defaults_are_the_config_defaults() -> None:
    parser = build_parser()
    for command in (
        ["run", "scene", "--out", "o"],
        ["batch", "scene", "--config", "3", "--reasoner", "local", "--out", "o"],
    ):
        args = parser.parse_args(command)
        assert args.timeout == ReasonerConfig.timeout_s
        for flag, name in (
            ("image_width", "image_width"),
            ("concurrency", "concurrency"),
            ("write_rule", "write_rule"),
        ):
            assert getattr(args, flag) == getattr(RunConfig, name), (command[0], flag)
        assert args.sampling_interval == RunConfig.sampling_interval
    assert parser.parse_args(["run", "scene", "--out", "o"]).reasoner == ReasonerConfig.spec


def test_option_pairs() -> None:
    assert parse_option_pairs(["temperature=0.2", "max-tokens = 300"], "--reasoner-option") == {
        "temperature": "0.2",
        "max_tokens": "300",
    }
    with pytest.raises(ConfigError, match="--reasoner-option 'temperature': expected KEY=VALUE"):
        parse_option_pairs(["temperature"], "--reasoner-option")


def test_build_options_leaves_none_to_the_default() -> None:
    assert build_options(_EchoOptions, {"temperature": None}, {}, "x") == _EchoOptions()


def test_a_mistyped_reasoner_option_on_the_command_line_is_exit_2(scene_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    command = [sys.executable, "-m", "carma", "run", str(scene_dir), "--reasoner", "test", "--out", str(out)]
    proc = subprocess.run(
        [*command, "--reasoner-option", "temprature=0.2"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == (
        "carma: error: reasoner test: unknown option 'temprature'; its options: none"
    )
    assert "Traceback" not in proc.stderr
    assert not out.exists()  # refused before anything was written
