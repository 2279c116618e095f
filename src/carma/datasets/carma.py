"""Reader for a CARMA dataset scene folder (layout: the dataset's README).

Everything is typed and lazy: listing a scene reads file names only; a frame's pickle is
unpickled (through the restricted loader) when that frame is asked for, and reference
crops are decoded on first use.

Example::

    scene = CarmaScene.open("../shared/datasets/carma/scene_009_PsortO")
    for frame in scene.iter_frames():
        for person in frame.persons:
            print(frame.timestamp, person.person_id, person.label, person.trigger)
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from carma.datasets.paths import GROUND_TRUTH, GROUND_TRUTH_FILE, OBJECT_IMAGES, PERSON_ACTIONS, RUNS
from carma.datasets.safe_pickle import load_pickle, read_regular_file
from carma.errors import DatasetError
from carma.runfolder.layout import check_person_id, check_timestamp, is_result_name, parse_result_name
from carma.types import ROBOT_HAND, Configuration, DetectorMessage, Frame, PersonView, TimedTriplet, Triplet
from carma.untrusted import PIXELS_ENV_VAR, check_pixels, decode_image, image_size, load_json_file, max_pixels

logger = logging.getLogger(__name__)


def read_json(path: Path) -> Any:
    """Read a JSON file; a missing, oversized or malformed file is a one-line :class:`DatasetError`."""
    return load_json_file(Path(path))


#: Spellings of ``robot_interaction`` as a string that the real annotations use (``"True"``).
_BOOL_STRINGS = {"true": True, "false": False}

#: At most this many per-file correction warnings per folder read; the rest are summed up in
#: one line (a dense ground-truth folder of scene_033 has 133 files with the same quirk).
_WARNINGS_PER_FOLDER = 3


def correct_entry(entry: Any) -> tuple[Any, list[str]]:
    """One triplet entry with the known annotation quirks of the dataset read as meant.

    Returns the corrected entry and a short note per correction. The quirks (dataset README,
    "Quirks of the real annotations"): an action padded with whitespace (``"\\tgrasp"``) is
    the stripped action; ``robot_interaction`` written as the string ``"True"``/``"False"``
    is that boolean; an empty action with no object states no event (idle); ``into`` is the
    ``in`` relation. Anything else is left alone for :meth:`Triplet.from_dict` to judge, so
    a real error still fails.
    """
    if not isinstance(entry, Mapping):
        return entry, []
    fixed = dict(entry)
    notes: list[str] = []
    action = fixed.get("action")
    if isinstance(action, str) and action != action.strip():
        if action.strip():
            fixed["action"] = action.strip()
            notes.append(f"action {action!r} read as {action.strip()!r}")
        else:
            action = fixed["action"] = ""  # whitespace only: as empty (idle, or an error if it names an object)
    if action == "" and not fixed.get("object") and not fixed.get("on") and not fixed.get("in"):
        fixed["action"] = "idle"
        notes.append("empty action read as idle")
    robot = fixed.get("robot_interaction")
    if isinstance(robot, str) and robot.strip().lower() in _BOOL_STRINGS:
        fixed["robot_interaction"] = _BOOL_STRINGS[robot.strip().lower()]
        notes.append(f"robot_interaction {robot!r} read as {str(fixed['robot_interaction']).lower()}")
    if "into" in fixed and not fixed.get("in") and not fixed.get("on"):
        fixed["in"] = fixed.pop("into")
        notes.append("'into' read as 'in'")
    return fixed, notes


def _summarize(notes: list[str]) -> str:
    """``a (2×), b``: each distinct correction once, with how many entries it applied to."""
    counts: dict[str, int] = {}
    for note in notes:
        counts[note] = counts.get(note, 0) + 1
    return "; ".join(f"{n} ({k} entries)" if k > 1 else n for n, k in counts.items())


def _warn_corrected(path: Path, notes: list[str]) -> None:
    logger.warning("%s: corrected %s", path, _summarize(notes))


def _entry_triplet(entry: Any, where: str, notes: list[str]) -> Triplet:
    fixed, corrected = correct_entry(entry)
    try:
        triplet = Triplet.from_dict(fixed)
    except ValueError as e:
        raise DatasetError(f"{where}: {e}") from e
    notes.extend(corrected)
    return triplet


def _read_entries(path: Path) -> tuple[list[tuple[str | None, Triplet]], list[str]]:
    """The entries of a triplet file and the quirk corrections made to read them."""
    data = read_json(path)
    if isinstance(data, dict):
        data = [data]
    if not isinstance(data, list):
        raise DatasetError(f"{path}: expected a list of triplets, got {type(data).__name__}")
    out: list[tuple[str | None, Triplet]] = []
    notes: list[str] = []
    for i, entry in enumerate(data):
        if (
            isinstance(entry, dict)
            and "action" not in entry
            and entry
            and all(isinstance(v, dict) for v in entry.values())
        ):
            for person, value in entry.items():
                out.append((str(person), _entry_triplet(value, f"{path}: entry {i} ({person})", notes)))
        else:
            out.append((None, _entry_triplet(entry, f"{path}: entry {i}", notes)))
    return out, notes


def read_triplet_entries(path: Path) -> list[tuple[str | None, Triplet]]:
    """A triplet JSON file as ``(actor, triplet)`` pairs.

    The usual entry is a triplet (actor from the file name: ``None`` here). The authors'
    whole-frame baseline runs (``<ts>_id_image_<k>.json``) nest entries by person instead:
    ``[{"<person>": {triplet}}]``; those come back with the person as actor. The dataset's
    annotation quirks are read as meant (:func:`correct_entry`), with one warning for the
    file saying what was corrected; any other malformed entry is a :class:`DatasetError`
    naming the file and the entry.
    """
    out, notes = _read_entries(path)
    if notes:
        _warn_corrected(path, notes)
    return out


def read_triplet_file(path: Path) -> list[Triplet]:
    """A triplet JSON file: a list of entries (a single object is accepted too)."""
    return [t for _, t in read_triplet_entries(path)]


def read_result_folder(folder: Path) -> list[TimedTriplet]:
    """All ``<ts>_id_<person>.json`` files of a folder as time-ordered triplets.

    Several entries in one file become several triplets at the same time. Other files
    (``processing_time.json``, ``run.json``, mosaics) are ignored. Files whose quirks were
    corrected are named one warning each (the first few; then one line with how many more).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such folder")
    out: list[TimedTriplet] = []
    corrected = 0
    for path in sorted(folder.iterdir()):
        if not is_result_name(path.name):
            continue
        t, person = parse_result_name(path.name)
        entries, notes = _read_entries(path)
        if notes:
            corrected += 1
            if corrected <= _WARNINGS_PER_FOLDER:
                _warn_corrected(path, notes)
        for actor, triplet in entries:
            out.append(TimedTriplet(t=t, actor=actor or person, triplet=triplet, meta={"file": path.name}))
    if corrected > _WARNINGS_PER_FOLDER:
        logger.warning("%s: %d more file(s) corrected the same ways", folder, corrected - _WARNINGS_PER_FOLDER)
    out.sort(key=lambda r: (r.t, r.actor))
    return out


