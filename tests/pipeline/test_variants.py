"""The robustness variants: what each transform does to an image."""

from __future__ import annotations

import numpy as np

from carma.testing.variants import (
    VARIANTS,
    blur,
    compose,
    farther,
    jpeg,
    mirror,
    noise,
    resolution,
    white_balance,
)


def _image() -> np.ndarray:
    rng = np.random.default_rng(3)
    im = rng.integers(0, 256, (90, 120, 3), dtype=np.uint8)
    im[30:60, 40:80] = (20, 200, 220)
    return im


def test_every_variant_keeps_a_bgr_image() -> None:
    im = _image()
    for name, v in VARIANTS.items():
        for t in (v.crops, v.references):
            if t is None:
                continue
            out = t(im)
            assert out.dtype == np.uint8 and out.ndim == 3 and out.shape[2] == 3, name
    assert VARIANTS["original"].crops is None


def test_distance_keeps_the_size_and_shrinks_the_content() -> None:
    im = np.full((90, 120, 3), 200, np.uint8)
    im[30:60, 40:80] = (20, 200, 220)  # a 40 px wide yellow block
    out = farther(0.5)(im)
    assert out.shape == im.shape
    # The block is now half as wide, in the middle; the border is a flat, neutral grey.
    _, xs = np.nonzero((out[..., 2] > 180) & (out[..., 0] < 60))
    assert 19 <= xs.max() - xs.min() + 1 <= 21
    assert abs((xs.min() + xs.max()) / 2 - 60) <= 2
    assert np.ptp(out[0, 0]) == 0 and np.array_equal(out[0, 0], out[-1, -1])
    # Edge replication repeats the content's edge pixels into the border instead.
    streaks = farther(0.5, "replicate")(im)
    top, left = 22, 30  # where the 45x60 content starts
    assert np.array_equal(streaks[0, 0], streaks[top, left])


def test_resolution_white_balance_mirror_and_compose() -> None:
    im = _image()
    assert resolution(0.5)(im).shape == (45, 60, 3)
    warm = white_balance(0.8, 1.0, 1.15)(im).astype(np.int32)
    assert warm[..., 0].sum() < im[..., 0].astype(np.int32).sum()
    assert np.array_equal(mirror(mirror(im)), im)
    both = compose(resolution(0.5), mirror)(im)
    assert np.array_equal(both, mirror(resolution(0.5)(im)))


def test_noise_is_reproducible_and_degradations_change_pixels() -> None:
    im = _image()
    assert np.array_equal(noise(8)(im), noise(8)(im))
    assert not np.array_equal(noise(8)(im), im)
    assert np.abs(noise(8)(im).astype(np.int32) - im).mean() < 10
    assert not np.array_equal(jpeg(25)(im), im)
    assert blur(5)(im).std() < im.std()
