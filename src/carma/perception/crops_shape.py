"""How far a held object is turned from its reference pose (a cup being poured).

An object has a measurable orientation when its reference silhouette is elongated
(:data:`ELONGATED`: a cup, a bottle, a jug); its pixels of its colour at the hand give a
principal axis, compared with the reference's (:func:`tilt`). Such an object held turned is
matched at the hand turned back upright (:func:`upright_window`).

Assumed: the object is coloured (an achromatic one has no colour to segment it by) and
enough of it is seen (:data:`TILT_MIN_PIXELS`). Round or achromatic objects, or too few
pixels, have no measurable tilt: ``None``, no evidence either way.
"""

from __future__ import annotations

import numpy as np

from carma.perception.localize import ObjectLocalizer

#: An object has a measurable orientation when its silhouette is this elongated (ratio of
#: its principal axes): a cup, a bottle, a jug. A round one (fruit, a bowl from the front)
#: has none, so its tilt is never measured.
ELONGATED = 1.5

#: Fewest pixels of the object's colour at a hand for its orientation to be measured.
TILT_MIN_PIXELS = 12

#: An object held within this many degrees of its reference pose is matched as it is (the
#: localiser's templates tolerate a small turn).
UPRIGHT_TOLERANCE_DEG = 20.0

#: Back-projected colour probability above which a pixel is in the object's colour.
COLOUR_PROBABILITY = 0.5


def principal_axis(mask: np.ndarray) -> tuple[float, float] | None:
    """Direction (degrees, 0-180, image axes) of the longer principal axis of the set pixels
    and the ratio of the axes' lengths; ``None`` for fewer than :data:`TILT_MIN_PIXELS`."""
    ys, xs = np.nonzero(mask)
    if len(xs) < TILT_MIN_PIXELS:
        return None
    cov = np.cov(np.stack([xs.astype(np.float64), ys.astype(np.float64)]))
    evals, evecs = np.linalg.eigh(cov)
    major = evecs[:, 1]
    angle = float(np.degrees(np.arctan2(major[1], major[0]))) % 180.0
    return angle, float(np.sqrt(max(evals[1], 1e-9) / max(evals[0], 1e-9)))


def _elongated_reference(localizer: ObjectLocalizer | None, obj: str) -> tuple[float, float] | None:
    """The principal axis of ``obj``'s reference silhouette when it is coloured and elongated."""
    ref = next((t for t in localizer.templates if t.object_id == obj), None) if localizer else None
    if localizer is None or ref is None or not ref.chromatic:
        return None
    axis = principal_axis(ref.mask > 0)
    return axis if axis is not None and axis[1] >= ELONGATED else None


def upright_window(
    localizer: ObjectLocalizer | None, window: np.ndarray, hsv: np.ndarray, obj: str
) -> np.ndarray | None:
    """``window`` rotated about its centre so that the pixels of ``obj``'s colour line up
    with the reference silhouette's principal axis; ``None`` when the object has no
    measurable orientation or is already within :data:`UPRIGHT_TOLERANCE_DEG`."""
    import cv2

    ref_axis = _elongated_reference(localizer, obj)
    if localizer is None or ref_axis is None:
        return None
    seen = principal_axis(localizer.backproject(hsv, obj) > COLOUR_PROBABILITY)
    if seen is None or seen[1] < ELONGATED:
        return None
    turn = ((seen[0] - ref_axis[0]) + 90.0) % 180.0 - 90.0
    if abs(turn) < UPRIGHT_TOLERANCE_DEG:
        return None
    h, w = window.shape[:2]
    # Image y grows downwards: turning the seen axis back is a positive OpenCV angle.
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), turn, 1.0)
    return cv2.warpAffine(window, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def tilt(
    localizer: ObjectLocalizer | None,
    hsv: np.ndarray,
    obj: str,
    centre: tuple[float, float],
    radius: float,
    skin: np.ndarray | None,
) -> tuple[float, float] | None:
    """How far (degrees, 0-90) ``obj`` near ``centre`` (pixels) is turned from its pose in
    the reference crop, and how elongated its visible part is.

    Measured from the principal axis of the pixels of the object's colour within two
    object radii (``radius``, pixels) of ``centre``, those more typical of the person's
    skin (``skin``, a histogram over the localiser's bins) left out, against the reference
    silhouette's axis."""
    ref_axis = _elongated_reference(localizer, obj)
    if localizer is None or ref_axis is None:
        return None
    h, w = hsv.shape[:2]
    r = int(2.0 * radius)
    x0, x1 = max(0, int(centre[0]) - r), min(w, int(centre[0]) + r + 1)
    y0, y1 = max(0, int(centre[1]) - r), min(h, int(centre[1]) + r + 1)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None
    sub = hsv[y0:y1, x0:x1]
    colour = localizer.backproject(sub, obj) > COLOUR_PROBABILITY
    if skin is not None:
        sub_bins = localizer.bins(sub)
        colour &= localizer.histogram(obj).reshape(-1)[sub_bins] >= skin[sub_bins]
    seen = principal_axis(colour)
    if seen is None or seen[1] < ELONGATED:
        return None
    diff = abs(seen[0] - ref_axis[0]) % 180.0
    return float(min(diff, 180.0 - diff)), float(seen[1])


__all__ = ["ELONGATED", "principal_axis", "tilt", "upright_window"]
