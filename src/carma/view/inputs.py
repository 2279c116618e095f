"""The frames of a run on raw input (a video, an image folder, a bag), read again for the views.

A run on a dataset scene shows the scene's recorded person crops; a run on a video keeps no
frames of its own, but ``run.json`` names its input and the options it was read with. So
``carma view OUT --video`` opens that input again, through the same frame source and the
Person Tracker the run used (a fresh, in-memory Memory: a run that started from an empty
Memory gets the same ``person_N`` ids, and with them its prompts and triplets beside each
person). A camera or a ROS topic cannot be read again. An input that is no longer where
``run.json`` says is one line naming it; ``input=`` (``--input``) says where it is now.

Example::

    view = with_input_frames(load_run("out/clip"))
    write_video(view, "out/clip/run.mp4")
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from carma.errors import CarmaError
from carma.perception.sources import is_live_input, recognise
from carma.runfolder import RUN_FILE
from carma.types import Frame
from carma.view.run import RunView

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Stamp:
    timestamp: float


@dataclass
class InputScene:
    """What the views read of a scene (``frames``, ``duration``, ``iter_frames``, ``objects``),
    from a raw input read again."""

    spec: str
    options: dict[str, Any]
    objects: list[Any]
    name: str
    root: Path
    frames: list[_Stamp] = field(default_factory=list)
    robot_hand: Path | None = None
    gaps: list[Any] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return self.frames[-1].timestamp - self.frames[0].timestamp if len(self.frames) > 1 else 0.0

    def iter_frames(self) -> Iterator[Frame]:
        """The input's frames through the Person Tracker, as the run saw them."""
        from carma.memory import open_memory
        from carma.perception.sources import open_source
        from carma.perception.tracker import PersonTracker

        with open_memory("sqlite:///:memory:") as store, open_source(self.spec, **self.options) as source:
            tracker = PersonTracker(memory=store)
            for index, frame in enumerate(source):
                yield replace(tracker.update(frame), index=index)


def run_input(view: RunView) -> str | None:
    """The raw input ``run.json`` names (``None`` for a dataset scene or an unknown run)."""
    config = view.info.get("config")
    spec = config.get("scene") if isinstance(config, dict) else None
    if not isinstance(spec, str) or not spec:
        return None
    found = recognise(spec)  # an input that is gone now is still named: its frames may be elsewhere
    return None if found is not None and not found[1].raw else spec


def with_input_frames(view: RunView, input: str | Path | None = None) -> RunView:
    """``view`` with its scene's frames read again from the run's raw input (see the module
    docstring); a view that has recorded frames, or is not of a raw-input run, is returned as is."""
    if view.scene is not None and view.scene.frames:
        return view
    named = run_input(view)
    if named is None:
        return view
    if is_live_input(named):
        raise CarmaError(f"{view.out}: the run read {named}, a live stream: there are no frames to read again")
    spec = str(input) if input is not None else named
    if not Path(spec).exists():
        raise CarmaError(
            f"{named}: the run's input (named in {view.out / RUN_FILE}) is not there any more; "
            "pass --input PATH to read it from where it is now"
        )
    config = view.info.get("config") or {}
    options = {k: v for k, v in (config.get("source_options") or {}).items() if v is not None}
    scene = _input_scene(spec, config, options)
    scene.frames = [_Stamp(f.timestamp) for f in _timestamps(spec, options)]
    if not scene.frames:
        raise CarmaError(f"{spec}: the run's input has no readable frame")
    return dataclasses.replace(view, scene=scene)  # type: ignore[arg-type]


def _timestamps(spec: str, options: dict[str, Any]) -> Iterator[Frame]:
    from carma.perception.sources import open_source

    with open_source(spec, **options) as source:
        yield from source


def _input_scene(spec: str, config: dict[str, Any], options: dict[str, Any]) -> InputScene:
    """The known objects as the run found them (``--objects``, or ``object_images/`` beside the input)."""
    from carma.config import Configuration, RunConfig
    from carma.pipeline.run import _open_scene

    objects = config.get("objects")
    run = RunConfig(
        scene=Path(spec),
        configuration=Configuration.parse(config.get("configuration") or "trigger"),
        objects=Path(objects) if objects else None,
    )
    shell = _open_scene(run)
    return InputScene(spec=spec, options=options, objects=list(shell.objects), name=Path(spec).name, root=Path(spec))


__all__ = ["InputScene", "run_input", "with_input_frames"]
