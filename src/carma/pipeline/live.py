"""The live loop: frames pushed from outside, reasoner calls in the background.

:meth:`Pipeline.run` reads a recording and waits for each answer before the next frame;
on a robot the camera does not wait. :class:`LivePipeline` takes one frame at a time
(:meth:`~LivePipeline.step`, or :meth:`~LivePipeline.run_async` over an async iterator),
runs tracker, action detector and prompt building at once, and hands prompts to a pool of
reasoner threads through a bounded queue. Answers are grounded and written (Memory, the
triplet files, the journal) in the caller's thread at the next ``step``, in the order the
prompts were made, so the outcome does not depend on which answer came first.

When ``max_pending`` prompts are waiting, a new trigger first cancels the oldest prompt
not yet sent (the newest state of a person matters most to a robot), else it is dropped;
both are counted as ``prompts_dropped`` in ``run.json``. An answer that arrives after a
newer prompt of the same person was made is ``late`` (that prompt's "previous triplet"
could not include it): it is still applied, and counted. ``run.json``'s ``live`` block has
the latency from each trigger to its written triplet (median, p95).

The ``local`` reasoner computes on the pixels in Python (pose, hands, colours, rules), which
would hold the GIL the perception thread needs; in the live loop it answers in a process of
its own (:class:`ReasonerProcess`), one prompt at a time in the order they were made (it
keeps per-person state), so perception keeps the camera's rate. Other backends wait on the
network and stay on threads. Perception in the live loop uses the tracker's ``video`` pose
mode with a worker per core (:class:`~carma.perception.tracker.TrackerOptions`).

``local`` measures the pose again on each person crop rather than reusing the tracker's
full-frame keypoints (``view.keypoints``). Measured on scene_009's recording (138 crops,
the crop's pose from :class:`~carma.perception.hands.HandDetector`): the tracker's shoulder
width over the crop's is 0.97 at the median in ``static`` mode (10th-90th percentile
0.85-1.04) and 1.05 in ``video`` mode (0.86-1.12), the shoulder points 0.04 / 0.06 shoulder
widths apart. So the full-frame pose is not 25 % narrower here, but single frames differ by
up to 15 %, and ``local``'s thresholds (in shoulder widths, tuned on crop poses) would see
another scale frame by frame; no one factor corrects that, and the same answers were not
shown, so the crop pose is kept. Example::

    from carma.pipeline.live import LivePipeline
    with LivePipeline(config) as live:                # config.scene: the camera or a recording
        for frame in camera_frames():                 # carma.types.Frame with .image
            for triplet in live.step(frame):          # returns at once
                robot.react(triplet)
    print(live.result.counts)                         # after the with block: all answers in
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing
import os
import statistics
import threading
import time
from collections import deque
from collections.abc import AsyncIterable, Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from carma.config import RunConfig
from carma.errors import ConfigError, ReasonerError
from carma.memory.worldstate import ROBOT_HAND
from carma.perception.pose import VIDEO
from carma.perception.tracker import TrackerOptions
from carma.pipeline.run import Pipeline, RunResult, _PersonState
from carma.reasoner.prompt import Prompt
from carma.runfolder import CACHE_DIR
from carma.types import Frame, PersonView, TimedTriplet

#: Pose worker processes of the live path (:mod:`carma.perception.poseworkers`, below the
#: reasoner's priority): one per person at the paper's table of three, so that the three
#: poses of a frame are asked at once (a worker answers one call at a time), and one per core
#: up to the tracker's four persons on a bigger machine.
LIVE_POSE_WORKERS = min(TrackerOptions.max_persons, max(3, os.cpu_count() or 1))

#: How the live path finds poses: video mode, the graphs in :data:`LIVE_POSE_WORKERS`
#: processes, each person's model on every second frame (everyone's on the same frames) and the
#: landmarks carried by optical flow in between: three persons' 45 model calls a second at
#: 15 frames/s are more than two cores give (about 30 ms of CPU each), 23 are not.
LIVE_TRACKER = TrackerOptions(mode=VIDEO, workers=LIVE_POSE_WORKERS, processes=True, model_every=2)


def _serve(conn: Any, reasoner_config: Any, context: dict[str, Any]) -> None:
    """The reasoner process: build the backend, then answer prompts until ``None`` comes."""
    import signal

    # Ctrl-C in a terminal reaches the whole process group: the parent decides (it waits for
    # the answers still out, which this process gives)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        reasoner = reasoner_config.build(**context)
    except BaseException as e:  # the parent raises it: a one-line error, as in-thread
        conn.send(("error", _picklable(e)))
        return
    conn.send(("ready", None))
    try:
        while (prompt := conn.recv()) is not None:
            try:
                conn.send(("ok", reasoner.answer(prompt)))
            except Exception as e:  # handed to the run's error handling in the parent
                conn.send(("error", _picklable(e)))
    except EOFError:  # the parent went away
        pass
    finally:
        reasoner.close()


def _picklable(error: BaseException) -> BaseException:
    import pickle

    try:
        pickle.loads(pickle.dumps(error))
        return error
    except Exception:
        return ReasonerError(f"{type(error).__name__}: {error}")


class ReasonerProcess:
    """A reasoner built from a :class:`~carma.config.ReasonerConfig` in a process of its own.

    :meth:`answer` sends a prompt and waits for the answer (the caller's thread blocks on a
    pipe, without the GIL); one prompt at a time, so a stateful reasoner sees them in order.
    The child is started with ``spawn`` (the parent runs MediaPipe's threads; ``fork`` would
    copy their locks). An error the backend raises is raised here.
    """

    def __init__(self, reasoner_config: Any, **context: Any) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve, args=(child, reasoner_config, context), name="carma-reasoner", daemon=True
        )
        self._proc.start()
        child.close()
        self._lock = threading.Lock()
        self.pid = self._proc.pid
        self._receive()  # "ready", or the backend's start-up error

    def _receive(self) -> Any:
        try:
            kind, value = self._conn.recv()
        except EOFError as e:
            raise ReasonerError(f"the reasoner process ended (exit code {self._proc.exitcode})") from e
        if kind == "error":
            raise value
        return value

    def answer(self, prompt: Prompt) -> Any:
        with self._lock:
            self._conn.send(prompt)
            return self._receive()

    def close(self) -> None:
        with self._lock:
            with contextlib.suppress(OSError):
                self._conn.send(None)
            self._proc.join(timeout=10)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
            self._conn.close()


@dataclass
class LiveResult(RunResult):
    """A run's result plus what the live loop had to give up."""

    dropped: int = 0
    late: int = 0

    @property
    def counts(self) -> dict[str, int]:
        return {**super().counts, "prompts_dropped": self.dropped, "prompts_late": self.late}


