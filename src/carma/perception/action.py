"""Action Detectors: per person, an action label per frame and a trigger when it changes.

Every detector has the same small shape: ``update(view) -> view`` returns the person view
with ``label`` and ``trigger`` set, ``reset()`` forgets all persons. Detectors are chosen
by name (``--detector recorded|pose``); a learned model (the paper's I3D-style network)
plugs in by registering another name.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from carma.errors import ConfigError
from carma.types import Frame, PersonView


class ActionDetector(ABC):
    """Consumes one person view per frame; returns it with ``label``/``trigger`` decided."""

    name: str = ""

    @abstractmethod
    def update(self, view: PersonView) -> PersonView:
        """Label this frame of one person; ``trigger`` true when the action changed."""

    def reset(self) -> None:  # noqa: B027 - stateless detectors need nothing
        """Forget every person's history."""


class RecordedDetector(ActionDetector):
    """The dataset's own detector output, as recorded: how the paper's experiments ran."""

    name = "recorded"

    def update(self, view: PersonView) -> PersonView:
        return view


DetectorFactory = Callable[[dict[str, Any]], ActionDetector]
_DETECTORS: dict[str, DetectorFactory] = {"recorded": lambda options: RecordedDetector()}
# Detectors in modules of their own, imported only when chosen (they pull in MediaPipe).
_LAZY = {"pose": "carma.perception.action_pose"}


def register_detector(name: str) -> Callable[[DetectorFactory], DetectorFactory]:
    def decorate(factory: DetectorFactory) -> DetectorFactory:
        _DETECTORS[name] = factory
        return factory

    return decorate


def detector_names() -> list[str]:
    return sorted({*_DETECTORS, *_LAZY})


def get_detector(name: str, **options: Any) -> ActionDetector:
    """The detector registered as ``name``; unknown names list the known ones."""
    if name not in _DETECTORS and name in _LAZY:
        importlib.import_module(_LAZY[name])
    factory = _DETECTORS.get(name)
    if factory is None:
        raise ConfigError(f"unknown action detector {name!r}; expected one of {', '.join(detector_names())}")
    detector = factory(options)
    detector.name = name
    return detector


class FrameDetector:
    """Applies a per-person detector to every person of a frame (``update(frame) -> frame``)."""

    def __init__(self, detector: ActionDetector) -> None:
        self.detector = detector

    def update(self, frame: Frame) -> Frame:
        return replace(frame, persons=tuple(self.detector.update(view) for view in frame.persons))

    def reset(self) -> None:
        self.detector.reset()


def pose_frame_detector() -> FrameDetector:
    """The ``pose`` detector over whole frames (for ``benchmarks/bench_perception.py``)."""
    return FrameDetector(get_detector("pose"))
