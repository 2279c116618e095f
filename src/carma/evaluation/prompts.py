"""Score any reasoner on exactly the prompts the paper's runs asked (``carma eval prompts``).

A dataset scene keeps, per paper configuration, the prompts its published GPT-4o run was
asked, as images, with an annotation beside each::

    SCENE/object_images/object_1.jpg …          the objects, in this (natural) order
    SCENE/ground_truth/<cfg>/<ts>_id_<person>.jpg   the prompt mosaic the VLM saw
    SCENE/ground_truth/<cfg>/<ts>_id_<person>.json  its annotation: a list of triplet dicts
    SCENE/runs/<cfg>/<ts>_id_<person>.json      the published run's answer to that prompt
    SCENE/runs/<model-run>/<ts>_id_<person>.json    the authors' later runs (same frames, where they answered)
    SCENE/person_actions/<ts>_id_<person>.pkl   the detector's label at each frame (for the label caption)

``<cfg>`` is ``use_label-use_trigger-use_previous_triplet`` (``True-True-True`` = paper
configuration 4). A mosaic is one row of equal tiles, each framed by a black border
(on scene_009: 128 px wide, 117 px high, 2 px black borders, one cell every 132 px): first one tile per
object in ``object_images`` order (``robot_hand`` last where the scene has one), then the
person's last crops ``image_0..image_{n-1}`` (n = 4, fewer at the very start of a scene);
captions are printed in a white area below the row. :func:`slice_mosaic` finds the tiles
from the image itself (rows and columns that are uniformly black or white are borders and
gaps), so carma's own ``--save-prompts`` mosaics (white 4 px gaps) slice too.

:func:`score_prompts` turns every mosaic of a configuration into the
:class:`~carma.reasoner.prompt.Prompt` the pipeline would have built (tiles as images with
``source`` set to the tile's pixels; object tiles captioned with the object ids; the last
person tile captioned with the detector's label, read from ``person_actions/`` at that
frame, and/or the backend's own previous answer, as the configuration says;
``context["history"]`` the triplets written so far, as the pipeline writes them: changed and
not idle), asks the backend in time order and scores each answer against the annotation.

Scoring, per prompt:

- an answer is **correct** when it equals at least one entry of the annotation list (an
  annotation may allow several readings); equal means same action, same ``object``, same
  ``on``. ``robot_interaction`` is not compared (the issue's definition; scene_009 has no robot).
- action equality is the authors' event classes by default (``match="events"``: grasp,
  pick_up and hold all count as hold, place = place_down, fill = pour), since an annotation
  says "pick_up" at one prompt and "hold" at the next for one and the same grasp.
  ``match="tsr"`` is the paper's TSR matching: the dataset's synonyms (pick_up = grasp,
  place = place_down, fill = pour), but grasp ≠ hold.
- idle (also an empty annotation list) equals idle, whatever object it names.
- a backend that answers "no change" (``triplet=None``: a replay of an unrecorded prompt)
  keeps its previous answer (idle before the first one), as the pipeline reads it; a
  backend that fails (invalid answer after retries, unreachable) scores a miss.

Published runs, side by side: ``runs/<cfg>`` (the run named like the configuration folder)
wrote a file only when its answer changed, so where it has no file for a prompt its answer
is its latest earlier file's (idle before the first; "unchanged" and "idle" cannot be told
apart, both are not written). In the dataset that run has a file for every prompt of its
folder, since the folder was made from its files. Any other run folder (the authors' later
runs) counts only where it has a file for exactly that frame and person. The three other
paper configurations' runs are left out: at the same frame their prompt carried other
captions, and they are scored with their own ``--config``.

Limits: the folder holds only the prompts where the published run wrote a file; a backend
is asked those, not the prompts in between that the published run answered "unchanged", so
its history is thinner than in a pipeline run.

Example::

    from carma.evaluation.prompts import score_prompts
    score = score_prompts("scene_009_PsortO", "trigger-label-prev", "local")
    print(score.correct, "/", score.prompts, score.runs["True-True-True"].correct)
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from carma.config import Configuration, ReasonerConfig
from carma.datasets.carma import CarmaScene, read_image, read_triplet_file
from carma.errors import ConfigError, DatasetError, ReasonerError
from carma.evaluation.tsr import same_action
from carma.reasoner.base import Reasoner
from carma.reasoner.prompt import ObjectGallery, Prompt, build_prompt, encode_image
from carma.runfolder import parse_result_name
from carma.types import ROBOT_HAND, PersonView, TimedTriplet, Triplet, eval_action

logger = logging.getLogger(__name__)

Match = Literal["tsr", "events"]

#: A pixel is border/gap when all channels are this dark, or all this light (JPEG keeps a
#: 0-valued border within a few levels; white gaps within ~20 levels next to bright images).
_DARK = 60
_LIGHT = 200
#: Share of a row's / column's pixels that must be border-coloured for it to be a border.
_BORDER_SHARE = 0.98
#: Tiles of one mosaic are equal; a piece this much narrower than the widest is an artefact.
_MIN_TILE_SHARE = 0.25
#: A tile may look narrower than its cell (dark content along its edge), but not below this
#: share of it: then the row is not one of equal tiles.
_MIN_WIDTH_SHARE = 0.7
#: The paper's window: person crops per prompt.
_WINDOW = 4
#: File names keep timestamps to ~1 µs; frames are ~70 ms apart.
_TIME_EPS = 1e-4


# -- slicing ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TileBox:
    """One tile of a mosaic in pixels: rows ``y0:y1``, columns ``x0:x1``."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        return self.y1 - self.y0


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open ``(start, stop)`` of each run of ``True`` in a 1-D mask."""
    padded = np.concatenate([[False], mask.astype(bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _pieces(border: np.ndarray) -> list[tuple[int, int]]:
    """Column spans between border columns (``border``: the tile row's border-coloured pixels)."""
    pieces = _runs(border.mean(axis=0) < _BORDER_SHARE)
    if not pieces:
        return []
    widest = max(b - a for a, b in pieces)
    return [(a, b) for a, b in pieces if b - a >= _MIN_TILE_SHARE * widest]


def tile_boxes(image: np.ndarray, where: str = "mosaic") -> list[TileBox]:
    """Find the tiles of a one-row prompt mosaic from its borders and gaps.

    The tile row is the first band of rows that are not uniformly border-coloured (black or
    white); inside it, columns that are uniformly black separate the tiles (uniformly white
    where no black column does: carma's own mosaics have white gaps).

    Raises:
        DatasetError: no tile row, or tiles of unequal width (``where`` names the file).
    """
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        raise DatasetError(f"{where}: expected an HxWx3 image, got shape {getattr(image, 'shape', None)}")
    dark = image.max(axis=2) < _DARK
    light = image.min(axis=2) > _LIGHT
    border_rows = (dark.mean(axis=1) >= _BORDER_SHARE) | (light.mean(axis=1) >= _BORDER_SHARE)
    content = np.flatnonzero(~border_rows)
    if content.size == 0:
        raise DatasetError(f"{where}: no tile row found (the image is uniformly dark or light)")
    top = int(content[0])
    below = np.flatnonzero(border_rows[top:])
    bottom = top + int(below[0]) if below.size else image.shape[0]
    band = slice(top, bottom)
    # Black borders (the dataset's mosaics) first: white also occurs inside tiles (the table,
    # a white background beside an object), black across a whole tile height hardly ever.
    # White gaps (carma's own --save-prompts mosaics) only when no black border splits the row.
    pieces = _pieces(dark[band])
    if len(pieces) <= 1:
        gaps = _pieces(light[band])
        pieces = gaps if len(gaps) > len(pieces) else pieces
    if not pieces:
        raise DatasetError(f"{where}: no tiles found in the tile row (rows {top}..{bottom})")
    return [TileBox(a, top, b, bottom) for a, b in _on_grid(pieces, where)]


def _mode(values: Sequence[int]) -> int:
    return int(np.bincount(np.asarray(values)).argmax())


def _on_grid(pieces: Sequence[tuple[int, int]], where: str) -> list[tuple[int, int]]:
    """Snap the pieces to the mosaic's grid of equal cells.

    Content as dark as the border along a tile's whole edge (a dark jacket at the crop's
    side) makes a piece narrower than its tile; the tiles' common width and pitch (the most
    frequent ones) and the grid's offset (from the pieces found whole) put it back.
    """
    widths = [b - a for a, b in pieces]
    width = _mode(widths)
    starts = [a for a, _ in pieces]
    pitch = _mode([b - a for a, b in itertools.pairwise(starts)]) if len(pieces) > 1 else width
    whole = [a - k * pitch for k, (a, b) in enumerate(pieces) if b - a == width]
    offset = int(np.median(whole))
    cells: list[tuple[int, int]] = []
    for k, (a, b) in enumerate(pieces):
        x0 = offset + k * pitch
        # A piece may be narrower than its cell, never reach outside it (1 px of JPEG slack).
        if a < x0 - 1 or b > x0 + width + 1 or b - a < width * _MIN_WIDTH_SHARE:
            raise DatasetError(
                f"{where}: tile {k + 1} at columns {a}..{b} is off the grid of {width} px tiles every {pitch} px "
                f"(tile widths {widths}); not a one-row prompt mosaic"
            )
        cells.append((x0, x0 + width))
    return cells


def slice_mosaic(image: np.ndarray, where: str = "mosaic") -> list[np.ndarray]:
    """The tiles of a mosaic, left to right, as BGR arrays (copies, without borders)."""
    return [np.ascontiguousarray(image[b.y0 : b.y1, b.x0 : b.x1]) for b in tile_boxes(image, where)]


# -- the recorded prompts ------------------------------------------------------------------


@dataclass(frozen=True)
class RecordedPrompt:
    """One prompt of a published run: its mosaic and the annotation beside it."""

    t: float
    person: str
    mosaic: Path
    truth: tuple[Triplet, ...]


def recorded_prompts(scene: CarmaScene, configuration: Configuration | str) -> list[RecordedPrompt]:
    """The mosaics of ``ground_truth/<cfg folder>/`` with their annotations, in time order.

    Raises:
        DatasetError: no such folder, no mosaics in it, a mosaic without its annotation.
    """
    folder = scene.prompt_ground_truth(configuration)
    out: list[RecordedPrompt] = []
    for path in sorted(folder.glob("*_id_*.jpg")):
        t, person = parse_result_name(path.name)
        annotation = path.with_suffix(".json")
        if not annotation.exists():
            raise DatasetError(f"{path}: no annotation {annotation.name} beside the prompt mosaic")
        out.append(RecordedPrompt(t, person, path, tuple(read_triplet_file(annotation))))
    if not out:
        raise DatasetError(f"{folder}: no prompt mosaics (<ts>_id_<person>.jpg) for configuration {folder.name}")
    out.sort(key=lambda p: (p.t, p.person))
    return out


# -- scoring -------------------------------------------------------------------------------


def _same_action(a: str, b: str, match: Match) -> bool:
    return same_action(a, b) if match == "tsr" else eval_action(a) == eval_action(b)


def is_correct(answer: Triplet | None, truth: Sequence[Triplet], match: Match = "tsr") -> bool:
    """Whether ``answer`` equals one of the annotated entries (action, object, ``on``).

    Idle equals idle whatever object is named; an empty annotation is idle; no answer
    (the backend failed) is never correct.
    """
    if answer is None:
        return False
    entries = list(truth) or [Triplet.idle()]
    for entry in entries:
        if answer.is_idle or entry.is_idle:
            if answer.is_idle and entry.is_idle:
                return True
            continue
        if _same_action(answer.action, entry.action, match) and (answer.object, answer.on) == (entry.object, entry.on):
            return True
    return False


@dataclass(frozen=True)
class RunAnswer:
    """A published run's answer to one prompt; ``carried`` when read from an earlier file."""

    triplet: Triplet
    correct: bool
    carried: bool = False

    def to_json(self) -> dict[str, Any]:
        return {"answer": self.triplet.to_dict(), "correct": self.correct, "carried": self.carried}


@dataclass(frozen=True)
class RunScore:
    """How many of the prompts a published run answered, and how many correctly."""

    answered: int = 0
    correct: int = 0

    def to_json(self) -> dict[str, int]:
        return {"answered": self.answered, "correct": self.correct}


@dataclass(frozen=True)
class PromptRow:
    """One prompt: the annotation, the backend's answer and the published runs' answers."""

    t: float
    person: str
    truth: tuple[Triplet, ...]
    answer: Triplet | None
    correct: bool
    runs: Mapping[str, RunAnswer] = field(default_factory=dict)
    #: "answered", "no-change" (kept the previous answer) or "failed: …"
    outcome: str = "answered"
    confidence: float | None = None
    #: The backend's own account of its answer (the ``local`` reasoner's measurements).
    evidence: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "t": self.t,
            "person": self.person,
            "truth": [e.to_dict() for e in self.truth],
            "answer": self.answer.to_dict() if self.answer is not None else None,
            "correct": self.correct,
            "outcome": self.outcome,
            "confidence": self.confidence,
            "evidence": dict(self.evidence),
            "runs": {name: r.to_json() for name, r in self.runs.items()},
        }


