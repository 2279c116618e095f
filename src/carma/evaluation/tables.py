"""Paper-style tables: Table I (TSR), Table II (per-role accuracy) and event scores.

A :class:`Table` is plain data (title, header, rows) rendered to Markdown, LaTeX or a
rich console table, so the same numbers can go to a terminal, a README or a paper.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from carma.config import Configuration
from carma.datasets.carma import CarmaScene
from carma.errors import DatasetError
from carma.evaluation.events import EventResult, flatten_timeline, score_events
from carma.evaluation.sequence import sequence_accuracy
from carma.evaluation.tsr import TsrResult, task_success_rate

#: Paper Table I, "Sorting Fruits, 1P" column: the setting of scene_009_PsortO.
PAPER_TSR_SORTING_1P: dict[Configuration, float] = {
    Configuration.SAMPLING_PREV: 0.53,
    Configuration.TRIGGER_PREV: 0.56,
    Configuration.TRIGGER: 0.69,
    Configuration.TRIGGER_LABEL_PREV: 0.45,
}


@dataclass
class Table:
    title: str
    header: list[str]
    rows: list[list[Any]]
    notes: list[str] = field(default_factory=list)

    @staticmethod
    def _cell(value: Any) -> str:
        if isinstance(value, float):
            return f"{value:.3f}"
        return "" if value is None else str(value)

    def markdown(self) -> str:
        lines = [f"**{self.title}**", "", "| " + " | ".join(self.header) + " |"]
        lines.append("|" + "|".join([" --- "] * len(self.header)) + "|")
        lines += ["| " + " | ".join(self._cell(v) for v in row) + " |" for row in self.rows]
        lines += [f"\n{n}" for n in self.notes]
        return "\n".join(lines)

    def latex(self) -> str:
        def esc(text: str) -> str:
            return text.replace("_", r"\_").replace("&", r"\&").replace("%", r"\%")

        cols = "|l|" + "c|" * (len(self.header) - 1)
        lines = [
            r"\begin{table}[t]",
            rf"\caption{{{esc(self.title)}}}",
            r"\begin{center}",
            rf"\begin{{tabular}}{{{cols}}}",
            r"\hline",
            " & ".join(esc(h) for h in self.header) + r" \\",
            r"\hline",
        ]
        for row in self.rows:
            lines.append(" & ".join(esc(self._cell(v)) for v in row) + r" \\")
            lines.append(r"\hline")
        lines += [r"\end{tabular}", r"\end{center}", r"\end{table}"]
        return "\n".join(lines)

    def rich(self) -> Any:
        """A rich table that never cuts a cell (use :meth:`split` first to fit a terminal)."""
        from rich.table import Table as RichTable

        table = RichTable(title=self.title)
        for i, (name, width) in enumerate(zip(self.header, self.widths(), strict=True)):
            table.add_column(name, justify="left" if i == 0 else "right", no_wrap=True, min_width=width)
        for row in self.rows:
            table.add_row(*(self._cell(v) for v in row))
        return table

    def widths(self) -> list[int]:
        """Each column's width: its longest cell or header."""
        cells = [self.header, *([self._cell(v) for v in row] for row in self.rows)]
        return [max(len(str(r[i])) for r in cells) for i in range(len(self.header))]

    def text(self) -> str:
        """Plain aligned text, every cell whole (for pipes and files: no terminal to fit)."""
        widths = self.widths()

        def line(cells: Sequence[str]) -> str:
            parts = [c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths, strict=True))]
            return "  ".join(parts).rstrip()

        lines = [self.title, line(self.header), line(["-" * w for w in widths])]
        lines += [line([self._cell(v) for v in row]) for row in self.rows]
        return "\n".join(lines + self.notes)

    def split(self, width: int) -> list[Table]:
        """Column blocks that each fit ``width`` characters as a rich table, every block
        repeating the first (name) column; names are never cut, so a narrow terminal gets
        more blocks rather than shorter names."""
        widths = [w + 3 for w in self.widths()]  # rich: one space of padding each side + a border
        blocks: list[list[int]] = [[]]
        used = 1 + widths[0]
        for i in range(1, len(widths)):
            if blocks[-1] and used + widths[i] > width:
                blocks.append([])
                used = 1 + widths[0]
            blocks[-1].append(i)
            used += widths[i]
        if len(blocks) == 1:
            return [self]
        out = []
        for n, cols in enumerate(blocks, 1):
            keep = [0, *cols]
            out.append(
                Table(
                    f"{self.title} ({n}/{len(blocks)})",
                    [self.header[i] for i in keep],
                    [[row[i] for i in keep] for row in self.rows],
                    self.notes if n == len(blocks) else [],
                )
            )
        return out

    def to_json(self) -> dict[str, Any]:
        return {"title": self.title, "header": self.header, "rows": self.rows, "notes": self.notes}


