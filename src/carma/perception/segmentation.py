"""Which pixels of a crop are a person: MediaPipe's bundled selfie-segmentation model.

:class:`PersonSegmenter` wraps the ``selfie_segmentation`` graph that the MediaPipe wheel
ships (``mediapipe/modules/selfie_segmentation/selfie_segmentation.tflite``; a missing file
is refused, never downloaded). It runs on one image at a time and depends only on its
pixels (deterministic), so results are cached by content.

The model was trained on people facing a camera at arm's length; on a person seen from
above a table it still covers head, torso and arms, and its mask ends roughly at the table
edge. What it does not promise: held objects are sometimes inside the mask and sometimes
not, so a user must treat the region at the hands as undecided (see
:data:`PERSON_PROBABILITY` for the cut).
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import PerceptionError
from carma.perception.imagecache import ImageCache
from carma.perception.pose import EXTRA_HINT

#: The model's output is a per-pixel probability of "person"; 0.5 is its decision boundary
#: (the soft edge of a silhouette is about 2-3 px wide at 256 px input, so the cut moves the
#: boundary by no more than that).
PERSON_PROBABILITY = 0.5


def _model_path() -> Path:
    try:
        import mediapipe as mp
    except ImportError as e:
        raise PerceptionError(f"MediaPipe is not installed (needed for person segmentation): {EXTRA_HINT}") from e
    return Path(mp.__file__).parent / "modules" / "selfie_segmentation" / "selfie_segmentation.tflite"


class PersonSegmenter:
    """``mask(image)`` -> bool (h, w): the person's pixels in a BGR image.

    The graph is built on first use and serialised by a lock (it is not re-entrant);
    ``calls`` counts model runs (cache hits do not run it)."""

    def __init__(self, cache_size: int = 64) -> None:
        self._graph: Any = None
        self._lock = threading.Lock()
        self._cache: ImageCache[np.ndarray] = ImageCache(cache_size)
        self.calls = 0

    def _build(self) -> Any:
        model = _model_path()
        if not model.exists():
            raise PerceptionError(
                f"{model}: MediaPipe's bundled segmentation model is missing (reinstall: {EXTRA_HINT})"
            )
        import mediapipe as mp

        # model_selection=0: the general (square, 256 x 256 input) model, the file above.
        return mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=0)

    def probability(self, image: np.ndarray) -> np.ndarray:
        """Per-pixel person probability, float32 (h, w), cached by content."""
        return self._cache.get(image, self._probability)

    def _probability(self, image: np.ndarray) -> np.ndarray:
        rgb = np.ascontiguousarray(image[:, :, ::-1])
        with self._lock:
            if self._graph is None:
                self._graph = self._build()
            self.calls += 1
            result = self._graph.process(rgb)
        return np.asarray(result.segmentation_mask, np.float32).copy()

    def mask(self, image: np.ndarray) -> np.ndarray:
        return self.probability(image) >= PERSON_PROBABILITY

    def close(self) -> None:
        with self._lock:
            if self._graph is not None:
                self._graph.close()
                self._graph = None
