"""The variants that change what is in the picture, and the person segmentation they use,
on real scene_009 crops: what each does to the image."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from carma.datasets import CarmaScene
from carma.datasets.carma import read_image
from carma.errors import PerceptionError
from carma.perception.segmentation import PersonSegmenter
from carma.testing.variants import (
    VARIANTS,
    arm_from_scene,
    clothing,
    from_above,
    jacket_like,
    object_colour,
    shift,
    tile,
    turn,
)


def _reaching(scene_crops: list[np.ndarray]) -> np.ndarray:
    """A crop of the person at the table, reaching (the 41st frame)."""
    return scene_crops[40]


def test_person_segmentation_covers_the_person_not_the_room(scene_crops: list[np.ndarray]) -> None:
    crop = _reaching(scene_crops)
    seg = PersonSegmenter()
    try:
        mask = seg.mask(crop)
        assert mask.shape == crop.shape[:2] and mask.dtype == bool
        h, w = mask.shape
        # The torso (the crop's middle, a third down) is person; the top corners (the
        # chairs behind) are not.
        assert mask[h // 4 : h // 2, 2 * w // 5 : 3 * w // 5].mean() > 0.9
        assert mask[: h // 6, : w // 8].mean() < 0.2
        again = seg.mask(crop.copy())
        assert np.array_equal(mask, again) and seg.calls == 1  # cached by content
    finally:
        seg.close()


def test_object_colour_reads_the_reference_not_its_backdrop(scene_dir: Path) -> None:
    refs = {o.id: read_image(o.path) for o in CarmaScene.open(scene_dir).objects}
    lab = {k: object_colour(v) for k, v in refs.items()}
    # The orange is bright and strongly chromatic, red-yellow; the black bowl is dark and
    # grey though its reference has a grey carpet band at the top; the plate is pale.
    L, a, b = lab["object_4"]
    assert a > 150 and b > 145
    L, a, b = lab["object_3"]
    assert L < 70 and abs(a - 128) < 8 and abs(b - 128) < 8
    assert lab["object_5"][0] > 120


def test_clothing_recolours_the_clothes_and_spares_face_table_and_objects(scene_crops: list[np.ndarray]) -> None:
    crop = _reaching(scene_crops)
    out = clothing((96.0, 172.0, 163.0))(crop)
    assert out.shape == crop.shape
    before = cv2.cvtColor(crop, cv2.COLOR_BGR2LAB).astype(np.float32)
    after = cv2.cvtColor(out, cv2.COLOR_BGR2LAB).astype(np.float32)
    changed = np.abs(after - before).sum(axis=2) > 20
    h, w = changed.shape
    # The black shirt in the middle of the torso turns orange.
    torso = (slice(h // 4, h // 2), slice(2 * w // 5, 3 * w // 5))
    assert changed[torso].mean() > 0.6
    assert np.median(after[torso][..., 1]) > 160
    # The white table (the bottom rows) and the rest of the room stay as they were.
    assert changed[int(0.85 * h) :].mean() < 0.05
    assert changed[: h // 6, : w // 8].mean() < 0.05


def test_a_jacket_over_a_black_shirt_keeps_the_shirt(scene_dir: Path, scene_crops: list[np.ndarray]) -> None:
    """The jacket in the dark red apple's colour (object 1) open over the black shirt: the
    sides of the torso take the apple's hue, a band down the middle stays as it was."""
    crop = _reaching(scene_crops)
    out = jacket_like(0)(scene_dir)(crop)
    before = cv2.cvtColor(crop, cv2.COLOR_BGR2LAB).astype(np.float32)
    after = cv2.cvtColor(out, cv2.COLOR_BGR2LAB).astype(np.float32)
    changed = np.abs(after - before).sum(axis=2) > 6
    h, w = changed.shape
    # Across the chest, columns by how much of them changed: jacket, shirt, jacket.
    cols = changed[int(0.3 * h) : int(0.45 * h)].mean(axis=0)
    jacket = np.nonzero(cols > 0.6)[0]
    assert len(jacket) > 0.15 * w
    between = cols[jacket.min() : jacket.max() + 1]
    assert (between < 0.1).sum() >= 0.05 * w  # the shirt, unchanged, between the jacket's sides
    # The table and the room stay as they were.
    assert changed[int(0.85 * h) :].mean() < 0.05
    assert np.array_equal(jacket_like(0)(scene_dir)(crop), out)  # deterministic


