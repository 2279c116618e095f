"""Which pixels of a crop are a person: MediaPipe's bundled selfie-segmentation model.

:class:`PersonSegmenter` wraps the ``selfie_segmentation`` graph that the MediaPipe wheel
ships (``mediapipe/modules/selfie_segmentation/selfie_segmentation.tflite``; a missing file
is refused, never downloaded). It runs on one image at a time and depends only on its
pixels (deterministic), so results are cached by content.

The model was trained on people facing a camera at arm's length; on a person at a table it
covers head, torso and arms, but it also spills onto a white table next to the person, and
held objects are sometimes inside the mask and sometimes not: a user must not read the
mask alone as "body" (see :meth:`carma.perception.crops.CropMeasurer.covered`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from carma.perception.imagecache import ImageCache
from carma.perception.mpgraph import LazyGraph, bundled, import_mediapipe

#: The model's output is a per-pixel probability of "person"; 0.5 is its decision boundary
#: (the soft edge of a silhouette is about 2-3 px wide at 256 px input, so the cut moves the
#: boundary by no more than that).
PERSON_PROBABILITY = 0.5


class PersonSegmenter(LazyGraph):
    """``mask(image)`` -> bool (h, w): the person's pixels in a BGR image; ``calls`` counts
    model runs (cache hits do not run it)."""

    def __init__(self, cache_size: int = 64) -> None:
        super().__init__()
        self._cache: ImageCache[np.ndarray] = ImageCache(cache_size)

    def models(self) -> list[Path]:
        return [bundled("selfie_segmentation", "selfie_segmentation.tflite")]

    def _build(self) -> Any:
        mp = import_mediapipe()

        # model_selection=0: the general (square, 256 x 256 input) model, the file above.
        return mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=0)

    def probability(self, image: np.ndarray) -> np.ndarray:
        """Per-pixel person probability, float32 (h, w), cached by content."""
        return self._cache.get(image, lambda im: np.asarray(self._process(im).segmentation_mask, np.float32).copy())

    def mask(self, image: np.ndarray) -> np.ndarray:
        return self.probability(image) >= PERSON_PROBABILITY