@dataclass(frozen=True)
class PromptScore:
    """A backend scored on a configuration's recorded prompts, with the published runs."""

    scene: str
    configuration: Configuration
    reasoner: str
    match: Match
    rows: tuple[PromptRow, ...]
    runs: Mapping[str, RunScore]

    @property
    def prompts(self) -> int:
        return len(self.rows)

    @property
    def correct(self) -> int:
        return sum(r.correct for r in self.rows)

    @property
    def accuracy(self) -> float:
        return self.correct / self.prompts if self.prompts else 0.0

    @property
    def failed(self) -> int:
        return sum(r.outcome.startswith("failed") for r in self.rows)

    def to_json(self) -> dict[str, Any]:
        return {
            "scene": self.scene,
            "configuration": self.configuration.value,
            "folder": self.configuration.folder,
            "reasoner": self.reasoner,
            "match": self.match,
            "prompts": self.prompts,
            "correct": self.correct,
            "accuracy": self.accuracy,
            "failed": self.failed,
            "runs": {name: r.to_json() for name, r in self.runs.items()},
            "rows": [r.to_json() for r in self.rows],
        }


def published_answers(
    scene: CarmaScene, configuration: Configuration, prompts: Sequence[RecordedPrompt], match: Match = "events"
) -> dict[str, dict[tuple[float, str], RunAnswer]]:
    """Each published run's answers to the prompts, keyed by (t, person) (see module doc)."""
    others = {c.folder for c in Configuration} - {configuration.folder}
    out: dict[str, dict[tuple[float, str], RunAnswer]] = {}
    for run in scene.runs():
        if run.name in others:
            continue
        own = run.name == configuration.folder
        by_person: dict[str, list[TimedTriplet]] = {}
        for row in run.results:
            by_person.setdefault(row.actor, []).append(row)
        answers: dict[tuple[float, str], RunAnswer] = {}
        for p in prompts:
            rows = by_person.get(p.person, [])
            # Several entries in one file: the first is the answer (a reasoner states one triplet).
            exact = next((r for r in rows if abs(r.t - p.t) < _TIME_EPS), None)
            if exact is not None:
                answers[(p.t, p.person)] = RunAnswer(exact.triplet, is_correct(exact.triplet, p.truth, match))
            elif own:
                earlier = [r for r in rows if r.t < p.t]
                carried = earlier[-1].triplet if earlier else Triplet.idle()
                answers[(p.t, p.person)] = RunAnswer(carried, is_correct(carried, p.truth, match), carried=True)
        if answers:
            out[run.name] = answers
    return out


