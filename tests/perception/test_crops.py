"""The crop measurement of the local reasoner on real scene_009 crops."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from carma.datasets import CarmaScene
from carma.errors import PerceptionError
from carma.perception.crops import CANONICAL_SCALE, REENCODED_GREY, CropMeasurer
from carma.testing.variants import clothing_like, farther, resolution

pytestmark = pytest.mark.dataset


def _crop(scene_dir: Path, t: float) -> np.ndarray:
    scene = CarmaScene.open(scene_dir)
    ref = min(scene.frames, key=lambda f: abs(f.timestamp - t))
    return ref.load().persons[0].crop


def _learnt_measurer(scene_dir: Path, scene: CarmaScene) -> CropMeasurer:
    """A measurer with the scene's references that has learnt the objects' sizes from ten
    crops before the right hand takes the yellow apple."""
    m = CropMeasurer()
    m.set_references([(o.id, o.image) for o in scene.objects])
    for t in np.linspace(1742756700.0, 1742756709.0, 10):
        m.measure(_crop(scene_dir, float(t)))
    return m


def test_measure_needs_references() -> None:
    with pytest.raises(PerceptionError, match="set_references"):
        CropMeasurer().measure(np.zeros((50, 50, 3), np.uint8))


@pytest.mark.parametrize("change", [resolution(0.5), farther(0.5), resolution(1.6)], ids=["half", "2x far", "1.6x"])
def test_every_crop_is_measured_at_the_persons_scale(scene_dir: Path, change) -> None:  # type: ignore[no-untyped-def]
    """Resolution and distance do not change the person's size in the measured crop, nor
    where the hands are relative to the shoulders."""
    scene = CarmaScene.open(scene_dir)
    crop = _crop(scene_dir, 1742756709.35)  # the right hand on the yellow apple
    m = CropMeasurer()
    m.set_references([(o.id, o.image) for o in scene.objects])
    a, b = m.measure(crop), m.measure(change(crop))
    assert a.hands.found and b.hands.found
    for x in (a, b):
        assert abs(x.hands.scale - CANONICAL_SCALE) <= 0.2 * CANONICAL_SCALE
    for ha in a.contents:
        hb = next(h for h in b.contents if h.side == ha.side)
        pa, pb = a.rel(ha.grasp), b.rel(hb.grasp)
        assert np.hypot(pa[0] - pb[0], pa[1] - pb[1]) < 0.3, (ha.side, pa, pb)  # pose noise on a small person


def test_a_warmer_camera_finds_the_same_hand_contents(scene_dir: Path) -> None:
    from carma.testing.variants import white_balance

    scene = CarmaScene.open(scene_dir)
    crop = _crop(scene_dir, 1742756709.35)
    m = _learnt_measurer(scene_dir, scene)
    plain = m.measure(crop)
    warm = m.measure(white_balance(0.8, 1.0, 1.15)(crop))

    def held(x):  # type: ignore[no-untyped-def]
        right = next(c for c in x.contents if c.side == "right")
        return max(right.shares, key=lambda o: right.shares[o])

    assert held(plain) == held(warm) == "object_2"


@pytest.mark.parametrize(
    ("change", "scene_share"),
    [
        (None, (0.85, 1.0)),  # the recorded crop: a few rows at its border may be padding
        (farther(0.5), (0.2, 0.3)),  # shrunk to half, flat grey around: a quarter is scene
        (farther(0.5, "replicate"), (0.2, 0.3)),  # edges replicated: streaks are no scene
        (farther(0.7), (0.4, 0.6)),
    ],
    ids=["recorded", "2x far flat", "2x far replicated", "1/0.7 far"],
)
def test_padding_is_told_from_the_scene(scene_dir: Path, change, scene_share: tuple[float, float]) -> None:  # type: ignore[no-untyped-def]
    from carma.perception.crops import content_mask

    crop = _crop(scene_dir, 1742756727.2)
    if change is not None:
        crop = change(crop)
    lo, hi = scene_share
    assert lo <= content_mask(crop).mean() <= hi


def test_lighting_is_normalised_from_the_scene_not_the_padding(scene_dir: Path) -> None:
    """The same crop with and without a wide grey border: the scene's pixels come out alike."""
    import cv2

    from carma.perception.colour import normalise_lighting
    from carma.perception.crops import content_mask

    crop = _crop(scene_dir, 1742756727.2)
    h, w = crop.shape[:2]
    padded = cv2.copyMakeBorder(crop, h // 2, h // 2, w // 2, w // 2, cv2.BORDER_CONSTANT, value=(127, 127, 127))
    mask = content_mask(padded)
    inner = normalise_lighting(padded, mask=mask)[h // 2 : h // 2 + h, w // 2 : w // 2 + w]
    plain = normalise_lighting(crop, mask=content_mask(crop))
    assert float(np.abs(inner.astype(int) - plain.astype(int)).mean()) < 6.0
    unmasked = normalise_lighting(padded)[h // 2 : h // 2 + h, w // 2 : w // 2 + w]
    assert float(np.abs(unmasked.astype(int) - plain.astype(int)).mean()) > float(
        np.abs(inner.astype(int) - plain.astype(int)).mean()
    )


@pytest.mark.slow
def test_object_sizes_are_learnt_per_person(scene_dir: Path) -> None:
    """An object on the table measures differently in the shoulder widths of a person near
    the camera and of one across the table: one person's crops teach nothing about the
    other's, and each learns its own from its own crops (here the same person at 0.8 of the
    resolution, who must learn the same sizes in shoulder widths)."""
    scene = CarmaScene.open(scene_dir)
    m = CropMeasurer()
    m.set_references([(o.id, o.image) for o in scene.objects])
    times = [float(t) for t in np.linspace(1742756700.0, 1742756716.0, 12)]
    for t in times:
        m.measure(_crop(scene_dir, t), "near")
    near = m.scale_of("near").calibration
    assert near, "the scene's objects are calibrated from one person's crops"
    assert m.scale_of("far").calibration == {}
    smaller = resolution(0.8)
    for t in times:
        m.measure(smaller(_crop(scene_dir, t)), "far")
    far = m.scale_of("far").calibration
    shared = sorted(set(near) & set(far))
    assert shared, (near, far)
    for obj in shared:
        assert abs(np.log(far[obj][0] / near[obj][0])) <= 2 * np.log(1.25), (obj, near[obj], far[obj])


@pytest.mark.slow
def test_clothes_of_an_objects_colour_do_not_set_its_size(scene_dir: Path) -> None:
    """A shirt or sleeve of an object's colour matches that object's reference well, and lies
    below the shoulders like the table: a size learnt there would be the clothes'. Clothes
    recoloured to each object's colour in turn leave every learnt size within the factor of
    the unchanged crops' (without telling the person apart, the black bowl learnt from an
    orange person's crops measured 0.113 shoulder widths squared against 0.057)."""
    scene = CarmaScene.open(scene_dir)
    refs = [(o.id, o.image) for o in scene.objects]
    times = [float(t) for t in np.linspace(1742756700.0, 1742756716.0, 12)]
    crops = [_crop(scene_dir, t) for t in times]

    def sizes(transform=None) -> dict[str, float]:
        m = CropMeasurer()
        try:
            m.set_references(refs)
            for c in crops:
                m.measure(transform(c) if transform else c, "p")
            return {o: c[0] for o, c in m.scale_of("p").calibration.items()}
        finally:
            m.close()

    unchanged = sizes()
    assert len(unchanged) >= 3, unchanged
    for i in range(len(refs)):
        recoloured = sizes(clothing_like(i)(scene_dir))
        assert recoloured, i
        for obj in set(recoloured) & set(unchanged):
            ratio = recoloured[obj] / unchanged[obj]
            assert abs(np.log(ratio)) <= 2 * np.log(1.25), (i, obj, recoloured[obj], unchanged[obj])


def _reencoded(image: np.ndarray, quality: int) -> np.ndarray:
    import cv2

    return cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], cv2.IMREAD_COLOR)


def _warmer(image: np.ndarray) -> np.ndarray:
    """Another camera's white balance: red up, blue down by a tenth."""
    gains = np.array([0.9, 1.0, 1.1])  # BGR
    return np.clip(image.astype(np.float64) * gains, 0, 255).astype(np.uint8)


def test_the_people_learnt_outlive_the_references_reencoded(scene_dir: Path) -> None:
    """Every recorded prompt mosaic carries its own JPEG copy of the reference tiles: the same
    camera and people, whose clothes and rolls are kept (a roll needs more crops than one
    prompt has); the objects' sizes are learnt afresh; other references start afresh."""
    scene = CarmaScene.open(scene_dir)
    refs = [(o.id, o.image) for o in scene.objects]
    m = CropMeasurer()
    m.set_references(refs)
    for t in np.linspace(1742756700.0, 1742756716.0, 12):
        m.measure(_crop(scene_dir, float(t)), "p")
    clothes, rolls = len(m.clothes["p"].crops), list(m.rolls["p"])
    assert clothes and len(rolls) == 12 and m.scale_of("p").calibration
    m.set_references([(i, _reencoded(a, 50)) for i, a in refs])  # 1.6-2.7 grey levels apart
    assert len(m.clothes["p"].crops) == clothes and m.rolls["p"] == rolls
    assert m.scale_of("p").calibration == {}
    m.measure(_crop(scene_dir, 1742756717.0), "p")
    assert len(m.rolls["p"]) == 13  # the next crop adds to what was learnt
    warm = [(i, _warmer(a)) for i, a in refs]
    apart = [float(np.mean(np.abs(w.astype(int) - a.astype(int)))) for (_, w), (_, a) in zip(warm, refs, strict=True)]
    assert min(apart) > REENCODED_GREY
    m.set_references(warm)
    assert m.clothes == {} and m.rolls == {}
    m.measure(_crop(scene_dir, 1742756717.0), "p")
    assert len(m.rolls["p"]) == 1
    m.set_references([(i, _warmer(a)) for i, a in refs[:-1]])  # one object fewer: another scene
    assert m.rolls == {}


@pytest.mark.slow
def test_a_colour_all_around_the_hand_is_no_held_object(scene_dir: Path) -> None:
    """The right hand on the yellow apple, then the same crop with a ring of the apple's colour
    painted around the hand, beyond the apple (clothes of that colour behind the hand): the
    colour that fills the surroundings is no evidence of a held object (the appearance match
    at the hand counts the object's colour around it against it)."""
    import cv2

    from carma.testing.variants import object_colour

    scene = CarmaScene.open(scene_dir)
    crop = _crop(scene_dir, 1742756709.35)
    m = _learnt_measurer(scene_dir, scene)
    plain = m.measure(crop)
    right = next(c for c in plain.contents if c.side == "right")
    assert right.shares["object_2"] >= 0.3
    sw = plain.hands.scale / plain.resample
    gx, gy = (v / plain.resample for v in right.grasp)
    lab = np.uint8([[object_colour(next(o.image for o in scene.objects if o.id == "object_2"))]])
    bgr = tuple(int(v) for v in cv2.cvtColor(lab, cv2.COLOR_LAB2BGR)[0, 0])
    painted = crop.copy()
    yy, xx = np.mgrid[0 : crop.shape[0], 0 : crop.shape[1]]
    d = np.hypot(xx - gx, yy - gy)
    painted[(d > 0.3 * sw) & (d < 0.6 * sw)] = bgr
    after = m.measure(painted)
    right = next(c for c in after.contents if c.side == "right")
    assert right.shares.get("object_2", 0.0) == 0.0, right.shares


def test_padding_rows_and_columns_are_found_in_any_shape() -> None:
    from carma.perception.crops import content_mask

    rng = np.random.default_rng(4)
    scene = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    padded = np.concatenate([np.repeat(scene[:1], 6, axis=0), scene], axis=0)  # 6 replicated rows on top
    padded = np.concatenate([padded, np.repeat(padded[:, -1:], 5, axis=1)], axis=1)  # 5 columns at the right
    mask = content_mask(padded)
    assert mask.shape == (46, 55)
    assert not mask[:5].any() and mask[6:, :50].all() and not mask[:, 51:].any()
    for shape in ((1, 5, 3), (5, 1, 3), (1, 1, 3)):  # nothing to compare: all scene
        assert content_mask(rng.integers(0, 256, shape, dtype=np.uint8)).all()


def test_pale_clothes_do_not_set_the_crops_gamma(scene_dir: Path) -> None:
    """Clothes as pale as the plate fill half the person's crop. The gamma comes from the
    room behind the person, so the face keeps the saturation it has above dark clothes (read
    off the whole crop, the pale clothes raised the median, the gamma brought it down and
    saturated every colour: skin then took the yellow apple's colour in the hand)."""
    import cv2

    from carma.perception.hands import NOSE

    scene = CarmaScene.open(scene_dir)
    crop = _crop(scene_dir, 1742756709.35)
    pale = clothing_like(4)(scene_dir)(crop)
    m = CropMeasurer()
    m.set_references([(o.id, o.image) for o in scene.objects])

    def face_saturation(x) -> float:  # type: ignore[no-untyped-def]
        assert x.hands.found and x.hands.keypoints is not None
        nx, ny = x.hands.keypoints[NOSE, :2]
        disc = np.zeros(x.hsv.shape[:2], np.uint8)
        cv2.circle(disc, (int(nx), int(ny)), int(0.15 * x.sw), (1,), -1)
        return float(np.median(x.hsv[..., 1][disc > 0]))

    dark_face, pale_face = face_saturation(m.measure(crop, "dark")), face_saturation(m.measure(pale, "pale"))
    assert abs(pale_face - dark_face) <= 12, (dark_face, pale_face)
