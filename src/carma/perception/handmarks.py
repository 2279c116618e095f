"""Every hand in a crop, 21 points each: MediaPipe's bundled hand landmark and palm models.

:class:`HandLandmarker` wraps ``mp.solutions.hands`` on single images (``static_image_mode``:
a result depends only on the image's pixels, deterministic and cacheable), with the
``hand_landmark_full`` and ``palm_detection_full`` models the wheel ships (a missing file is
refused, never downloaded). Unlike the pose's three points per hand it finds hands that
belong to no detected body: another person's arm reaching into this person's crop.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from carma.perception.imagecache import ImageCache
from carma.perception.mpgraph import LazyGraph, bundled, import_mediapipe

#: Up to this many hands per crop: the crop owner's two and another person's two.
MAX_HANDS = 4
#: The palm detector's score above which a hand counts (its own default is 0.5; hands at
#: a table are small and often half-closed, 0.3 keeps them without admitting faces).
MIN_HAND_SCORE = 0.3


class HandLandmarker(LazyGraph):
    """``hands(image)`` -> list of (21, 2) float64 arrays (x, y pixels), one per hand found,
    in the model's order; cached by content; ``calls`` counts model runs."""

    def __init__(self, cache_size: int = 64) -> None:
        super().__init__()
        self._cache: ImageCache[list[np.ndarray]] = ImageCache(cache_size)

    def models(self) -> list[Path]:
        return [
            bundled("hand_landmark", "hand_landmark_full.tflite"),
            bundled("palm_detection", "palm_detection_full.tflite"),
        ]

    def _build(self) -> Any:
        mp = import_mediapipe()

        return mp.solutions.hands.Hands(
            static_image_mode=True, max_num_hands=MAX_HANDS, model_complexity=1, min_detection_confidence=MIN_HAND_SCORE
        )

    def hands(self, image: np.ndarray) -> list[np.ndarray]:
        return self._cache.get(image, self._hands)

    def _hands(self, image: np.ndarray) -> list[np.ndarray]:
        h, w = image.shape[:2]
        result = self._process(image)
        return [
            np.array([(p.x * w, p.y * h) for p in lm.landmark], np.float64)
            for lm in (result.multi_hand_landmarks or [])
        ]
