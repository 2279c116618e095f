"""Hands in a person crop: where each hand is, and how big the person is.

The local reasoner and the ``pose`` action detector reason about hand-object distances,
so they need, per crop, a point per hand and a length to measure distances in. Both come
from MediaPipe's bundled pose model (legacy ``mediapipe.solutions.pose``, loaded from
site-packages, no download): the hand point is the mean of wrist, index and pinky
knuckles (the palm, where a grasped object sits) and the scale is the shoulder width,
which does not change when the person reaches or when the crop is cut differently.

Every crop is processed on its own (``static_image_mode``), so the result depends only
on the pixels: deterministic, cacheable, and independent of the order of calls.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from carma.errors import PerceptionError
from carma.perception.imagecache import ImageCache
from carma.perception.pose import LANDMARK, PoseModel

logger = logging.getLogger(__name__)

#: The landmarks used here, by name from MediaPipe's table (:data:`carma.perception.pose.LANDMARK`).
NOSE, L_SHOULDER, R_SHOULDER = LANDMARK["nose"], LANDMARK["left_shoulder"], LANDMARK["right_shoulder"]
L_WRIST, R_WRIST = LANDMARK["left_wrist"], LANDMARK["right_wrist"]
L_PINKY, R_PINKY, L_INDEX, R_INDEX = (LANDMARK[n] for n in ("left_pinky", "right_pinky", "left_index", "right_index"))
L_THUMB, R_THUMB = LANDMARK["left_thumb"], LANDMARK["right_thumb"]
L_HIP, R_HIP = LANDMARK["left_hip"], LANDMARK["right_hip"]
L_ELBOW, R_ELBOW = LANDMARK["left_elbow"], LANDMARK["right_elbow"]

#: Below this pose visibility a hand is reported but flagged as unsure (hidden or out of view).
MIN_VISIBILITY = 0.3


@dataclass(frozen=True, slots=True)
class Hand:
    """One hand in crop pixels: ``palm`` (x, y), ``wrist``, ``tip`` (index knuckle) and how
    sure the pose model is that it sees it. ``side`` is the person's side (left/right)."""

    side: str
    palm: tuple[float, float]
    wrist: tuple[float, float]
    tip: tuple[float, float]
    visibility: float

    @property
    def visible(self) -> bool:
        return self.visibility >= MIN_VISIBILITY


@dataclass(frozen=True, slots=True)
class HandObservation:
    """The hands of the person in one crop plus the person's scale.

    ``scale`` is the shoulder width in pixels (distances are divided by it, so thresholds
    mean the same at any camera distance); ``shoulders`` is their mid-point, a reference
    point on the body. ``found`` is false when no pose was detected (then ``hands`` is empty
    and ``scale`` falls back to a fraction of the crop height).
    """

    image_size: tuple[int, int]  # (width, height)
    hands: tuple[Hand, ...] = ()
    scale: float = 1.0
    shoulders: tuple[float, float] | None = None
    found: bool = False
    keypoints: Any = field(default=None, repr=False, compare=False)  # (33, 3) x, y, visibility

    def hand(self, side: str) -> Hand | None:
        for h in self.hands:
            if h.side == side:
                return h
        return None


#: Crops smaller than this (pixels, longer side) without a pose are searched again, enlarged,
#: whole and in their middle part (this share of width and height).
SMALL_CROP = 600
MIDDLE_SHARE = 0.6

#: The shoulder width is at least this many times the nose's height above the shoulders.
NECK_TO_SHOULDERS = 2.0

#: Fallback person scale when no pose is found: shoulder width is about this part of a
#: CARMA person crop's height (upper body plus workspace), measured on scene_009.
FALLBACK_SCALE_OF_HEIGHT = 0.42


