"""The content-keyed image cache shared by the hand detector and the crop measurer."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from carma.perception.imagecache import ImageCache, image_key


def _image(value: int, shape: tuple[int, ...] = (8, 6, 3)) -> np.ndarray:
    return np.full(shape, value, np.uint8)


def test_same_pixels_hit_whatever_array_holds_them() -> None:
    cache: ImageCache[int] = ImageCache(4)
    calls: list[int] = []

    def compute(im: np.ndarray) -> int:
        calls.append(1)
        return int(im.sum())

    a = _image(3)
    assert cache.get(a, compute) == cache.get(a.copy(), compute) == int(a.sum())
    assert len(calls) == 1 and (cache.hits, cache.misses) == (1, 1)
    # A view that is not contiguous has the same content key as its copy.
    big = np.zeros((8, 12, 3), np.uint8)
    assert image_key(big[:, ::2]) == image_key(np.ascontiguousarray(big[:, ::2]))


def test_shape_is_part_of_the_key() -> None:
    assert image_key(_image(0, (8, 6, 3))) != image_key(_image(0, (6, 8, 3)))


def test_least_recently_used_goes_first() -> None:
    cache: ImageCache[int] = ImageCache(2)
    for v in (1, 2):
        cache.get(_image(v), lambda im: int(im[0, 0, 0]))
    cache.get(_image(1), lambda im: -1)  # a hit: 1 is now the most recent
    cache.get(_image(3), lambda im: 3)  # evicts 2
    assert len(cache) == 2
    assert cache.get(_image(2), lambda im: -2) == -2  # recomputed
    assert cache.get(_image(3), lambda im: -3) == 3  # still there


def test_threads_get_one_answer() -> None:
    cache: ImageCache[int] = ImageCache(8)
    results: list[int] = []

    def work() -> None:
        for v in range(20):
            results.append(cache.get(_image(v % 5), lambda im: int(im[0, 0, 0]) * 10))

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(set(results)) == [0, 10, 20, 30, 40] and len(results) == 80


def test_size_must_be_positive() -> None:
    with pytest.raises(ValueError, match="cache size"):
        ImageCache(0)
