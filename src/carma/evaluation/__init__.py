"""The paper's metrics with the dataset README's exact definitions.

- :func:`task_success_rate`: TSR and per-role accuracy (Tables I, II), file by file.
- :func:`score_events`: event precision/recall/F1 against ``ground_truth.json``.
- :func:`sequence_accuracy`: ordered non-idle triplets aligned by edit distance.
- :mod:`carma.evaluation.tables`: paper-style tables as Markdown, LaTeX or rich.
"""

from carma.evaluation.events import Counts, EventResult, flatten_timeline, match_events, score_events
from carma.evaluation.sequence import SequenceResult, sequence_accuracy
from carma.evaluation.tables import Table, event_results, events_table, roles_table, tsr_results, tsr_table
from carma.evaluation.tsr import TsrResult, task_success_rate

__all__ = [
    "Counts",
    "EventResult",
    "SequenceResult",
    "Table",
    "TsrResult",
    "event_results",
    "events_table",
    "flatten_timeline",
    "match_events",
    "roles_table",
    "score_events",
    "sequence_accuracy",
    "task_success_rate",
    "tsr_results",
    "tsr_table",
]
