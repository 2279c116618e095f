"""Every hand in a crop, 21 points each: MediaPipe's bundled hand landmark and palm models.

:class:`HandLandmarker` wraps ``mp.solutions.hands`` on single images (``static_image_mode``:
a result depends only on the image's pixels, deterministic and cacheable), with the
``hand_landmark_full`` and ``palm_detection_full`` models the wheel ships (a missing file is
refused, never downloaded). Unlike the pose's three points per hand it finds hands that
belong to no detected body: another person's arm reaching into this person's crop.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import PerceptionError
from carma.perception.imagecache import ImageCache
from carma.perception.pose import EXTRA_HINT

#: Up to this many hands per crop: the crop owner's two and another person's two.
MAX_HANDS = 4
#: The palm detector's score above which a hand counts (its own default is 0.5; hands at
#: a table are small and often half-closed, 0.3 keeps them without admitting faces).
MIN_HAND_SCORE = 0.3


def _model_files() -> list[Path]:
    try:
        import mediapipe as mp
    except ImportError as e:
        raise PerceptionError(f"MediaPipe is not installed (needed for hand landmarks): {EXTRA_HINT}") from e
    root = Path(mp.__file__).parent / "modules"
    return [
        root / "hand_landmark" / "hand_landmark_full.tflite",
        root / "palm_detection" / "palm_detection_full.tflite",
    ]


class HandLandmarker:
    """``hands(image)`` -> list of (21, 2) float64 arrays (x, y pixels), one per hand found,
    in the model's order; cached by content, serialised by a lock; ``calls`` counts runs."""

    def __init__(self, cache_size: int = 64) -> None:
        self._graph: Any = None
        self._lock = threading.Lock()
        self._cache: ImageCache[list[np.ndarray]] = ImageCache(cache_size)
        self.calls = 0

    def _build(self) -> Any:
        for model in _model_files():
            if not model.exists():
                raise PerceptionError(f"{model}: MediaPipe's bundled hand model is missing (reinstall: {EXTRA_HINT})")
        import mediapipe as mp

        return mp.solutions.hands.Hands(
            static_image_mode=True, max_num_hands=MAX_HANDS, model_complexity=1, min_detection_confidence=MIN_HAND_SCORE
        )

    def hands(self, image: np.ndarray) -> list[np.ndarray]:
        return self._cache.get(image, self._hands)

    def _hands(self, image: np.ndarray) -> list[np.ndarray]:
        h, w = image.shape[:2]
        rgb = np.ascontiguousarray(image[:, :, ::-1])
        with self._lock:
            if self._graph is None:
                self._graph = self._build()
            self.calls += 1
            result = self._graph.process(rgb)
        return [
            np.array([(p.x * w, p.y * h) for p in lm.landmark], np.float64)
            for lm in (result.multi_hand_landmarks or [])
        ]

    def close(self) -> None:
        with self._lock:
            if self._graph is not None:
                self._graph.close()
                self._graph = None
