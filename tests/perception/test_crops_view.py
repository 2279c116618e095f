"""What the crop measurement learns from the view itself, on real scene_009 crops: which way
is down (a camera on its side), whose body covers a place (another person's arm too), and
whether a place still shows an object's colour."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from carma.datasets import CarmaScene
from carma.datasets.carma import read_image
from carma.perception.crops import CropMeasurer
from carma.perception.crops_types import CropMeasurement, body_frame
from carma.perception.crops_view import (
    ROLL_NOISE,
    ROLL_QUORUM,
    TABLE_LINE,
    VIEW_NOISE,
    VIEW_QUORUM,
    VIEW_RETURN,
    foreshortening,
    person_roll,
    upright_view,
)
from carma.perception.handmarks import HandLandmarker
from carma.perception.hands import L_SHOULDER, R_SHOULDER, HandDetector
from carma.testing.variants import arm_from_scene, from_above, turn


def _references(scene_dir: Path) -> list[tuple[str, np.ndarray]]:
    return [(o.id, read_image(o.path)) for o in CarmaScene.open(scene_dir).objects]


def test_a_crop_on_its_side_is_measured_upright(scene_crops: list[np.ndarray]) -> None:
    crop = scene_crops[40]
    detector = HandDetector()
    try:
        upright = detector.detect(crop)
        assert upright.keypoints is not None
        # Upright already: nothing turned, the very same image.
        same, obs = upright_view(crop, upright)
        assert same is crop and obs is upright
        for k in (1, 3):  # turned 90 degrees either way
            turned = np.ascontiguousarray(np.rot90(crop, k))
            seen = detector.detect(turned)
            assert seen.found
            back, obs = upright_view(turned, seen)
            assert np.array_equal(back, crop)
            assert obs.keypoints is not None
            # The pose found on the turned crop, turned back, lies on the upright pose.
            for j in (L_SHOULDER, R_SHOULDER):
                err = np.hypot(*(obs.keypoints[j, :2] - upright.keypoints[j, :2])) / upright.scale
                assert err < 0.15, (k, j, err)
    finally:
        detector.close()


def test_body_frame_turns_an_offset_along_the_persons_down() -> None:
    """A person rolled 30 degrees (clockwise on screen): a point straight below their
    shoulders along their body is straight "down" in their frame, and pixel() undoes rel()."""
    roll = np.radians(30.0)
    down = (-np.sin(roll), np.cos(roll))  # the person's down, in pixels
    assert np.allclose(body_frame(down[0], down[1], roll), (0.0, 1.0))
    assert body_frame(3.0, -2.0, 0.0) == (3.0, -2.0)
    from carma.perception.hands import HandObservation

    obs = HandObservation((200, 200), scale=50.0, shoulders=(100.0, 60.0), found=True)
    a = CropMeasurement(obs, (), {}, np.zeros((1, 1, 3)), np.zeros((1, 1, 3)), roll=roll)
    assert np.allclose(a.rel((100.0 + 50.0 * down[0], 60.0 + 50.0 * down[1])), (0.0, 1.0))
    assert np.allclose(a.pixel(a.rel((37.0, 151.0))), (37.0, 151.0))
    # A view from above shows depths shorter: rel gives them as the nominal view would.
    short = CropMeasurement(obs, (), {}, np.zeros((1, 1, 3)), np.zeros((1, 1, 3)), roll=roll, depth_factor=0.5)
    assert np.allclose(short.rel((100.0 + 50.0 * down[0], 60.0 + 50.0 * down[1])), (0.0, 2.0))
    assert np.allclose(short.pixel(short.rel((37.0, 151.0))), (37.0, 151.0))


def test_the_view_is_the_persons_typical_table_line() -> None:
    assert foreshortening([0.6] * (VIEW_QUORUM - 1)) == 1.0  # too few crops yet
    assert foreshortening([TABLE_LINE * 1.1] * VIEW_QUORUM) == 1.0  # within the pose's error
    assert foreshortening([TABLE_LINE * 1.6] * VIEW_QUORUM) == 1.0  # never from below the table
    lines = [0.2, 0.7, 0.7, 0.7, 0.7, 3.0]  # one table missed, one found far away: the median
    assert foreshortening(lines) == pytest.approx(0.7 / TABLE_LINE)
    assert 0.7 / TABLE_LINE < 1.0 / VIEW_NOISE


def test_a_view_once_taken_stays_while_the_median_drifts_near_its_bound() -> None:
    """The camera does not move: a median of 0.75-0.80 (jacket + seen from above) crossing
    1 / VIEW_NOISE must not flip every depth by the whole correction between prompts."""
    near = TABLE_LINE * 1.02 / VIEW_NOISE  # just within the nominal view's error
    assert foreshortening([near] * VIEW_QUORUM) == 1.0  # not taken from the nominal view ...
    assert foreshortening([near] * VIEW_QUORUM, taken=0.75) == pytest.approx(near / TABLE_LINE)  # ... kept once taken
    back = TABLE_LINE / VIEW_RETURN**0.5  # back within VIEW_RETURN of the nominal line
    assert foreshortening([back] * VIEW_QUORUM, taken=0.75) == 1.0


def test_the_measurer_keeps_a_persons_view_near_its_bound() -> None:
    m = CropMeasurer()
    near = TABLE_LINE * 1.02 / VIEW_NOISE
    for line in [0.7] * VIEW_QUORUM:
        assert m._view("p", line) in (1.0, pytest.approx(0.7 / TABLE_LINE))
    assert m.current_view("p")[1] == pytest.approx(0.7 / TABLE_LINE)
    for _ in range(3 * VIEW_QUORUM):
        m._view("p", near)  # the median drifts past the bound
    assert m.current_view("p")[1] == pytest.approx(near / TABLE_LINE)
    assert m._view("q", near) == 1.0 and m.current_view("q")[1] == 1.0  # another person: their own


@pytest.mark.slow
def test_a_table_seen_from_above_is_learnt_from_where_it_begins(scene_dir: Path, scene_crops: list[np.ndarray]) -> None:
    """On scene_009's crops the table begins about a shoulder width below the shoulders
    (the nominal view: no correction); brought closer to them (a camera looking down, here
    to 0.45 of the depths), the person's depth factor is learnt below 1."""
    m = CropMeasurer()
    m.set_references(_references(scene_dir))
    above = from_above(0.45)
    try:
        tops = []
        for crop in scene_crops[20:80:6]:
            front, top = m.measure(crop, "front"), m.measure(above(crop), "above")
            tops.append(top)
        lines, squashed = m.table_lines["front"], m.table_lines["above"]
        assert len(lines) >= VIEW_QUORUM and len(squashed) >= VIEW_QUORUM
        assert abs(np.log(np.median(lines) / TABLE_LINE)) < np.log(VIEW_NOISE)
        assert front.depth_factor == 1.0
        assert np.median(squashed) < 0.7 * np.median(lines)
        assert 0.45 < top.depth_factor < 1.0 / VIEW_NOISE
        # The first crop was measured before the view was learnt; read in the view learnt
        # since, its depths are stretched back as the newest crop's are.
        first = tops[0]
        assert first.depth_factor == 1.0
        roll, depth = m.current_view("above")
        assert roll == 0.0 and depth == top.depth_factor
        again = first.in_view(roll, depth)
        point = (first.hands.shoulders[0], first.hands.shoulders[1] + first.hands.scale)  # 1 sw below
        assert first.rel(point)[1] == pytest.approx(1.0)
        assert again.rel(point)[1] == pytest.approx(1.0 / depth)
        assert again.pixel(again.rel(point)) == pytest.approx(point)
        assert m.current_view("front") == (0.0, 1.0)
    finally:
        m.close()


