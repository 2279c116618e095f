"""Masked NCC by shared spectra against OpenCV's masked matchTemplate, which it replaces."""

from __future__ import annotations

import numpy as np
import pytest

from carma.perception.correlate import ImageSpectra, MaskedTemplate

cv2 = pytest.importorskip("cv2")


def _disc(h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[:h, :w]
    return (((yy - h / 2 + 0.5) / (h / 2)) ** 2 + ((xx - w / 2 + 0.5) / (w / 2)) ** 2 <= 1.0).astype(np.float32)


@pytest.mark.parametrize(("shape", "tshape"), [((120, 97), (21, 27)), ((64, 64), (28, 28)), ((301, 250), (25, 9))])
def test_equals_opencv_masked_ccoeff_normed_on_textured_images(shape: tuple[int, int], tshape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape) + sum(tshape))
    image = cv2.GaussianBlur(rng.integers(0, 256, shape, dtype=np.uint8), (5, 5), 1.5)
    y, x = 17, 11
    template = image[y : y + tshape[0], x : x + tshape[1]].copy()
    mask = _disc(*tshape)
    expected = cv2.matchTemplate(image, template, cv2.TM_CCOEFF_NORMED, mask=mask)
    got = ImageSpectra(image).ncc(MaskedTemplate.of(template, mask))
    assert got.shape == expected.shape
    assert np.abs(got - expected).max() < 1e-3
    assert np.unravel_index(np.argmax(got), got.shape) == (y, x)  # the template's own place
    assert got[y, x] == pytest.approx(1.0, abs=1e-5)


def test_spectra_are_shared_by_templates_and_do_not_change() -> None:
    rng = np.random.default_rng(3)
    image = cv2.GaussianBlur(rng.integers(0, 256, (90, 80), dtype=np.uint8), (3, 3), 1.0)
    spectra = ImageSpectra(image)
    a = MaskedTemplate.of(image[5:25, 5:30], _disc(20, 25))
    b = MaskedTemplate.of(image[40:52, 30:41], np.ones((12, 11), np.float32))
    first = spectra.ncc(a)
    spectra.ncc(b)
    assert np.array_equal(spectra.ncc(a), first)


def test_a_flat_window_or_template_matches_nothing() -> None:
    image = np.full((60, 70), 128, np.uint8)
    image[30:, 35:] = np.random.default_rng(1).integers(0, 256, (30, 35), dtype=np.uint8)
    template = image[35:50, 40:58].copy()
    ncc = ImageSpectra(image).ncc(MaskedTemplate.of(template, np.ones((15, 18), np.float32)))
    assert np.all(np.isfinite(ncc))
    assert np.all(ncc[:10, :10] == 0.0)  # the flat corner: no correlation, where OpenCV divides by zero
    flat = MaskedTemplate.of(np.full((15, 18), 90, np.uint8), np.ones((15, 18), np.float32))
    assert not ImageSpectra(image).ncc(flat).any()


def test_a_template_larger_than_the_image_is_refused() -> None:
    with pytest.raises(ValueError, match="larger than the image"):
        ImageSpectra(np.zeros((10, 10), np.uint8)).ncc(MaskedTemplate.of(np.zeros((12, 5)), np.ones((12, 5))))


def test_the_halves_share_the_pieces_and_equal_each_half_on_its_own() -> None:
    rng = np.random.default_rng(7)
    image = cv2.GaussianBlur(rng.integers(0, 256, (110, 130), dtype=np.uint8), (5, 5), 1.5)
    template = image[20:43, 31:58].copy()
    mask = _disc(23, 27)
    th, tw = mask.shape
    lower, upper, right, left = (mask.copy() for _ in range(4))
    lower[: th // 2] = 0
    upper[th // 2 :] = 0
    right[:, : tw // 2] = 0
    left[:, tw // 2 :] = 0
    family = MaskedTemplate.with_halves(template, mask)
    assert len(family.pieces) == 3  # three pieces' transforms serve five masks
    spectra = ImageSpectra(image)
    got = spectra.ncc_members(family)
    assert len(got) == 5
    for member, own_mask in zip(got, (mask, lower, upper, right, left), strict=True):
        alone = spectra.ncc(MaskedTemplate.of(template, own_mask))
        assert np.abs(member - alone).max() < 1e-6
        expected = cv2.matchTemplate(image, template, cv2.TM_CCOEFF_NORMED, mask=own_mask)
        assert np.abs(member - expected).max() < 1e-3
    assert got[0][20, 31] == pytest.approx(1.0, abs=1e-5)
    assert np.array_equal(got[0], spectra.ncc(family))  # ncc() is the whole mask's


def test_a_flat_half_matches_nothing_while_the_rest_still_does() -> None:
    rng = np.random.default_rng(5)
    image = cv2.GaussianBlur(rng.integers(0, 256, (80, 90), dtype=np.uint8), (3, 3), 1.0)
    template = image[10:30, 12:36].copy()
    template[:10] = 77  # the upper half one grey level
    got = ImageSpectra(image).ncc_members(MaskedTemplate.with_halves(template, np.ones((20, 24), np.float32)))
    assert not got[2].any()  # upper: flat
    assert got[1][10, 12] == pytest.approx(1.0, abs=1e-5)  # lower: textured, at its own place
    assert all(np.all(np.isfinite(g)) for g in got)
