"""Action Detectors: per person, an action label per frame and a trigger when it changes.

Every detector has the same small shape: ``update(view) -> view`` returns the person view
with ``label`` and ``trigger`` set, ``reset()`` forgets all persons. Detectors are chosen
by name (``--detector recorded|pose``); a learned model (the paper's I3D-style network)
plugs in by registering another name.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import replace
from typing import Any, TypeVar

from carma.registry import NoOptions, Registry
from carma.types import Frame, PersonView

F = TypeVar("F", bound=Callable[..., Any])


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


#: Every action detector by name; those in modules of their own are imported only when chosen
#: (they pull in MediaPipe).
DETECTORS: Registry[ActionDetector] = Registry("action detector", builtin={"pose": "carma.perception.action_pose"})


@DETECTORS.register("recorded")
def _recorded(arg: str, options: NoOptions) -> ActionDetector:
    return RecordedDetector()


def register_detector(name: str, options: type = NoOptions) -> Callable[[F], F]:
    """Register a factory ``(arg, options) -> ActionDetector`` for ``name``."""
    return DETECTORS.register(name, options)


def detector_names() -> tuple[str, ...]:
    return DETECTORS.names()


def get_detector(name: str, **options: Any) -> ActionDetector:
    """The detector registered as ``name`` with its options; unknown names list the known ones."""
    detector = DETECTORS.create(name, **options)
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