@pytest.mark.slow
def test_the_persons_typical_size_is_their_median_over_their_crops(
    scene_dir: Path, scene_crops: list[np.ndarray]
) -> None:
    """Per person, the shoulder width of every crop with a pose, measured once per crop;
    no typical size before SIZE_QUORUM crops."""
    from carma.perception.crops import SIZE_QUORUM
    from carma.testing.variants import farther

    crops = scene_crops[20 : 20 + 4 * (SIZE_QUORUM + 2) : 4]
    m = CropMeasurer()
    m.set_references(_references(scene_dir))
    try:
        for i, crop in enumerate(crops):
            m.measure(crop, "near")
            m.measure(crop, "near")  # the same crop again: counted once
            m.measure(farther(0.5)(crop), "far")
            if i < SIZE_QUORUM - 1:
                assert m.typical_size("near") is None
        near, far = m.typical_size("near"), m.typical_size("far")
        assert near is not None and far is not None
        assert len(m.sizes["near"]) <= len(crops)
        assert far == pytest.approx(0.5 * near, rel=0.2)
    finally:
        m.close()


@pytest.mark.slow
def test_the_persons_roll_is_learnt_from_their_crops(scene_dir: Path, scene_crops: list[np.ndarray]) -> None:
    """The person's roll is their median over their crops: about -30 degrees (clockwise
    positive) for the crops turned 30 degrees counter-clockwise, none (within ROLL_NOISE, a
    lean) for the upright ones; none either before ROLL_QUORUM crops agree."""
    detector = HandDetector()
    try:
        upright = person_roll(detector.detect(scene_crops[40]))
        rolled = person_roll(detector.detect(turn(30)(scene_crops[40])))
    finally:
        detector.close()
    assert upright is not None and rolled is not None
    assert abs(np.degrees(upright)) < ROLL_NOISE
    assert abs(np.degrees(rolled) + 30.0) < 8.0
    m = CropMeasurer()
    m.set_references(_references(scene_dir))
    try:
        rolls = []
        for crop in scene_crops[20:80:10]:
            a, b = m.measure(crop, "upright"), m.measure(turn(30)(crop), "rolled")
            rolls.append(b.roll)
        assert a.roll == 0.0
        assert rolls[: ROLL_QUORUM - 1] == [0.0] * (ROLL_QUORUM - 1)  # too few crops yet
        assert abs(np.degrees(rolls[-1]) + 30.0) < 8.0
        # What the crops measured first are read in at decision time: the roll learnt since.
        assert m.current_view("rolled")[0] == rolls[-1]
        assert m.current_view("upright")[0] == 0.0
        assert len(m.rolls["rolled"]) == 6
    finally:
        m.close()


