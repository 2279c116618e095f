"""Results of a computation on an image, kept by the image's content.

The pipeline shows each person crop in up to four prompts (the window), and the local
reasoner and the ``pose`` detector see the same crop again: keyed by the pixels (BLAKE2b of
the bytes, and the shape), the second to fourth look are free, whatever object holds the
array. Least recently used entries go first; thread-safe. Only for computations that depend
on the pixels alone (deterministic), which is what makes a content key correct.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Generic, TypeVar

import numpy as np

V = TypeVar("V")


def image_key(image: np.ndarray) -> str:
    """The content key of an image: its bytes' hash and its shape."""
    return hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=16).hexdigest() + str(image.shape)


class ImageCache(Generic[V]):
    """At most ``size`` results of ``compute(image)`` by :func:`image_key`."""

    def __init__(self, size: int = 64) -> None:
        if size < 1:
            raise ValueError(f"cache size must be >= 1, got {size}")
        self.size = size
        self._entries: OrderedDict[str, V] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, image: np.ndarray, compute: Callable[[np.ndarray], V], tag: str = "") -> V:
        """The cached result for ``image`` (and ``tag``: what else the result depends on), else
        ``compute(image)``, kept. ``compute`` runs outside the cache's lock (two threads may
        compute one image at once: same result)."""
        key = image_key(image) + tag
        with self._lock:
            if key in self._entries:
                self._entries.move_to_end(key)
                self.hits += 1
                return self._entries[key]
            self.misses += 1
        value = compute(image)
        with self._lock:
            self._entries[key] = value
            self._entries.move_to_end(key)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return value

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()
