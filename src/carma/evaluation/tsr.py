"""Task Success Rate (paper Table I) and per-role accuracy (Table II).

The dataset README's definition: predictions and the per-prompt ground truth are compared
file by file (matched by name), entry by entry; an entry counts when action, object and
robot_interaction all match; TSR = matches / compared positions, where each file
contributes the length of the longer of its two lists. A file present on one side only
contributes its entries as misses.

TSR is defined on the answers as the paper's system wrote them: a carma run folder keeps that
stream in ``OUT/answers/`` (its top-level files are the grounded events), and
:func:`answer_stream` picks it, so ``task_success_rate(OUT, GT)`` scores the right files.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from carma.datasets.carma import read_triplet_file
from carma.errors import DatasetError
from carma.runfolder.layout import RESULT_NAME, is_result_name
from carma.types import ACTION_SYNONYMS


@dataclass(frozen=True)
class TsrResult:
    """TSR and per-role accuracies over ``compared`` positions."""

    tsr: float
    action_accuracy: float
    object_accuracy: float
    on_accuracy: float
    robot_accuracy: float
    compared: int
    matched: int
    files: int
    only_in_pred: list[str] = field(default_factory=list)
    only_in_gt: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _result_files(folder: Path, side: str) -> dict[str, Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such {side} folder")
    return {p.name: p for p in folder.iterdir() if is_result_name(p.name)}


def _renamed(name: str, actors: Mapping[str, str]) -> str:
    match = RESULT_NAME.match(name)
    if match is None or match["person"] not in actors:
        return name
    return f"{match['ts']}_id_{actors[match['person']]}.{match['ext']}"


def same_action(a: str, b: str) -> bool:
    """TSR's action equality: the word itself, up to the dataset's synonyms.

    Unlike event scoring, grasp and hold are different answers here: the per-prompt ground
    truth says which of the two the prompt's frames show (that is how the published TSR
    values come out: 0.529/0.556/0.667/0.455 on scene_009).
    """

    def canon(word: str) -> str:
        key = word.strip().lower()
        return ACTION_SYNONYMS[key].value if key in ACTION_SYNONYMS else key

    return canon(a) == canon(b)


def answer_stream(folder: Path) -> Path:
    """The folder holding a run's answer stream: ``folder/answers`` in a carma run folder,
    else ``folder`` itself (a published run, another tool's)."""
    answers = Path(folder) / "answers"
    return answers if answers.is_dir() else Path(folder)


def task_success_rate(pred_dir: Path, gt_dir: Path, actors: Mapping[str, str] | None = None) -> TsrResult:
    """Score a predictions folder (its answer stream, :func:`answer_stream`) against a
    per-prompt ground-truth folder; ``actors`` renames predicted persons to annotated ones
    first (:func:`carma.evaluation.actors.match_tsr_actors`)."""
    pred = _result_files(answer_stream(pred_dir), "prediction")
    if actors:
        pred = {_renamed(name, actors): path for name, path in pred.items()}
    gt = _result_files(gt_dir, "ground-truth")
    if not gt:
        raise DatasetError(f"{gt_dir}: no <ts>_id_<person>.json ground-truth files")
    compared = matched = action_ok = object_ok = on_ok = robot_ok = 0
    for name in sorted(set(pred) | set(gt)):
        p = read_triplet_file(pred[name]) if name in pred else []
        g = read_triplet_file(gt[name]) if name in gt else []
        for i in range(max(len(p), len(g))):
            compared += 1
            if i >= len(p) or i >= len(g):
                continue
            a, b = p[i], g[i]
            act = same_action(a.action, b.action)
            obj = a.object == b.object
            on = a.on == b.on
            rob = a.robot_interaction == b.robot_interaction
            action_ok += act
            object_ok += obj
            on_ok += on
            robot_ok += rob
            matched += act and obj and rob

    def ratio(n: int) -> float:
        return n / compared if compared else 0.0

    return TsrResult(
        tsr=ratio(matched),
        action_accuracy=ratio(action_ok),
        object_accuracy=ratio(object_ok),
        on_accuracy=ratio(on_ok),
        robot_accuracy=ratio(robot_ok),
        compared=compared,
        matched=matched,
        files=len(set(pred) | set(gt)),
        only_in_pred=sorted(set(pred) - set(gt)),
        only_in_gt=sorted(set(gt) - set(pred)),
    )
