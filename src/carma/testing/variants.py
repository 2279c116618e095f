"""Changed copies of a scene: the same recording as another camera or room would give it.

A *variant* is a named :class:`Variant`: a transform of every person crop and, optionally,
of the objects' reference crops (a mirror, or another camera's white balance, changes
those too; a camera moved farther away does not, since the references were taken once).
:func:`variant_pipeline` runs the real pipeline with the variant as one more stage of its
frame stream (:meth:`Variant.transform_frame`), nothing else differs. The transforms are
plain functions ``BGR uint8 -> BGR uint8`` and compose with
:func:`compose`; noise is seeded by the image's content, so every run is reproducible.

Some variants change *what is in the picture* rather than how the camera renders it; they
need the scene (its reference crops, one of its own crops) and are built from it when the
pipeline opens it (:attr:`Variant.scene`, a ``scene folder -> Transform`` builder):

* :func:`clothing` recolours the person's clothes (MediaPipe's bundled person segmentation
  and pose, dark achromatic pixels on the body, hands and face left alone) to the colour
  of one of the scene's objects, taken from its reference crop; :func:`jacket_like` the
  same with the shirt in the middle of the torso left black (a brown jacket open over a
  black shirt next to a dark red apple);
* :func:`turn` rotates the crop (the table ends up at one side), :func:`shift` moves the
  content so the table fills one side, :func:`from_above` brings everything below the
  shoulders closer to them (a camera looking down on the table);
* :func:`second_arm` composes a forearm and hand cut from one of the scene's own crops
  (mirrored) into every crop, reaching in from the side over the table: another person's
  arm in this person's crop;
* :func:`tile` stretches crops (and references) to the dataset's 128 x 128 px prompt tiles.

:data:`VARIANTS` is the catalogue the local reasoner's tests and
``benchmarks/bench_local.py`` use (camera and room changes, content changes, and
combinations of them)::

    from carma.testing.variants import VARIANTS, variant_pipeline
    pipeline = variant_pipeline(config, VARIANTS["warm white balance"])
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from carma.config import RunConfig
from carma.pipeline.run import Pipeline
from carma.types import Frame

Transform = Callable[[np.ndarray], np.ndarray]


def gamma(g: float) -> Transform:
    """Gamma change: ``g < 1`` brightens, ``g > 1`` darkens."""
    import cv2

    lut = np.clip(255.0 * (np.arange(256) / 255.0) ** g, 0, 255).astype(np.uint8)
    return lambda im: cv2.LUT(im, lut)


def brightness(delta: int) -> Transform:
    """Add ``delta`` to every channel (clipped)."""
    return lambda im: np.clip(im.astype(np.int16) + delta, 0, 255).astype(np.uint8)


def farther(factor: float, fill: str = "flat") -> Transform:
    """The camera ``1/factor`` times farther: shrink by ``factor``, pad back to size (the crop
    box stays as large, the person in it gets smaller).

    A real camera would show more of the room there, which no transform knows; ``"flat"``
    fills it with a neutral grey as bright as the crop's border (a colourless backdrop
    that looks like no object), ``"replicate"`` repeats the edge pixels, which smears
    whatever the border cuts (a plate, a chair) into long streaks.
    """
    import cv2

    def apply(im: np.ndarray) -> np.ndarray:
        h, w = im.shape[:2]
        size = (max(1, round(w * factor)), max(1, round(h * factor)))
        small = cv2.resize(im, size, interpolation=cv2.INTER_AREA)
        top, left = (h - small.shape[0]) // 2, (w - small.shape[1]) // 2
        bottom, right = h - small.shape[0] - top, w - small.shape[1] - left
        if fill == "replicate":
            return cv2.copyMakeBorder(small, top, bottom, left, right, cv2.BORDER_REPLICATE)
        border = np.concatenate([small[0], small[-1], small[:, 0], small[:, -1]]).astype(np.float32)
        grey = float(np.median(border.mean(axis=1)))
        colour = (grey, grey, grey)
        return cv2.copyMakeBorder(small, top, bottom, left, right, cv2.BORDER_CONSTANT, value=colour)

    return apply


def resolution(factor: float) -> Transform:
    """A lower-resolution camera: the crop itself becomes ``factor`` times as large."""
    import cv2

    def apply(im: np.ndarray) -> np.ndarray:
        h, w = im.shape[:2]
        return cv2.resize(im, (max(1, round(w * factor)), max(1, round(h * factor))), interpolation=cv2.INTER_AREA)

    return apply


def white_balance(blue: float, green: float, red: float) -> Transform:
    """Gains per channel: ``white_balance(0.8, 1.0, 1.15)`` is a warmer camera."""
    gains = np.array([blue, green, red], np.float32)
    return lambda im: np.clip(im.astype(np.float32) * gains, 0, 255).astype(np.uint8)


def jpeg(quality: int) -> Transform:
    """Re-encode at JPEG ``quality`` (block artefacts, smeared colour)."""
    import cv2

    def apply(im: np.ndarray) -> np.ndarray:
        ok, buf = cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        return cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else im

    return apply


def noise(sigma: float) -> Transform:
    """Gaussian sensor noise of ``sigma`` grey levels, seeded by the image's content."""

    def apply(im: np.ndarray) -> np.ndarray:
        seed = int.from_bytes(hashlib.blake2b(np.ascontiguousarray(im).data, digest_size=8).digest(), "little")
        n = np.random.default_rng(seed).normal(0.0, sigma, im.shape)
        return np.clip(im.astype(np.float32) + n, 0, 255).astype(np.uint8)

    return apply


