"""The run's timeline against ground truth as one PNG (matplotlib), for a README or a paper.

Per person three rows over the run's time: the prompts (ticks coloured by outcome), the
written triplets and the ground-truth events, coloured as ``carma eval events`` judged them
(matched, false, missed), matched pairs joined by a dashed line.
"""

from __future__ import annotations

import io
from pathlib import Path

from carma.errors import CarmaError
from carma.files import write_private
from carma.view.run import RunView

OUTCOME_COLOURS = {"written": "#1b7f3b", "rejected": "#9aa0a6", "failed": "#d93025"}
STATUS_COLOURS = {"matched": "#1b7f3b", "false": "#d93025", "missed": "#e8710a", "unscored": "#5f6368"}
_OTHER_OUTCOME = "#c8ccd0"


def _label(triplet_text: str) -> str:
    return triplet_text.replace("place_down", "place").replace("object_", "o")


def timeline_png(view: RunView, path: str | Path, width_in: float = 12.0, dpi: int = 110) -> Path:
    """Draw the timeline of ``view`` to ``path`` (PNG); returns the path."""
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise CarmaError(f"--png needs matplotlib: pip install 'carma-hri[view]' ({e})") from e
    path = Path(path)
    persons = view.persons or ["-"]
    t0, t1 = view.time_range
    fig, axes = plt.subplots(len(persons), 1, figsize=(width_in, 1.0 + 2.2 * len(persons)), squeeze=False, sharex=True)
    rows = {"prompts": 2.0, "triplets": 1.0, "ground truth": 0.0}
    for ax, person in zip(axes[:, 0], persons, strict=True):
        prompts = [p for p in view.prompts if p.person == person]
        for p in prompts:
            ax.vlines(
                p.t - t0,
                rows["prompts"] - 0.25,
                rows["prompts"] + 0.25,
                colors=OUTCOME_COLOURS.get(p.outcome, _OTHER_OUTCOME),
            )
        gts = [g for g in view.ground_truth if g.event.actor == person]
        for g in gts:
            if g.other_t is not None:
                ax.plot(
                    [g.event.t - t0, g.other_t - t0],
                    [rows["ground truth"], rows["triplets"]],
                    "--",
                    color="#1b7f3b",
                    lw=0.8,
                )
        for i, m in enumerate(m for m in view.triplets if m.event.actor == person):
            x = m.event.t - t0
            ax.plot(x, rows["triplets"], "o", ms=8, color=STATUS_COLOURS[m.status])
            ax.annotate(
                _label(m.event.triplet.describe()),
                (x, rows["triplets"]),
                xytext=(0, 9 + 9 * (i % 2)),
                textcoords="offset points",
                ha="center",
                fontsize=7,
            )
        for i, g in enumerate(gts):
            x = g.event.t - t0
            ax.plot(x, rows["ground truth"], "D", ms=7, color=STATUS_COLOURS[g.status])
            ax.annotate(
                _label(g.event.triplet.describe()),
                (x, rows["ground truth"]),
                xytext=(0, -14 - 9 * (i % 2)),
                textcoords="offset points",
                ha="center",
                fontsize=7,
            )
        ax.set_yticks(list(rows.values()), list(rows.keys()))
        ax.set_ylim(-0.9, 2.6)
        ax.set_xlim(-0.02 * (t1 - t0), 1.02 * (t1 - t0))
        ax.grid(axis="x", color="#eeeeee")
        ax.set_title(
            f"person {person[:8]}: {len(prompts)} prompts, "
            f"{sum(1 for m in view.triplets if m.event.actor == person)} triplets, {len(gts)} ground-truth events",
            fontsize=9,
            loc="left",
        )
        for side in ("top", "right"):
            ax.spines[side].set_visible(False)
    axes[-1, 0].set_xlabel("seconds from the start of the run")
    title = f"carma run {view.name}"
    if view.events is not None:
        c = view.events.counts
        title += f"   event F1 {c.f1:.3f} (tp {c.tp}, fp {c.fp}, fn {c.fn}; ±{view.events.tolerance:g} s)"
    fig.suptitle(title, fontsize=10, x=0.01, ha="left")
    handles = [
        plt.Line2D([], [], color=c, marker="s", ls="", label=f"prompt {k}") for k, c in OUTCOME_COLOURS.items()
    ] + [plt.Line2D([], [], color=c, marker="o", ls="", label=k) for k, c in STATUS_COLOURS.items() if k != "unscored"]
    fig.legend(handles=handles, loc="upper right", ncol=6, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        png = io.BytesIO()
        fig.savefig(png, dpi=dpi, format="png")
        write_private(path, png.getvalue())  # who did what when: 0600 like the run's other files
    except OSError as e:
        raise CarmaError(f"{path}: cannot write ({e.strerror or e})") from e
    finally:
        plt.close(fig)
    return path