@dataclass
class _FrameInfo:
    """What the scene's recorded perception says about the prompts' frames."""

    times: list[float]
    index: dict[float, int]
    labels: dict[tuple[float, str], str]

    def frame_of(self, t: float) -> float | None:
        i = int(np.searchsorted(self.times, t - _TIME_EPS))
        return self.times[i] if i < len(self.times) and abs(self.times[i] - t) < _TIME_EPS else None

    def tile_times(self, t: float, n: int) -> list[float]:
        """Times of the ``n`` person tiles (the last ``n`` frames up to ``t``).

        At a frame missing from ``person_actions/`` (or without it) they are spaced by the
        median frame period back from ``t``, since the crops in between are not known.
        """
        own = self.frame_of(t)
        if own is not None:
            i = self.times.index(own)
            if i + 1 >= n:
                return self.times[i + 1 - n : i + 1]
        period = float(np.median(np.diff(self.times))) if len(self.times) > 1 else 0.0
        return [t - (n - 1 - k) * period for k in range(n)]


def _frame_info(scene: CarmaScene) -> _FrameInfo:
    # One pass over the recorded frames (restricted unpickling) for labels and frame
    # indices that count missing frames, as the pipeline numbers them.
    info = _FrameInfo([], {}, {})
    for frame in scene.iter_frames():
        key = round(frame.timestamp, 6)
        info.times.append(frame.timestamp)
        info.index[key] = frame.index
        for view in frame.persons:
            info.labels[(key, view.person_id)] = view.label
    return info