def _person_id(key: object, source: Path) -> str:
    if not isinstance(key, str) or not key:
        raise DatasetError(f"{source}: person key must be a non-empty string, got {type(key).__name__}")
    return check_person_id(key[3:] if key.startswith("id_") else key, source)


def _message(raw: object, source: Path) -> DetectorMessage:
    if not isinstance(raw, Mapping):
        raise DatasetError(f"{source}: a message must be a dict, got {type(raw).__name__}")
    missing = {"action", "image", "timestamp", "trigger"} - set(raw)
    if missing:
        raise DatasetError(f"{source}: message lacks {', '.join(sorted(missing))}")
    image = raw["image"]
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        shape = getattr(image, "shape", type(image).__name__)
        raise DatasetError(f"{source}: message image must be uint8 HxWx3, got {shape}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise DatasetError(f"{source}: empty message image ({image.shape[0]}x{image.shape[1]})")
    cap = max_pixels()
    if image.shape[0] * image.shape[1] > cap:
        raise DatasetError(
            f"{source}: message image of {image.shape[1]}x{image.shape[0]} pixels is over the cap of {cap} "
            f"(set {PIXELS_ENV_VAR} to allow more)"
        )
    try:
        ts = float(raw["timestamp"])
    except (TypeError, ValueError, OverflowError) as e:
        raise DatasetError(f"{source}: bad message timestamp {type(raw['timestamp']).__name__}") from e
    check_timestamp(ts, source)
    return DetectorMessage(timestamp=ts, action=str(raw["action"]), trigger=bool(raw["trigger"]), image=image)


@dataclass(frozen=True)
class FrameRef:
    """A frame of a scene that has not been read yet."""

    timestamp: float
    path: Path

    def load(self, index: int = 0) -> Frame:
        """Unpickle (restricted) and validate this frame's per-person messages."""
        data = load_pickle(self.path)
        if not isinstance(data, Mapping):
            raise DatasetError(f"{self.path}: expected a dict of person id to messages, got {type(data).__name__}")
        persons: list[PersonView] = []
        seen: dict[str, object] = {}
        for key, raw_messages in data.items():
            person = _person_id(key, self.path)
            if person in seen:
                raise DatasetError(
                    f"{self.path}: person keys {seen[person]!r} and {key!r} name the same person {person}"
                )
            seen[person] = key
            if not isinstance(raw_messages, list) or not raw_messages:
                raise DatasetError(f"{self.path}: person {person} has no message list")
            messages = tuple(_message(m, self.path) for m in raw_messages)
            current = messages[-1]
            persons.append(
                PersonView(
                    person_id=person,
                    timestamp=self.timestamp,
                    crop=current.image,
                    label=current.action,
                    trigger=any(m.trigger for m in messages),
                    messages=messages,
                )
            )
        return Frame(timestamp=self.timestamp, persons=tuple(persons), index=index, source=str(self.path))


@dataclass(frozen=True)
class ObjectInstance:
    """A known object instance of a scene: its id and reference crop file."""

    id: str
    path: Path

    @cached_property
    def image(self) -> np.ndarray:
        """The reference crop, BGR uint8."""
        return read_image(self.path)


def read_image(path: Path) -> np.ndarray:
    """Decode an image file to BGR uint8 (its pixels checked first, :func:`decode_image`); an
    unreadable file is a :class:`DatasetError`."""
    image = decode_image(read_regular_file(Path(path)), path)
    if image is None:
        raise DatasetError(f"{path}: not a readable image (PNG, JPEG, WebP, TIFF or BMP)")
    return image


def check_image_pixels(data: bytes, path: object) -> tuple[int, int] | None:
    """The ``(width, height)`` of image ``data`` (``None`` for a format without a header carma
    reads); over the pixel cap (:func:`max_pixels`) a :class:`DatasetError` naming ``path``."""
    size = image_size(data)
    if size is not None:
        check_pixels(*size, path)
    return size


@dataclass(frozen=True)
class RunFolder:
    """A published (or carma-written) run: ``runs/<name>/`` of triplet files."""

    name: str
    path: Path

    @cached_property
    def results(self) -> list[TimedTriplet]:
        return read_result_folder(self.path)

    @cached_property
    def processing_time(self) -> dict[str, float] | None:
        """``{"processing_time": s, "images": n}`` where the run has one."""
        path = self.path / "processing_time.json"
        if not path.exists():
            return None
        data = read_json(path)
        if not isinstance(data, dict):
            raise DatasetError(f"{path}: expected an object, got {type(data).__name__}")
        return {k: float(v) for k, v in data.items() if isinstance(v, (int, float))}

    @property
    def configuration(self) -> Configuration | None:
        """The paper configuration for the four ``use_label-use_trigger-use_prev`` folders."""
        try:
            return Configuration.parse(self.name)
        except Exception:
            return None


def read_timeline(path: Path) -> dict[str, list[TimedTriplet]]:
    """``ground_truth.json``: ``{person: {ts: [triplet]}}`` → per person, time-ordered.

    Annotation quirks are corrected as in :func:`read_triplet_entries` (one warning for the file).
    """
    data = read_json(path)
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: expected {{person: {{timestamp: [triplet]}}}}, got {type(data).__name__}")
    out: dict[str, list[TimedTriplet]] = {}
    notes: list[str] = []
    for person, events in data.items():
        if not isinstance(events, dict):
            raise DatasetError(f"{path}: events of {person} must be an object of timestamp to triplets")
        rows: list[TimedTriplet] = []
        for ts, entries in events.items():
            try:
                t = check_timestamp(float(ts), f"{path}: {person}")
            except (ValueError, OverflowError) as e:
                raise DatasetError(f"{path}: bad timestamp {ts[:40]!r} for {person}") from e
            if isinstance(entries, dict):
                entries = [entries]
            if not isinstance(entries, list):
                raise DatasetError(f"{path}: {person} at {ts}: expected a list of triplets")
            for i, entry in enumerate(entries):
                where = f"{path}: {person} at {ts}" + (f" entry {i}" if len(entries) > 1 else "")
                triplet = _entry_triplet(entry, where, notes)
                rows.append(TimedTriplet(t=t, actor=_person_id(person, path), triplet=triplet))
        rows.sort(key=lambda r: r.t)
        out[_person_id(person, path)] = rows
    if notes:
        _warn_corrected(path, notes)
    return out


class FrameCounter:
    """Counts frame slots across missing files, so "every 4th frame" means what it meant.

    A scene file's messages are those accumulated since the detector's last trigger, each
    with its own timestamp: when the previous file's time is among them, nothing is missing
    in between, whatever the time step (the recorder pauses now and then). Otherwise the
    gap is measured in frame periods (median of the steps known to be single frames).
    """

    def __init__(self) -> None:
        self.index = -1
        self._last: float | None = None
        self._steps: list[float] = []
        self.gaps: list[tuple[float, float, int]] = []

    def advance(self, frame_time: float, message_times: list[float]) -> int:
        last = self._last
        self._last = frame_time
        if last is None:
            self.index = 0
            return 0
        dt = frame_time - last
        if any(abs(t - last) < 1e-6 for t in message_times) or not self._steps:
            self._steps.append(dt)
            self.index += 1
            return self.index
        period = float(np.median(self._steps))
        step = max(1, round(dt / period)) if period > 0 else 1
        if step > 1:
            self.gaps.append((last, frame_time, step - 1))
        else:
            self._steps.append(dt)
        self.index += step
        return self.index


@dataclass
class CarmaScene:
    """One CARMA scene folder: frames, objects, ground truth and runs, read on demand."""

    root: Path
    frames: list[FrameRef]
    objects: list[ObjectInstance]
    gaps: list[tuple[float, float, int]] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.root.name

    @classmethod
    def open(cls, root: str | Path, *, need_frames: bool = True) -> CarmaScene:
        """List a scene folder; raises :class:`DatasetError` if it is not one.

        ``need_frames=False`` accepts a scene without ``person_actions/`` (enough for scoring:
        ground truth and runs only).
        """
        root = Path(root)
        if not root.exists():
            raise DatasetError(f"{root}: no such scene folder")
        if not root.is_dir():
            raise DatasetError(f"{root}: not a folder")
        actions = root / PERSON_ACTIONS
        objects_dir = root / OBJECT_IMAGES
        if need_frames and (not actions.is_dir() or not objects_dir.is_dir()):
            raise DatasetError(f"{root}: unknown layout (a CARMA scene has person_actions/ and object_images/)")
        if not need_frames and not any((root / p).exists() for p in (PERSON_ACTIONS, GROUND_TRUTH_FILE, RUNS)):
            raise DatasetError(f"{root}: unknown layout (no person_actions/, ground_truth.json or runs/)")
        refs: list[tuple[float, Path]] = []
        for path in actions.iterdir() if actions.is_dir() else ():
            if path.suffix != ".pkl":
                continue
            t, _person = parse_result_name(path.name)
            refs.append((t, path))
        refs.sort()
        if need_frames and not refs:
            raise DatasetError(f"{actions}: empty scene (no <ts>_id_<person>.pkl files)")
        frames = [FrameRef(t, p) for t, p in refs]
        objects = sorted(
            (
                ObjectInstance(p.stem, p)
                for p in (objects_dir.iterdir() if objects_dir.is_dir() else ())
                if p.suffix.lower() in (".jpg", ".jpeg", ".png")
            ),
            key=lambda o: _natural_key(o.id),
        )
        return cls(root=root, frames=frames, objects=objects)

    # -- frames -----------------------------------------------------------------
    def iter_frames(self) -> Iterator[Frame]:
        """Load frames in time order; ``Frame.index`` counts missing frames too.

        Gaps are reported once, in one log line, when the iteration ends.
        """
        counter = FrameCounter()
        for ref in self.frames:
            frame = ref.load()
            times = [m.timestamp for p in frame.persons for m in p.messages]
            yield replace(frame, index=counter.advance(ref.timestamp, times))
        self.gaps = counter.gaps
        if counter.gaps:
            spans = ", ".join(f"{a:.2f}..{b:.2f}" for a, b, _ in counter.gaps)
            logger.warning("%s: %d frame(s) missing (between %s); continuing", self.name, self.missing_frames, spans)

    @property
    def duration(self) -> float:
        return self.frames[-1].timestamp - self.frames[0].timestamp if len(self.frames) > 1 else 0.0

    @property
    def missing_frames(self) -> int:
        return sum(n for _, _, n in self.gaps)

    @cached_property
    def robot_hand(self) -> Path | None:
        """``robot_hand.jpg`` where the scene has one (shown to the reasoner as ``robot_hand``)."""
        for candidate in (self.root / "robot_hand.jpg", self.root / OBJECT_IMAGES / "robot_hand.jpg"):
            if candidate.exists():
                return candidate
        return None

    def object_ids(self) -> list[str]:
        return [o.id for o in self.objects if o.id != ROBOT_HAND]

    # -- ground truth -------------------------------------------------------------
    @cached_property
    def timeline(self) -> dict[str, list[TimedTriplet]]:
        """``ground_truth.json``: the event timeline per person."""
        path = self.root / "ground_truth.json"
        if not path.exists():
            raise DatasetError(f"{path}: scene has no ground-truth timeline")
        return read_timeline(path)

    @cached_property
    def dense_annotations(self) -> list[TimedTriplet]:
        """``ground_truth/<ts>_id_<person>.json``: one annotation per camera frame."""
        return read_result_folder(self.root / GROUND_TRUTH)

    def prompt_ground_truth(self, configuration: Configuration | str) -> Path:
        """Folder of the per-prompt annotation of a configuration's published run."""
        cfg = Configuration.parse(configuration)
        path = self.root / GROUND_TRUTH / cfg.folder
        if not path.is_dir():
            raise DatasetError(f"{path}: no per-prompt ground truth for configuration {cfg.value}")
        return path

    # -- runs ---------------------------------------------------------------------
    def runs(self, prefix: str = "") -> list[RunFolder]:
        """Run folders under ``runs/`` whose name starts with ``prefix`` (``NAME*``)."""
        base = self.root / "runs"
        if not base.is_dir():
            return []
        return [RunFolder(p.name, p) for p in sorted(base.iterdir()) if p.is_dir() and p.name.startswith(prefix)]

    def run(self, name: str) -> RunFolder:
        if not name or any(c in name for c in "/\\\0") or name in (".", ".."):
            raise DatasetError(f"{name!r}: a run name is a folder directly under {self.root / 'runs'}")
        path = self.root / "runs" / name
        if not path.is_dir():
            raise DatasetError(f"{path}: no such run")
        return RunFolder(name, path)


def _natural_key(text: str) -> tuple[Any, ...]:
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", text))
