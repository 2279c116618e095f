"""The CARMA pipeline: frames in, grounded triplets out (paper Fig. 1).

Per frame and person: the action detector labels the crop and may trigger; the last
``window`` crops are kept (each JPEG-encoded once); the configuration decides whether the
reasoner is asked (every ``sampling_interval``-th frame, or on a trigger) and whether the
prompt carries the previous triplet and/or the label. Every run keeps both streams: the
answers as the paper's system writes them (a file when a person's answer differs from their
previous one and is not idle, ``out/answers/``: what TSR scores), and the events Memory's
world state lets through (:mod:`carma.memory.grounding`), in Memory, as
``out/<ts>_id_<person>.json`` in the dataset's format and as ``out/triplets.jsonl``/``.csv``.
``out/run.json`` records the configuration, backend, counts, timings and every reasoner
call; ``out/prompts.jsonl`` is the journal a resumed run continues from.

Example::

    from carma import Configuration, RunConfig
    from carma.pipeline import run_pipeline

    result = run_pipeline(RunConfig(scene=Path("scene_009_PsortO"), configuration=Configuration.TRIGGER,
                                    reasoner="replay:scene_009_PsortO/runs/False-True-False", out=Path("out")))
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from carma import __version__
from carma.config import RunConfig
from carma.datasets.carma import CarmaScene
from carma.datasets.paths import OBJECT_IMAGES
from carma.errors import CarmaError, ConfigError, ReasonerError, VLMResponseError
from carma.memory.grounding import GROUNDED, EventLog
from carma.memory.worldstate import ROBOT_HAND
from carma.perception.action import ActionDetector, get_detector
from carma.pipeline.dispatch import Answered, Ask, Dispatcher
from carma.pipeline.inputs import check_input
from carma.reasoner.base import Reasoner, ReasonerAnswer
from carma.reasoner.prompt import ObjectGallery, Prompt, PromptImage, build_prompt, encode_image
from carma.reasoner.transport import EndpointUnavailable
from carma.runfolder import (
    CACHE_DIR,
    GROUNDING_FILE,
    PROMPTS_DIR,
    RUN_FILE,
    OutputFolder,
    PromptRecord,
    RunRecord,
    triplet_tables,
)
from carma.types import Frame, PersonView, TimedTriplet, Triplet

logger = logging.getLogger(__name__)

#: Prompt mosaics a run writes to ``OUT/prompts/`` at most (about 5000 prompts of a 5-object
#: scene at 50 KB each); the run goes on without images beyond it.
MOSAIC_BUDGET_BYTES = 256 * 2**20


@dataclass
class RunResult:
    """What a run produced."""

    config: RunConfig
    run_id: str
    triplets: list[TimedTriplet] = field(default_factory=list)
    prompts: list[PromptRecord] = field(default_factory=list)
    frames: int = 0
    missing_frames: int = 0
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def counts(self) -> dict[str, int]:
        outcomes: dict[str, int] = {}
        for p in self.prompts:
            outcomes[p.outcome] = outcomes.get(p.outcome, 0) + 1
        return {
            "frames": self.frames,
            "missing_frames": self.missing_frames,
            "prompts": len(self.prompts),
            "triplets": len(self.triplets),
            "failed": outcomes.get("failed", 0),
            **{f"outcome_{k}": v for k, v in sorted(outcomes.items())},
        }


def run_id_for(config: RunConfig) -> str:
    """A stable id per output folder and configuration: a resumed run keeps its id."""
    digest = hashlib.sha256(f"{Path(config.out).resolve()}|{config.configuration.value}".encode()).hexdigest()[:10]
    return f"{Path(config.out).name}-{config.configuration.value}-{digest}"


# -- the pipeline ---------------------------------------------------------------------


class _PersonState:
    def __init__(self, window: int) -> None:
        self.images: deque[PromptImage] = deque(maxlen=window)
        self.views: deque[PersonView] = deque(maxlen=window)
        self.previous: Triplet | None = None


class Pipeline:
    """One run of CARMA over a scene; build with a :class:`RunConfig`, call :meth:`run`.

    ``reasoner``, ``detector`` and ``memory`` may be passed in (tests, notebooks); by
    default they are built from the config's strings. ``transforms`` (``frame -> frame``)
    change every frame before perception, e.g. the variants of
    :mod:`carma.testing.variants`; ``reference_transform`` changes the objects' reference
    crops the same way (a camera whose every image is changed).
    """

    def __init__(
        self,
        config: RunConfig,
        *,
        reasoner: Reasoner | None = None,
        detector: ActionDetector | None = None,
        memory: Any = None,
        transforms: Sequence[Callable[[Frame], Frame]] = (),
        reference_transform: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self.transforms = tuple(transforms)
        config = replace(config, scene=config.input)  # what the input is, decided once
        self.input = config.input
        self.raw = self.input.raw
        self.scene = _open_scene(config)
        self.config = config = check_input(config, reasoner is None, detector is None)
        self.reasoner = reasoner or config.reasoner.build(scene=self.input.path, cache_dir=Path(config.out) / CACHE_DIR)
        self.detector = detector or get_detector(config.detector or "recorded")
        self._memory = memory
        self._owns_memory = memory is None
        self.run_id = run_id_for(config)
        objects = [(o.id, o.image) for o in self.scene.objects if o.id != ROBOT_HAND]
        if self.scene.robot_hand is not None:
            from carma.datasets.carma import read_image

            objects.append((ROBOT_HAND, read_image(self.scene.robot_hand)))
        if reference_transform is not None:
            objects = [(i, reference_transform(im)) for i, im in objects]
        self.gallery = ObjectGallery(objects, config.image_width)
        # RGB-D input without reference crops: the Object Detector finds the objects at
        # start-up and again after every interaction (event-driven, paper section III).
        self.object_detector: Any = None
        # The world state every answer is checked against (write rule "grounded"): one per
        # scene, all persons, so a handover or a taken object is seen from both sides.
        from carma.memory.grounding import Grounder

        self.grounder = Grounder()
        self.decisions: list[Any] = []
        # Events wait here while a later answer may still correct them (a placement's support).
        self.events = EventLog.of(self.grounder.rules)
        self.out = OutputFolder(Path(config.out))
        self._entries: list[dict[str, Any]] | None = None  # the journal, once open_out() locked the folder
        self._preflight_done = False
        self._frames_seen = 0
        self._mosaic_bytes = 0
        self._made_memory: list[Path] = []  # a SQLite Memory's files this run created

    # Memory is opened lazily so that a bad URL fails before any frame is read, with one line.
    def _open_memory(self) -> Any:
        if self._memory is not None:
            return self._memory
        from carma.memory import open_memory

        url = self.config.memory_url
        if url.lower().startswith("sqlite:///") and ":memory:" not in url:
            from carma.memory.sqlite import sqlite_path

            path = Path(sqlite_path(url))
            if not path.exists():
                self._made_memory = [path, path.with_name(path.name + "-wal"), path.with_name(path.name + "-shm")]
        self._memory = open_memory(url)
        return self._memory

    def close(self) -> None:
        """Close the reasoner, the output folder, and the Memory if this pipeline opened it.
        A start that failed before its first frame leaves nothing behind that it made
        (:meth:`OutputFolder.discard`): the same command, once the cause is fixed, just runs."""
        self.reasoner.close()
        if self._memory is not None and self._owns_memory:
            self._memory.close()
            self._memory = None
        if self._frames_seen == 0:
            out = self.out.path.resolve()
            made = [str(p.resolve().relative_to(out)) for p in self._made_memory if p.resolve().is_relative_to(out)]
            self.out.discard(also=made if self._owns_memory else ())
        self.out.close()

    def _import_scene(self, store: Any) -> None:
        if self.raw:
            from carma.memory import Instance

            for obj in self.scene.objects:  # seen at the first frame (see _objects_seen_at)
                store.upsert_instance(Instance(id=obj.id, kind="object", label=obj.id))
            return
        from carma.memory.importer import import_scene

        import_scene(store, self.scene)

    def frames(self) -> Iterator[Frame]:
        """The run's one frame stream: the input's source (:meth:`~carma.perception.sources.Input.open`;
        a dataset scene's recorded crops included), whole images through the Person Tracker,
        then each of ``transforms`` (e.g. :mod:`carma.testing.variants`)."""
        store = self._open_memory()
        tracker: Any = None
        source = self.input.open()
        # the stages (threads reading the source) end before the source closes
        with source, contextlib.ExitStack() as stages:
            frames: Iterable[Frame] = source
            if self.raw:  # decoding, pose and tracking as stages on the cores, in frame order
                from carma.perception.stages import needs_tracking, perceive
                from carma.perception.tracker import PersonTracker

                tracker = PersonTracker(memory=store)
                staged = perceive(source, tracker, on_first=lambda f: self._objects_seen_at(store, f.timestamp))
                frames = stages.enter_context(contextlib.closing(staged))
            for index, frame in enumerate(frames):
                if tracker is not None and needs_tracking(frame):
                    frame = replace(frame, index=index)
                for transform in self.transforms:
                    frame = transform(frame)
                self._frames_seen += 1  # a run that got a frame this far is kept when it fails
                yield frame

    def frame_total(self) -> int | None:
        """How many frames the run will read, where the input says (for progress bars): a
        dataset scene's, a video file's, an image folder's, a bag's; ``None`` for a stream."""
        if not self.raw:
            return len(self.scene.frames) or None
        if self.input.live:
            return None
        with self.input.open() as source:
            return source.total

    def _objects_seen_at(self, store: Any, t: float) -> None:
        """The known objects were at the table when the recording started: on its clock, not
        the run's, so that Memory's "last seen" agrees with the triplets' times."""
        from carma.memory import Instance

        for obj in self.scene.objects:
            store.upsert_instance(Instance(id=obj.id, kind="object", label=obj.id, first_seen=t, last_seen=t))

    def check_out(self) -> None:
        """Refuse an output folder that holds a run (without ``resume``/``overwrite``) or that
        another run uses, creating nothing (:meth:`OutputFolder.check`)."""
        config = self.config
        OutputFolder(Path(config.out), resume=config.resume, overwrite=config.overwrite).check()

    def preflight(self) -> None:
        """Check once, before the first frame and before anything is made in ``out``, that the
        reasoner's endpoint answers and that a Memory given by URL opens (``run`` does it too;
        the input was opened when the pipeline was built)."""
        if not self._preflight_done:
            self.reasoner.preflight()
            if self.config.memory.url is not None:
                self._open_memory()
            self._preflight_done = True

    def _should_prompt(self, frame: Frame, view: PersonView) -> bool:
        cfg = self.config.configuration
        if cfg.use_trigger:
            return view.trigger
        return frame.index % self.config.sampling_interval == 0

    def _ask(self, prompt: Prompt, reasoner: Any = None) -> tuple[ReasonerAnswer | None, str | None]:
        """``reasoner`` (default: the run's) answers ``prompt``; its errors as the record's."""
        try:
            return (reasoner or self.reasoner).answer(prompt), None
        except VLMResponseError as e:
            return None, self._redact(f"invalid answer: {e}")
        except EndpointUnavailable as e:  # the endpoint is down: the run stops (what was asked is in the journal)
            raise EndpointUnavailable(f"{e}; run stopped (--resume continues it)", retriable=True) from e
        except ReasonerError as e:
            return None, self._redact(f"reasoner failed: {e}")

    def _redact(self, text: str) -> str:
        from carma.redaction import redact

        return redact(text, getattr(self.reasoner, "secrets", ()))

    def open_out(self) -> None:
        """Lock and prepare the output folder (:class:`~carma.runfolder.OutputFolder`):
        a second process on it gets a one-line error naming this one. :meth:`run` does it
        when not done yet; the CLI does it first, so a refused folder is refused before any
        progress is shown."""
        if self._entries is not None:
            return
        config = self.config
        out = OutputFolder(
            Path(config.out), resume=config.resume, overwrite=config.overwrite, keep_cache=config.keep_cache
        )
        self._entries = out.open(config.configuration.value)
        self.out = out

    def run(self, on_frame: Callable[[Frame, RunResult], None] | None = None) -> RunResult:
        """Process every frame; returns the written triplets and the prompt records."""
        self.open_out()
        assert self._entries is not None
        try:
            return self._run(self._entries, on_frame)
        finally:
            self._entries = None
            self.out.close()

    def _run(self, entries: list[dict[str, Any]], on_frame: Callable[[Frame, RunResult], None] | None) -> RunResult:
        config = self.config
        self.preflight()
        journal = {(round(float(e["t"]), 6), e["person"]): e for e in entries if e.get("outcome") != "failed"}
        store = self._open_memory()
        from carma.memory import RunRecord

        started = time.time()
        if config.overwrite:
            store.delete_run(self.run_id)  # the run's files are gone: so are its triplets
        store.start_run(
            RunRecord(
                id=self.run_id,
                configuration=config.configuration.value,
                backend=config.reasoner.spec,
                started=started,
                meta={"scene": self.scene.name, "out": str(config.out), "detector": config.detector},
            )
        )
        self._import_scene(store)
        if self.raw and not self.gallery.images and self.input.depth:
            self._detect_objects_at_start(store)
        # The ids the prompts offer (found by the Object Detector for RGB-D input): grounding
        # rejects an answer naming any other.
        self.grounder.objects = frozenset([*self.gallery.ids, ROBOT_HAND])
        result = RunResult(config=config, run_id=self.run_id)
        persons: dict[str, _PersonState] = {}
        t0 = time.perf_counter()
        # A reasoner whose answers depend on the prompts before (``stateful``, e.g. ``local``)
        # is asked the journal's prompts again on resume, so that its state is what it was;
        # the journal's answers are kept.
        rebuild = bool(getattr(self.reasoner, "stateful", False))
        # Prompts of later frames are asked before earlier ones are answered where the
        # configuration and the reasoner allow (carma.pipeline.dispatch); answers are applied
        # here, in frame and person order, so the output never depends on who answered first.
        timing = {"reasoner_s": 0.0}

        def apply(frame: Frame, answered: list[Answered]) -> None:
            timing["reasoner_s"] += self._record(frame, answered, persons, result, store, on_frame)

        dispatcher = Dispatcher(
            self._ask,
            apply,
            workers=config.concurrency,
            look_ahead=self._can_look_ahead(),
            chained=config.configuration.use_previous,
        )
        try:
            for frame in self.frames():
                result.frames += 1
                asks: list[Ask] = []
                for view, build in self._observe(frame, persons, result.triplets):
                    done = journal.get((round(frame.timestamp, 6), view.person_id))
                    asks.append(Ask(view.person_id, build, done, view, ask_again=rebuild))
                dispatcher.submit(frame, asks)
            dispatcher.drain()
        finally:
            dispatcher.close()
        self.finish_events(result, store)
        reasoner_time = timing["reasoner_s"]
        total = time.perf_counter() - t0
        result.missing_frames = self.scene.missing_frames
        result.timings = {
            "total_s": round(total, 4),
            "reasoner_s": round(reasoner_time, 4),
            "overhead_s": round(max(0.0, total - reasoner_time), 4),
            "per_prompt_overhead_ms": round(1000 * max(0.0, total - reasoner_time) / max(1, len(result.prompts)), 3),
        }
        store.finish_run(self.run_id, counts=result.counts, timings=result.timings)
        self._write_run_file(result, started)
        return result

    def _can_look_ahead(self) -> bool:
        # Re-detected objects change later prompts' galleries: those wait for every answer.
        return self.config.concurrency > 1 and self.reasoner.order_independent and self.object_detector is None

    def _observe(
        self, frame: Frame, persons: dict[str, _PersonState], history: Sequence[TimedTriplet]
    ) -> list[tuple[PersonView, Callable[..., Prompt]]]:
        """Label every person of ``frame`` and keep their crops; for each the configuration
        asks about now, a prompt builder that only lacks ``previous`` (which, with overlapping
        calls, is known only once the person's earlier answer is in)."""
        config = self.config
        asked: list[tuple[PersonView, Callable[..., Prompt]]] = []
        # What Memory holds and will hold: the events still open to correction are known too.
        known = (*history, *self.events.pending)
        for raw_view in frame.persons:
            view = self.detector.update(raw_view)
            state = persons.setdefault(view.person_id, _PersonState(config.window))
            state.images.append(encode_image(view.crop, config.image_width, "image"))
            state.views.append(view)
            if not self._should_prompt(frame, view):
                continue
            build = functools.partial(
                build_prompt,
                person_id=view.person_id,
                timestamp=frame.timestamp,
                configuration=config.configuration,
                gallery=self.gallery,
                person_images=list(state.images),
                label=view.label,
                frame_index=frame.index,
                context={"history": known, "views": tuple(state.views), "frame_index": frame.index},
            )
            asked.append((view, build))
        return asked

    def _settle(
        self,
        frame: Frame,
        view: PersonView,
        prompt: Prompt,
        done: Mapping[str, Any] | None,
        answer: ReasonerAnswer | None,
        error: str | None,
        state: _PersonState,
        result: RunResult,
        store: Any,
    ) -> PromptRecord:
        """One prompt's outcome, written: its record (from the journal when ``done``, else from
        the reasoner's ``answer`` or ``error``), the answer applied, the journal line added."""
        if done is not None:
            record = PromptRecord.from_json(done)
            triplet = record.answer
        else:
            record = PromptRecord(
                t=frame.timestamp,
                person=view.person_id,
                frame=frame.index,
                outcome="failed",
                key=prompt.content_key(),
                captions=tuple(img.caption for img in (*prompt.objects, *prompt.person_images)),
            )
            triplet = None
            if answer is None:
                record = replace(record, error=error)
                logger.warning("prompt %s at %.3f failed: %s", view.person_id, frame.timestamp, error)
            else:
                triplet = answer.triplet
                record = replace(
                    record,
                    latency_s=round(answer.latency_s, 6),
                    tokens_in=answer.tokens_in,
                    tokens_out=answer.tokens_out,
                    images=answer.images,
                    attempts=answer.attempts,
                    cached=answer.cached,
                    answer=answer.triplet,
                    evidence=answer.evidence or {},
                    confidence=answer.confidence,
                )
        if record.error is None:
            record = replace(record, outcome=self._apply(frame, view, state, triplet, result, record, store))
        result.prompts.append(record)
        if done is None:
            self.out.journal(record.to_json())
        return record

    def _record(
        self,
        frame: Frame,
        answered: list[Answered],
        persons: dict[str, _PersonState],
        result: RunResult,
        store: Any,
        on_frame: Callable[[Frame, RunResult], None] | None,
    ) -> float:
        """Apply one frame's answers in person order; returns the reasoner time they took."""
        reasoner_time = 0.0
        for item in answered:
            view, prompt, done = item.ask.payload, item.prompt, item.ask.done
            if self.config.save_prompts:
                self._save_mosaic(prompt)
            if done is not None and item.ask.ask_again:
                self._check_rebuilt(dict(done), item.answer)
            if done is None and item.answer is not None:
                reasoner_time += item.answer.latency_s
            self._settle(frame, view, prompt, done, item.answer, item.error, persons[view.person_id], result, store)
        if self.object_detector is not None and any(r.outcome == "written" for r in result.prompts[-len(answered) :]):
            self._redetect(frame)
        if on_frame is not None:
            on_frame(frame, result)
        return reasoner_time

    def _apply(
        self,
        frame: Frame,
        view: PersonView,
        state: _PersonState,
        answer: Triplet | None,
        result: RunResult,
        record: PromptRecord,
        store: Any,
    ) -> str:
        if answer is None:
            return "no-change"
        t, person = frame.timestamp, view.person_id
        meta = {
            "configuration": self.config.configuration.value,
            "reasoner": self.config.reasoner.spec,
            "prompt": record.key,
            "evidence": dict(record.evidence),
            "confidence": record.confidence,
        }
        # The answer stream (the paper's write rule): a file when the answer changes and is not idle.
        changed = answer != state.previous
        state.previous = answer  # the prompt's "previous triplet" is the previous answer (the paper's)
        if changed and not answer.is_idle:
            self.out.write(self.out.answer_file(t, person), json.dumps([answer.to_dict()], indent=4))
        # The events: Memory's world state decides (write rule grounded, the default).
        decision = self.grounder.ground(t, person, answer)
        self.decisions.append(decision)
        if self.config.write_rule != GROUNDED:
            if not changed:
                return "unchanged"
            if answer.is_idle:
                return "idle"
            self._commit([[TimedTriplet(t=t, actor=person, triplet=answer, meta=meta)]], result, store)
            return "written"
        self.events.add(decision, meta)
        self._commit(self.events.settle(t), result, store)
        if decision.events:
            return "written"
        if decision.corrects is not None:
            return "corrected"
        return "idle" if answer.is_idle else "rejected"

    def _commit(self, groups: list[list[TimedTriplet]], result: RunResult, store: Any) -> None:
        """Write settled events: one dataset-format file per person and time, and Memory."""
        for group in groups:
            result.triplets.extend(group)
            name = self.out.result_file(group[0].t, group[0].actor)
            self.out.write(name, json.dumps([e.triplet.to_dict() for e in group], indent=4))
            store.add_triplets(self.run_id, group)

    def finish_events(self, result: RunResult, store: Any) -> None:
        """At the end of a run: write the events still open to correction; time order."""
        self._commit(self.events.settle(), result, store)
        result.triplets.sort(key=lambda e: (e.t, e.actor))  # stable: a file's order is kept

    def _check_rebuilt(self, done: dict[str, Any], again: ReasonerAnswer | None) -> None:
        """A stateful reasoner asked a journaled prompt again should answer as before."""
        answer = again.triplet.to_dict() if again is not None and again.triplet else None
        if answer != done.get("answer"):
            logger.warning(
                "resume: the reasoner now answers the prompt of %s at %.3f with %s, the journal has %s (kept)",
                done.get("person"),
                float(done.get("t", 0.0)),
                answer,
                done.get("answer"),
            )

    def _detect_objects_at_start(self, store: Any) -> None:
        from carma.perception.objects3d import ObjectDetector

        source: Any = self.input.open()
        intrinsics = source.intrinsics
        with source:
            first = next(iter(source), None)
        if first is None:
            raise ConfigError(f"{self.config.scene}: RGB-D recording has no readable frame")
        self.object_detector = ObjectDetector(intrinsics=intrinsics, memory=store)
        found = self.object_detector.update(first)
        if not found.ids:
            raise ConfigError(
                f"{self.config.scene}: the Object Detector found no object on the table in the first frame"
            )
        self.gallery = ObjectGallery(list(zip(found.ids, found.crops, strict=True)), self.config.image_width)
        logger.info("object detector: %d objects at start (%s)", len(found.ids), ", ".join(found.ids))

    def _redetect(self, frame: Frame) -> None:
        if frame.depth is None or frame.image is None:
            return
        try:
            found = self.object_detector.update(frame)
        except CarmaError as e:  # a bad depth frame must not end the run
            logger.warning("object re-detection at %.3f skipped: %s", frame.timestamp, e)
            return
        logger.info("object detector after an interaction: %s", ", ".join(found.ids))

    def _save_mosaic(self, prompt: Prompt) -> None:
        import cv2

        if self._mosaic_bytes >= MOSAIC_BUDGET_BYTES:
            return
        ok, buf = cv2.imencode(".jpg", prompt.mosaic(), [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            return
        self.out.write(self.out.result_file(prompt.timestamp, prompt.person_id, "jpg"), buf.tobytes())
        self._mosaic_bytes += len(buf)
        if self._mosaic_bytes >= MOSAIC_BUDGET_BYTES:
            logger.warning(
                "%s: prompt images reached %d MiB; later prompts are not saved as images (the run goes on)",
                self.out.path / PROMPTS_DIR,
                MOSAIC_BUDGET_BYTES >> 20,
            )

    def _write_run_file(self, result: RunResult, started: float, live: Mapping[str, Any] | None = None) -> None:
        record = RunRecord(
            carma_version=__version__,
            run_id=result.run_id,
            scene=self.scene.name,
            config=self.config.to_json(),
            backend=self.config.reasoner.spec,
            detector=self.config.detector,
            started=started,
            finished=time.time(),
            counts=result.counts,
            timings=result.timings,
            prompts=tuple(result.prompts),
            live=live,
        )
        self.out.write(RUN_FILE, record.dumps())
        for name, text in triplet_tables(result.triplets).items():
            self.out.write(name, text)
        if self.config.write_rule == GROUNDED:
            lines = (json.dumps(d.to_json()) + "\n" for d in self.decisions if d.decision != "accepted")
            self.out.write(GROUNDING_FILE, "".join(lines))


def _open_scene(config: RunConfig) -> CarmaScene:
    """A dataset scene, or for raw input (video, image folder, RGB-D recording, camera) a
    scene shell holding the known objects: ``object_images/`` beside the input or the folder
    given as ``config.objects``."""
    source = config.input
    scene = source.path
    if not source.raw:
        return CarmaScene.open(scene)
    objects_dir = Path(config.objects or (scene if scene.is_dir() else scene.parent) / OBJECT_IMAGES)
    if not objects_dir.is_dir() and source.depth:
        return CarmaScene(root=scene, frames=[], objects=[])  # the Object Detector finds them
    if not objects_dir.is_dir():
        raise ConfigError(
            f"{scene}: raw input needs reference crops of the objects: pass --objects DIR (object_x.jpg files), "
            "or give an RGB-D recording so the Object Detector can find them"
        )
    from carma.datasets.carma import ObjectInstance

    objects = sorted(
        (ObjectInstance(p.stem, p) for p in objects_dir.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png")),
        key=lambda o: o.id,
    )
    if not objects:
        raise ConfigError(f"{objects_dir}: no object reference crops (object_x.jpg)")
    return CarmaScene(root=scene, frames=[], objects=objects)


def run_pipeline(config: RunConfig, **components: Any) -> RunResult:
    """Build a :class:`Pipeline` and run it (see its docstring for ``components``)."""
    pipeline = Pipeline(config, **components)
    try:
        return pipeline.run()
    finally:
        pipeline.close()


__all__ = ["CarmaError", "Pipeline", "RunResult", "run_pipeline"]
