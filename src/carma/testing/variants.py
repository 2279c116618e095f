"""Changed copies of a scene: the same recording as another camera or room would give it.

A *variant* is a named :class:`Variant`: a transform of every person crop and, optionally,
of the objects' reference crops (a mirror, or another camera's white balance, changes
those too; a camera moved farther away does not, since the references were taken once).
:func:`variant_pipeline` runs the real pipeline with the variant as one more stage of its
frame stream (:meth:`Variant.transform_frame`), nothing else differs. The transforms are
plain functions ``BGR uint8 -> BGR uint8`` and compose with
:func:`compose`; noise is seeded by the image's content, so every run is reproducible.

:data:`VARIANTS` is the catalogue the local reasoner's tests and
``benchmarks/bench_local.py`` use (the changes of issue 9 and combinations of them)::

    from carma.testing.variants import VARIANTS, variant_pipeline
    pipeline = variant_pipeline(config, VARIANTS["warm white balance"])
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from carma.config import RunConfig
from carma.pipeline.run import Pipeline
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


def farther(factor: float, fill: str = "flat") -> Transform:
    """The camera ``1/factor`` times farther: shrink by ``factor``, pad back to size (the crop
    box stays as large, the person in it gets smaller).

    A real camera would show more of the room there, which no transform knows; ``"flat"``
    fills it with a neutral grey as bright as the crop's border (a colourless backdrop
    that looks like no object), ``"replicate"`` repeats the edge pixels, which smears
    whatever the border cuts (a plate, a chair) into long streaks.
    """
    import cv2

    def apply(im: np.ndarray) -> np.ndarray:
        h, w = im.shape[:2]
        size = (max(1, round(w * factor)), max(1, round(h * factor)))
        small = cv2.resize(im, size, interpolation=cv2.INTER_AREA)
        top, left = (h - small.shape[0]) // 2, (w - small.shape[1]) // 2
        bottom, right = h - small.shape[0] - top, w - small.shape[1] - left
        if fill == "replicate":
            return cv2.copyMakeBorder(small, top, bottom, left, right, cv2.BORDER_REPLICATE)
        border = np.concatenate([small[0], small[-1], small[:, 0], small[:, -1]]).astype(np.float32)
        grey = float(np.median(border.mean(axis=1)))
        colour = (grey, grey, grey)
        return cv2.copyMakeBorder(small, top, bottom, left, right, cv2.BORDER_CONSTANT, value=colour)

    return apply


def resolution(factor: float) -> Transform:
    """A lower-resolution camera: the crop itself becomes ``factor`` times as large."""
    import cv2

    def apply(im: np.ndarray) -> np.ndarray:
        h, w = im.shape[:2]
        return cv2.resize(im, (max(1, round(w * factor)), max(1, round(h * factor))), interpolation=cv2.INTER_AREA)

    return apply


def white_balance(blue: float, green: float, red: float) -> Transform:
    """Gains per channel: ``white_balance(0.8, 1.0, 1.15)`` is a warmer camera."""
    gains = np.array([blue, green, red], np.float32)
    return lambda im: np.clip(im.astype(np.float32) * gains, 0, 255).astype(np.uint8)


def jpeg(quality: int) -> Transform:
    """Re-encode at JPEG ``quality`` (block artefacts, smeared colour)."""
    import cv2

    def apply(im: np.ndarray) -> np.ndarray:
        ok, buf = cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        return cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else im

    return apply


def noise(sigma: float) -> Transform:
    """Gaussian sensor noise of ``sigma`` grey levels, seeded by the image's content."""

    def apply(im: np.ndarray) -> np.ndarray:
        seed = int.from_bytes(hashlib.blake2b(np.ascontiguousarray(im).data, digest_size=8).digest(), "little")
        n = np.random.default_rng(seed).normal(0.0, sigma, im.shape)
        return np.clip(im.astype(np.float32) + n, 0, 255).astype(np.uint8)

    return apply


def blur(size: int) -> Transform:
    """A ``size`` x ``size`` box blur (an out-of-focus or moving camera)."""
    import cv2

    return lambda im: cv2.blur(im, (size, size))


def mirror(im: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(im[:, ::-1])


def compose(*transforms: Transform) -> Transform:
    """Apply ``transforms`` left to right."""

    def apply(im: np.ndarray) -> np.ndarray:
        for t in transforms:
            im = t(im)
        return im

    return apply


@dataclass(frozen=True)
class Variant:
    """A change of the recording: what happens to the person crops and to the references."""

    name: str
    crops: Transform | None = None
    references: Transform | None = None

    def transform_frame(self, frame: Frame) -> Frame:
        """``frame`` with every person crop changed (a pipeline stage); pose keypoints measured
        on the unchanged crop no longer hold and are dropped."""
        if self.crops is None:
            return frame
        crops = self.crops
        return dataclasses.replace(
            frame, persons=tuple(dataclasses.replace(p, crop=crops(p.crop), keypoints=None) for p in frame.persons)
        )


_WARM = white_balance(0.8, 1.0, 1.15)
_COOL = white_balance(1.15, 1.0, 0.85)


def _variants(*items: Variant) -> dict[str, Variant]:
    return {v.name: v for v in items}


#: The catalogue: single changes (issue 9's table and the older lighting checks), then
#: combinations of them.
VARIANTS: dict[str, Variant] = _variants(
    Variant("original"),
    Variant("half resolution", resolution(0.5)),
    Variant("2x farther", farther(0.5)),
    Variant("2x farther, edges replicated", farther(0.5, "replicate")),
    Variant("0.8x farther", farther(0.8)),
    Variant("0.7x farther", farther(0.7)),
    Variant("warm white balance", _WARM),
    Variant("cool white balance", _COOL),
    Variant("warm camera (crops and references)", _WARM, _WARM),
    Variant("mirrored", mirror, mirror),
    Variant("gamma 0.6", gamma(0.6)),
    Variant("gamma 1.4", gamma(1.4)),
    Variant("gamma 1.6", gamma(1.6)),
    Variant("brightness -35", brightness(-35)),
    Variant("brightness +35", brightness(35)),
    Variant("jpeg 25", jpeg(25)),
    Variant("noise 8", noise(8)),
    Variant("blur 5", blur(5)),
    Variant("half resolution + warm", compose(resolution(0.5), _WARM)),
    Variant("2x farther + warm + noise 8", compose(farther(0.5), _WARM, noise(8))),
    Variant("0.7x farther + gamma 1.4 + jpeg 25", compose(farther(0.7), gamma(1.4), jpeg(25))),
    Variant("mirrored + cool + blur 5", compose(mirror, _COOL, blur(5)), mirror),
)


def variant_pipeline(config: RunConfig, variant: Variant | None = None, **components: Any) -> Pipeline:
    """The real pipeline over a scene whose crops (and optionally references) ``variant``
    changes: its transform is one more stage of the frame stream, nothing else differs."""
    variant = variant or Variant("original")
    return Pipeline(
        config,
        transforms=[variant.transform_frame] if variant.crops is not None else [],
        reference_transform=variant.references,
        **components,
    )
