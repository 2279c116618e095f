"""What each of the person's hands holds in one crop (:func:`hand_contents`).

Per hand the pose finds (visibility at least
:data:`~carma.perception.crops_types.HAND_VISIBILITY`), two cues, in this order:

1. **colour**: per coloured object, the share of its expected area (its silhouette at the
   scene's scale, :class:`~carma.perception.crops_scale.SceneScale`) found in a disc at the
   grasp point in its colour; pixels more typical of the person's skin (sampled from the
   face, :func:`skin_histogram`) or of their clothes (learnt from their chest,
   :class:`~carma.perception.crops_clothes.ClothingModel`) than of the object are left
   out, and an object seen lying clearly elsewhere gets no share;
2. **appearance**: of the objects whose colour share is large enough, the whole appearance
   (shape and colour, matched in a window at the hand; an elongated object held turned is
   matched turned back) decides which one the hand holds: one hand holds one thing.

Assumed: objects differ in colour or shape from each other and from skin; achromatic
objects (black, white, grey) have no hue to look for and are never found in a hand. When
the scene's scale is not yet known, the share is taken against the grasp disc's area.
"""

from __future__ import annotations

import numpy as np

from carma.perception.crops_scale import SceneScale, probe_scales
from carma.perception.crops_shape import COLOUR_PROBABILITY, upright_window
from carma.perception.crops_types import (
    ELSEWHERE_DISTANCE,
    ELSEWHERE_SCORE,
    HAND_RADIUS,
    HAND_VISIBILITY,
    IN_HAND_SHARE,
    LOCAL_SCORE,
    HandContent,
    grasp_point,
)
from carma.perception.hands import NOSE, HandObservation
from carma.perception.localize import H_BINS, MIN_SATURATION, S_BINS, ObjectLocalizer, ObjectLocation
from carma.types import ROBOT_HAND

#: The disc in which an object's position is measured, in grasp-disc radii: twice as large,
#: so that an object only partly inside the grasp disc does not seem to move with the hand.
CENTROID_RADIUS = 2.0

#: An object with fewer in-hand pixels than this share of the most present one is not held.
DOMINANT_SHARE = 0.5

#: Half-size (shoulder widths) of the window around a hand in which a candidate object's
#: whole appearance is matched (a fruit and the fingers around it).
LOCAL_WINDOW = 0.5

#: ... and how far (shoulder widths) from the grasp point that match may be.
LOCAL_OFFSET = 0.35

#: Without a known scale, an object's colour pixels are counted against this share of the
#: grasp disc's area (a fruit fills about a quarter of it).
UNCALIBRATED_FILL = 0.25

#: Radius (shoulder widths) of the disc at the nose where the person's skin colour is sampled
#: (the face between the eyes and the mouth).
SKIN_SAMPLE_RADIUS = 0.18
#: Fewest coloured face pixels that make a skin colour.
SKIN_MIN_PIXELS = 10


def skin_histogram(bins: np.ndarray, hsv: np.ndarray, obs: HandObservation) -> np.ndarray | None:
    """This person's skin colour (normalised hue/sat histogram) sampled from the face."""
    import cv2

    if not obs.found or obs.keypoints is None:
        return None
    nx, ny = obs.keypoints[NOSE, :2]
    face = np.zeros(hsv.shape[:2], np.uint8)
    cv2.circle(face, (int(nx), int(ny)), max(2, int(SKIN_SAMPLE_RADIUS * obs.scale)), (1,), -1)
    sel = (face > 0) & (hsv[..., 1] >= MIN_SATURATION)
    if sel.sum() < SKIN_MIN_PIXELS:
        return None
    counts = np.bincount(bins[sel], minlength=H_BINS * S_BINS).astype(np.float64)
    return counts / counts.sum()


def _appearance(
    localizer: ObjectLocalizer,
    scale: SceneScale,
    crop: np.ndarray,
    hsv: np.ndarray,
    g: tuple[float, float],
    sw: float,
    candidates: list[str],
) -> dict[str, float]:
    """Per candidate object, its appearance match score right at the grasp point ``g`` (0 when
    the best match is a neighbour lying beside the hand)."""
    h, w = crop.shape[:2]
    matches: dict[str, float] = {}
    rr = int(LOCAL_WINDOW * sw)
    wx0, wx1 = max(0, int(g[0]) - rr), min(w, int(g[0]) + rr + 1)
    wy0, wy1 = max(0, int(g[1]) - rr), min(h, int(g[1]) + rr + 1)
    window = crop[wy0:wy1, wx0:wx1]
    for o in candidates:
        known = scale.object_scale(o)
        if window.shape[0] < 8 or window.shape[1] < 8 or known is None:
            continue
        found = localizer.locate(window, object_ids=[o], scales=probe_scales(known)).get(o)
        if found is not None:
            # The match must be at the hand, not a neighbour lying next to it.
            off = np.hypot(found.centre[0] + wx0 - g[0], found.centre[1] + wy0 - g[1]) / sw
            matches[o] = found.score if off <= LOCAL_OFFSET else 0.0
        turned = upright_window(localizer, window, hsv[wy0:wy1, wx0:wx1], o)
        if turned is not None:
            # An elongated object held turned (a cup being poured) is matched turned back
            # to its reference pose; the window's centre stays put.
            again = localizer.locate(turned, object_ids=[o], scales=probe_scales(known)).get(o)
            if again is not None:
                cx, cy = (turned.shape[1] - 1) / 2.0, (turned.shape[0] - 1) / 2.0
                off = np.hypot(again.centre[0] - cx, again.centre[1] - cy) / sw
                gx, gy = g[0] - wx0 - (window.shape[1] - 1) / 2.0, g[1] - wy0 - (window.shape[0] - 1) / 2.0
                off = max(0.0, off - np.hypot(gx, gy) / sw)
                if off <= LOCAL_OFFSET:
                    matches[o] = max(matches.get(o, 0.0), again.score)
    return matches