class _Person:
    """The backend's state for one person, as the pipeline keeps it."""

    def __init__(self) -> None:
        self.previous: Triplet | None = None


def _objects(scene: CarmaScene) -> list[str]:
    ids = scene.object_ids()
    return [*ids, ROBOT_HAND] if scene.robot_hand is not None else ids


def score_prompts(
    scene: CarmaScene | str | Path,
    configuration: Configuration | str | int,
    reasoner: Reasoner | ReasonerConfig | str,
    *,
    match: Match = "events",
    image_width: int = 256,
    on_prompt: Callable[[PromptRow], None] | None = None,
    on_start: Callable[[int], None] | None = None,
    person_transform: Callable[[np.ndarray], np.ndarray] | None = None,
    reference_transform: Callable[[np.ndarray], np.ndarray] | None = None,
) -> PromptScore:
    """Ask ``reasoner`` every recorded prompt of ``configuration`` and score the answers.

    ``person_transform`` and ``reference_transform`` change each mosaic's person tiles and
    object tiles (BGR uint8 -> BGR uint8) before they are asked: the same prompts as another
    camera or room would give them (:func:`carma.testing.variants.variant_prompts`).

    ``reasoner`` is a backend, or a :class:`~carma.config.ReasonerConfig` or a spec string
    (``local``, ``replay:DIR``, ``openai:MODEL``…) built through the backend registry; a
    backend built here is closed here. See the module docstring for what is read and how it is scored.

    Raises:
        DatasetError: missing folder, no mosaics, unreadable image, wrong number of tiles.
    """
    if match not in ("tsr", "events"):
        raise ConfigError(f"unknown match {match!r}; expected tsr or events")
    if not isinstance(scene, CarmaScene):
        scene = CarmaScene.open(scene, need_frames=False)
    cfg = Configuration.parse(configuration)
    prompts = recorded_prompts(scene, cfg)
    object_ids = _objects(scene)
    if not object_ids:
        raise DatasetError(f"{scene.root / 'object_images'}: no object reference crops; cannot caption the tiles")
    has_frames = bool(scene.frames)
    info = _frame_info(scene) if has_frames else _FrameInfo([], {}, {})
    if cfg.use_label and not has_frames:
        logger.warning("%s: no person_actions/; prompts go without the detector's label", scene.name)
    published = published_answers(scene, cfg, prompts, match)
    if isinstance(reasoner, str):
        reasoner = ReasonerConfig(reasoner)
    owned = isinstance(reasoner, ReasonerConfig)
    backend = reasoner.build(scene=scene.root) if isinstance(reasoner, ReasonerConfig) else reasoner
    persons: dict[str, _Person] = {}
    history: list[TimedTriplet] = []
    rows: list[PromptRow] = []
    try:
        backend.preflight()  # as `carma run` does: a dead endpoint is one line before the first prompt
        if on_start is not None:
            on_start(len(prompts))
        for recorded in prompts:
            tiles = slice_mosaic(read_image(recorded.mosaic), str(recorded.mosaic))
            n_person = len(tiles) - len(object_ids)
            if not 1 <= n_person <= _WINDOW:
                raise DatasetError(
                    f"{recorded.mosaic}: {len(tiles)} tiles, expected {len(object_ids)} objects "
                    f"({', '.join(object_ids)}) + 1..{_WINDOW} person images"
                )
            if reference_transform is not None:
                tiles[: len(object_ids)] = [reference_transform(t) for t in tiles[: len(object_ids)]]
            if person_transform is not None:
                tiles[len(object_ids) :] = [person_transform(t) for t in tiles[len(object_ids) :]]
            state = persons.setdefault(recorded.person, _Person())
            prompt = _prompt(recorded, cfg, tiles, object_ids, n_person, info, state, history, image_width)
            row = _ask(backend, prompt, recorded, state, match, published)
            if row.answer is not None and row.outcome == "answered" and row.answer != state.previous:
                state.previous = row.answer
                if not row.answer.is_idle:
                    # The pipeline's record: changed, non-idle answers (the local reasoner
                    # replays world state from it).
                    history.append(TimedTriplet(t=recorded.t, actor=recorded.person, triplet=row.answer))
            rows.append(row)
            if on_prompt is not None:
                on_prompt(row)
    finally:
        if owned:
            backend.close()
    runs = {
        name: RunScore(answered=len(answers), correct=sum(a.correct for a in answers.values()))
        for name, answers in published.items()
    }
    name = backend.spec or type(backend).__name__
    return PromptScore(scene.name, cfg, name, match, tuple(rows), runs)


