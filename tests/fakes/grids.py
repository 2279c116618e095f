"""Batch grids for tests: synthetic scenes asked through the fake OpenAI-compatible server."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from carma.batch import BatchConfig, Limits
from carma.config import Configuration
from fakes.openai_server import MODEL
from fakes.scenes import two_person_scene


def openai_grid(root: Path, base_url: str, scenes: int, *, concurrent: int | None = None, **kw: Any) -> BatchConfig:
    """``scenes`` two-person scenes (12 frames: 6 + 4 prompts each) × configuration 3 × ``openai:``."""
    run_options = {"base_url": base_url, **kw.pop("run_options", {})}
    return BatchConfig(
        scenes=tuple(two_person_scene(root, frames=12, name=f"s{i}") for i in range(scenes)),
        configurations=(Configuration.TRIGGER,),
        reasoners=(f"openai:{MODEL}",),
        out=root / "grid",
        limits=Limits(concurrent=concurrent),
        run_options=run_options,
        **kw,
    )


def result_files(folder: Path) -> dict[str, str]:
    """A run's triplet files, byte for byte."""
    return {p.name: p.read_text() for p in sorted(folder.glob("*_id_*.json"))}