@dataclass
class _Pending:
    frame: Frame
    view: PersonView
    prompt: Prompt
    future: Future[Any] | None  # None: answered by the journal of a resumed run
    asked_at: float
    serial: int
    done: dict[str, Any] | None = None


class LivePipeline:
    """CARMA on frames pushed from outside (see the module docstring).

    Args:
        config: as for :class:`~carma.pipeline.run.Pipeline`; ``scene`` names the input (a
            camera ``camera:N``, a recording) and where the object crops are found.
        max_pending: prompts waiting or in flight at most (the bounded queue).
        reasoner_process: answer in a :class:`ReasonerProcess` (``None``: for the ``local``
            backend built from ``config``, not for a ``reasoner`` passed in).
        tracker: how raw frames are perceived (default :data:`LIVE_TRACKER`: ``video`` mode,
            the graphs in processes of their own, the model on every second frame per person).
        reasoner, detector, memory: passed to :class:`Pipeline` (tests, notebooks).
    """

    def __init__(
        self,
        config: RunConfig,
        *,
        max_pending: int = 8,
        reasoner_process: bool | None = None,
        tracker: TrackerOptions | None = None,
        **components: Any,
    ) -> None:
        if max_pending < 1:
            raise ConfigError(f"max_pending must be >= 1, got {max_pending}")
        if reasoner_process is None:
            reasoner_process = components.get("reasoner") is None and config.reasoner.name == "local"
        self.reasoner_process = reasoner_process
        self.tracker_options = tracker or LIVE_TRACKER
        self._worker: ReasonerProcess | None = None
        self.pipeline = Pipeline(config, **components)
        self.config = self.pipeline.config
        self.max_pending = max_pending
        self.result = LiveResult(config=self.config, run_id=self.pipeline.run_id)
        self.latencies: list[float] = []  # trigger -> written triplet, seconds
        self._persons: dict[str, _PersonState] = {}
        self._latest: dict[str, int] = {}  # person -> serial of their newest prompt
        self._pending: deque[_Pending] = deque()
        self._serial = 0
        self._last_image: Any = None
        self.repeated = 0  # frames that repeated the image before (see _repeats)
        self._started = False
        self._finished = False

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> LivePipeline:
        """Check the endpoint, open the output folder and Memory; ``step`` calls it if needed."""
        if self._started:
            return self
        p, config = self.pipeline, self.config
        p.check_out()
        p.preflight()
        p.open_out()
        entries = p._entries or []
        self._journal = {(round(float(e["t"]), 6), e["person"]): e for e in entries if e.get("outcome") != "failed"}
        self._store = p._open_memory()
        from carma.memory import RunRecord

        self._started_at = time.time()
        if config.overwrite:
            self._store.delete_run(p.run_id)  # the run's files are gone: so are its triplets
        self._store.start_run(
            RunRecord(
                id=p.run_id,
                configuration=config.configuration.value,
                backend=config.reasoner.spec,
                started=self._started_at,
                meta={"scene": p.scene.name, "out": str(config.out), "detector": config.detector, "live": True},
            )
        )
        p._import_scene(self._store)
        p.grounder.objects = frozenset([*p.gallery.ids, ROBOT_HAND])
        self._tracker: Any = None
        if p.raw:
            from carma.perception.tracker import PersonTracker

            self._tracker = PersonTracker(memory=self._store, options=self.tracker_options)
        if self.reasoner_process:
            self._worker = ReasonerProcess(config.reasoner, scene=p.input.path, cache_dir=Path(config.out) / CACHE_DIR)
        # one thread per prompt in flight; the process answers one at a time, in order
        workers = 1 if self._worker is not None else config.concurrency
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="carma-live")
        self._t0 = time.perf_counter()
        self._started = True
        return self

    def __enter__(self) -> LivePipeline:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        try:
            if exc[0] is None:
                self.finish()
        finally:
            self.close()

    def close(self) -> None:
        """Stop the workers (without waiting for answers) and close reasoner and Memory."""
        if self._started:
            self._pool.shutdown(wait=False, cancel_futures=True)
            if self._worker is not None:
                self._worker.close()
            if self._tracker is not None:
                self._tracker.close()
        self.pipeline.close()

    # -- frames in --------------------------------------------------------------------------
    def step(self, frame: Frame) -> list[TimedTriplet]:
        """Take one frame: perceive it, queue its prompts, write the answers that came in.

        Returns the triplets written during this call (answers to earlier prompts). Never
        waits for the reasoner.
        """
        self.start()
        p, result = self.pipeline, self.result
        # Answers in first: a prompt made now carries the newest previous triplet.
        written = self._collect(wait=False)
        frame = replace(frame, index=result.frames)
        p._frames_seen += 1  # a run that saw a frame is kept when it ends (Pipeline.close)
        if self._tracker is not None and frame.image is not None and not frame.persons:
            if result.frames == 0:
                p._objects_seen_at(self._store, frame.timestamp)
            frame = replace(self._tracker.update(frame), index=result.frames)
        result.frames += 1
        if self._repeats(frame):
            return written + self._collect(wait=False)
        for view, build in p._observe(frame, self._persons, result.triplets):
            self._ask(frame, view, build(previous=self._persons[view.person_id].previous))
        return written + self._collect(wait=False)

    def _repeats(self, frame: Frame) -> bool:
        """Whether ``frame`` shows exactly the image of the frame before. A recording replayed
        at a camera's rate (``carma run clip.mp4 --live``, a 4 Hz bag on a 15 Hz topic)
        repeats each image: the tracker still sees it, but the action detector and the
        prompts' crop windows are not shown it again, so a person's motion and the crops a
        reasoner sees are the recording's, not stretched by copies. A real camera's frames
        always differ (sensor noise), so this never skips one of them."""
        image, last = frame.image, self._last_image
        self._last_image = image
        if image is None or last is None or image.shape != last.shape:
            return False
        if image is last or np.array_equal(image, last):
            self.repeated += 1
            return True
        return False

    async def run_async(self, frames: AsyncIterable[Frame]) -> LiveResult:
        """``step`` every frame of an async iterator (a ROS subscription, a websocket), then
        :meth:`finish`. Perception runs in this thread between awaits; answers come from the
        reasoner threads."""
        async for frame in frames:
            self.step(frame)
            await asyncio.sleep(0)  # let the iterator's producer run
        return await asyncio.to_thread(self.finish)

    def run(self, frames: Iterable[Frame]) -> LiveResult:
        """``step`` every frame of an iterable (a camera source), then :meth:`finish`."""
        for frame in frames:
            self.step(frame)
        return self.finish()

    def _ask(self, frame: Frame, view: PersonView, prompt: Prompt) -> None:
        p, config = self.pipeline, self.config
        if config.save_prompts:
            p._save_mosaic(prompt)
        waiting = [e for e in self._pending if e.future is not None and not e.future.done()]
        if len(waiting) >= self.max_pending:
            # Full: make room by cancelling the oldest prompt not yet sent; else drop this one.
            oldest = next((e for e in waiting if e.future is not None and e.future.cancel()), None)
            self.result.dropped += 1
            if oldest is None:
                return
            self._pending.remove(oldest)
        self._serial += 1
        self._latest[view.person_id] = self._serial
        done = self._journal.get((round(frame.timestamp, 6), view.person_id))
        # A stateful reasoner (``local``) is shown journaled prompts again to rebuild its state.
        ask = done is None or bool(getattr(p.reasoner, "stateful", False))
        future = self._pool.submit(p._ask, prompt, self._worker) if ask else None
        self._pending.append(_Pending(frame, view, prompt, future, time.perf_counter(), self._serial, done))

    def crop_of(self, person_id: str) -> Any:
        """The person's latest crop (BGR), e.g. to publish beside a triplet; ``None`` if unseen."""
        state = self._persons.get(person_id)
        return state.views[-1].crop if state and state.views else None

    # -- answers out ------------------------------------------------------------------------
    def _collect(self, wait: bool) -> list[TimedTriplet]:
        """Apply finished answers in prompt order (all of them when ``wait``)."""
        written: list[TimedTriplet] = []
        while self._pending:
            entry = self._pending[0]
            if entry.future is not None and not entry.future.done() and not wait:
                break
            self._pending.popleft()
            written.extend(self._apply(entry))
        return written

    def _apply(self, entry: _Pending) -> list[TimedTriplet]:
        p, result = self.pipeline, self.result
        state = self._persons[entry.view.person_id]
        before = len(result.triplets)
        reply, error = None, None
        if entry.future is not None:
            reply, error = entry.future.result()  # EndpointUnavailable propagates: the run stops
        if entry.done is not None:
            if entry.future is not None:
                p._check_rebuilt(entry.done, reply)
        elif self._latest.get(entry.view.person_id, 0) > entry.serial:
            self.result.late += 1
        record = p._settle(entry.frame, entry.view, entry.prompt, entry.done, reply, error, state, result, self._store)
        # The latency to the decided events; a placement's files and Memory follow once no
        # later answer can correct its support (GroundingRules.correction_s of recording time).
        if record.outcome == "written":
            self.latencies.append(time.perf_counter() - entry.asked_at)
        return result.triplets[before:]

    def finish(self) -> LiveResult:
        """Wait for the answers still out, write them and ``run.json``; returns the result."""
        self.start()
        if self._finished:
            return self.result
        self._collect(wait=True)
        self._finished = True
        p, result = self.pipeline, self.result
        p.finish_events(result, self._store)
        result.missing_frames = p.scene.missing_frames
        total = time.perf_counter() - self._t0
        reasoner_time = sum(r.latency_s for r in result.prompts)
        result.timings = {
            "total_s": round(total, 4),
            "reasoner_s": round(reasoner_time, 4),
            "overhead_s": round(max(0.0, total - reasoner_time), 4),
            "per_prompt_overhead_ms": round(1000 * max(0.0, total - reasoner_time) / max(1, len(result.prompts)), 3),
        }
        self._store.finish_run(p.run_id, counts=result.counts, timings=result.timings)
        p._write_run_file(result, self._started_at, live={"max_pending": self.max_pending, **self.latency_summary()})
        return result

    def latency_summary(self) -> dict[str, Any]:
        """Trigger-to-event latency over this run (until grounding decided the prompt's
        events): count, median and p95 (seconds)."""
        values = sorted(self.latencies)
        if not values:
            return {"triplet_latency_n": 0, "triplet_latency_median_s": None, "triplet_latency_p95_s": None}
        p95 = values[min(len(values) - 1, round(0.95 * (len(values) - 1)))]
        return {
            "triplet_latency_n": len(values),
            "triplet_latency_median_s": round(statistics.median(values), 4),
            "triplet_latency_p95_s": round(p95, 4),
        }


__all__ = ["LivePipeline", "LiveResult", "ReasonerProcess"]
