"""The lifecycle every single-image MediaPipe graph in carma shares: built on first use from
a model file the wheel bundles (never downloaded), serialised by a lock (a graph is not
re-entrant), counted, released by :meth:`LazyGraph.close` (a later call builds it again).

:func:`import_mediapipe` is how carma imports MediaPipe: the package imports
``matplotlib.pyplot`` for its drawing helpers (about 0.7 s of CPU, a third of MediaPipe's
import), which carma never calls; pyplot is then imported when one of them first uses it.
"""

from __future__ import annotations

import importlib
import sys
import threading
import types
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import PerceptionError

#: What to install for MediaPipe (the pose model, segmentation, hand landmarks).
EXTRA_HINT = "pip install 'carma-hri[perception]'"

#: The module MediaPipe imports at its own import and uses only in its plotting helpers.
PYPLOT = "matplotlib.pyplot"


class _DeferredModule(types.ModuleType):
    """Stands in for a module until one of its attributes is first read, then imports the
    real one (and from then on is only a forwarder to it)."""

    def __getattr__(self, attr: str) -> Any:
        if attr.startswith("__"):
            raise AttributeError(attr)
        if sys.modules.get(self.__name__) is self:
            del sys.modules[self.__name__]
        return getattr(importlib.import_module(self.__name__), attr)


def import_mediapipe() -> Any:
    """The ``mediapipe`` package, imported without importing ``matplotlib.pyplot`` along
    with it (see the module docstring); an ``ImportError`` when MediaPipe is not installed."""
    if "mediapipe" in sys.modules:
        return sys.modules["mediapipe"]
    stand_in = None
    if PYPLOT not in sys.modules:
        stand_in = sys.modules[PYPLOT] = _DeferredModule(PYPLOT)
    try:
        import mediapipe
    finally:
        # Whoever imports pyplot from now on gets the real module; MediaPipe's drawing
        # helpers keep the stand-in, which imports it on first use.
        if stand_in is not None and sys.modules.get(PYPLOT) is stand_in:
            del sys.modules[PYPLOT]
    return mediapipe


def bundled(*parts: str) -> Path:
    """A file under the installed ``mediapipe/modules`` folder (MediaPipe not installed: a
    :class:`PerceptionError` naming the extra to install)."""
    try:
        mp = import_mediapipe()
    except ImportError as e:
        raise PerceptionError(f"MediaPipe is not installed: {EXTRA_HINT}") from e
    return Path(mp.__file__).parent.joinpath("modules", *parts)


class LazyGraph:
    """Subclasses name their :attr:`models` (bundled files, checked before building) and
    build the graph in :meth:`_build`; :meth:`_process` runs it on a BGR image."""

    def __init__(self) -> None:
        self._graph: Any = None
        self._lock = threading.Lock()
        self.calls = 0

    def models(self) -> list[Path]:
        return []

    def _build(self) -> Any:
        raise NotImplementedError

    def _process(self, image: np.ndarray) -> Any:
        rgb = np.ascontiguousarray(image[:, :, ::-1])
        with self._lock:
            if self._graph is None:
                for model in self.models():
                    if not model.exists():
                        raise PerceptionError(
                            f"{model}: a bundled MediaPipe model is missing (reinstall: {EXTRA_HINT})"
                        )
                self._graph = self._build()
            self.calls += 1
            return self._graph.process(rgb)

    def close(self) -> None:
        with self._lock:
            if self._graph is not None:
                self._graph.close()
                self._graph = None
