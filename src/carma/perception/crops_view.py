"""How a person crop is brought to one view before it is measured.

* **upright** (:func:`upright_view`): turned by quarter turns so that the person's body is
  below the shoulders, whatever the camera's roll or the side the table fills;
* **canonical scale** (:func:`canonical_view`): resampled so that the shoulders are
  :data:`CANONICAL_SCALE` pixels wide, so every pixel count means the same at any camera
  resolution or distance;
* **padding** (:func:`content_mask`): rows and columns at the border that copy their
  neighbour (edge replication, a flat fill: a crop cut at the camera frame's border) are
  marked as no scene;
* **roll** (:func:`person_roll`): how far the person's "down" is turned from the crop's
  within the quarter turn; the measurer keeps the median per person and measures
  positions along it when it is beyond :data:`ROLL_NOISE` and the person's crops agree on
  it (:data:`ROLL_QUORUM`, :data:`ROLL_SPREAD`);
* **the view of the table** (:func:`table_line`, :func:`foreshortening`): how far below the
  shoulder line the table top begins (its bright, neutral surface, found along the person's
  "down"); the measurer keeps the median per person, and a camera looking down on the table
  shows it closer below the shoulders than :data:`TABLE_LINE` (beyond :data:`VIEW_NOISE`):
  every depth below the shoulders is then stretched back by that factor
  (:attr:`~carma.perception.crops_types.CropMeasurement.depth_factor`), so "lifted", "at
  table height" and "in front of the body" mean what they mean in a view from the front;
  a view once taken is kept until the median comes back within :data:`VIEW_RETURN` (the
  camera does not move; a median drifting about the bound must not flip every depth).

Assumed: the pose model finds the person's shoulders and nose; the table top is the
brightest neutral surface below them (else no table line: the view is the nominal one).
Without a pose the crop is returned as it is (factor 1.0, ``found = False``); without a
visible nose, or for a person seen from the side, it is not turned.
"""

from __future__ import annotations

import numpy as np

from carma.perception.crops_types import HAND_VISIBILITY
from carma.perception.hands import (
    L_SHOULDER,
    NOSE,
    R_SHOULDER,
    HandDetector,
    HandObservation,
    observation_from_keypoints,
)

#: Shoulder width (pixels) every crop is resampled to before it is measured (enough pixels
#: for a fruit in a hand, about 25 px across, to keep its colour and shape), and the most it
#: is enlarged or shrunk for that (beyond, the interpolation invents or loses the detail).
CANONICAL_SCALE = 120.0
MAX_RESAMPLE = 4.0
#: A crop already within this factor of the canonical scale is measured as it is: the
#: shoulder width itself is only this exact (pose jitter), and resampling blurs.
RESAMPLE_TOLERANCE = 1.2

#: Shoulders narrower than this share of the body scale (which the head's height also
#: bounds, see :func:`~carma.perception.hands.observation_from_keypoints`) are a person
#: seen from the side: the shoulder line's normal then says nothing about "down".
FRONTAL_SHOULDERS = 0.6

#: Consecutive rows (columns) differing by less than this (mean absolute, grey levels) are
#: copies: padding, not scene (a real surface has sensor noise).
PADDING_DIFF = 1.0


#: A person leaning or reaching tilts the shoulder line by up to this much (degrees) while
#: the table stays below: a person's median roll within it is taken as none.
ROLL_NOISE = 10.0
#: A camera's roll is the same in every crop, a person's lean varies within ROLL_NOISE: when
#: the person's rolls scatter about their median by more than this (median absolute
#: deviation, degrees), they are the pose's errors (a body it only partly sees), not a roll.
ROLL_SPREAD = 5.0
#: Fewest crops of a person whose rolls must agree before one is taken as the camera's.
ROLL_QUORUM = 5

