"""What a placed object stands on: a larger known object, or the table.

:func:`support` reads the colours of a ring just below the object: each pixel goes to the
nearest of the supports' colours (their reference crops' median colour, lightness relative
to the table's, :func:`reference_colours`), the object's own, and the table lit or in
shadow. Shadowed neutral pixels (the placed object's and the hand's shadow, in which a pale
support and the table look alike) and the person's forearms count for neither.

Assumed: the table top is the brightest surface in the lower half of the crop and is
neutral (grey to white) after the white balance; a support is larger than what it carries
(:func:`larger`). When too few ring pixels tell anything (all shadow and hand), no support
is named (``""``, the table).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from carma.perception.crops_scale import SceneScale
from carma.perception.crops_types import CropMeasurement
from carma.perception.crops_view import lit_table
from carma.perception.hands import L_ELBOW, L_INDEX, L_WRIST, R_ELBOW, R_INDEX, R_WRIST
from carma.perception.localize import ObjectLocalizer

#: Share of the ring's telling pixels (a support's colour or the lit table, see
#: :data:`TABLE_SHADOW`) around a placed object that must have a support's colour.
SUPPORT_SHARE = 0.30

#: ... and the telling pixels must be at least this share of the ring's pixels that are not
#: the object itself (else the ring, all shadow and hand, tells nothing: no support).
SUPPORT_EVIDENCE = 0.2

#: A support must be at least this much larger (silhouette area) than the placed object.
SUPPORT_AREA_RATIO = 2.0

#: Width (shoulder widths) of a forearm, left out of the ring that tells a support.
ARM_WIDTH = 0.22
#: Ring around a placed object whose colours tell its support (in object radii): beyond the
#: object's own rim, within what a plate or bowl around it covers.
RING_INNER = 1.5
RING_OUTER = 3.0

#: Lightness of the table relative to its brightest part: lit, and in soft/deep shadow.
TABLE_LIGHTNESS = (100.0, 80.0, 60.0, 45.0)
#: At or below this relative lightness a neutral pixel is in a shadow (of the placed object,
#: of the hand placing it). A shadow darkens what it falls on and shrinks its chroma with
#: its lightness, so a pale, faintly tinted support in shadow (a grey-blue plate) looks
#: like the table in shadow: such pixels are evidence for neither.
TABLE_SHADOW = 60.0

#: Rows of a reference crop, at its top and bottom, that show the table it was cut from,
#: and the percentile of their lightness taken as that table's lit level.
REF_BORDER_ROWS = 3
REF_TABLE_PERCENTILE = 90

#: Fewest ring pixels (and fewest telling ones) that say anything about a support.
MIN_RING_PIXELS = 10

#: Weights of lightness and the two chroma axes when a ring pixel is given to the nearest
#: colour: lighting changes lightness, hardly chroma.
LAB_WEIGHTS = (0.25, 1.0, 1.0)


def reference_colours(localizer: ObjectLocalizer) -> dict[str, tuple[np.ndarray, float, float]]:
    """Per reference: its median colour (L relative to its table's, a, b), its silhouette
    area in pixels, and its table's lightness."""
    import cv2

    out: dict[str, tuple[np.ndarray, float, float]] = {}
    for t in localizer.templates:
        lab = cv2.cvtColor(t.image, cv2.COLOR_BGR2LAB).astype(np.float32)
        fg = lab[t.mask > 0]
        rows = REF_BORDER_ROWS
        border = np.concatenate([lab[:rows].reshape(-1, 3), lab[-rows:].reshape(-1, 3)])
        table_l = float(np.percentile(border[:, 0], REF_TABLE_PERCENTILE))
        # Mean colour with lightness relative to the table's (lighting-invariant).
        colour = np.array([np.median(fg[:, 0]) / max(table_l, 1.0), np.median(fg[:, 1]), np.median(fg[:, 2])])
        out[t.object_id] = (colour, float(t.mask.sum()), table_l)
    return out


def larger(colours: dict[str, tuple[np.ndarray, float, float]], scale: SceneScale, support: str, obj: str) -> bool:
    """Is ``support`` large enough to carry ``obj``?

    Reference crops cut from the camera's own frames keep the objects' relative sizes
    and are measured exactly (their silhouettes): they decide, and the scene's sizes
    (in shoulder widths, learnt on a grid of scales a factor 1.16 apart, so off by up
    to a step, a factor 1.35 in area) only veto a support they show no larger than the
    object. Crops all resized to one shape (prompt tiles, a user's photos) carry no
    relative size: then the scene's sizes decide alone, or, before the scene has shown
    both, anything may carry anything."""
    by_refs = colours[support][1] >= SUPPORT_AREA_RATIO * colours[obj][1]
    a, b = scale.calibration.get(support), scale.calibration.get(obj)
    if scale.refs_keep_size:
        return by_refs and (a is None or b is None or a[0] > b[0])
    if a is not None and b is not None:
        return a[0] >= SUPPORT_AREA_RATIO * b[0]
    return True


def arms(analysis: CropMeasurement) -> np.ndarray:
    """The person's forearms and hands (elbow to fingers, :data:`ARM_WIDTH` wide): a dark
    sleeve next to a held fruit is not a black bowl under it."""
    import cv2

    h, w = analysis.lab.shape[:2]
    mask = np.zeros((h, w), np.uint8)
    kp = analysis.hands.keypoints
    if kp is None:
        return mask.astype(bool)
    width = max(2, int(ARM_WIDTH * analysis.sw))
    for elbow, wrist, index in ((L_ELBOW, L_WRIST, L_INDEX), (R_ELBOW, R_WRIST, R_INDEX)):
        pts = [(int(kp[k, 0]), int(kp[k, 1])) for k in (elbow, wrist, index)]
        cv2.line(mask, pts[0], pts[1], (1,), width)
        cv2.line(mask, pts[1], pts[2], (1,), width)
    return mask.astype(bool)


def support(
    colours: dict[str, tuple[np.ndarray, float, float]],
    scale: SceneScale,
    analysis: CropMeasurement,
    centre: tuple[float, float],
    obj: str,
    object_ids: Sequence[str],
    radius: float,
) -> tuple[str, float, dict[str, float]]:
    """Which larger known object (or the table, ``""``) is under ``centre``.

    Looks at a ring just below the object: each pixel goes to the nearest of the
    supports' colours, the object's own, and the table lit or in shadow (lightness
    relative to the table's, so brightness changes do not matter; chroma weighs more
    than lightness). The object's own pixels, and shadowed neutral ones (at or below
    :data:`TABLE_SHADOW`: a pale support in the placed object's shadow looks just like
    the table in shadow), tell nothing; of the telling rest, the support with the
    largest share wins when the share is large enough (:data:`SUPPORT_SHARE`) and the
    telling pixels are enough of the ring (:data:`SUPPORT_EVIDENCE`).
    """
    if obj not in colours:
        return "", 0.0, {}
    supports = [o for o in object_ids if o != obj and o in colours and larger(colours, scale, o, obj)]
    if not supports:
        return "", 0.0, {}
    lab = analysis.lab
    h, w = lab.shape[:2]
    sw = analysis.sw
    # A ring just outside the object (radius ``radius``): what it stands on or in.
    r_in = max(RING_INNER * radius, 0.05 * sw)
    r_out = max(r_in + 2.0, RING_OUTER * radius)
    yy, xx = np.mgrid[0:h, 0:w]
    d2 = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2
    # Below the object along the person's "down" (their roll, see CropMeasurement.roll).
    below = -np.sin(analysis.roll) * (xx - centre[0]) + np.cos(analysis.roll) * (yy - centre[1]) >= 0
    ring = (d2 >= r_in**2) & (d2 <= r_out**2) & below & ~arms(analysis)
    if analysis.content is not None:
        ring &= analysis.content  # padding is no support
    total = int(ring.sum())
    if total < MIN_RING_PIXELS:
        return "", 0.0, {}
    table_l = lit_table(lab, analysis.content)
    pix = lab[ring].astype(np.float32)
    feats = np.stack([pix[:, 0] / max(table_l, 1.0) * 100.0, pix[:, 1], pix[:, 2]], axis=1)
    # The table, lit or in shadow (neutral grey at any lightness a shadow gives), and
    # every support's own colour; each ring pixel goes to the nearest.
    protos: list[tuple[str, np.ndarray]] = [("", np.array([v, 128.0, 128.0])) for v in TABLE_LIGHTNESS]
    for o in [*supports, obj]:
        c = colours[o][0]
        protos.append((o, np.array([c[0] * 100.0, c[1], c[2]])))
    weights = np.array(LAB_WEIGHTS, np.float32)
    dist = np.stack([(((feats - ref) ** 2) * weights).sum(axis=1) for _, ref in protos], axis=1)
    label = dist.argmin(axis=1)
    # Pixels of the object itself (its dark side, its rim) say nothing about the support,
    # nor do shadows on a pale surface (see TABLE_SHADOW).
    own = label == len(protos) - 1
    shadow = np.isin(label, [i for i, v in enumerate(TABLE_LIGHTNESS) if v <= TABLE_SHADOW])
    telling = max(1, int((~own & ~shadow).sum()))
    shares: dict[str, float] = {o: 0.0 for o in supports}
    for i, (name, _) in enumerate(protos[:-1]):
        if name:
            shares[name] += float((label == i).sum()) / telling
    best = max(supports, key=lambda o: shares[o])
    shares[""] = max(0.0, 1.0 - sum(shares.values()))
    if telling < max(MIN_RING_PIXELS, SUPPORT_EVIDENCE * int((~own).sum())):
        return "", 0.0, shares  # all shadow and hand: no evidence of a support
    if shares[best] >= SUPPORT_SHARE:
        return best, shares[best], shares
    return "", shares[""], shares


__all__ = ["SUPPORT_AREA_RATIO", "larger", "reference_colours", "support"]
