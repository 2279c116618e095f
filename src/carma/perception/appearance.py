"""Colour appearance embeddings shared by the person tracker and the object detector.

An HSV histogram is cheap, needs no learned weights (nothing to download), and is what tells
apart people in different clothes and fruits of different colours at a table. Joint
hue-saturation (12x4 bins) plus value (6 bins), each normalised and square-rooted: Euclidean
distance between two embeddings is then the Hellinger distance of the histograms (0 the same,
``sqrt(2)`` disjoint), which a Memory store's nearest-neighbour search can use directly.
"""

from __future__ import annotations

import numpy as np

EMBEDDING_SIZE = 12 * 4 + 6


def hsv_embedding(bgr: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """``float32 (54,)`` L2-normalised colour embedding of ``bgr`` pixels (``mask`` != 0 only).

    ``bgr`` is an HxWx3 image or an Nx3 array of pixels. Zeros when there are no pixels.
    """
    import cv2

    pixels = np.ascontiguousarray(bgr, dtype=np.uint8)
    if pixels.ndim == 2:
        pixels = pixels.reshape(-1, 1, 3)
    out = np.zeros(EMBEDDING_SIZE, np.float32)
    if pixels.size == 0:
        return out
    hsv = cv2.cvtColor(pixels, cv2.COLOR_BGR2HSV)
    m = None if mask is None else np.ascontiguousarray(mask, dtype=np.uint8).reshape(hsv.shape[:2])
    hs = cv2.calcHist([hsv], [0, 1], m, [12, 4], [0, 180, 0, 256]).ravel()
    v = cv2.calcHist([hsv], [2], m, [6], [0, 256]).ravel()
    if hs.sum() <= 0:
        return out
    out[:48] = np.sqrt(hs / hs.sum())
    out[48:] = np.sqrt(v / max(v.sum(), 1.0))
    return out / np.float32(np.linalg.norm(out))
