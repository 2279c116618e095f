"""The lifecycle every single-image MediaPipe graph in carma shares: built on first use from
a model file the wheel bundles (never downloaded), serialised by a lock (a graph is not
re-entrant), counted, released by :meth:`LazyGraph.close` (a later call builds it again).

:func:`import_mediapipe` is how carma imports MediaPipe: the package imports
``matplotlib.pyplot`` for its drawing helpers (about 0.7 s of CPU, a third of MediaPipe's
import, and 0.2 s more for the ``matplotlib`` package under it), which carma never calls;
both are then imported when one of them first uses pyplot.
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

#: The module MediaPipe imports at its own import and uses only in its plotting helpers,
#: and its package (imported by ``import matplotlib.pyplot`` first).
PYPLOT = "matplotlib.pyplot"
PLOTTING = "matplotlib"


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
    stand_ins: dict[str, _DeferredModule] = {}
    if PYPLOT not in sys.modules:
        stand_ins[PYPLOT] = _DeferredModule(PYPLOT)
        if PLOTTING not in sys.modules:
            # `import matplotlib.pyplot as plt` reads `pyplot` off the package: the package's
            # stand-in hands out pyplot's, and no other of its attributes is read meanwhile.
            stand_ins[PLOTTING] = _DeferredModule(PLOTTING)
            stand_ins[PLOTTING].pyplot = stand_ins[PYPLOT]  # type: ignore[attr-defined]
    sys.modules.update(stand_ins)
    try:
        import mediapipe
    finally:
        # Whoever imports matplotlib from now on gets the real modules; MediaPipe's drawing
        # helpers keep pyplot's stand-in, which imports it on first use.
        for name, stand_in in stand_ins.items():
            if sys.modules.get(name) is stand_in:
                del sys.modules[name]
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