def hand_contents(
    localizer: ObjectLocalizer,
    scale: SceneScale,
    crop: np.ndarray,
    hsv: np.ndarray,
    content: np.ndarray,
    obs: HandObservation,
    locations: dict[str, ObjectLocation],
    clothes: np.ndarray | None = None,
    bins: np.ndarray | None = None,
) -> list[HandContent]:
    """What each visible hand holds (see the module docstring); ``clothes`` is the person's
    clothing colours (:meth:`~carma.perception.crops_clothes.ClothingModel.colours`),
    ``bins`` the crop's hue/saturation bins when already computed."""
    h, w = crop.shape[:2]
    if bins is None:
        bins = localizer.bins(hsv)
    skin_hist = skin_histogram(bins, hsv, obs)
    contents: list[HandContent] = []
    yy, xx = np.mgrid[0:h, 0:w]
    for hand in obs.hands:
        if hand.visibility < HAND_VISIBILITY:
            continue
        g = grasp_point(hand)
        r = HAND_RADIUS * obs.scale
        r2 = CENTROID_RADIUS * r
        x0, x1 = max(0, int(g[0] - r2)), min(w, int(g[0] + r2) + 1)
        y0, y1 = max(0, int(g[1] - r2)), min(h, int(g[1] + r2) + 1)
        if x1 <= x0 or y1 <= y0:
            continue
        d2 = (xx[y0:y1, x0:x1] - g[0]) ** 2 + (yy[y0:y1, x0:x1] - g[1]) ** 2
        disc, wide = d2 <= r * r, d2 <= r2 * r2
        disc_area = float(np.pi * r * r)
        shares: dict[str, float] = {}
        counts: dict[str, float] = {}
        centroids: dict[str, tuple[float, float]] = {}
        sub = hsv[y0:y1, x0:x1]
        sub_bins = bins[y0:y1, x0:x1]
        for t in localizer.templates:
            if t.object_id == ROBOT_HAND or not t.chromatic:
                continue  # hue says nothing about black, white or grey things
            colour = localizer.backproject(sub, t.object_id) > COLOUR_PROBABILITY
            if skin_hist is not None:
                # Skin has the hue of apples and oranges: drop pixels whose colour is
                # more typical of this person's face than of the object.
                obj_hist = localizer.histogram(t.object_id).reshape(-1)
                colour &= obj_hist[sub_bins] >= skin_hist[sub_bins]
            if clothes is not None:
                # The clothes fill the disc behind a hand held in front of the body: drop
                # pixels whose colour is more typical of this person's clothes than of
                # the object.
                colour &= localizer.histogram(t.object_id).reshape(-1)[sub_bins] >= clothes[sub_bins]
            colour &= content[y0:y1, x0:x1]
            count = float((colour & disc).sum())
            expected = scale.expected_area(t.object_id, obs, localizer)
            share = min(1.0, count / expected) if expected else count / (UNCALIBRATED_FILL * disc_area)
            loc = locations.get(t.object_id)
            if (
                loc is not None
                and loc.score >= ELSEWHERE_SCORE
                and np.hypot(loc.centre[0] - g[0], loc.centre[1] - g[1]) > ELSEWHERE_DISTANCE * obs.scale
            ):
                share = 0.0  # the object is seen resting elsewhere
            shares[t.object_id] = share
            counts[t.object_id] = count
            around = colour & wide
            if around.any():
                ys, xs = np.nonzero(around)
                centroids[t.object_id] = (float(xs.mean() + x0), float(ys.mean() + y0))
        # Colour alone mistakes skin for a dark red apple, and a shadowed orange has some
        # of its colour too: the whole appearance (shape, colour, and no such colour
        # around it) right at the hand decides, and one hand holds one thing.
        matches: dict[str, float] = {}
        colour_shares = dict(shares)
        candidates = [o for o, v in shares.items() if v >= IN_HAND_SHARE]
        if candidates:
            matches = _appearance(localizer, scale, crop, hsv, g, obs.scale, candidates)
            if matches:
                best = max(matches, key=lambda o: matches[o])
                for o in candidates:
                    if o != best or matches[best] < LOCAL_SCORE:
                        shares[o] = 0.0
            else:
                most = max(counts[o] for o in candidates)
                for o in candidates:
                    if counts[o] < DOMINANT_SHARE * most:
                        shares[o] = 0.0
        contents.append(HandContent(hand.side, g, shares, hand.visibility, centroids, matches, colour_shares))
    return contents


__all__ = ["hand_contents", "skin_histogram"]
