"""Find known object instances in an RGB image by appearance, with no learned weights.

Each instance is known by one reference crop (the dataset's ``object_images/``, Memory's
crops). Two cues are combined per pixel and scale, because each fails where the other
works:

* **shape/context**: normalised cross-correlation (``TM_CCOEFF_NORMED``, masked to the
  object's silhouette) of the reference crop over the image, by spectra shared by every
  template on a pyramid level (:mod:`carma.perception.correlate`). Finds achromatic
  objects (a black bowl, a pale plate) and any object lying on the table as it was
  photographed; invariant to gain and offset of the brightness, so lighting changes
  matter little.
* **colour**: the share of the object's silhouette whose hue/saturation is typical of this
  object and of no other known one (histogram back-projection of a discriminative colour
  model, hue and saturation only, so brightness does not matter), minus the share of the
  ring around it that has the same colour (a red chair is not a red apple: it is bigger).
  Finds an object held in a hand in front of clothing, and survives a hand covering part
  of it.

Reference crops need not have the scene's resolution (scene_009's objects appear at about
0.45 of their reference size), so scales 0.25-1.5 are searched unless the caller narrows
them (the local reasoner does once it knows an object's scale). Each scale is matched on
a pyramid level where the template is about :data:`TEMPLATE_SIDE` pixels: a full search of
five objects in a 300 px crop takes about 0.2 s, a narrowed one a few tens of ms.
Achromatic objects (found by shape alone) are also matched by template halves, so a hand
over part of them does not hide them. Known limit: a pale plate half covered by a hand is
often missed (1/6 in the paste test), fruit are not (17/18).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from carma.errors import PerceptionError
from carma.perception.correlate import ImageSpectra, MaskedTemplate

logger = logging.getLogger(__name__)

#: Scale factors of the reference crop that are searched.
#: The reference crops may come from a different resolution than the person crops (in
#: scene_009 objects appear at about 0.45 of their reference size), hence a wide range.
DEFAULT_SCALES: tuple[float, ...] = tuple(round(0.25 * 1.16**k, 3) for k in range(13))  # 0.25 .. 1.48
#: A wider range for callers that narrow it themselves (the local reasoner's crop measurement
#: searches only sizes plausible for the person's scale): a camera twice as far, or half
#: the resolution, puts scene_009's objects at about 0.22 of their reference size.
WIDE_SCALES: tuple[float, ...] = tuple(round(0.1 * 1.16**k, 3) for k in range(19))  # 0.1 .. 1.45
#: The working resolution: images and templates are shrunk so that the longer side of a
#: reference crop is about this many pixels (detail finer than that carries no identity).
TEMPLATE_SIDE = 28
#: Ratio between pyramid levels.
LEVEL_RATIO = 1.19
#: Weight of the colour cue for chromatic objects (the rest is the grey-level NCC); for
#: achromatic ones (black, white, grey) hue is noise and the weight is small.
COLOUR_WEIGHT = 0.55
ACHROMATIC_COLOUR_WEIGHT = 0.1
#: A half-template match counts this much of a whole one (it is weaker evidence).
HALF_WEIGHT = 0.9
#: Padding (share of the image's shorter side) that lets objects cut by the border be found.
PAD_SHARE = 0.12
#: How much object colour in the ring around a window costs (same-coloured larger things).
RING_PENALTY = 0.7
H_BINS, S_BINS = 30, 16
#: A pixel is "chromatic" above this HSV saturation; below, its hue is noise.
MIN_SATURATION = 30
#: ... and above this value (brightness): in dark pixels saturation is noise too.
MIN_VALUE = 25


@dataclass(frozen=True, slots=True)
class ObjectLocation:
    """Where one instance is in an image.

    ``box`` is the window the reference crop matches (x0, y0, x1, y1, pixels of the image);
    ``object_box`` the object's own silhouette inside it; ``centre`` the silhouette's
    centre. ``score`` (about 0..1) combines ``ncc`` and ``colour``; below ~0.35 the object
    is probably not in view.
    """

    object_id: str
    box: tuple[float, float, float, float]
    object_box: tuple[float, float, float, float]
    centre: tuple[float, float]
    score: float
    ncc: float
    colour: float
    scale: float

    @property
    def size(self) -> float:
        """Geometric mean of the silhouette's width and height (pixels)."""
        x0, y0, x1, y1 = self.object_box
        return float(np.sqrt(max(x1 - x0, 1.0) * max(y1 - y0, 1.0)))


def iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two (x0, y0, x1, y1) boxes."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def foreground_mask(reference: np.ndarray) -> np.ndarray:
    """The object's silhouette in its reference crop (uint8 0/1).

    Reference crops show the object roughly centred on the table, with its shadow; the
    shadow is table colour, only darker, so colour thresholds keep it. GrabCut, seeded with
    the crop's inner part as "maybe object" and its border as background, separates object
    from table and shadow by colour models of both (OpenCV's RNG is seeded: deterministic).
    """
    import cv2

    h, w = reference.shape[:2]
    mask = np.zeros((h, w), np.uint8)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    rect = (int(w * 0.08), int(h * 0.08), max(1, int(w * 0.84)), max(1, int(h * 0.84)))
    cv2.setRNGSeed(0)
    try:
        cv2.grabCut(reference, mask, rect, bgd, fgd, 5, cv2.GC_INIT_WITH_RECT)
        out = ((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)).astype(np.uint8)
    except cv2.error:
        out = np.zeros((h, w), np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(out, connectivity=8)
    if n <= 1 or stats[1:, cv2.CC_STAT_AREA].max() < 0.02 * h * w:
        # Nothing separable: assume the object fills the inner ellipse of its crop.
        out = np.zeros((h, w), np.uint8)
        cv2.ellipse(out, (w // 2, h // 2), (max(1, int(w * 0.4)), max(1, int(h * 0.4))), 0, 0, 360, (1,), -1)
        return out
    out = (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    contours, _ = cv2.findContours(out, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, (1,), thickness=-1)
    return out


def _hue_is_noise(hsv: np.ndarray) -> np.ndarray:
    """Where a pixel's hue says nothing: low saturation or dark."""
    return (hsv[..., 1] < MIN_SATURATION) | (hsv[..., 2] < MIN_VALUE)


def _hs_hist(hsv: np.ndarray, mask: np.ndarray) -> np.ndarray:
    import cv2

    hist = cv2.calcHist([hsv], [0, 1], mask, [H_BINS, S_BINS], [0, 180, 0, 256]).astype(np.float64)
    total = hist.sum()
    return hist / total if total > 0 else hist


@dataclass(frozen=True)
class _Template:
    object_id: str
    image: np.ndarray  # BGR reference crop
    mask: np.ndarray  # silhouette 0/1
    chromatic: bool
    fg_box: tuple[int, int, int, int]


class ObjectLocalizer:
    """Locates a fixed set of known instances in images (build once per scene).

    ``scales`` are sizes relative to the reference crop. The image is searched on a small
    pyramid: for each scale the level is used at which the template is about
    :data:`TEMPLATE_SIDE` pixels, so every scale costs about the same.
    """

    def __init__(self, references: Iterable[tuple[str, np.ndarray]], scales: Sequence[float] = DEFAULT_SCALES) -> None:
        import cv2

        self.scales = tuple(sorted(scales))
        self._nearest: dict[float, float] = {}
        templates: list[_Template] = []
        hists: dict[str, np.ndarray] = {}
        bg_hist = np.zeros((H_BINS, S_BINS))
        for object_id, image in references:
            if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or min(image.shape[:2]) < 8:
                raise PerceptionError(
                    f"{object_id}: reference crop must be HxWx3 of 8 px or more, got {getattr(image, 'shape', None)}"
                )
            image = np.ascontiguousarray(image)
            mask = foreground_mask(image)
            hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
            chroma = ((hsv[..., 1] >= MIN_SATURATION) & (hsv[..., 2] >= MIN_VALUE)).astype(np.uint8)
            chromatic = bool(chroma[mask > 0].mean() > 0.5)
            hists[object_id] = _hs_hist(hsv, (mask & chroma) * 255)
            bg_hist += _hs_hist(hsv, ((1 - mask) & chroma) * 255)
            ys, xs = np.nonzero(mask)
            fg_box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
            templates.append(_Template(object_id, image, mask, chromatic, fg_box))
        if not templates:
            raise PerceptionError("object localisation needs at least one reference crop")
        self.templates = tuple(templates)
        self._hists = hists
        # Discriminative colour model: P(object | hue, sat) against the other objects and the
        # reference crops' surroundings, with a floor so that unseen colours stay unlikely.
        floor = 0.5 / (H_BINS * S_BINS)
        everything = sum(hists.values()) + bg_hist
        self._prob_tables: dict[str, np.ndarray] = {}
        for object_id, hist in hists.items():
            smoothed = cv2.GaussianBlur(hist.astype(np.float32), (5, 5), 1.2).astype(np.float64)
            prob = smoothed / (smoothed + (everything - hist) + floor)
            self._prob_tables[object_id] = np.clip(prob, 0, 1).astype(np.float32)
        # How much of each object shows its own colour in its reference (highlights, shadow
        # and a dark skin's unhued pixels do not): what a place it fills can show at most.
        self._own_colour: dict[str, float] = {}
        for t in templates:
            own = self.backproject(cv2.cvtColor(t.image, cv2.COLOR_BGR2HSV), t.object_id) > 0.5
            self._own_colour[t.object_id] = float(own[t.mask > 0].mean())
        # Pyramid levels (image scale factors) and, per (object, scale), the level and the
        # template/mask/ring at that level.
        self._levels: tuple[float, ...] = tuple(float(LEVEL_RATIO**-k) for k in range(12))
        self._scaled: dict[tuple[str, float], tuple[int, np.ndarray, np.ndarray]] = {}
        self._shape_masks: dict[tuple[str, float], MaskedTemplate] = {}
        for t in templates:
            side = max(t.image.shape[:2])
            for s in self.scales:
                want = min(1.0, TEMPLATE_SIDE / (s * side))
                level = int(np.argmin([abs(np.log(f / want)) for f in self._levels]))
                f = s * self._levels[level]
                tw, th = max(4, round(t.image.shape[1] * f)), max(4, round(t.image.shape[0] * f))
                gray = cv2.cvtColor(cv2.resize(t.image, (tw, th), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2GRAY)
                m = cv2.resize(t.mask.astype(np.float32), (tw, th), interpolation=cv2.INTER_AREA)
                m = (m > 0.5).astype(np.float32)
                k = max(3, (min(tw, th) // 3) | 1)
                ring = cv2.dilate(m, np.ones((k, k), np.uint8)) - m
                # The shape cue compares the silhouette plus a thin margin of surroundings (the
                # object's outline), not the reference's whole background, which differs
                # wherever the object is moved to.
                margin = max(3, (min(tw, th) // 6) | 1)
                shape_mask = cv2.dilate(m, np.ones((margin, margin), np.uint8))
                # The colour cue in one correlation: the silhouette's mean object colour minus
                # RING_PENALTY times the ring's (correlation is linear in the kernel).
                msum, rsum = float(m.sum()), float(ring.sum())
                kernel = m / max(msum, 1.0)
                if rsum > 0:
                    kernel = kernel - RING_PENALTY * ring / rsum
                self._scaled[(t.object_id, s)] = (level, gray, kernel.astype(np.float32))
                # Achromatic objects are found by shape alone; a hand over one half of them
                # ruins a whole-template correlation, so halves are tried as well.
                self._shape_masks[(t.object_id, s)] = (
                    MaskedTemplate.of(gray, shape_mask) if t.chromatic else MaskedTemplate.with_halves(gray, shape_mask)
                )

    @property
    def object_ids(self) -> tuple[str, ...]:
        return tuple(t.object_id for t in self.templates)

    def _nearest_scale(self, wanted: float) -> float:
        # Memoised: every localisation of a crop asks for the same few scales.
        near = self._nearest.get(wanted)
        if near is None:
            near = self._nearest[wanted] = min(self.scales, key=lambda c: abs(float(np.log(c / max(wanted, 1e-6)))))
        return near

    def colour_probability(self, image: np.ndarray, object_id: str) -> np.ndarray:
        """Per pixel, how typical its colour is of ``object_id`` (0..1, float32)."""
        import cv2

        if object_id not in self._prob_tables:
            raise PerceptionError(f"unknown object {object_id!r}; known: {', '.join(self.object_ids)}")
        return self.backproject(cv2.cvtColor(image, cv2.COLOR_BGR2HSV), object_id)

    def backproject(self, hsv: np.ndarray, object_id: str) -> np.ndarray:
        """Per pixel of an HSV image, how typical its colour is of ``object_id`` (0..1,
        float32; 0 where hue is noise: low saturation or dark)."""
        return self.backproject_bins(self.bins(hsv), _hue_is_noise(hsv), object_id)

    def backproject_bins(self, bins: np.ndarray, noise: np.ndarray, object_id: str) -> np.ndarray:
        """:meth:`backproject` from the pixels' :meth:`bins` and where their hue is noise,
        so an image's bins are computed once for every object."""
        prob = self._prob_tables[object_id].reshape(-1)[bins]
        prob[noise] = 0.0
        return prob

    def own_colour(self, object_id: str) -> float:
        """The share of the object's reference silhouette that :meth:`backproject` finds in
        its colour (above 0.5)."""
        return self._own_colour[object_id]

    def histogram(self, object_id: str) -> np.ndarray:
        """The object's normalised hue/saturation histogram (H_BINS x S_BINS)."""
        return self._hists[object_id]

    def bins(self, hsv: np.ndarray) -> np.ndarray:
        """Each pixel's flat hue/saturation bin index (for histogram look-ups)."""
        hb = np.minimum((hsv[..., 0].astype(np.int32) * H_BINS) // 180, H_BINS - 1)
        sb = np.minimum((hsv[..., 1].astype(np.int32) * S_BINS) // 256, S_BINS - 1)
        return hb * S_BINS + sb

    def prepare(self, image: np.ndarray, suppress: np.ndarray | None = None) -> PreparedImage:
        """``image`` (and its ``suppress`` mask, see :meth:`locate`) made ready for several
        :meth:`locate` calls: its padded pyramid levels and colour back-projections are
        computed once, on first use, and shared by every object and scale looked for in it."""
        return PreparedImage(self, image, suppress)

    def locate(
        self,
        image: np.ndarray | PreparedImage,
        object_ids: Iterable[str] | None = None,
        scales: Sequence[float] | None = None,
        suppress: np.ndarray | None = None,
    ) -> dict[str, ObjectLocation]:
        """The best location of every known object (or of ``object_ids``) in ``image``.

        Every object gets its best window, however poor; callers judge ``score``.
        ``scales`` narrows the search to a subset of the localiser's scales (the nearest
        ones are used), e.g. once the scene's object scale is known. ``suppress`` (HxW,
        non-zero = ignore) marks pixels that cannot be an object (a face: skin has the hue
        of apples and oranges); windows centred there are not considered. ``image`` may be
        a :class:`PreparedImage` of this localiser (then it carries its own ``suppress``):
        the same answer, without preparing the image again.

        The image is padded by edge replication so that an object cut by the crop's border
        (a plate at the edge of the table) is still found; its box may then extend beyond
        the image.
        """
        import cv2

        if isinstance(image, PreparedImage):
            if image.localizer is not self:
                raise PerceptionError("a prepared image is only for the localiser that prepared it")
            prepared = image
        else:
            prepared = PreparedImage(self, image, suppress)
        wanted = set(object_ids) if object_ids is not None else None
        use_scales = self.scales
        if scales is not None:
            use_scales = tuple(sorted({self._nearest_scale(s) for s in scales}))
        pad = prepared.pad
        out: dict[str, ObjectLocation] = {}
        for t in self.templates:
            if wanted is not None and t.object_id not in wanted:
                continue
            w_col = COLOUR_WEIGHT if t.chromatic else ACHROMATIC_COLOUR_WEIGHT
            best: tuple[float, float, float, float, float, float] | None = None  # score, ncc, col, scale, x, y
            for s in use_scales:
                k, gray_t, colour_kernel = self._scaled[(t.object_id, s)]
                gray, _, block = prepared.level(k)
                th, tw = gray_t.shape[:2]
                if th >= gray.shape[0] or tw >= gray.shape[1]:
                    continue  # (OpenCV's masked matching also fails on equal sizes)
                prob = prepared.probability(k, t.object_id)
                spectra = prepared.spectra(k)
                ncc, *halves = spectra.ncc_members(self._shape_masks[(t.object_id, s)])
                for half in halves:
                    ncc = np.maximum(ncc, HALF_WEIGHT * half)
                col = cv2.matchTemplate(prob, colour_kernel, cv2.TM_CCORR)
                combined = (1.0 - w_col) * np.maximum(ncc, 0) + w_col * np.maximum(col, 0)
                if block is not None:
                    cy, cx = th // 2, tw // 2
                    combined[block[cy : cy + combined.shape[0], cx : cx + combined.shape[1]] > 0] = 0.0
                _, mx, _, loc = cv2.minMaxLoc(combined)
                if best is None or mx > best[0]:
                    x, y = loc
                    inv = 1.0 / self._levels[k]
                    best = (float(mx), float(ncc[y, x]), float(col[y, x]), s, x * inv, y * inv)
            if best is None:
                continue
            score, ncc_v, col_v, s, x0, y0 = best
            x0, y0 = x0 - pad, y0 - pad
            box = (x0, y0, x0 + t.image.shape[1] * s, y0 + t.image.shape[0] * s)
            fx0, fy0, fx1, fy1 = t.fg_box
            obox = (x0 + fx0 * s, y0 + fy0 * s, x0 + fx1 * s, y0 + fy1 * s)
            centre = ((obox[0] + obox[2]) / 2.0, (obox[1] + obox[3]) / 2.0)
            out[t.object_id] = ObjectLocation(t.object_id, box, obox, centre, score, ncc_v, col_v, s)
        return out


class PreparedImage:
    """An image padded for :meth:`ObjectLocalizer.locate`, with its pyramid levels (grey, HSV,
    the ``suppress`` mask) and per-object colour back-projections made on first use and
    kept: a crop in which every object is looked for is resized and converted once, not
    once per object. Built by :meth:`ObjectLocalizer.prepare`; read-only for callers."""

    def __init__(self, localizer: ObjectLocalizer, image: np.ndarray, suppress: np.ndarray | None = None) -> None:
        import cv2

        if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise PerceptionError(
                f"localisation needs an HxWx3 uint8 image, got {getattr(image, 'shape', None)} "
                f"{getattr(image, 'dtype', '')}"
            )
        self.localizer = localizer
        h0, w0 = image.shape[:2]
        self.pad = max(1, round(PAD_SHARE * min(h0, w0)))
        pad = self.pad
        self._padded = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
        self._blocked: np.ndarray | None = None
        if suppress is not None:
            if suppress.shape[:2] != (h0, w0):
                raise PerceptionError(f"suppress mask must be {h0}x{w0}, got {suppress.shape}")
            self._blocked = cv2.copyMakeBorder(
                (suppress > 0).astype(np.uint8), pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=(0,)
            )
        self._levels: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray | None]] = {}
        self._probs: dict[tuple[int, str], np.ndarray] = {}
        self._spectra: dict[int, ImageSpectra] = {}
        self._bins: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def level(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Grey, HSV and the suppress mask (or ``None``) at pyramid level ``k``."""
        import cv2

        if k not in self._levels:
            padded, blocked = self._padded, self._blocked
            f = self.localizer._levels[k]
            size = (max(1, round(padded.shape[1] * f)), max(1, round(padded.shape[0] * f)))
            small = padded if f == 1.0 else cv2.resize(padded, size, interpolation=cv2.INTER_AREA)
            block = None
            if blocked is not None:
                block = blocked if f == 1.0 else cv2.resize(blocked, size, interpolation=cv2.INTER_NEAREST)
            self._levels[k] = (cv2.cvtColor(small, cv2.COLOR_BGR2GRAY), cv2.cvtColor(small, cv2.COLOR_BGR2HSV), block)
        return self._levels[k]

    def spectra(self, k: int) -> ImageSpectra:
        """The grey image's spectra at level ``k``, shared by every template matched there."""
        if k not in self._spectra:
            self._spectra[k] = ImageSpectra(self.level(k)[0])
        return self._spectra[k]

    def probability(self, k: int, object_id: str) -> np.ndarray:
        """``object_id``'s colour back-projection at level ``k``."""
        if (k, object_id) not in self._probs:
            if k not in self._bins:
                hsv = self.level(k)[1]
                self._bins[k] = (self.localizer.bins(hsv), _hue_is_noise(hsv))
            self._probs[(k, object_id)] = self.localizer.backproject_bins(*self._bins[k], object_id)
        return self._probs[(k, object_id)]


def locate_all(
    image: np.ndarray, references: Mapping[str, np.ndarray] | Iterable[tuple[str, np.ndarray]]
) -> dict[str, ObjectLocation]:
    """One-shot convenience: build a localiser for ``references`` and run it on ``image``."""
    items = references.items() if isinstance(references, Mapping) else references
    return ObjectLocalizer(items).locate(image)