def test_hand_landmarker_finds_another_persons_hand(scene_dir: Path, scene_crops: list[np.ndarray]) -> None:
    crop = scene_crops[110]
    marks = HandLandmarker()
    try:
        own = marks.hands(crop)
        with_arm = marks.hands(arm_from_scene("left")(scene_dir)(crop))
        assert all(h.shape == (21, 2) for h in own + with_arm)
        # The composed arm's hand is found at the crop's left edge, besides the person's own.
        assert len(with_arm) == len(own) + 1
        assert min(float(h[:, 0].mean()) for h in with_arm) < 0.2 * crop.shape[1]
    finally:
        marks.close()


def test_covered_and_colour_at_tell_a_hidden_place_from_an_empty_one(
    scene_dir: Path, scene_crops: list[np.ndarray]
) -> None:
    measurer = CropMeasurer()
    try:
        measurer.set_references(_references(scene_dir))
        crop = scene_crops[40]
        for earlier in scene_crops[25:40]:
            measurer.measure(earlier)  # the scene's scale is learnt from crops before
        plain = measurer.measure(crop)
        # The lying orange (object_4): its place shows its colour; the bare table beside it
        # does not, and no body covers it (the segmentation, which spills onto the table
        # around the person, may lump a dark object lying there with the body: "covered"
        # then vetoes "taken", the cautious side).
        loc = plain.locations.get("object_4")
        assert loc is not None
        orange = plain.rel(loc.centre)
        assert (measurer.colour_at(plain, "object_4", orange, 0.15) or 0.0) >= 0.3
        table = (orange[0], orange[1] + 0.45)
        assert (measurer.colour_at(plain, "object_4", table, 0.15) or 0.0) < 0.05
        assert measurer.covered(plain, table, 0.15) < 0.1
        # The person's own shirt is a body; so is another person's arm composed in at the left.
        assert measurer.covered(plain, (0.0, 0.6), 0.15) > 0.9
        armed = measurer.measure(arm_from_scene("left")(scene_dir)(crop))
        assert armed.image is not None and plain.image is not None
        ys, xs = np.nonzero(np.abs(armed.image.astype(int) - plain.image.astype(int)).sum(axis=2) > 60)
        assert len(xs) > 0
        inside = armed.rel((float(np.median(xs)), float(np.median(ys))))
        assert measurer.covered(armed, inside, 0.1) > 0.5
        # A place off the crop (a remembered rest the crop no longer shows) says nothing.
        off = (-50.0, 50.0)
        assert measurer.covered(plain, off, 0.15) == 0.0
        assert measurer.colour_at(plain, "object_4", off, 0.15) is None
        # Achromatic objects have no colour to look for.
        assert measurer.colour_at(plain, "object_3", orange, 0.15) is None
    finally:
        measurer.close()


