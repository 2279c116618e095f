"""What a person wears, learnt from their chest over their crops, on real scene_009 crops."""

from __future__ import annotations

import numpy as np
import pytest

from carma.datasets import CarmaScene
from carma.perception.crops import CropMeasurer
from carma.perception.crops_clothes import ClothingModel, chest_mask
from carma.perception.hands import NOSE, HandObservation
from carma.testing.variants import clothing, object_colour, tile

pytestmark = pytest.mark.dataset


@pytest.mark.slow
def test_the_clothes_colours_are_learnt_per_person(scene_dir, scene_crops: list[np.ndarray]) -> None:  # type: ignore[no-untyped-def]
    """The same crops, once as recorded (black shirt, dark jacket) and once with the clothes
    in the orange's colour, measured as two people: the black clothes leave little with a
    hue and none of it in the orange's colours; the orange clothes are nearly all the
    orange's colours."""
    scene = CarmaScene.open(scene_dir)
    m = CropMeasurer()
    m.set_references([(o.id, o.image) for o in scene.objects])
    orange = clothing(object_colour(next(o.image for o in scene.objects if o.id == "object_4")))
    for crop in scene_crops[0:80:8]:
        m.measure(crop, "black")
        m.measure(orange(crop), "orange")
    localizer = m.localizer
    assert localizer is not None
    colours = localizer.histogram("object_4").reshape(-1) > 0
    black, dressed = m.clothes["black"].histogram(), m.clothes["orange"].histogram()
    assert black is not None and dressed is not None
    assert black.sum() < 0.2 and black[colours].sum() < 0.05
    assert dressed[colours].sum() > 0.5
    assert len(m.clothes["black"].crops) >= 8 and len(m.clothes["orange"].crops) >= 8  # the crops with a pose


def test_no_chest_without_a_face_above_the_shoulders(scene_crops: list[np.ndarray]) -> None:
    """A crop cut at the neck (the nose not above the shoulders in view) and a crop without
    a pose teach nothing about the clothes."""
    from carma.perception.hands import HandDetector

    crop = scene_crops[40]
    hands = HandDetector()
    try:
        obs = hands.detect(crop)
    finally:
        hands.close()
    h, w = crop.shape[:2]
    chest = chest_mask(obs, (h, w))
    assert chest is not None and 0.02 < chest.mean() < 0.3
    kp = obs.keypoints.copy()
    kp[NOSE, 1] = -5.0  # the face above the crop's top edge
    cut = HandObservation(obs.image_size, obs.hands, obs.scale, obs.shoulders, True, kp)
    assert chest_mask(cut, (h, w)) is None
    assert chest_mask(HandObservation((w, h)), (h, w)) is None
    model = ClothingModel()
    model.learn(np.zeros((h, w), np.int64), np.zeros((h, w, 3), np.uint8), None)
    assert model.histogram() is None


@pytest.mark.slow
def test_a_jacket_open_over_a_black_shirt_is_told_from_an_apple_of_its_colour(  # type: ignore[no-untyped-def]
    scene_dir, scene_crops: list[np.ndarray]
) -> None:
    """At the prompts' 128 px tiles, a jacket in the dark red apple's colour open over a
    black shirt: a quarter of the chest has a hue. Weighed as shares of the whole chest, the
    jacket outweighs the apple on a third of its colour; as a colour distribution
    (``colours``), on most of it, while the black shirt outweighs none of the apple's."""
    scene = CarmaScene.open(scene_dir)
    small = tile(128)
    m = CropMeasurer()
    m.set_references([(o.id, small(o.image)) for o in scene.objects])
    jacket = clothing(object_colour(next(o.image for o in scene.objects if o.id == "object_1")), shirt=True)
    for crop in scene_crops[0:80:8]:
        m.measure(jacket(small(crop)), "jacket")
        m.measure(small(crop), "black")
    assert m.localizer is not None
    apple = m.localizer.histogram("object_1").reshape(-1)
    worn, black = m.clothes["jacket"], m.clothes["black"]
    shares, colours = worn.histogram(), worn.colours()
    assert shares is not None and colours is not None
    assert 0.1 < shares.sum() < 0.5  # the jacket: part of the chest
    # measured: 0.32 of the jacket's colour left out of the apple's as shares, 0.80 as colours
    assert colours[shares >= apple].sum() < 0.5
    assert colours[colours >= apple].sum() > 0.6
    shirt = black.colours()
    assert shirt is not None and apple[shirt >= apple].sum() < 0.01  # measured: 0.0
