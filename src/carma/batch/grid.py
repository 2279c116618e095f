"""The grid of a batch: scenes × configurations × reasoners × repeats, one cell per ``carma run``.

A cell's output folder is ``OUT/<scene>/<configuration>/<reasoner>[-k]`` (``-k`` only with
``repeat > 1``, k from 0 like the authors' run folders) and holds exactly what ``carma run``
writes there. A cell is complete when its ``run.json`` says the run finished with the cell's
configuration and backend: the pipeline writes that file last, atomically, so a crashed or
killed cell never looks complete and is resumed from its journal instead.

The reasoner ``replay`` without a folder means "the published run of the cell's
configuration": ``replay:<scene>/runs/<use_label-use_trigger-use_previous>``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from carma.config import Configuration, ReasonerConfig, RunConfig
from carma.datasets.paths import GROUND_TRUTH_FILE, RUNS, is_dataset_scene
from carma.errors import CarmaError, ConfigError
from carma.reasoner.base import parse_spec
from carma.reasoner.limits import Limits
from carma.runfolder import read_run_record

#: Written into a cell's folder when the cell failed with something other than a CarmaError.
ERROR_FILE = "batch-error.txt"

ENGINES = ("local", "ray")
#: ``run_options`` keys that are the reasoner's settings (:class:`~carma.config.ReasonerConfig`).
REASONER_SETTINGS = ("base_url", "timeout_s", "max_retries", "options")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")

#: Most repeats of one cell (``--repeat``): the grid is planned up front, cell by cell.
MAX_REPEAT = 1000


def reasoner_slug(spec: str) -> str:
    """A folder name for a backend spec: ``openai:gpt-4o`` → ``openai-gpt-4o``."""
    slug = _UNSAFE.sub("-", spec.replace(":", "-").replace("/", "-")).strip("-.")
    return slug or "reasoner"


@dataclass(frozen=True)
class Cell:
    """One ``carma run`` of a batch."""

    scene: Path
    configuration: Configuration
    reasoner: str
    repeat: int | None = None  # k of ``--repeat N`` (None when N is 1)

    @property
    def folder(self) -> Path:
        """The cell's folder relative to the batch's output root."""
        name = reasoner_slug(self.reasoner) + (f"-{self.repeat}" if self.repeat is not None else "")
        return Path(self.scene.name) / self.configuration.value / name

    @property
    def name(self) -> str:
        return self.folder.as_posix()

    @property
    def family(self) -> str:
        """The row of the report: ``<configuration>/<reasoner>``, repeats summed as ``…*``."""
        base = f"{self.configuration.value}/{reasoner_slug(self.reasoner)}"
        return base + "*" if self.repeat is not None else base

    @property
    def spec(self) -> str:
        """The backend spec the run gets (bare ``replay``: the published run of this configuration)."""
        if self.reasoner.strip().lower() == "replay":
            return f"replay:{self.scene / 'runs' / self.configuration.folder}"
        return self.reasoner


@dataclass(frozen=True)
class BatchConfig:
    """Everything a batch needs; ``run_options`` go into every cell's :class:`RunConfig`
    (``detector``, ``write_rule``, ``base_url``, ``timeout_s``, ``concurrency``, ``memory`` …).

    ``workers``: cells run at once (local engine: processes; ``ray`` without ``address``: the
    CPUs of the Ray started for the batch). ``limits``: each VLM endpoint's budget, shared by
    all workers. ``overwrite`` re-runs complete cells.
    """

    scenes: tuple[Path, ...]
    configurations: tuple[Configuration, ...]
    reasoners: tuple[str, ...]
    out: Path
    repeat: int = 1
    engine: str = "local"
    address: str | None = None
    workers: int | None = None
    overwrite: bool = False
    limits: Limits = field(default_factory=Limits)
    run_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.scenes:
            raise ConfigError("batch: no scene given")
        if not self.configurations:
            raise ConfigError("batch: no configuration given")
        if not self.reasoners:
            raise ConfigError("batch: no reasoner given")
        if self.repeat < 1:
            raise ConfigError(f"--repeat must be >= 1, got {self.repeat}")
        if self.repeat > MAX_REPEAT:
            raise ConfigError(f"--repeat must be at most {MAX_REPEAT}, got {self.repeat}")
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.engine not in ENGINES:
            raise ConfigError(f"unknown engine {self.engine!r}; expected one of {', '.join(ENGINES)}")
        if self.address is not None and self.engine != "ray":
            raise ConfigError("--address is for --engine ray")
        for key in ("scene", "configuration", "reasoner", "out", "resume", "overwrite"):
            if key in self.run_options:
                raise ConfigError(f"batch: run option {key!r} is set per cell, not for the batch")

    def cells(self) -> list[Cell]:
        """The grid, scene-major (one scene's cells next to each other)."""
        repeats: Sequence[int | None] = list(range(self.repeat)) if self.repeat > 1 else [None]
        return [
            Cell(Path(scene), cfg, reasoner, k)
            for scene in self.scenes
            for cfg in self.configurations
            for reasoner in self.reasoners
            for k in repeats
        ]

    @property
    def uses_remote_backend(self) -> bool:
        return any(parse_spec(r).traits.remote for r in self.reasoners)

    def run_config(self, cell: Cell, *, resume: bool = False) -> RunConfig:
        """The cell's ``carma run``: the reasoner settings of ``run_options`` (``base_url``,
        ``timeout_s``, ``max_retries``) go to its :class:`ReasonerConfig`, a ``base_url`` only to
        a backend that has a server (a grid may mix ``local`` with ``openai:…``)."""
        from carma.reasoner.base import REASONERS

        options = dict(self.run_options)
        settings = {k: options.pop(k) for k in REASONER_SETTINGS if k in options}
        if not REASONERS.accepts(parse_spec(cell.spec).name, "base_url"):
            settings.pop("base_url", None)
        return RunConfig(
            scene=cell.scene,
            configuration=cell.configuration,
            reasoner=ReasonerConfig(cell.spec, **settings),
            out=Path(self.out) / cell.folder,
            resume=resume,
            overwrite=self.overwrite,
            **options,
        )


def validate(config: BatchConfig) -> list[Cell]:
    """Check the grid before any work starts; returns its cells.

    Raises :class:`ConfigError` naming the scene, configuration or reasoner that cannot run.
    """
    for scene in config.scenes:
        scene = Path(scene)
        if not scene.exists():
            raise ConfigError(f"{scene}: no such scene")
        scored_only = (scene / GROUND_TRUTH_FILE).exists() or (scene / RUNS).is_dir()
        if scene.is_dir() and not is_dataset_scene(scene) and scored_only:
            raise ConfigError(f"{scene}: no person_actions/ (this scene can be scored, not run)")
    names = [Path(s).name for s in config.scenes]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ConfigError(f"batch: two scenes named {duplicates[0]} would share an output folder")
    for spec in config.reasoners:
        check_reasoner(spec)
    cells = config.cells()
    from carma.reasoner.base import REASONERS

    for cell in cells:
        run = config.run_config(cell)  # the run options are checked as ``carma run`` checks them
        REASONERS.options(run.reasoner.name, run.reasoner.backend_options())  # and the backend's, unbuilt
        if cell.spec != cell.reasoner and not Path(parse_spec(cell.spec).arg).is_dir():
            raise ConfigError(
                f"reasoner replay: {cell.scene.name} has no published run of configuration "
                f"{cell.configuration.value} (runs/{cell.configuration.folder})"
            )
    slugs: dict[str, str] = {}
    for spec in config.reasoners:
        other = slugs.setdefault(reasoner_slug(spec), spec)
        if other != spec:
            raise ConfigError(f"batch: reasoners {other!r} and {spec!r} would share an output folder")
    return cells


def check_reasoner(spec: str) -> None:
    """A spec ``carma run`` would accept, checked without building the backend (no key needed yet)."""
    parse_spec(spec)  # the registry's message lists the backends; a missing model or folder is one line


def finished_run(folder: Path, cell: Cell) -> bool:
    """Whether ``folder`` holds the finished run of ``cell`` (see the module docstring)."""
    try:
        record = read_run_record(folder)
    except CarmaError:  # not a run record: not finished, so resumed from its journal
        return False
    return (
        record is not None
        and bool(record.finished)
        and record.configuration == cell.configuration.value
        and record.backend == cell.spec
    )


def started_run(folder: Path) -> bool:
    """Whether ``folder`` holds anything of a run (it is then resumed, never overwritten)."""
    folder = Path(folder)
    return folder.is_dir() and any(folder.iterdir())


__all__ = [
    "ENGINES",
    "ERROR_FILE",
    "BatchConfig",
    "Cell",
    "check_reasoner",
    "finished_run",
    "reasoner_slug",
    "started_run",
    "validate",
]