def _prompt(
    recorded: RecordedPrompt,
    cfg: Configuration,
    tiles: Sequence[np.ndarray],
    object_ids: Sequence[str],
    n_person: int,
    info: _FrameInfo,
    state: _Person,
    history: Sequence[TimedTriplet],
    image_width: int,
) -> Prompt:
    n_obj = len(object_ids)
    gallery = ObjectGallery(list(zip(object_ids, tiles[:n_obj], strict=True)), image_width)
    person_tiles = tiles[n_obj:]
    images = [encode_image(tile, image_width, "image") for tile in person_tiles]
    times = info.tile_times(recorded.t, n_person) if info.times else [recorded.t] * n_person
    own = info.frame_of(recorded.t)
    label = info.labels.get((round(own, 6), recorded.person)) if own is not None else None
    if cfg.use_label and label is None:
        logger.warning("%s: no person_actions frame at %.3f; asked without a label", recorded.mosaic, recorded.t)
    views = tuple(
        PersonView(
            person_id=recorded.person,
            timestamp=tt,
            crop=tile,
            label=info.labels.get((round(tt, 6), recorded.person), "idle"),
        )
        for tt, tile in zip(times, person_tiles, strict=True)
    )
    index = info.index.get(round(own, 6), 0) if own is not None else 0
    return build_prompt(
        person_id=recorded.person,
        timestamp=recorded.t,
        configuration=cfg,
        gallery=gallery,
        person_images=images,
        previous=state.previous,
        label=label,
        frame_index=index,
        context={"history": tuple(history), "views": views, "frame_index": index},
    )


