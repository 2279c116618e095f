"""What a reasoner spec means, decided once: ``parse_spec`` and the backends' own traits."""

from __future__ import annotations

from pathlib import Path

import pytest

from carma.batch import BatchConfig
from carma.config import Configuration, ReasonerConfig
from carma.errors import ConfigError
from carma.reasoner.base import REASONERS, ReasonerTraits, parse_spec, register_backend
from carma.testing.reasoner import ScriptedReasoner


@pytest.mark.parametrize(
    ("spec", "name", "arg", "remote", "mediapipe"),
    [
        ("local", "local", "", False, True),
        ("openai:gpt-4o", "openai", "gpt-4o", True, False),
        (" OpenAI : gpt-4o-mini ", "openai", "gpt-4o-mini", True, False),
        ("gemini:gemini-2.5-flash", "gemini", "gemini-2.5-flash", True, False),
        ("replay:runs/x", "replay", "runs/x", False, False),
        ("replay", "replay", "", False, False),
        ("test", "test", "", False, False),
    ],
)
def test_a_spec_and_what_its_backend_declares(spec: str, name: str, arg: str, remote: bool, mediapipe: bool) -> None:
    parsed = parse_spec(spec)
    assert (parsed.name, parsed.arg, parsed.traits.remote, parsed.traits.needs_mediapipe) == (
        name,
        arg,
        remote,
        mediapipe,
    )
    assert ReasonerConfig(spec).name == name


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("openai", "needs a model name, e.g. openai:gpt-4o"),
        ("gemini:", "needs a model name, e.g. gemini:gemini-2.5-flash"),
        ("replay:", r"needs a folder after ':' \(or plain 'replay'\)"),
        ("llama:7b", r"unknown reasoner 'llama'; expected one of azure:DEPLOYMENT, .*openai:MODEL"),
    ],
)
def test_a_spec_that_cannot_run_is_one_line(spec: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_spec(spec)


def test_a_new_remote_backend_shares_the_batch_budget_without_an_edit_elsewhere(tmp_path: Path) -> None:
    register_backend("farmodel", traits=ReasonerTraits(remote=True, arg="model name", arg_required=True))(
        lambda arg, options: ScriptedReasoner({})
    )
    try:
        grid = BatchConfig(
            scenes=(tmp_path,), configurations=(Configuration.TRIGGER,), reasoners=("farmodel:m1",), out=tmp_path
        )
        assert grid.uses_remote_backend
        with pytest.raises(ConfigError, match="needs a model name"):
            parse_spec("farmodel")
        local = BatchConfig(
            scenes=(tmp_path,), configurations=(Configuration.TRIGGER,), reasoners=("local",), out=tmp_path
        )
        assert not local.uses_remote_backend
    finally:
        REASONERS._entries.pop("farmodel")
