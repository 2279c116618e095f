"""RGB localisation of known instances: reference crops pasted into real scene_009 crops."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from carma.errors import PerceptionError
from carma.perception.localize import ObjectLocalizer, foreground_mask, iou


@pytest.fixture(scope="module")
def references(scene_dir: Path) -> list[tuple[str, np.ndarray]]:
    from carma.datasets import CarmaScene

    return [(o.id, o.image) for o in CarmaScene.open(scene_dir).objects]


@pytest.fixture(scope="module")
def localizer(references: list[tuple[str, np.ndarray]]) -> ObjectLocalizer:
    return ObjectLocalizer(references)


def _backgrounds(crops: list[np.ndarray]) -> list[np.ndarray]:
    # Person crops from idle, reaching and carrying moments, above the table edge (person,
    # jacket, red and blue chairs: the real objects lie lower and must not compete with the
    # pasted one), enlarged so that the plate at 1.2x fits with room to move.
    picks = [crops[i][: int(crops[i].shape[0] * 0.55)] for i in (5, 25, 40, 55, 75, 95)]
    return [cv2.resize(c, (c.shape[1] * 2, c.shape[0] * 3), interpolation=cv2.INTER_LINEAR) for c in picks]


def _paste(background: np.ndarray, ref: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, tuple[float, ...]]:
    s = float(rng.uniform(0.8, 1.2))
    patch = cv2.resize(ref, (round(ref.shape[1] * s), round(ref.shape[0] * s)), interpolation=cv2.INTER_AREA)
    h, w = background.shape[:2]
    y = int(rng.integers(0, h - patch.shape[0]))
    x = int(rng.integers(0, w - patch.shape[1]))
    out = background.copy()
    out[y : y + patch.shape[0], x : x + patch.shape[1]] = patch
    return out, (x, y, x + patch.shape[1], y + patch.shape[0])


def _occlude(image: np.ndarray, box: tuple[float, ...], rng: np.random.Generator) -> np.ndarray:
    """A skin-coloured 'hand' over about a quarter of the pasted object."""
    x0, y0, x1, y1 = (int(v) for v in box)
    cx = int(rng.integers(x0, x1))
    out = image.copy()
    cv2.ellipse(out, (cx, y0 + (y1 - y0) // 3), ((x1 - x0) // 4, (y1 - y0) // 4), 0, 0, 360, (120, 150, 205), -1)
    return out


FRUIT = ("object_1", "object_2", "object_4")


@pytest.mark.dataset
@pytest.mark.parametrize(
    ("occluded", "min_rate", "min_fruit_rate"),
    [
        (False, 0.9, 0.9),  # the brief's bar: IoU >= 0.5 for >= 90% of pastes
        # A hand over part of the object: the fruit (colour cue) stay found; the plate and
        # the bowl, found mostly by shape, suffer (known limit, see the module docstring).
        pytest.param(True, 0.7, 0.9, marks=pytest.mark.slow),
    ],
)
def test_pasted_references_are_found(
    localizer: ObjectLocalizer,
    references: list[tuple[str, np.ndarray]],
    scene_crops: list[np.ndarray],
    occluded: bool,
    min_rate: float,
    min_fruit_rate: float,
) -> None:
    rng = np.random.default_rng(9)
    hits: dict[str, list[bool]] = {object_id: [] for object_id, _ in references}
    misses = []
    for background in _backgrounds(scene_crops):
        for object_id, ref in references:
            image, box = _paste(background, ref, rng)
            if occluded:
                image = _occlude(image, box, rng)
            found = localizer.locate(image, object_ids=[object_id])[object_id]
            overlap = iou(found.box, box)
            hits[object_id].append(overlap >= 0.5)
            if overlap < 0.5:
                misses.append((object_id, round(overlap, 2), round(found.score, 2)))
    every = [h for v in hits.values() for h in v]
    fruit = [h for o in FRUIT for h in hits[o]]
    assert sum(every) / len(every) >= min_rate, f"{sum(every)}/{len(every)} found; misses {misses}"
    assert sum(fruit) / len(fruit) >= min_fruit_rate, f"fruit {sum(fruit)}/{len(fruit)}; misses {misses}"


@pytest.mark.dataset
def test_mirrored_and_relit_pastes(references: list[tuple[str, np.ndarray]], scene_crops: list[np.ndarray]) -> None:
    # Mirror everything (crops and references) and darken the scene but not the references.
    mirrored = ObjectLocalizer([(i, np.ascontiguousarray(r[:, ::-1])) for i, r in references])
    lut = np.clip(255 * (np.arange(256) / 255) ** 1.5, 0, 255).astype(np.uint8)
    rng = np.random.default_rng(3)
    hits = total = 0
    for background in _backgrounds(scene_crops)[:3]:
        for object_id, ref in references:
            image, box = _paste(np.ascontiguousarray(background[:, ::-1]), np.ascontiguousarray(ref[:, ::-1]), rng)
            found = mirrored.locate(cv2.LUT(image, lut), object_ids=[object_id])[object_id]
            hits += iou(found.box, box) >= 0.5
            total += 1
    assert hits / total >= 0.8


@pytest.mark.dataset
def test_objects_on_the_real_table_are_found(localizer: ObjectLocalizer, scene_crops: list[np.ndarray]) -> None:
    # An idle frame: the apples and the orange lie on the table in the lower part of the crop.
    crop = scene_crops[5]
    found = localizer.locate(crop, object_ids=["object_1", "object_2", "object_4"])
    h = crop.shape[0]
    for object_id in ("object_1", "object_2", "object_4"):
        loc = found[object_id]
        assert loc.score > 0.6, object_id
        assert loc.centre[1] > 0.6 * h, object_id  # on the table, not the face or the chairs
    assert found["object_1"].centre[0] < found["object_4"].centre[0]  # red apple left of the orange


@pytest.mark.dataset
def test_foreground_masks_are_objects(references: list[tuple[str, np.ndarray]]) -> None:
    for object_id, ref in references:
        mask = foreground_mask(ref)
        share = mask.mean()
        assert 0.15 < share < 0.85, (object_id, share)
        h, w = mask.shape
        assert mask[h // 2, w // 2] == 1, object_id  # centred object


def test_deterministic_and_box_convention() -> None:
    rng = np.random.default_rng(0)
    ref = np.full((60, 60, 3), 230, np.uint8)
    cv2.circle(ref, (30, 30), 18, (30, 60, 220), -1)
    image = (rng.random((200, 240, 3)) * 60 + 150).astype(np.uint8)
    image[100:160, 50:110] = ref
    loc = ObjectLocalizer([("red", ref)], scales=(0.9, 1.0, 1.1))
    a = loc.locate(image)["red"]
    b = loc.locate(image.copy())["red"]
    assert a == b
    assert iou(a.box, (50, 100, 110, 160)) > 0.8
    x0, y0, x1, y1 = a.object_box
    assert a.box[0] <= x0 < x1 <= a.box[2] and a.box[1] <= y0 < y1 <= a.box[3]


@pytest.mark.parametrize(
    ("build", "error"),
    [
        (lambda: ObjectLocalizer([]), PerceptionError),  # nothing to look for
        (lambda: ObjectLocalizer([("x", np.zeros((4, 4, 3), np.uint8))]), PerceptionError),  # tiny reference
        (lambda: ObjectLocalizer([("x", np.zeros((20, 20), np.uint8))]), PerceptionError),  # not BGR
        (
            lambda: ObjectLocalizer([("x", np.zeros((20, 20, 3), np.uint8))]).locate(np.zeros((5, 5))),
            PerceptionError,
        ),  # image not BGR
        (
            lambda: ObjectLocalizer([("x", np.zeros((20, 20, 3), np.uint8))]).colour_probability(
                np.zeros((5, 5, 3), np.uint8), "y"
            ),
            PerceptionError,
        ),  # unknown id
    ],
)
def test_bad_input_raises(build: object, error: type[Exception]) -> None:
    with pytest.raises(error):
        build()  # type: ignore[operator]


def _scene_with_two_objects() -> tuple[ObjectLocalizer, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    red = np.full((60, 60, 3), 230, np.uint8)
    cv2.circle(red, (30, 30), 18, (30, 60, 220), -1)
    bowl = np.full((70, 70, 3), 230, np.uint8)
    cv2.circle(bowl, (35, 35), 25, (30, 30, 30), -1)
    image = (rng.random((220, 260, 3)) * 60 + 150).astype(np.uint8)
    image[100:160, 40:100] = red
    image[20:90, 150:220] = bowl
    face = np.zeros(image.shape[:2], np.uint8)
    face[0:40, 0:60] = 1
    loc = ObjectLocalizer([("red", red), ("bowl", bowl)], scales=(0.8, 0.9, 1.0, 1.1, 1.2))
    return loc, image, face


def test_prepared_image_locates_exactly_as_the_image() -> None:
    """One prepared pyramid, shared by every object and scale of a crop, gives bit-identical
    locations to preparing the image on every call (the reasoner's answers rest on it)."""
    loc, image, face = _scene_with_two_objects()
    prepared = loc.prepare(image, suppress=face)
    for ids, scales in ((["red"], (0.9, 1.0, 1.1)), (["bowl"], None), (None, (1.2,)), (["red"], (0.8,))):
        assert loc.locate(prepared, object_ids=ids, scales=scales) == loc.locate(
            image, object_ids=ids, scales=scales, suppress=face
        )
    assert loc.locate(prepared)["red"].score > 0.5  # it found the object, not only agreed
    other, _, _ = _scene_with_two_objects()
    with pytest.raises(PerceptionError, match="prepared"):
        other.locate(prepared)


def test_backprojection_from_bins_is_the_table_lookup() -> None:
    """The colour model read through flat bins equals the (hue, saturation) table look-up,
    with hue-less pixels (low saturation, dark) at zero."""
    loc, image, _ = _scene_with_two_objects()
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    hsv[:10, :, 1] = 5  # grey: no hue
    hsv[10:20, :, 2] = 5  # dark: no hue
    table = loc._prob_tables["red"]
    hb = np.minimum((hsv[..., 0].astype(np.int32) * 30) // 180, 29)
    sb = np.minimum((hsv[..., 1].astype(np.int32) * 16) // 256, 15)
    want = table[hb, sb]
    want[:20] = 0.0
    got = loc.backproject(hsv, "red")
    assert np.array_equal(got, want)
    assert got[100:160, 40:100].max() > 0.5  # the red disc is typical of "red"


def test_colour_cue_is_silhouette_minus_ring() -> None:
    """The colour cue in one correlation equals the silhouette's mean colour probability
    minus RING_PENALTY times the ring's (two correlations), to float precision."""
    from carma.perception.localize import RING_PENALTY

    loc, image, _ = _scene_with_two_objects()
    red = loc.templates[0]
    m = cv2.resize(red.mask.astype(np.float32), (30, 30), interpolation=cv2.INTER_AREA)
    m = (m > 0.5).astype(np.float32)
    ring = cv2.dilate(m, np.ones((11, 11), np.uint8)) - m
    prob = loc.backproject(cv2.cvtColor(image, cv2.COLOR_BGR2HSV), "red")
    two = (
        cv2.matchTemplate(prob, m, cv2.TM_CCORR) / m.sum()
        - RING_PENALTY * cv2.matchTemplate(prob, ring, cv2.TM_CCORR) / ring.sum()
    )
    kernel = (m / m.sum() - RING_PENALTY * ring / ring.sum()).astype(np.float32)
    one = cv2.matchTemplate(prob, kernel, cv2.TM_CCORR)
    assert np.abs(one - two).max() < 1e-5
    assert two.max() > 0.3