#: How far below the shoulder line (shoulder widths, along the person's "down") the table
#: top begins in a view from the front at a standing person's height: scene_009's recorded
#: crops give a median of 1.10 (p10-p90 1.05-1.20), its 128 px prompt tiles 0.95-1.0 (the
#: pose's scale error at that size); this is between. A camera higher up, looking down on the table, sees it
#: begin closer below the shoulders (foreshortened); every depth the hand rules measure
#: (lifted, at table height, in front of the body) is taken relative to this.
TABLE_LINE = 1.0
#: A person's median table line within this factor of :data:`TABLE_LINE` is the nominal
#: view: the line moves by 10-20 % with the pose's scale error alone (a person far away,
#: 128 px tiles, a turned crop), no camera change.
VIEW_NOISE = 1.3
#: ... and a view once taken beyond it returns to the nominal one only within this factor:
#: the camera does not move within a recording, while a person's median line drifts with
#: the pose's error around its true value; a median near the bound would flip the view
#: from prompt to prompt, and with it every depth by the whole correction (a resting place
#: learnt in one view compared with a hand measured in the other). Jacket + seen from
#: above: medians of 0.75-0.80 flipped the view between 0.75 and 1 four times.
VIEW_RETURN = 1.1
#: The foreshortening taken is kept within these bounds: a camera sees a table top from
#: above or level with it, never from below, so a line deeper than the nominal one is the
#: pose's scale error (a person seen small has their shoulders measured narrower, every
#: depth in shoulder widths longer: "2x farther" gives 1.30), not the view; and a table
#: seen from straight above is not a scene the rules know.
VIEW_LIMITS = (0.5, 1.0)
#: Fewest crops of a person with a table line before their view is learnt: more than one
#: prompt's four, since a person leaning in to reach the table brings the shoulders closer
#: to it in their first crops (scene_009's first crops: 0.75-0.8), and a view decided on
#: those stretched a hand's jitter by the bowl into a carry (seen from above, the pose
#: detector's triggers: 0.600 with six crops, 0.000 with three).
VIEW_QUORUM = 6
#: The lit table's lightness: this percentile of the lightness of the crop's lower half (the
#: table side once the crop is upright; the top few percent are highlights).
TABLE_PERCENTILE = 95
#: Table top pixels: at least this share of the lit table's lightness, of chroma (Lab) at
#: most TABLE_CHROMA: white to light grey.
TABLE_LIT_SHARE = 0.75
TABLE_CHROMA = 15.0
#: The line is searched within this many shoulder widths either side of the shoulders'
#: mid-point, in steps of LINE_STEP, as the first depth from which at least
#: TABLE_ROW_SHARE of every step's pixels, over LINE_RUN, are table top (the arms, the
#: objects and their shadows cover the rest).
LINE_BAND = 1.5
LINE_STEP = 0.05
LINE_RUN = 0.2
TABLE_ROW_SHARE = 0.5
#: Deepest line looked for (shoulder widths).
LINE_MAX = 3.0
#: Fewest pixels in a step for its share to count.
LINE_MIN_PIXELS = 20


def down_normal(obs: HandObservation) -> np.ndarray | None:
    """The person's "down" in the crop: the normal of the shoulder line pointing away from
    the face (pixels, not normalised); ``None`` without a visible nose, or for a person seen
    from the side (:data:`FRONTAL_SHOULDERS`)."""
    kp = obs.keypoints
    if kp is None:
        return None
    ls, rs, nose = kp[L_SHOULDER, :2], kp[R_SHOULDER, :2], kp[NOSE, :2]
    if kp[NOSE, 2] < HAND_VISIBILITY or float(np.hypot(*(rs - ls))) < FRONTAL_SHOULDERS * obs.scale:
        return None
    mid = (ls + rs) / 2.0
    normal = np.array([-(rs - ls)[1], (rs - ls)[0]])
    if float(np.dot(normal, nose - mid)) > 0:
        normal = -normal
    return normal


def person_roll(obs: HandObservation) -> float | None:
    """How far (radians) the person's "down" (:func:`down_normal`) is turned from the crop's
    +y, clockwise on screen positive (a crop turned 30 degrees counter-clockwise gives
    about -30 degrees); ``None`` when it is unknown."""
    normal = down_normal(obs)
    if normal is None:
        return None
    return float(np.arctan2(-normal[0], normal[1]))


