"""Console output shared by the subcommands: rich on stdout, progress on stderr."""

from __future__ import annotations

from typing import Any


def console() -> Any:
    from rich.console import Console

    return Console(highlight=False, soft_wrap=True)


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