def test_turn_shift_and_tile_put_the_table_elsewhere(scene_crops: list[np.ndarray]) -> None:
    crop = _reaching(scene_crops)
    h, w = crop.shape[:2]

    def bright(im: np.ndarray) -> np.ndarray:
        return cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) > 200

    # The table is the bright bottom of the crop; turned 90 degrees it is at the right.
    assert bright(crop)[int(0.8 * h) :].mean() > 0.6
    turned = turn(90)(crop)
    assert turned.shape == (w, h, 3)
    assert bright(turned)[:, : turned.shape[1] // 6].mean() < 0.2 < bright(turned)[:, -turned.shape[1] // 6 :].mean()
    assert turn(-90)(turned).tobytes() == crop.tobytes()
    oblique = turn(30)(crop)
    assert oblique.shape[0] > h and oblique.shape[1] > w
    up = shift(0.0, -0.3)(crop)
    assert up.shape == crop.shape and np.ptp(up[-5:].reshape(-1, 3), axis=0).max() == 0  # flat fill below
    assert tile(128)(crop).shape == (128, 128, 3)
    # Seen from above: the table begins closer below the shoulders, the bottom flat grey.
    top = from_above(0.6)(crop)
    assert top.shape == crop.shape and np.ptp(top[-5:].reshape(-1, 3), axis=0).max() == 0

    def table_top(im: np.ndarray) -> int:
        rows = bright(im).mean(axis=1) > 0.5
        return int(np.argmax(rows))

    assert table_top(top) < table_top(crop) - 0.05 * h
    assert np.array_equal(top[: int(0.1 * h)], crop[: int(0.1 * h)])  # above the shoulders as it was


def test_second_arm_is_composed_at_the_side_only(scene_dir: Path, scene_crops: list[np.ndarray]) -> None:
    crop = _reaching(scene_crops)
    transform = arm_from_scene("right")(scene_dir)
    out = transform(crop)
    assert out.shape == crop.shape
    diff = np.abs(out.astype(np.int16) - crop).sum(axis=2) > 30
    h, w = diff.shape
    _, xs = np.nonzero(diff)
    assert diff.sum() > 0.005 * h * w  # an arm, not a few pixels
    assert xs.min() >= int(0.65 * w) and xs.max() >= w - 3  # it reaches in from the right edge
    assert np.array_equal(transform(crop), out)  # deterministic


def test_content_variants_are_in_the_catalogue_and_build_from_the_scene(scene_dir: Path) -> None:
    content = [
        n for n in VARIANTS if n.startswith(("clothing", "jacket", "turned", "shifted", "seen", "second arm", "128 px"))
    ]
    assert "seen from above" in content
    assert "jacket like object 1 over a black shirt" in content and "128 px tiles + jacket like object 1" in content
    assert [n for n in content if n.startswith("clothing like object") and "+" not in n] == [
        f"clothing like object {i}" for i in range(1, 6)
    ]
    for name in content:
        built = VARIANTS[name].for_scene(scene_dir)
        assert built.crops is not None and built.scene is None, name


def test_a_missing_bundled_model_is_refused_not_downloaded(tmp_path: Path) -> None:
    class Missing(PersonSegmenter):
        def models(self) -> list[Path]:
            return [tmp_path / "selfie_segmentation.tflite"]

    with pytest.raises(PerceptionError, match="bundled MediaPipe model is missing"):
        Missing().mask(np.zeros((8, 8, 3), np.uint8))
