"""Changed copies of a scene for robustness checks: mirrored, relit, farther away.

A variant transforms every person crop (and, for a mirror, the objects' reference crops
too, so that the scene stays consistent) and otherwise runs the real pipeline unchanged.
Used by the local reasoner's tests and ``benchmarks/bench_local.py``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator

import numpy as np

from carma.config import RunConfig
from carma.pipeline.run import Pipeline
from carma.reasoner.prompt import ObjectGallery
from carma.types import Frame

Transform = Callable[[np.ndarray], np.ndarray]


def gamma(g: float) -> Transform:
    """Gamma change: ``g < 1`` brightens, ``g > 1`` darkens."""
    import cv2

    lut = np.clip(255.0 * (np.arange(256) / 255.0) ** g, 0, 255).astype(np.uint8)
    return lambda im: cv2.LUT(im, lut)


def brightness(delta: int) -> Transform:
    """Add ``delta`` to every channel (clipped)."""
    return lambda im: np.clip(im.astype(np.int16) + delta, 0, 255).astype(np.uint8)


def farther(factor: float) -> Transform:
    """The camera ``1/factor`` times farther: shrink by ``factor``, pad back to size."""
    import cv2

    def apply(im: np.ndarray) -> np.ndarray:
        h, w = im.shape[:2]
        size = (max(1, round(w * factor)), max(1, round(h * factor)))
        small = cv2.resize(im, size, interpolation=cv2.INTER_AREA)
        top, left = (h - small.shape[0]) // 2, (w - small.shape[1]) // 2
        return cv2.copyMakeBorder(
            small, top, h - small.shape[0] - top, left, w - small.shape[1] - left, cv2.BORDER_REPLICATE
        )

    return apply


def mirror(im: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(im[:, ::-1])


#: name -> (crop transform, also transform the reference crops?)
VARIANTS: dict[str, tuple[Transform | None, bool]] = {
    "original": (None, False),
    "mirrored": (mirror, True),
    "gamma 0.6": (gamma(0.6), False),
    "gamma 1.6": (gamma(1.6), False),
    "brightness -35": (brightness(-35), False),
    "brightness +35": (brightness(35), False),
    "0.7x farther": (farther(0.7), False),
}


class VariantPipeline(Pipeline):
    """The real pipeline over a scene whose crops (and optionally references) are changed."""

    def __init__(self, config: RunConfig, transform: Transform | None, references: bool = False) -> None:
        super().__init__(config)
        self.transform = transform
        if transform is not None and references:
            self.gallery = ObjectGallery([(o.id, transform(o.image)) for o in self.scene.objects], config.image_width)

    def frames(self) -> Iterator[Frame]:
        for frame in super().frames():
            if self.transform is None:
                yield frame
                continue
            persons = tuple(dataclasses.replace(p, crop=self.transform(p.crop)) for p in frame.persons)
            yield dataclasses.replace(frame, persons=persons)