def _ask(
    backend: Reasoner,
    prompt: Prompt,
    recorded: RecordedPrompt,
    state: _Person,
    match: Match,
    published: Mapping[str, Mapping[tuple[float, str], RunAnswer]],
) -> PromptRow:
    runs = {
        name: answers[(recorded.t, recorded.person)]
        for name, answers in published.items()
        if (recorded.t, recorded.person) in answers
    }
    from carma.reasoner.transport import EndpointUnavailable

    try:
        answer = backend.answer(prompt)
    except EndpointUnavailable as e:  # the endpoint is down: every later prompt would fail the same way
        raise ReasonerError(f"{e}; eval prompts stopped at the prompt of {recorded.person} at {recorded.t:.3f}") from e
    except ReasonerError as e:  # VLMResponseError included: a miss, as the pipeline records it
        logger.warning("%s at %.3f: %s", recorded.person, recorded.t, e)
        return PromptRow(recorded.t, recorded.person, recorded.truth, None, False, runs, f"failed: {e}")
    if answer.triplet is None:
        kept = state.previous or Triplet.idle()
        return PromptRow(
            recorded.t,
            recorded.person,
            recorded.truth,
            kept,
            is_correct(kept, recorded.truth, match),
            runs,
            "no-change",
            answer.confidence,
            dict(answer.evidence or {}),
        )
    return PromptRow(
        recorded.t,
        recorded.person,
        recorded.truth,
        answer.triplet,
        is_correct(answer.triplet, recorded.truth, match),
        runs,
        "answered",
        answer.confidence,
        dict(answer.evidence or {}),
    )


__all__ = [
    "PromptRow",
    "PromptScore",
    "RecordedPrompt",
    "RunAnswer",
    "RunScore",
    "TileBox",
    "is_correct",
    "published_answers",
    "recorded_prompts",
    "score_prompts",
    "slice_mosaic",
    "tile_boxes",
]
