"""Colour constancy for crops of a table scene: the table is the white reference.

Hue and saturation, on which carma's colour models rest, change with the camera's white
balance and with the light in the room. Every CARMA crop (person crops and the objects'
reference crops alike) shows the table top, the largest bright, nearly neutral surface in
view, so the illuminant is read off it (a white-patch estimate: the median colour of the
pixels nearly as bright as the brightest surface) and divided out per channel (von Kries adaptation). Then the
levels are stretched and a gamma brings the median to a fixed level, so brightness offset,
gain and gamma do not matter either.

The median that sets the gamma can be read off chosen pixels (``levels``): the person
crops use the room behind the person, above their shoulders, with the person's
segmentation left out, and per person the median over their crops so far. Read off the
whole crop, a pale shirt filling half of it raised the median, and the gamma that brought
it back down saturated every colour (skin then took a yellow apple's colour); read off all
the room around the person, the table's share of the view (a camera looking down on it)
set the gamma instead.

Assumption and what happens when it fails: when the brightest pixels are not the table
(no table in view, a lamp, a white wall), the gains are those of whatever is brightest,
clamped to :data:`MAX_GAIN`; a crop that is one flat colour is returned unchanged.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: The brightest share of pixels that may be highlights rather than a surface, and how
#: bright (relative to the rest) a pixel must be to count as the white surface.
HIGHLIGHT_SHARE = 0.005
WHITE_LEVEL = 0.85
#: Gains beyond this factor (or below its inverse) are not trusted.
MAX_GAIN = 1.6
#: Median level (0..1) after the stretch of the room behind a person, above their shoulders
#: (of the whole crop when too little of it is in view): the level scene_009's camera gives
#: (median 0.39 over its prompt tiles), so a camera's crops keep about the tones of the
#: reference crops cut from its frames, which are only white-balanced.
MEDIAN_LEVEL = 0.38


def white_gains(image: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Per-channel (B, G, R) gains that make the table in ``image`` neutral (read only where
    ``mask``, HxW bool, is true when given: padding is no surface)."""
    px = image.reshape(-1, 3)
    # The channels' mean (their sum is exact in float32), then the pixels in the mask: the
    # same values as the masked pixels' float32 mean, without copying the image twice.
    lum = (px[:, 0].astype(np.float32) + px[:, 1] + px[:, 2]) / np.float32(3.0)
    if mask is not None and _usable(mask):
        inside = mask.reshape(-1)
        px, lum = px[inside], lum[inside]
    # The white patch: pixels nearly as bright as the brightest surface in view (a few
    # highlights excluded). Clipped pixels stay in: a table burnt out to white is white.
    top = float(np.quantile(lum, 1.0 - HIGHLIGHT_SHARE))
    white = np.median(px[lum >= WHITE_LEVEL * top].astype(np.float32), axis=0)
    if float(white.min()) < 20.0:
        return np.ones(3, np.float32)  # nothing bright in view: no estimate
    gains = float(white.mean()) / white
    return np.clip(gains, 1.0 / MAX_GAIN, MAX_GAIN).astype(np.float32)


def _usable(mask: np.ndarray | None) -> bool:
    return mask is not None and int(mask.sum()) >= 0.1 * mask.size


def balance(image: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """``image`` with its white balance corrected so that the table is neutral."""
    import cv2

    gains = white_gains(image, mask)
    if np.allclose(gains, 1.0, atol=0.01):
        return image
    # One look-up table per channel: the same float32 products as scaling every pixel.
    lut = np.clip(np.arange(256, dtype=np.float32)[:, None] * gains, 0, 255).astype(np.uint8)
    return cv2.LUT(image, lut.reshape(256, 1, 3))


def normalise_lighting(
    image: np.ndarray,
    median_level: float | None = MEDIAN_LEVEL,
    mask: np.ndarray | None = None,
    levels: np.ndarray | None = None,
    typical: Callable[[float], float] | None = None,
) -> np.ndarray:
    """White balance, then levels and gamma: the darkest and brightest percent span the
    full range and the median lands on ``median_level`` (``None``: stretch only). With
    ``mask`` (HxW bool) the statistics come from its pixels only (the scene, not padding).
    With ``levels`` (HxW bool, at least a tenth of the image) the median that sets the gamma
    is that of those pixels (the room behind the person, above their shoulders), passed through
    ``typical`` when given (the person's median over their crops so far: who stands where
    hides different parts of the room)."""
    import cv2

    image = balance(image, mask)
    full = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    gray = full[mask] if _usable(mask) else full
    lo, hi = (float(v) for v in np.percentile(gray, [1, 99]))
    if hi - lo < 20:
        return image
    g = 1.0
    if median_level:
        around = _usable(levels)
        mid = full[levels] if around else gray
        med = float(np.median(np.clip((mid.astype(np.float32) - lo) / (hi - lo), 0, 1)))
        if around and typical is not None:
            med = typical(med)
        g = float(np.clip(np.log(median_level) / np.log(min(max(med, 0.02), 0.98)), 0.4, 2.5))
    x = np.arange(256, dtype=np.float32)
    lut = np.clip(255.0 * np.clip((x - lo) / (hi - lo), 0, 1) ** g, 0, 255).astype(np.uint8)
    return cv2.LUT(image, lut)
