"""What a person wears: the colours of their chest, learnt over their crops.

A jacket or shirt fills the person crop behind the hands; where its colour is close to an
object's (a brown jacket and a dark red apple, a black jacket's dark, noisy pixels after a
128 px tile's compression), colour alone reads the clothes as that object in every hand
held in front of the body. :class:`ClothingModel` learns, per person, the hue/saturation
histogram of the chest (:func:`chest_mask`: between the shoulders, from below the collar
to above the table, the hands and what they hold left out) in every crop of that person
measured so far. :meth:`ClothingModel.histogram` gives, per bin, the median over those
crops of its share of all chest pixels, so what passes one crop's chest counts for nothing.
:meth:`ClothingModel.colours` is that as a distribution over the hued pixels, comparable
with an object's colour histogram: :mod:`carma.perception.crops_hands` drops, from a
hand's colour evidence, the pixels whose colour is more typical of this person's clothes
than of the object. Compared as shares of the whole chest, a jacket open over a black shirt
(a quarter of the chest in a dark red apple's colour) never outweighed the apple in any bin,
and the jacket was read as the apple held; a garment with almost no hue (a black shirt) is
weighed as if :data:`MIN_HUED_SHARE` of its chest had one, so its few hued pixels
(compression noise) are not blown up into a colour.

Assumed: the person faces the camera with the chest in view below the shoulders (the
pose's shoulder line, the face in view above it); nothing rests on the table above
:data:`~carma.perception.crops_types.REST_BELOW_SHOULDERS`. When the pose is not found, the
face is not in the crop above the shoulders (a crop cut at the neck: the pose then guesses
a body it only partly sees), or the chest shows fewer than :data:`MIN_CHEST_PIXELS`, the
crop teaches nothing; before any crop has, nothing is dropped (the hands are judged as
without the model). An object of exactly the clothes' colour loses the pixels it shares
with them: its evidence comes from its other colours and its shape.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from carma.perception.crops_types import REST_BELOW_SHOULDERS
from carma.perception.hands import HandObservation
from carma.perception.localize import H_BINS, MIN_SATURATION, MIN_VALUE, S_BINS

#: The chest starts this far (shoulder widths) below the shoulder line: below the collar,
#: the chin and the hair that falls onto the shoulders.
CHEST_TOP = 0.1
#: ... and ends where a table may begin: objects rest at least REST_BELOW_SHOULDERS below
#: the shoulders, so nothing lying on the table is taken for clothes.
CHEST_BOTTOM = REST_BELOW_SHOULDERS
#: The chest is this far (shoulder widths) inside the shoulder points on either side: the
#: upper arms and the room beside them stay out.
CHEST_INSET = 0.1
#: A disc of this radius (shoulder widths) about each of the hand's pose points (wrist,
#: knuckles, thumb) is no clothing: the hand and a fruit in it (about 0.2 across) beside
#: the fingers.
HAND_CLEARANCE = 0.35
#: Fewest chest pixels in a crop for it to say what the person wears.
MIN_CHEST_PIXELS = 30
#: Clothes with a hue on less than this share of the chest count as colourless: their hued
#: pixels (a black shirt's compression noise) weigh as that share's, not as a whole garment.
MIN_HUED_SHARE = 0.05


def chest_mask(obs: HandObservation, shape: tuple[int, int], content: np.ndarray | None = None) -> np.ndarray | None:
    """The person's chest in a crop of ``shape`` (HxW bool), hands left out (see the module
    docstring); ``None`` without a pose."""
    import cv2

    from carma.perception.hands import (
        L_INDEX,
        L_PINKY,
        L_SHOULDER,
        L_THUMB,
        L_WRIST,
        NOSE,
        R_INDEX,
        R_PINKY,
        R_SHOULDER,
        R_THUMB,
        R_WRIST,
    )

    kp = obs.keypoints
    if not obs.found or kp is None:
        return None
    sw = obs.scale
    h, w = shape
    (lx, ly), (rx, ry) = kp[L_SHOULDER, :2], kp[R_SHOULDER, :2]
    nx, ny = kp[NOSE, :2]
    if not (0 <= nx < w and 0 <= ny < min(ly, ry)):
        # No face in view above the shoulders: the pose guesses a body it only partly
        # sees (a crop cut at the neck), and its "chest" may be anything.
        return None
    x0, x1 = sorted((float(lx), float(rx)))
    x0, x1 = x0 + CHEST_INSET * sw, x1 - CHEST_INSET * sw
    top = (ly + ry) / 2.0
    y0, y1 = top + CHEST_TOP * sw, top + CHEST_BOTTOM * sw
    c0, c1 = max(0, int(np.ceil(x0))), min(w, int(x1) + 1)
    r0, r1 = max(0, int(np.ceil(y0))), min(h, int(y1) + 1)
    if c1 <= c0 or r1 <= r0:
        return None
    mask = np.zeros((h, w), np.uint8)
    mask[r0:r1, c0:c1] = 1
    for k in (L_WRIST, L_INDEX, L_PINKY, L_THUMB, R_WRIST, R_INDEX, R_PINKY, R_THUMB):
        cv2.circle(mask, (int(kp[k, 0]), int(kp[k, 1])), max(1, int(HAND_CLEARANCE * sw)), (0,), -1)
    chest = mask.astype(bool)
    if content is not None:
        chest &= content
    return chest


@dataclass
class ClothingModel:
    """One person's clothes: per crop of theirs, the share of its chest pixels in each
    hue/saturation bin (pixels without a hue in none)."""

    crops: list[np.ndarray] = field(default_factory=list)

    def learn(self, bins: np.ndarray, hsv: np.ndarray, chest: np.ndarray | None) -> None:
        """Add one crop's chest (``bins`` from :meth:`ObjectLocalizer.bins`)."""
        if chest is None or int(chest.sum()) < MIN_CHEST_PIXELS:
            return
        hued = chest & (hsv[..., 1] >= MIN_SATURATION) & (hsv[..., 2] >= MIN_VALUE)
        self.crops.append(np.bincount(bins[hued], minlength=H_BINS * S_BINS) / float(chest.sum()))

    def histogram(self) -> np.ndarray | None:
        """Per bin, the median over the person's crops of its share of the chest: what they
        wear shows in most crops, what one crop's chest happens to hold (a fruit carried
        past it, the table under a pose placed too low) does not. ``None`` before any crop
        taught anything."""
        if not self.crops:
            return None
        return np.median(np.stack(self.crops), axis=0)

    def colours(self) -> np.ndarray | None:
        """:meth:`histogram` over the chest's hued pixels only (at least
        :data:`MIN_HUED_SHARE` of it): the clothes' colour distribution, like an object's
        histogram, whatever share of the chest a black shirt under an open jacket takes."""
        hist = self.histogram()
        if hist is None:
            return None
        return hist / max(float(hist.sum()), MIN_HUED_SHARE)


__all__ = ["CHEST_BOTTOM", "CHEST_TOP", "HAND_CLEARANCE", "MIN_HUED_SHARE", "ClothingModel", "chest_mask"]