class HandDetector:
    """MediaPipe Pose (:class:`~carma.perception.pose.PoseModel`) on single crops, with a
    content-keyed cache (:class:`~carma.perception.imagecache.ImageCache`).

    The pipeline shows each crop in up to four prompts; the cache makes the second to fourth
    look free. Thread-safe.
    """

    def __init__(self, model_complexity: int = 1, min_detection_confidence: float = 0.3, cache_size: int = 64) -> None:
        self.model = PoseModel(model_complexity=model_complexity, min_detection_confidence=min_detection_confidence)
        self._cache: ImageCache[HandObservation] = ImageCache(cache_size)

    def detect(self, crop: np.ndarray) -> HandObservation:
        """Hands and scale in one BGR crop."""
        if not isinstance(crop, np.ndarray) or crop.ndim != 3 or crop.shape[2] != 3:
            raise PerceptionError(f"hand detection needs an HxWx3 image, got shape {getattr(crop, 'shape', None)}")
        return self._cache.get(crop, self._detect)

    def _detect(self, crop: np.ndarray) -> HandObservation:
        """The pose in ``crop``; a person too small for the pose model (a far camera, a low
        resolution) is looked for again in the crop enlarged twice, then in its middle part
        (trackers centre their crops on the person) enlarged, keypoints mapped back."""
        import cv2

        h, w = crop.shape[:2]
        kp = self._keypoints(crop)
        if kp is None and max(h, w) < SMALL_CROP:
            for share in (1.0, MIDDLE_SHARE):
                x0, y0 = round(w * (1 - share) / 2), round(h * (1 - share) / 2)
                part = cv2.resize(crop[y0 : h - y0, x0 : w - x0], None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
                kp = self._keypoints(part)
                if kp is not None:
                    kp[:, 0] = kp[:, 0] / 2.0 + x0
                    kp[:, 1] = kp[:, 1] / 2.0 + y0
                    break
        if kp is None:
            return HandObservation((w, h), scale=FALLBACK_SCALE_OF_HEIGHT * h)
        return observation_from_keypoints(kp, (w, h))

    def _keypoints(self, image: np.ndarray) -> np.ndarray | None:
        return self.model.landmarks(image)

    def close(self) -> None:
        self.model.close()


def pose_array(keypoints: Any) -> np.ndarray | None:
    """(33, 3) x, y, visibility from what a :class:`~carma.types.PersonView` may carry: such an
    array, or the person tracker's one-person ``KeyPoints``; ``None`` for anything else."""
    if isinstance(keypoints, np.ndarray):
        ok = keypoints.ndim == 2 and keypoints.shape[0] >= 25 and keypoints.shape[1] >= 3
        return keypoints if ok else None
    xy = getattr(keypoints, "xy", None)
    vis = getattr(keypoints, "visibility", None)
    if isinstance(xy, np.ndarray) and isinstance(vis, np.ndarray) and xy.ndim == 3 and len(xy) == 1:
        return np.concatenate([xy[0], vis[0][:, None]], axis=1).astype(np.float64)
    return None


def observation_from_keypoints(kp: np.ndarray, image_size: tuple[int, int]) -> HandObservation:
    """Build a :class:`HandObservation` from (33, 3) pose keypoints (x, y px, visibility).

    Public so that keypoints computed elsewhere (the full-frame pose of the tracker,
    mapped into the crop) give the same hands without running the model again.
    """
    kp = np.asarray(kp, dtype=np.float64)
    if kp.ndim != 2 or kp.shape[0] < 25 or kp.shape[1] < 3:
        raise PerceptionError(f"pose keypoints must be (33, 3), got {kp.shape}")
    w, h = image_size
    hands = []
    for side, wrist, index, pinky in (("left", L_WRIST, L_INDEX, L_PINKY), ("right", R_WRIST, R_INDEX, R_PINKY)):
        pts = kp[[wrist, index, pinky], :2]
        palm = pts.mean(axis=0)
        vis = float(kp[[wrist, index, pinky], 2].mean())
        hands.append(
            Hand(
                side,
                (float(palm[0]), float(palm[1])),
                (float(kp[wrist, 0]), float(kp[wrist, 1])),
                (float(kp[index, 0]), float(kp[index, 1])),
                vis,
            )
        )
    ls, rs = kp[L_SHOULDER, :2], kp[R_SHOULDER, :2]
    width = float(np.hypot(*(ls - rs)))
    mid = (ls + rs) / 2.0
    # A side view shortens the shoulders; the head does not shorten with it (shoulder width
    # is 2.5-4.4 times the nose's height above the shoulders' mid-point, scene_009). A floor
    # from the body, not from the crop, so a person far away in a large crop stays small.
    neck = float(np.hypot(*(kp[NOSE, :2] - mid))) if kp[NOSE, 2] >= MIN_VISIBILITY else 0.0
    scale = max(width, NECK_TO_SHOULDERS * neck, 1.0)
    return HandObservation((w, h), tuple(hands), scale, (float(mid[0]), float(mid[1])), True, keypoints=kp)
