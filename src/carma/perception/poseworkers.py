"""Pose graphs in processes of their own, at a lower priority than the reasoner.

On the live path perception and the ``local`` reasoner share the machine's cores, and they
matter differently: a frame perception is too late for is skipped (the loop takes the
newest), an answer the reasoner is late with is late. Threads share their process's
priority, so the live path (``TrackerOptions(processes=True)``) hosts its pose graphs in
:class:`PoseWorkers`: a few child processes at :data:`NICE`, each holding any number of
graphs, one call at a time per process.

Measured on a 2-core machine (``benchmarks/bench_live.py``, ``local`` at a 15 frames/s
camera, with one core busy with other work, workers at nice 5): trigger -> triplet median
560 ms, p95 860 ms, 4 prompts late with the graphs in worker processes; median 1000 ms, p95
1200 ms, 10 late with the same graphs on threads. On a slower machine of the same kind (one
pose call 55-68 ms), two runs each, cores otherwise idle: p95 1399 and 1596 ms at nice 10,
1990 and 2045 ms at nice 5, the frames kept about the same (8.8-9.9 frames/s). Throughput
is the same either way (three persons per frame, ``bench_perception.py``: 34-35 against
33-36 person crops/s): MediaPipe releases the GIL, so two graphs on two threads already run
on two cores (27 ms a call each).

:class:`RemotePoseModel` is a :class:`~carma.perception.posemodel.PoseModel` that lives in a
worker: the same ``check``/``landmarks``/``forget``/``close``, the same ``calls`` and
``detections`` counts, the same results to the bit (a static call is a pure function of its
pixels; a video graph sees its person's frames in order, as in-process). Images go over the
pipe as raw bytes with a fixed header and landmarks come back as raw float64: nothing is
pickled.

The children are started with ``spawn`` (the parent runs MediaPipe's threads, whose locks
``fork`` would copy) when the pool is built, all at once, so their MediaPipe imports overlap;
:meth:`PoseWorkers.wait` waits until every one has built its first graph. A child that
cannot start (no MediaPipe, a model file missing) raises :class:`PerceptionError` there; one
that dies later makes the next call raise it. They ignore Ctrl-C: the parent decides.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import struct
import threading
from typing import Any

import numpy as np

from carma.errors import PerceptionError

#: A request: operation (``b"L"`` landmarks, ``b"F"`` forget), graph id, static (0/1),
#: image height, width, and the (w, h) the landmarks are scaled to.
_REQUEST = struct.Struct("<cIBIIII")
#: The landmarks' shape in a reply: MediaPipe's 33 pose landmarks, x, y, visibility.
_LANDMARKS = (33, 3)
_FOUND, _NOBODY, _FAILED = b"\x01", b"\x00", b"\x02"

#: How much nicer than their parent the workers run (see the module docstring): at 10 a busy
#: worker gets about a ninth of the CPU time of a busy reasoner on the same core (Linux's
#: weights: 1024 at nice 0, 110 at 10), so an answer is not shared out with three graphs.
NICE = 10


def _serve(conn: Any, min_detection_confidence: float) -> None:
    """The child: graphs by id, built on first use; requests answered in order."""
    try:
        import os
        import signal

        import cv2

        # Ctrl-C reaches the whole process group: the parent decides, and closes the pool
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        os.nice(NICE)
        cv2.setNumThreads(1)  # the parent's cores are shared out between the workers
        from carma.perception.posemodel import PoseModel

        graphs: dict[int, PoseModel] = {}
        PoseModel(min_detection_confidence=min_detection_confidence).check().close()  # fails here, not at a frame
    except BaseException as e:  # told to the parent, which raises it
        conn.send_bytes(_FAILED + str(e).encode("utf-8", "replace"))
        return
    conn.send_bytes(_FOUND)
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        if not data:
            return
        op, gid, static, h, w, sw, sh = _REQUEST.unpack_from(data)
        try:
            model = graphs.get(gid)
            if model is None:
                model = graphs[gid] = PoseModel(
                    min_detection_confidence=min_detection_confidence, static_image_mode=bool(static)
                )
            if op == b"F":
                model.forget()
                conn.send_bytes(_NOBODY)
                continue
            image = np.frombuffer(data, np.uint8, offset=_REQUEST.size).reshape(h, w, 3)
            kp = model.landmarks(image, size=(sw, sh))
            conn.send_bytes(_NOBODY if kp is None else _FOUND + np.ascontiguousarray(kp, np.float64).tobytes())
        except Exception as e:  # one failed call, told to the caller
            conn.send_bytes(_FAILED + str(e).encode("utf-8", "replace"))


class _Worker:
    """One child process and its pipe (one request at a time)."""

    def __init__(self, ctx: Any, min_detection_confidence: float, index: int) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_serve, args=(child, min_detection_confidence), name=f"carma-pose{index}", daemon=True
        )
        self.proc.start()
        child.close()
        self.lock = threading.Lock()
        self.ready = False

    def reply(self) -> bytes:
        try:
            data: bytes = self.conn.recv_bytes()
        except (EOFError, OSError) as e:
            raise PerceptionError(f"a pose worker process ended (exit code {self.proc.exitcode})") from e
        if data[:1] == _FAILED:
            raise PerceptionError(data[1:].decode("utf-8", "replace"))
        return data

    def wait(self) -> None:
        with self.lock:
            if not self.ready:
                self.reply()
                self.ready = True

    def call(self, request: bytes, image: np.ndarray | None = None) -> bytes:
        with self.lock:
            if not self.ready:
                self.reply()
                self.ready = True
            try:
                self.conn.send_bytes(request if image is None else request + image.tobytes())
            except OSError as e:
                raise PerceptionError(f"a pose worker process ended (exit code {self.proc.exitcode})") from e
            return self.reply()

    def close(self) -> None:
        with self.lock:
            with contextlib.suppress(OSError):
                self.conn.send_bytes(b"")
            self.proc.join(timeout=5)
            if self.proc.is_alive():
                self.proc.kill()
                self.proc.join()
            self.conn.close()


class RemotePoseModel:
    """A pose graph in a :class:`PoseWorkers` process, used like a
    :class:`~carma.perception.posemodel.PoseModel` (see the module docstring)."""

    def __init__(self, worker: _Worker, gid: int, *, static_image_mode: bool) -> None:
        self.worker = worker
        self.gid = gid
        self.static_image_mode = static_image_mode
        self._tracking = False  # video mode: the graph follows someone (as PoseModel keeps it)
        self.calls = 0
        self.detections = 0

    def _request(self, op: bytes, h: int = 0, w: int = 0, size: tuple[int, int] = (0, 0)) -> bytes:
        return _REQUEST.pack(op, self.gid, int(self.static_image_mode), h, w, *size)

    def check(self) -> RemotePoseModel:
        self.worker.wait()
        return self

    def landmarks(self, image: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray | None:
        h, w = image.shape[:2]
        image = np.ascontiguousarray(image, np.uint8)
        self.calls += 1
        self.detections += self.static_image_mode or not self._tracking
        reply = self.worker.call(self._request(b"L", h, w, size or (w, h)), image)
        self._tracking = reply[:1] == _FOUND
        if not self._tracking:
            return None
        return np.frombuffer(reply, np.float64, offset=1).reshape(_LANDMARKS).copy()

    def forget(self) -> None:
        if self.static_image_mode or not self._tracking:
            return
        self.calls += 1  # the grey image that makes the graph lose the track
        self.worker.call(self._request(b"F"))
        self._tracking = False

    def close(self) -> None:
        """The graph stays in its worker until the pool closes (a graph holds little)."""


class PoseWorkers:
    """``n`` pose worker processes; :meth:`model` places a new graph on the one hosting the
    fewest. Started at once; closed (children ended) by :meth:`close`."""

    def __init__(self, n: int, *, min_detection_confidence: float = 0.5) -> None:
        if n < 1:
            raise ValueError(f"pose workers must be >= 1, got {n}")
        ctx = multiprocessing.get_context("spawn")
        self._workers = [_Worker(ctx, min_detection_confidence, i) for i in range(n)]
        self._hosted = [0] * n
        self._next_id = 0

    def __len__(self) -> int:
        return len(self._workers)

    def wait(self) -> PoseWorkers:
        """Wait until every worker has started (raises what a failed one reported)."""
        try:
            for worker in self._workers:
                worker.wait()
        except PerceptionError:
            self.close()
            raise
        return self

    def model(self, *, static_image_mode: bool, worker: int | None = None) -> RemotePoseModel:
        """A new graph, on ``worker`` or else on the worker hosting the fewest."""
        k = worker if worker is not None else min(range(len(self._workers)), key=self._hosted.__getitem__)
        self._hosted[k] += 1
        self._next_id += 1
        return RemotePoseModel(self._workers[k], self._next_id, static_image_mode=static_image_mode)

    def index(self, model: RemotePoseModel) -> int:
        """Which worker hosts ``model``."""
        return self._workers.index(model.worker)

    def pids(self) -> list[int | None]:
        return [w.proc.pid for w in self._workers]

    def close(self) -> None:
        for worker in self._workers:
            worker.close()


__all__ = ["PoseWorkers", "RemotePoseModel"]
