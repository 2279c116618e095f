"""Console output shared by the subcommands: rich on stdout, progress on stderr."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Any


def console() -> Any:
    """stdout for people. Ids, labels and answers come from files and servers anyone may
    write: markup is off (``[bold]`` in an id is text) and every string is passed through
    :func:`carma.untrusted.printable` (escape sequences shown, not sent to the terminal)."""
    from rich.console import Console

    from carma.untrusted import printable

    class _Console(Console):
        def render_str(self, text: str, **kwargs: Any) -> Any:
            return super().render_str(printable(text), **kwargs)

    return _Console(highlight=False, soft_wrap=True, markup=False)


def print_tables(tables: list[Any]) -> None:
    """Tables on stdout: rich in a terminal, split into column blocks that fit its width (names
    are never cut); plain aligned text when piped or redirected, every cell whole."""
    if sys.stdout.isatty():
        out = console()
        for t in tables:
            for block in t.split(out.width):
                out.print(block.rich())
            for note in t.notes:
                out.print(note)
        return
    from carma.untrusted import printable

    sys.stdout.write(printable("\n\n".join(t.text() for t in tables)) + "\n")


def warn(line: str) -> None:
    """One line on stderr that is never wrapped (a log record is, by the terminal's width)."""
    from rich.console import Console

    Console(stderr=True, highlight=False, soft_wrap=True).print(f"carma: warning: {line}", markup=False)


def progress(transient: bool = False) -> Any:
    """A rich progress bar on stderr (so ``--json`` output on stdout stays clean)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
        console=Console(stderr=True),
        transient=transient,
    )


def default_of(cls: type, name: str) -> Any:
    """The default of dataclass ``cls``'s field ``name``: the CLI takes its defaults from the
    config objects, so that they are written once."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()  # type: ignore[operator]


def add_reasoner_settings(p: Any) -> None:
    """``--base-url``, ``--timeout``, ``--reasoner-option KEY=VALUE`` (:class:`~carma.config.ReasonerConfig`)."""
    from carma.config import ReasonerConfig

    p.add_argument(
        "--base-url", help="OpenAI-compatible server for openai: backends (vLLM, Ollama, llama.cpp, LM Studio)"
    )
    timeout = default_of(ReasonerConfig, "timeout_s")
    p.add_argument("--timeout", type=float, default=timeout, help=f"seconds per reasoner request ({timeout:g})")
    p.add_argument(
        "--reasoner-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option of the reasoner backend (e.g. temperature=0.2, max_tokens=300); may be repeated; "
        "an option the backend does not take is an error",
    )


def reasoner_config(args: argparse.Namespace, spec: str | None = None) -> Any:
    """The :class:`~carma.config.ReasonerConfig` of ``--reasoner`` (or ``spec``) and the settings above."""
    from carma.config import ReasonerConfig
    from carma.registry import parse_option_pairs

    return ReasonerConfig(
        spec=spec if spec is not None else args.reasoner,
        base_url=args.base_url,
        timeout_s=args.timeout,
        options=parse_option_pairs(args.reasoner_option, "--reasoner-option"),
    )


def add_run_settings(p: Any) -> None:
    """The options of a run that ``carma run`` and ``carma batch`` share; defaults from
    :class:`~carma.config.RunConfig`."""
    from carma.config import RunConfig

    def d(name: str) -> Any:
        return default_of(RunConfig, name)

    p.add_argument(
        "--memory", metavar="URL", help="sqlite:///file.db | postgresql://… | mongodb://… (default: OUT/memory.db)"
    )
    p.add_argument(
        "--detector",
        help="action detector: recorded (a dataset scene's labels; its default) | pose (raw input's default)",
    )
    p.add_argument(
        "--write-rule",
        default=d("write_rule"),
        help="what the top-level triplet files and Memory hold: grounded (the events Memory's world state "
        "lets through; default) | answer-changes (the paper's answer stream). Every run also keeps the "
        "answer stream in OUT/answers/, which eval tsr scores",
    )
    add_reasoner_settings(p)
    p.add_argument(
        "--image-width",
        type=int,
        default=d("image_width"),
        help=f"prompt images are downscaled to this width ({d('image_width')})",
    )
    p.add_argument(
        "--sampling-interval",
        type=int,
        default=d("sampling_interval"),
        help=f"configuration 1 asks every N-th frame ({d('sampling_interval')})",
    )
    p.add_argument(
        "--concurrency",
        type=int,
        default=d("concurrency"),
        help="reasoner calls in flight: persons of one frame, and later prompts where the configuration allows "
        f"({d('concurrency')})",
    )