def test_a_place_known_roughly_is_searched_and_weighed_by_the_objects_own_colour(
    scene_dir: Path, scene_crops: list[np.ndarray]
) -> None:
    """Where a hand held an object is off its centre by up to its radius: the best disc
    about it finds the object; the bare table stays bare however far one looks about it.
    Shares are over what the object itself shows of its colour: a dark apple less than an
    orange."""
    measurer = CropMeasurer()
    try:
        localizer = measurer.set_references(_references(scene_dir))
        own = {t.object_id: localizer.own_colour(t.object_id) for t in localizer.templates if t.chromatic}
        assert all(0.0 < v <= 1.0 for v in own.values())
        assert own["object_1"] < own["object_4"]  # the dark red apple shows its hue on less of itself
        for earlier in scene_crops[25:40]:
            measurer.measure(earlier)
        plain = measurer.measure(scene_crops[40])
        loc = plain.locations.get("object_4")
        assert loc is not None
        orange = plain.rel(loc.centre)
        beside = (orange[0] + 0.12, orange[1] - 0.08)
        at = measurer.colour_at(plain, "object_4", beside, 0.15) or 0.0
        found = measurer.colour_at(plain, "object_4", beside, 0.15, search_sw=0.15) or 0.0
        assert found >= 0.3 and found > at
        assert found >= (measurer.colour_at(plain, "object_4", orange, 0.15) or 0.0) - 1e-6
        table = (orange[0], orange[1] + 0.45)
        assert (measurer.colour_at(plain, "object_4", table, 0.15, search_sw=0.1) or 0.0) < 0.05
    finally:
        measurer.close()


def test_another_persons_hand_is_told_from_the_owners(scene_dir: Path) -> None:
    """A second arm composed in at the right while the person's left hand is out of view:
    the pose puts the left wrist on that hand, whose forearm does not continue the pose's."""
    scene = CarmaScene.open(scene_dir)
    crop = next(f.persons[0].crop for f in scene.iter_frames() if f.persons and abs(f.timestamp - 1742756712.29) < 0.05)
    measurer = CropMeasurer()
    try:
        measurer.set_references(_references(scene_dir))
        plain = measurer.measure(crop)
        armed = measurer.measure(arm_from_scene("right")(scene_dir)(crop))
        for a in (plain, armed):
            right = next(c for c in a.contents if c.side == "right")
            assert not measurer.bodies.foreign_hand_near(a, a.rel(right.grasp), 0.15)  # the owner's own
        left = next(c for c in armed.contents if c.side == "left")
        assert left.grasp[0] > 0.8 * crop.shape[1] * armed.resample  # on the composed hand
        assert measurer.bodies.foreign_hand_near(armed, armed.rel(left.grasp), 0.15)
    finally:
        measurer.close()