def upright_view(crop: np.ndarray, obs: HandObservation) -> tuple[np.ndarray, HandObservation]:
    """``crop`` turned by the multiple of 90 degrees that puts the person's body below the
    shoulders, with its pose turned alike.

    The camera's roll is learnt from the person, not assumed: "down" is the normal of the
    shoulder line pointing away from the face (the torso's direction; a person at a table
    has the table on that side). A camera turned on its side, or a crop in which the table
    fills one side, is measured as if upright. Within 45 degrees of upright the crop is
    left as it is (a person leaning or reaching tilts the shoulders, the table stays
    below); without a visible nose, or seen from the side (:data:`FRONTAL_SHOULDERS`), the
    direction is unknown and nothing is turned.
    """
    kp = obs.keypoints
    assert kp is not None
    normal = down_normal(obs)
    if normal is None:
        return crop, obs
    # np.rot90 (counter-clockwise) maps a vector (dx, dy) to (dy, -dx): pick the number of
    # quarter turns after which "down" points most nearly along +y.
    best, vec = 0, normal.copy()
    best_y = vec[1]
    for k in (1, 2, 3):
        vec = np.array([vec[1], -vec[0]])
        if vec[1] > best_y + 1e-9:
            best, best_y = k, vec[1]
    if best == 0:
        return crop, obs
    pts = np.array(kp, dtype=np.float64, copy=True)
    h, w = crop.shape[:2]
    for _ in range(best):
        # A pixel (x, y) of an image w wide goes to (y, w - 1 - x); width and height swap.
        pts[:, 0], pts[:, 1] = pts[:, 1].copy(), (w - 1) - pts[:, 0]
        h, w = w, h
    turned = np.ascontiguousarray(np.rot90(crop, best))
    return turned, observation_from_keypoints(pts, (turned.shape[1], turned.shape[0]))


def canonical_view(crop: np.ndarray, hands: HandDetector) -> tuple[np.ndarray, HandObservation, float]:
    """The crop turned upright and resampled so that the person's shoulders are
    :data:`CANONICAL_SCALE` pixels wide, with its pose and the resampling factor: every pixel
    count then means the same whatever the camera's resolution or distance."""
    import cv2

    obs = hands.detect(crop)
    if not obs.found or obs.keypoints is None:
        return crop, obs, 1.0
    crop, obs = upright_view(crop, obs)
    assert obs.keypoints is not None  # upright_view keeps the pose
    f = float(np.clip(CANONICAL_SCALE / obs.scale, 1.0 / MAX_RESAMPLE, MAX_RESAMPLE))
    if abs(np.log(f)) < np.log(RESAMPLE_TOLERANCE):
        return crop, obs, 1.0
    h, w = crop.shape[:2]
    size = (max(8, round(w * f)), max(8, round(h * f)))
    resized = cv2.resize(crop, size, interpolation=cv2.INTER_CUBIC if f > 1 else cv2.INTER_AREA)
    kp = np.array(obs.keypoints, dtype=np.float64, copy=True)
    kp[:, 0] *= size[0] / w
    kp[:, 1] *= size[1] / h
    return resized, observation_from_keypoints(kp, size), f


def _scene_span(same: np.ndarray) -> tuple[int, int]:
    """First and last index of the scene along one axis, given ``same[i]`` (line ``i + 1``
    copies line ``i``); runs of more than two copied lines at either end are padding (one or
    two are a crop's resampled last line)."""
    n = len(same) + 1
    first = 0
    while first < n - 1 and same[first]:
        first += 1
    last = n - 1
    while last > first and same[last - 1]:
        last -= 1
    return (first if first > 2 else 0), (last if last < n - 3 else n - 1)


def _step_sums(image: np.ndarray, axis: int) -> np.ndarray:
    """Per row (``axis`` 0) or column (1) but the last: the sum of the absolute differences
    to the next one, over all its pixels and channels."""
    import cv2

    n = image.shape[axis] - 1
    if n < 1 or image.size == 0:
        return np.zeros(max(n, 0), np.int64)
    steps = cv2.absdiff(image[1:], image[:-1]) if axis == 0 else cv2.absdiff(image[:, 1:], image[:, :-1])
    if axis == 1:
        steps = np.moveaxis(steps, 1, 0)
    return steps.reshape(n, -1).sum(axis=1, dtype=np.int64)


