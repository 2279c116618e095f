"""Colour constancy for crops of a table scene: the table is the white reference.

Hue and saturation, on which carma's colour models rest, change with the camera's white
balance and with the light in the room. Every CARMA crop (person crops and the objects'
reference crops alike) shows the table top, the largest bright, nearly neutral surface in
view, so the illuminant is read off it (a white-patch estimate: the median colour of the
pixels nearly as bright as the brightest surface) and divided out per channel (von Kries adaptation). Then the
levels are stretched and a gamma brings the median to a fixed level, so brightness offset,
gain and gamma do not matter either.

Assumption and what happens when it fails: when the brightest pixels are not the table
(no table in view, a lamp, a white wall), the gains are those of whatever is brightest,
clamped to :data:`MAX_GAIN`; a crop that is one flat colour is returned unchanged.
"""

from __future__ import annotations

import numpy as np

#: The brightest share of pixels that may be highlights rather than a surface, and how
#: bright (relative to the rest) a pixel must be to count as the white surface.
HIGHLIGHT_SHARE = 0.005
WHITE_LEVEL = 0.85
#: Gains beyond this factor (or below its inverse) are not trusted.
MAX_GAIN = 1.6
#: Median level (0..1) after the stretch: the typical mid-level of a person-at-table crop.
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
    image: np.ndarray, median_level: float | None = MEDIAN_LEVEL, mask: np.ndarray | None = None
) -> np.ndarray:
    """White balance, then levels and gamma: the darkest and brightest percent span the
    full range and the median lands on ``median_level`` (``None``: stretch only). With
    ``mask`` (HxW bool) the statistics come from its pixels only (the scene, not padding)."""
    import cv2

    image = balance(image, mask)
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if _usable(mask):
        gray = gray[mask]
    lo, hi = (float(v) for v in np.percentile(gray, [1, 99]))
    if hi - lo < 20:
        return image
    g = 1.0
    if median_level:
        med = float(np.median(np.clip((gray.astype(np.float32) - lo) / (hi - lo), 0, 1)))
        g = float(np.clip(np.log(median_level) / np.log(min(max(med, 0.02), 0.98)), 0.4, 2.5))
    x = np.arange(256, dtype=np.float32)
    lut = np.clip(255.0 * np.clip((x - lo) / (hi - lo), 0, 1) ** g, 0, 255).astype(np.uint8)
    return cv2.LUT(image, lut)
