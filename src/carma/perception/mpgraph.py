"""The lifecycle every single-image MediaPipe graph in carma shares: built on first use from
a model file the wheel bundles (never downloaded), serialised by a lock (a graph is not
re-entrant), counted, released by :meth:`LazyGraph.close` (a later call builds it again)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from carma.errors import PerceptionError
from carma.perception.pose import EXTRA_HINT


def bundled(*parts: str) -> Path:
    """A file under the installed ``mediapipe/modules`` folder (MediaPipe not installed: a
    :class:`PerceptionError` naming the extra to install)."""
    try:
        import mediapipe as mp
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