def content_mask(image: np.ndarray) -> np.ndarray:
    """HxW bool: false on the rows and columns at the border that are padding (each a copy of
    its inner neighbour, as edge replication or a flat fill gives), true elsewhere."""
    h, w = image.shape[:2]
    # Mean absolute step to the next row (column) below PADDING_DIFF, as exact integer sums.
    top, bottom = _scene_span(_step_sums(image, 0) < PADDING_DIFF * (image.size // max(h, 1)))
    left, right = _scene_span(_step_sums(image, 1) < PADDING_DIFF * (image.size // max(w, 1)))
    mask = np.zeros((h, w), bool)
    mask[top : bottom + 1, left : right + 1] = True
    return mask


def lit_table(lab: np.ndarray, content: np.ndarray | None) -> float:
    """The lit table top's lightness (Lab L, :data:`TABLE_PERCENTILE` of the crop's lower
    half, its scene pixels where it has any); 255 for an empty crop."""
    h = lab.shape[0]
    lower = lab[h // 2 :, :, 0]
    if content is not None and content[h // 2 :].any():
        lower = lower[content[h // 2 :]]
    return float(np.percentile(lower, TABLE_PERCENTILE)) if lower.size else 255.0


def table_line(lab: np.ndarray, content: np.ndarray | None, obs: HandObservation, roll: float) -> float | None:
    """How far below the shoulder line (shoulder widths along the person's "down") the
    table top begins in this crop (see :data:`LINE_BAND`); ``None`` without a pose or with
    no table found (a crop of the person alone)."""
    if not obs.found or obs.shoulders is None or obs.keypoints is None:
        return None
    h, w = lab.shape[:2]
    inside = content if content is not None else np.ones((h, w), bool)
    lightness = lab[..., 0].astype(np.float32)
    lit = lit_table(lab, content)
    chroma = np.hypot(lab[..., 1].astype(np.float32) - 128.0, lab[..., 2].astype(np.float32) - 128.0)
    table = (lightness >= TABLE_LIT_SHARE * lit) & (chroma <= TABLE_CHROMA) & inside
    yy, xx = np.mgrid[0:h, 0:w]
    sx, sy = obs.shoulders
    dx, dy = (xx - sx) / obs.scale, (yy - sy) / obs.scale
    c, si = float(np.cos(roll)), float(np.sin(roll))
    across, depth = c * dx + si * dy, -si * dx + c * dy  # body_frame, on the whole grid
    band = (np.abs(across) <= LINE_BAND) & inside
    steps = np.floor(depth[band] / LINE_STEP).astype(np.int64)
    keep = (steps >= 0) & (steps < int(LINE_MAX / LINE_STEP))
    steps, on_table = steps[keep], table[band][keep]
    n = int(LINE_MAX / LINE_STEP)
    pixels = np.bincount(steps, minlength=n)
    tabled = np.bincount(steps, weights=on_table.astype(np.float64), minlength=n)
    share = np.where(pixels >= LINE_MIN_PIXELS, tabled / np.maximum(pixels, 1), 0.0)
    run = max(1, round(LINE_RUN / LINE_STEP))
    full = share >= TABLE_ROW_SHARE
    for i in range(n - run + 1):
        if full[i : i + run].all():
            return float(i * LINE_STEP)
    return None


def foreshortening(lines: list[float], taken: float = 1.0) -> float:
    """A person's view from their crops' table lines: their median over :data:`TABLE_LINE`
    (depths in the image are this factor of the nominal view's), 1 before
    :data:`VIEW_QUORUM` lines or within :data:`VIEW_NOISE`; once a view other than the
    nominal one is ``taken``, it is left only within :data:`VIEW_RETURN`."""
    if len(lines) < VIEW_QUORUM:
        return 1.0
    factor = float(np.median(lines)) / TABLE_LINE
    if abs(np.log(factor)) <= np.log(VIEW_NOISE if taken == 1.0 else VIEW_RETURN):
        return 1.0
    return float(np.clip(factor, *VIEW_LIMITS))


__all__ = [
    "CANONICAL_SCALE",
    "ROLL_NOISE",
    "ROLL_QUORUM",
    "ROLL_SPREAD",
    "TABLE_LINE",
    "VIEW_NOISE",
    "VIEW_RETURN",
    "canonical_view",
    "content_mask",
    "down_normal",
    "foreshortening",
    "lit_table",
    "person_roll",
    "table_line",
    "upright_view",
]
