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