def _mean(values: Sequence[float]) -> float | None:
    return sum(values) / len(values) if values else None


def tsr_results(scene: CarmaScene) -> dict[Configuration, TsrResult]:
    """TSR of each published configuration run of a scene that has its per-prompt GT."""
    out: dict[Configuration, TsrResult] = {}
    for cfg in Configuration:
        run = scene.root / "runs" / cfg.folder
        gt = scene.root / "ground_truth" / cfg.folder
        if run.is_dir() and gt.is_dir():
            out[cfg] = task_success_rate(run, gt)
    return out


def tsr_table(scenes: Sequence[CarmaScene], results: dict[str, dict[Configuration, TsrResult]] | None = None) -> Table:
    """Paper Table I: configurations x scenes, with the mean over scenes."""
    results = results or {s.name: tsr_results(s) for s in scenes}
    names = [s.name for s in scenes]
    rows: list[list[Any]] = []
    for cfg in Configuration:
        values = [results[n][cfg].tsr if cfg in results[n] else None for n in names]
        rows.append([f"{cfg.number}) {cfg.description}", *values, _mean([v for v in values if v is not None])])
    notes = []
    if any(n.startswith("scene_009") for n in names):
        paper = ", ".join(f"{v:.2f}" for v in PAPER_TSR_SORTING_1P.values())
        notes.append(f"Paper Table I, Sorting Fruits 1P (scene_009): {paper}.")
    return Table("Table I: Task Success Rate (TSR)", ["configuration", *names, "mean"], rows, notes)


def roles_table(
    scenes: Sequence[CarmaScene], results: dict[str, dict[Configuration, TsrResult]] | None = None
) -> Table:
    """Paper Table II: per configuration, action and object accuracy per scene."""
    results = results or {s.name: tsr_results(s) for s in scenes}
    header = ["configuration"]
    for s in scenes:
        header += [f"{s.name} actions", f"{s.name} objects"]
    rows: list[list[Any]] = []
    for cfg in Configuration:
        row: list[Any] = [f"{cfg.number}) {cfg.description}"]
        for s in scenes:
            r = results[s.name].get(cfg)
            row += [r.action_accuracy, r.object_accuracy] if r else [None, None]
        rows.append(row)
    return Table("Table II: accuracy per role", header, rows)


def event_results(scenes: Sequence[CarmaScene], prefix: str, tolerance: float = 5.0) -> EventResult:
    """Micro-aggregated event scores of every ``runs/<prefix>*`` folder of the scenes."""
    total = EventResult(tolerance=tolerance)
    for scene in scenes:
        gt = flatten_timeline(scene.timeline)
        for run in scene.runs(prefix):
            total.add(score_events(gt, run.results, tolerance))
    if total.runs == 0:
        raise DatasetError(f"no run folder matches runs/{prefix}* in {', '.join(s.name for s in scenes)}")
    return total


def run_families(scenes: Sequence[CarmaScene]) -> list[str]:
    """Run names with the trailing iteration number removed (``gpt-5-0`` → ``gpt-5-``)."""
    names: set[str] = set()
    for scene in scenes:
        for run in scene.runs():
            stem = run.name.rstrip("0123456789")
            names.add(stem if stem.endswith("-") and stem != run.name else run.name)
    return sorted(names)


def events_table(scenes: Sequence[CarmaScene], tolerance: float = 5.0) -> Table:
    """Event P/R/F1 and sequence accuracy of every run family, micro-averaged over scenes."""
    rows: list[list[Any]] = []
    for family in run_families(scenes):
        result = event_results(scenes, family, tolerance)
        seq_matched = seq_len = 0
        for scene in scenes:
            gt = flatten_timeline(scene.timeline)
            for run in scene.runs(family):
                seq = sequence_accuracy(gt, run.results)
                seq_matched += seq.matched
                seq_len += seq.length
        c = result.counts
        name = family.rstrip("-") + ("*" if family.endswith("-") else "")
        rows.append(
            [
                name,
                result.runs,
                c.tp,
                c.fp,
                c.fn,
                c.precision,
                c.recall,
                c.f1,
                seq_matched / seq_len if seq_len else None,
            ]
        )
    return Table(
        f"Event scores vs ground_truth.json (tolerance {tolerance:g} s)",
        ["run", "folders", "tp", "fp", "fn", "precision", "recall", "F1", "sequence acc."],
        rows,
    )


def open_scenes(paths: Sequence[Path]) -> list[CarmaScene]:
    return [CarmaScene.open(p) for p in paths]
