"""MediaPipe's bundled pose model on single images: :class:`PoseModel`, the one wrapper of
the pose graph that every pose user in carma shares (the person tracker, the local reasoner's
hand detector, the ``pose`` action detector, the pose worker processes).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import PerceptionError
from carma.perception.mpgraph import EXTRA_HINT, import_mediapipe

#: What :meth:`PoseModel.forget` shows a video-mode graph (RGB, nobody in it).
_GREY = np.full((64, 64, 3), 127, np.uint8)

#: The landmark model files of ``model_complexity`` 0, 1, 2; only ``full`` is in the wheel.
_MODEL_FILES = {0: "pose_landmark_lite.tflite", 1: "pose_landmark_full.tflite", 2: "pose_landmark_heavy.tflite"}


def _pose_model_path(model_complexity: int = 1) -> Path:

    try:
        mp = import_mediapipe()
    except ImportError as e:
        raise PerceptionError(f"MediaPipe is not installed (needed for pose): {EXTRA_HINT}") from e
    return Path(mp.__file__).parent / "modules" / "pose_landmark" / _MODEL_FILES.get(model_complexity, "?")


class PoseModel:
    """MediaPipe's bundled pose model on single images: the one wrapper of the MediaPipe graph
    that every pose user in carma shares (the person tracker's :class:`MediaPipePose`, the
    :class:`~carma.perception.hands.HandDetector` of the local reasoner and the ``pose``
    action detector).

    ``static_image_mode`` (default): every image on its own, so a result depends only on its
    pixels (deterministic, cacheable, independent of call order); ``False`` is MediaPipe's
    video mode (one person tracked from call to call, see :meth:`forget`). A model file that
    is not in the wheel is refused rather than downloaded. The graph is built on first use (and again after
    :meth:`close`); calls are serialised by a lock (the graph is not re-entrant). ``calls``
    counts model runs, ``detections`` those that ran the person detector (all of them in
    static mode; in video mode those where the graph was not following anyone).
    """

    def __init__(
        self, *, model_complexity: int = 1, min_detection_confidence: float = 0.5, static_image_mode: bool = True
    ) -> None:
        self.model_complexity = model_complexity
        self.min_detection_confidence = min_detection_confidence
        self.static_image_mode = static_image_mode
        self._graph: Any = None
        self._tracking = False  # video mode: the graph follows someone
        self._lock = threading.Lock()
        self.calls = 0
        self.detections = 0

    def _build(self) -> Any:
        model = _pose_model_path(self.model_complexity)
        if not model.exists():
            # mediapipe would try to download it: refuse instead.
            raise PerceptionError(f"{model}: MediaPipe's bundled pose model is missing (reinstall: {EXTRA_HINT})")

        mp = import_mediapipe()

        return mp.solutions.pose.Pose(
            static_image_mode=self.static_image_mode,
            model_complexity=self.model_complexity,
            smooth_landmarks=False,
            enable_segmentation=False,
            min_detection_confidence=self.min_detection_confidence,
        )

    def check(self) -> PoseModel:
        """Build the graph now (a missing MediaPipe or model file fails here, not at a frame)."""
        with self._lock:
            if self._graph is None:
                self._graph = self._build()
        return self

    def landmarks(self, image: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray | None:
        """The pose in a BGR image as (33, 3) float64: x, y in its pixels (or in those of an
        image of ``size`` (w, h) it was resized from) and visibility; ``None`` when the model
        finds nobody."""
        w, h = size if size is not None else (image.shape[1], image.shape[0])
        rgb = np.ascontiguousarray(image[:, :, ::-1])
        with self._lock:
            if self._graph is None:
                self._graph = self._build()
            self.calls += 1
            self.detections += self.static_image_mode or not self._tracking
            result = self._graph.process(rgb)
            self._tracking = bool(result.pose_landmarks)
        if not result.pose_landmarks:
            return None
        return np.array([(lm.x * w, lm.y * h, lm.visibility) for lm in result.pose_landmarks.landmark], np.float64)

    def forget(self) -> None:
        """Video mode: drop the tracked person, so the next call detects again (exactly as a
        fresh graph would: measured equal to the static result). One grey image makes the
        graph lose the track: 21 ms, where rebuilding the graph (``reset``) took 80 ms."""
        if self.static_image_mode or not self._tracking:
            return
        with self._lock:
            if self._graph is None:
                return  # a fresh graph has nobody to forget
            self.calls += 1
            self._graph.process(_GREY)
            self._tracking = False

    def close(self) -> None:
        """Release the graph (a later call builds it again)."""
        with self._lock:
            if self._graph is not None:
                self._graph.close()
                self._graph = None
