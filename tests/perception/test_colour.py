"""Colour constancy: the table is the white reference, for any camera balance."""

from __future__ import annotations

import numpy as np
import pytest

from carma.perception.colour import MAX_GAIN, balance, normalise_lighting, white_gains
from carma.testing.variants import white_balance


def _table_scene() -> np.ndarray:
    """A white table (bottom half), a grey wall, a red and a yellow fruit, a dark sleeve."""
    im = np.full((120, 160, 3), 110, np.uint8)
    im[60:] = (225, 225, 225)
    im[75:95, 30:50] = (40, 40, 170)  # red (BGR)
    im[75:95, 90:110] = (40, 200, 220)  # yellow
    im[20:60, 60:100] = (30, 30, 30)
    return im


@pytest.mark.parametrize("gains", [(0.8, 1.0, 1.15), (1.15, 1.0, 0.85), (1.0, 0.9, 1.0)])
def test_a_colour_cast_is_undone_from_the_table(gains: tuple[float, float, float]) -> None:
    scene = _table_scene()
    cast = white_balance(*gains)(scene)
    fixed = balance(cast).astype(np.float32)
    table = fixed[100:, :].reshape(-1, 3).mean(axis=0)
    assert np.ptp(table) <= 3.0  # neutral again
    # The fruit keep their hue relationship to the table: red stays red, yellow yellow.
    red, yellow = fixed[85, 40], fixed[85, 100]
    assert red[2] > 2 * red[0] and yellow[1] > 2 * yellow[0]
    # ... and land near the uncast colours, up to the common brightness gain.
    ratio = fixed[85, 40] / np.maximum(scene[85, 40].astype(np.float32), 1)
    assert np.ptp(ratio[1:]) < 0.15


def test_a_burnt_out_table_counts_as_white() -> None:
    scene = _table_scene()
    scene[60:] = 255
    assert np.allclose(white_gains(scene), 1.0, atol=0.01)


def test_a_bright_coloured_backdrop_does_not_set_the_white() -> None:
    """A large, warm, mid-bright area (a wooden wall) must not be taken for the table."""
    scene = _table_scene()
    scene[:60] = (90, 120, 170)
    g = white_gains(scene)
    assert np.allclose(g, 1.0, atol=0.02)


def test_gains_are_bounded_and_flat_images_pass_unchanged() -> None:
    blue = np.zeros((40, 40, 3), np.uint8)
    blue[..., 0] = 200
    blue[..., 1:] = 60
    assert white_gains(blue).max() <= MAX_GAIN + 1e-6
    assert white_gains(blue).min() >= 1 / MAX_GAIN - 1e-6
    flat = np.full((30, 30, 3), 128, np.uint8)
    assert np.array_equal(normalise_lighting(flat), flat)
    dark = np.full((30, 30, 3), 5, np.uint8)
    assert np.allclose(white_gains(dark), 1.0)


def test_balance_scales_each_channel_by_its_gain_on_any_view() -> None:
    """The gains are applied per channel and clipped, pixel for pixel, also to a strided view
    of a larger image and with a mask for the statistics."""
    cast = white_balance(0.8, 1.0, 1.3)(_table_scene())
    view = cast[::2, 1::3]
    mask = np.zeros(view.shape[:2], bool)
    mask[5:, 3:] = True
    for image, m in ((cast, None), (view, None), (view, mask)):
        gains = white_gains(image, m)
        assert not np.allclose(gains, 1.0, atol=0.01)
        expected = np.clip(image.astype(np.float32) * gains, 0, 255).astype(np.uint8)
        assert np.array_equal(balance(image, m), expected)


def test_the_gamma_is_read_off_the_room_not_the_persons_clothes() -> None:
    """A pale shirt filling a quarter of the crop raises its median; read off the room
    (``levels``), the gamma and so every colour stay as they are with a dark shirt, and a
    person's typical level (``typical``) replaces one crop's."""
    dark = np.full((120, 160, 3), 110, np.uint8)  # the wall
    dark[80:] = (225, 225, 225)  # the table
    dark[90:105, 90:110] = (40, 200, 220)  # a yellow fruit
    dark[40:80, :20] = (30, 30, 30)  # a dark chair
    dark[40:80, 20:140] = (35, 30, 30)  # a dark shirt
    pale = dark.copy()
    pale[40:80, 20:140] = (200, 185, 170)  # a pale one
    room = np.ones(dark.shape[:2], bool)
    room[40:80, 20:140] = False
    a = normalise_lighting(dark, levels=room)
    b = normalise_lighting(pale, levels=room)
    assert np.array_equal(a[room], b[room])
    # Read off the whole crop, the pale shirt darkens (and saturates) the room and the fruit.
    c = normalise_lighting(pale)
    assert int(c[95, 100].astype(int).sum()) < int(a[95, 100].astype(int).sum()) - 30
    assert int(c[10, 10, 0]) < int(a[10, 10, 0]) - 30
    # The level handed on is the one used: a brighter typical level darkens the crop.
    seen: list[float] = []
    d = normalise_lighting(dark, levels=room, typical=lambda m: seen.append(m) or 0.6)
    assert len(seen) == 1 and 0.0 < seen[0] < 0.6
    assert int(d[10, 10, 0]) < int(a[10, 10, 0]) - 20