def blur(size: int) -> Transform:
    """A ``size`` x ``size`` box blur (an out-of-focus or moving camera)."""
    import cv2

    return lambda im: cv2.blur(im, (size, size))


def mirror(im: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(im[:, ::-1])


def compose(*transforms: Transform) -> Transform:
    """Apply ``transforms`` left to right."""

    def apply(im: np.ndarray) -> np.ndarray:
        for t in transforms:
            im = t(im)
        return im

    return apply


def tile(size: int = 128) -> Transform:
    """The image stretched to ``size`` x ``size`` px, as the dataset's prompt mosaics show
    every crop and reference (aspect not kept)."""
    import cv2

    return lambda im: cv2.resize(im, (size, size), interpolation=cv2.INTER_AREA)


def turn(degrees: float) -> Transform:
    """The crop rotated by ``degrees`` (counter-clockwise) about its centre, the corners
    filled with the crop's median border grey; 90 puts the table (below the person) at the
    right-hand side, -90 at the left, and the box grows to hold the whole turned crop."""
    import cv2

    def apply(im: np.ndarray) -> np.ndarray:
        h, w = im.shape[:2]
        if degrees % 90 == 0:
            return np.ascontiguousarray(np.rot90(im, int(degrees // 90) % 4))
        m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), degrees, 1.0)
        c, s = abs(m[0, 0]), abs(m[0, 1])
        nw, nh = int(h * s + w * c), int(h * c + w * s)
        m[0, 2] += (nw - w) / 2.0
        m[1, 2] += (nh - h) / 2.0
        grey = _border_grey(im)
        return cv2.warpAffine(im, m, (nw, nh), flags=cv2.INTER_LINEAR, borderValue=(grey, grey, grey))

    return apply


def shift(dx: float, dy: float) -> Transform:
    """The content moved by (``dx``, ``dy``) of the crop's width and height, the uncovered
    part flat grey: ``shift(0, -0.3)`` puts the table into the lower half of the box."""
    import cv2

    def apply(im: np.ndarray) -> np.ndarray:
        h, w = im.shape[:2]
        m = np.array([[1.0, 0.0, dx * w], [0.0, 1.0, dy * h]], np.float64)
        grey = _border_grey(im)
        return cv2.warpAffine(im, m, (w, h), flags=cv2.INTER_NEAREST, borderValue=(grey, grey, grey))

    return apply


def from_above(factor: float) -> Transform:
    """The camera higher, looking down on the table: everything below the person's shoulder
    line (found by the pose; the crop's top quarter without one) brought ``factor`` times
    as far below it, the uncovered bottom flat grey. The table and what lies on it then
    start closer below the shoulders, as they do seen from above (``factor`` 0.6: a table
    top about 1.1 shoulder widths below the shoulders seen at about 0.65)."""
    import cv2

    from carma.perception.hands import L_SHOULDER, R_SHOULDER

    def apply(im: np.ndarray) -> np.ndarray:
        h, w = im.shape[:2]
        kp = _pose().landmarks(im)
        top = float(kp[[L_SHOULDER, R_SHOULDER], 1].mean()) if kp is not None else 0.25 * h
        top = float(np.clip(top, 0.0, h - 1.0))
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        # Output row y shows input row top + (y - top) / factor below the shoulders.
        src_y = np.where(yy > top, top + (yy - top) / factor, yy).astype(np.float32)
        grey = _border_grey(im)
        return cv2.remap(
            im,
            xx,
            src_y,
            interpolation=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(grey, grey, grey),
        )

    return apply


def _border_grey(im: np.ndarray) -> float:
    border = np.concatenate([im[0], im[-1], im[:, 0], im[:, -1]]).astype(np.float32)
    return float(np.median(border.mean(axis=1)))


#: Clothing is what the person segmentation covers, darker than this (Lab L, 0-255) and of
#: less chroma than :data:`CLOTHING_CHROMA`: scene_009's person wears a black shirt and a
#: dark jacket; skin, the white table and every coloured object stay out.
CLOTHING_LIGHTNESS = 110
CLOTHING_CHROMA = 18.0
#: Discs of this radius (shoulder widths) about the face and about each hand (wrist to
#: fingertips) are never recoloured: what the hands hold and the skin stay as they are.
SPARE_FACE = 0.45
SPARE_HAND = 0.35
#: A reference crop's object is what differs from its background (the border's median
#: colour) by more than this (Lab distance): a white or grey backdrop is left out.
OBJECT_CONTRAST = 30.0


@cache
def _pose() -> Any:
    from carma.perception.pose import PoseModel

    return PoseModel(min_detection_confidence=0.3)


@cache
def _segmenter() -> Any:
    from carma.perception.segmentation import PersonSegmenter

    return PersonSegmenter(cache_size=8)


def _body(im: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, float]:
    """Person mask, pose keypoints (or ``None``) and shoulder width (px) of ``im``."""
    from carma.perception.hands import L_SHOULDER, R_SHOULDER

    mask = _segmenter().mask(im)
    kp = _pose().landmarks(im)
    scale = float(np.hypot(*(kp[L_SHOULDER, :2] - kp[R_SHOULDER, :2]))) if kp is not None else 0.0
    return mask, kp, max(scale, 0.25 * im.shape[1])


def object_colour(reference: np.ndarray) -> tuple[float, float, float]:
    """The median Lab colour of the object in a reference crop (the pixels that differ from
    the crop's border by :data:`OBJECT_CONTRAST`)."""
    import cv2

    lab = cv2.cvtColor(reference, cv2.COLOR_BGR2LAB).astype(np.float32)
    border = np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    d = np.linalg.norm(lab - np.median(border, axis=0), axis=2)
    # The object sits in the middle of its reference crop; a backdrop band at the edge is
    # no part of it.
    h, w = d.shape
    central = np.zeros_like(d, dtype=bool)
    central[h // 4 : h - h // 4, w // 4 : w - w // 4] = True
    sel = lab[(d > OBJECT_CONTRAST) & central]
    if len(sel) < 10:
        sel = lab[central]
    # Its own colour, not its grey shadow or a highlight: the more colourful half.
    chroma = np.hypot(sel[:, 1] - 128.0, sel[:, 2] - 128.0)
    med = np.median(sel[chroma >= np.median(chroma)], axis=0)
    return float(med[0]), float(med[1]), float(med[2])


#: The shirt under an open jacket: the clothing within this many shoulder widths either side
#: of the line from the shoulders' mid-point straight down stays as it is (black).
SHIRT_HALF_WIDTH = 0.18


def clothing(colour: tuple[float, float, float], shirt: bool = False) -> Transform:
    """The person's clothes recoloured to the Lab ``colour``: chroma replaced, lightness
    moved to the colour's with the clothing's own shading kept (folds stay folds). With
    ``shirt`` the middle of the torso (:data:`SHIRT_HALF_WIDTH`) keeps its own colour: a
    jacket of that colour open over a black shirt."""
    import cv2

    from carma.perception.hands import L_INDEX, L_SHOULDER, L_WRIST, NOSE, R_INDEX, R_SHOULDER, R_WRIST

    target = np.array(colour, np.float32)

    def apply(im: np.ndarray) -> np.ndarray:
        mask, kp, scale = _body(im)
        lab = cv2.cvtColor(im, cv2.COLOR_BGR2LAB).astype(np.float32)
        chroma = np.hypot(lab[..., 1] - 128.0, lab[..., 2] - 128.0)
        cloth = mask & (lab[..., 0] < CLOTHING_LIGHTNESS) & (chroma < CLOTHING_CHROMA)
        if kp is not None:
            spare = np.zeros(im.shape[:2], np.uint8)
            nx, ny = kp[NOSE, :2]
            cv2.circle(spare, (int(nx), int(ny)), int(SPARE_FACE * scale), (1,), -1)
            for a, b in ((L_WRIST, L_INDEX), (R_WRIST, R_INDEX)):
                for k in (a, b):
                    cv2.circle(spare, (int(kp[k, 0]), int(kp[k, 1])), int(SPARE_HAND * scale), (1,), -1)
            if shirt:
                # The shirt: a band straight down from between the shoulders.
                mx, my = (kp[L_SHOULDER, :2] + kp[R_SHOULDER, :2]) / 2.0
                half = int(SHIRT_HALF_WIDTH * scale)
                spare[max(0, int(my)) :, max(0, int(mx) - half) : max(0, int(mx) + half + 1)] = 1
            cloth &= spare == 0
        if not cloth.any():
            return im
        # The clothing's shading (folds, the light from above) kept as a difference.
        shade = lab[..., 0] - float(np.median(lab[..., 0][cloth]))
        out = lab.copy()
        out[..., 0] = np.where(cloth, np.clip(target[0] + shade, 0, 255), lab[..., 0])
        out[..., 1] = np.where(cloth, target[1], lab[..., 1])
        out[..., 2] = np.where(cloth, target[2], lab[..., 2])
        return cv2.cvtColor(out.astype(np.uint8), cv2.COLOR_LAB2BGR)

    return apply


#: The composed arm reaches this share of the crop's width in from its side edge, with its
#: hand at this share of the crop's height (over the table of a person seen at a table).
ARM_REACH = 0.30
ARM_HEIGHT = 0.72


def arm_patch(crop: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """A forearm and hand cut from ``crop`` (elbow to fingertips, on the person mask), as
    (BGR patch, mask), the hand on the patch's left; ``None`` when no pose is found."""
    import cv2

    from carma.perception.hands import L_ELBOW, L_INDEX, L_WRIST, R_ELBOW, R_INDEX, R_WRIST

    mask, kp, scale = _body(crop)
    if kp is None:
        return None
    side = max(((L_ELBOW, L_WRIST, L_INDEX), (R_ELBOW, R_WRIST, R_INDEX)), key=lambda s: float(kp[s[2], 2]))
    band = np.zeros(crop.shape[:2], np.uint8)
    pts = [(int(kp[k, 0]), int(kp[k, 1])) for k in side]
    width = max(3, int(0.35 * scale))
    cv2.line(band, pts[0], pts[1], (1,), width)
    cv2.line(band, pts[1], pts[2], (1,), width)
    cv2.circle(band, pts[2], int(0.2 * scale), (1,), -1)
    arm = (band > 0) & mask
    if arm.sum() < 20:
        return None
    ys, xs = np.nonzero(arm)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    patch, pmask = crop[y0:y1, x0:x1], arm[y0:y1, x0:x1]
    # Turn the arm horizontal with the hand on the left: it reaches in from the right edge.
    (ex, ey), (ix, iy) = pts[0], pts[2]
    angle = float(np.degrees(np.arctan2(iy - ey, ix - ex)))
    h, w = patch.shape[:2]
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), angle - 180.0, 1.0)
    c, s = abs(m[0, 0]), abs(m[0, 1])
    nw, nh = int(h * s + w * c) + 1, int(h * c + w * s) + 1
    m[0, 2] += (nw - w) / 2.0
    m[1, 2] += (nh - h) / 2.0
    patch = cv2.warpAffine(patch, m, (nw, nh), flags=cv2.INTER_LINEAR)
    pmask = cv2.warpAffine(pmask.astype(np.uint8), m, (nw, nh), flags=cv2.INTER_NEAREST) > 0
    ys, xs = np.nonzero(pmask)
    return patch[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1], pmask[
        ys.min() : ys.max() + 1, xs.min() : xs.max() + 1
    ]


def second_arm(patch: np.ndarray, mask: np.ndarray, side: str = "right") -> Transform:
    """``patch`` (an arm with its hand on the left, :func:`arm_patch`) pasted into every crop
    reaching :data:`ARM_REACH` of its width in from the ``side`` edge at
    :data:`ARM_HEIGHT`: another person's arm and hand over this person's table."""
    import cv2

    def apply(im: np.ndarray) -> np.ndarray:
        h, w = im.shape[:2]
        f = ARM_REACH * w / patch.shape[1]
        pw, ph = max(2, round(patch.shape[1] * f)), max(2, round(patch.shape[0] * f))
        p = cv2.resize(patch, (pw, ph), interpolation=cv2.INTER_AREA)
        m = cv2.resize(mask.astype(np.uint8), (pw, ph), interpolation=cv2.INTER_NEAREST) > 0
        if side == "left":
            p, m = p[:, ::-1], m[:, ::-1]
        top = int(np.clip(ARM_HEIGHT * h - ph / 2.0, 0, max(0, h - ph)))
        left = w - pw if side == "right" else 0
        out = im.copy()
        ph, pw = min(ph, h - top), min(pw, w - left)
        region = out[top : top + ph, left : left + pw]
        region[m[:ph, :pw]] = p[:ph, :pw][m[:ph, :pw]]
        return out

    return apply


def _scene_references(scene: Path) -> list[tuple[str, np.ndarray]]:
    from carma.datasets import CarmaScene
    from carma.datasets.carma import read_image

    return [(o.id, read_image(o.path)) for o in CarmaScene.open(scene).objects]


def clothing_like(index: int) -> Callable[[Path], Transform]:
    """Builder: the clothes recoloured to the colour of the scene's ``index``-th object."""

    def build(scene: Path) -> Transform:
        return clothing(object_colour(_scene_references(scene)[index][1]))

    return build


def jacket_like(index: int) -> Callable[[Path], Transform]:
    """Builder: a jacket in the colour of the scene's ``index``-th object, open over a black
    shirt (:func:`clothing` with ``shirt``): a brown jacket next to a dark red apple."""

    def build(scene: Path) -> Transform:
        return clothing(object_colour(_scene_references(scene)[index][1]), shirt=True)

    return build


#: Which of the scene's crops the composed arm is cut from: the middle one (a person who
#: works at the table has an arm out there).
ARM_SOURCE = 0.5


def arm_from_scene(side: str = "right") -> Callable[[Path], Transform]:
    """Builder: :func:`second_arm` with an arm cut (and mirrored) from one of the scene's own
    crops; crops without a found pose are skipped."""

    def build(scene: Path) -> Transform:
        from carma.datasets import CarmaScene

        frames = [f for f in CarmaScene.open(scene).iter_frames() if f.persons]
        start = int(ARM_SOURCE * len(frames))
        for f in frames[start:] + frames[:start]:
            cut = arm_patch(f.persons[0].crop)
            if cut is not None:
                return second_arm(cut[0][:, ::-1], cut[1][:, ::-1], side)
        return lambda im: im

    return build


@dataclass(frozen=True)
class Variant:
    """A change of the recording: what happens to the person crops and to the references.

    ``scene`` builds a further crop transform from the scene folder (content changes that
    need the scene's references or crops); it runs before ``crops``."""

    name: str
    crops: Transform | None = None
    references: Transform | None = None
    scene: Callable[[Path], Transform] | None = None

    def for_scene(self, scene: Path) -> Variant:
        """This variant with its scene-built transform made (and composed first)."""
        if self.scene is None:
            return self
        built = self.scene(Path(scene))
        crops = compose(built, self.crops) if self.crops is not None else built
        return dataclasses.replace(self, crops=crops, scene=None)

    def transform_frame(self, frame: Frame) -> Frame:
        """``frame`` with every person crop changed (a pipeline stage); pose keypoints measured
        on the unchanged crop no longer hold and are dropped."""
        if self.crops is None:
            return frame
        crops = self.crops
        return dataclasses.replace(
            frame, persons=tuple(dataclasses.replace(p, crop=crops(p.crop), keypoints=None) for p in frame.persons)
        )


_WARM = white_balance(0.8, 1.0, 1.15)
_COOL = white_balance(1.15, 1.0, 0.85)


def _variants(*items: Variant) -> dict[str, Variant]:
    return {v.name: v for v in items}


#: The catalogue: single changes (issue 9's table and the older lighting checks), then
#: combinations of them.
VARIANTS: dict[str, Variant] = _variants(
    Variant("original"),
    Variant("half resolution", resolution(0.5)),
    Variant("2x farther", farther(0.5)),
    Variant("2x farther, edges replicated", farther(0.5, "replicate")),
    Variant("0.8x farther", farther(0.8)),
    Variant("0.7x farther", farther(0.7)),
    Variant("warm white balance", _WARM),
    Variant("cool white balance", _COOL),
    Variant("warm camera (crops and references)", _WARM, _WARM),
    Variant("mirrored", mirror, mirror),
    Variant("gamma 0.6", gamma(0.6)),
    Variant("gamma 1.4", gamma(1.4)),
    Variant("gamma 1.6", gamma(1.6)),
    Variant("brightness -35", brightness(-35)),
    Variant("brightness +35", brightness(35)),
    Variant("jpeg 25", jpeg(25)),
    Variant("noise 8", noise(8)),
    Variant("blur 5", blur(5)),
    Variant("half resolution + warm", compose(resolution(0.5), _WARM)),
    Variant("2x farther + warm + noise 8", compose(farther(0.5), _WARM, noise(8))),
    Variant("0.7x farther + gamma 1.4 + jpeg 25", compose(farther(0.7), gamma(1.4), jpeg(25))),
    Variant("mirrored + cool + blur 5", compose(mirror, _COOL, blur(5)), mirror),
    # What is in the picture: clothing in each object's colour, the table at one side, a
    # second person's arm, the dataset's prompt tiles, and combinations.
    *(Variant(f"clothing like object {i + 1}", scene=clothing_like(i)) for i in range(5)),
    Variant("turned 90 (table at the right)", turn(90)),
    Variant("turned -90 (table at the left)", turn(-90)),
    Variant("turned 30", turn(30)),
    Variant("shifted up 0.3", shift(0.0, -0.3)),
    Variant("seen from above", from_above(0.6)),
    Variant("second arm from the right", scene=arm_from_scene("right")),
    Variant("second arm from the left", scene=arm_from_scene("left")),
    Variant("128 px tiles", tile(128), tile(128)),
    Variant("128 px tiles + clothing like object 1", tile(128), tile(128), scene=clothing_like(0)),
    Variant("128 px tiles + second arm", tile(128), tile(128), scene=arm_from_scene("right")),
    # A jacket in the dark red apple's colour (scene_009's object 1; a brown jacket) open
    # over a black shirt, alone and at the dataset's prompt tiles.
    Variant("jacket like object 1 over a black shirt", scene=jacket_like(0)),
    Variant("128 px tiles + jacket like object 1", tile(128), tile(128), scene=jacket_like(0)),
    # That jacket with the table seen from above: a recording of another lab, as described.
    Variant("jacket like object 1 + seen from above", from_above(0.6), scene=jacket_like(0)),
    Variant(
        "clothing like object 4 + second arm + warm",
        _WARM,
        scene=lambda p: compose(clothing_like(3)(p), arm_from_scene()(p)),
    ),
    Variant("turned 30 + 2x farther + jpeg 25", compose(turn(30), farther(0.5), jpeg(25))),
    Variant(
        "clothing like object 2 + mirrored + half resolution",
        compose(mirror, resolution(0.5)),
        mirror,
        scene=clothing_like(1),
    ),
)


def variant_prompts(
    scene: Any, configuration: Any, reasoner: Any, variant: Variant | None = None, **options: Any
) -> Any:
    """:func:`carma.evaluation.prompts.score_prompts` over a scene's recorded prompt mosaics
    whose person tiles (and optionally object tiles) ``variant`` changes: the paper's own
    prompts as another camera or room would give them."""
    from carma.datasets import CarmaScene
    from carma.evaluation.prompts import score_prompts

    opened = scene if isinstance(scene, CarmaScene) else CarmaScene.open(scene, need_frames=False)
    variant = (variant or Variant("original")).for_scene(opened.root)
    return score_prompts(
        opened,
        configuration,
        reasoner,
        person_transform=variant.crops,
        reference_transform=variant.references,
        **options,
    )


def variant_pipeline(config: RunConfig, variant: Variant | None = None, **components: Any) -> Pipeline:
    """The real pipeline over a scene whose crops (and optionally references) ``variant``
    changes: its transform is one more stage of the frame stream, nothing else differs."""
    variant = (variant or Variant("original")).for_scene(config.input.path)
    return Pipeline(
        config,
        transforms=[variant.transform_frame] if variant.crops is not None else [],
        reference_transform=variant.references,
        **components,
    )
