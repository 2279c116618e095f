"""What a run is given as input, checked before the first frame (and before ``--out`` is touched).

Raw input (a video, images, a camera, a bag, a ROS topic) gets the ``pose`` action detector
unless told otherwise and refuses ``recorded``; the source's options (``--fps``,
``--start-time``, ``--topic``) are parsed and refused for dataset scenes; a missing
MediaPipe is named with its extra; the input is opened once so that its errors (a bag
without ``--topic``, a bad ``timestamps.txt``, a camera that does not open, a rosbridge that
does not answer) are one line before anything runs.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from carma.config import RunConfig
from carma.errors import ConfigError

#: Inputs that are streams, not files: opened only when the frames are wanted.
LIVE_INPUTS = ("camera:", "rosbridge:/")


def source_options(config: RunConfig) -> dict[str, Any]:
    """The frame source's options a run was given, ``start_time`` parsed (an error is one line)."""
    from carma.perception.sources import parse_start_time

    options = dict(config.source_options)
    if "start_time" in options:
        options["start_time"] = parse_start_time(options["start_time"])
    return options


def resolve_detector(config: RunConfig, raw: bool) -> RunConfig:
    """The action detector a run uses: ``pose`` for raw input, the recorded labels for a
    dataset scene, unless the config names one. Recorded labels on raw input would leave
    every person without a trigger (0 prompts, 0 triplets): refused."""
    if config.detector is None:
        return replace(config, detector="pose" if raw else "recorded")
    if raw and config.detector == "recorded":
        raise ConfigError(
            f"{config.scene}: --detector recorded reads a dataset scene's recorded labels and triggers; "
            "raw input has none (use --detector pose, the default for raw input)"
        )
    return config


def check_extras(config: RunConfig, raw: bool, builds_reasoner: bool = True, builds_detector: bool = True) -> None:
    """Fail before the first frame, with the extra to install, when a part of the run needs
    MediaPipe and it is missing (the person tracker, the pose detector, the local reasoner's
    hands) rather than at the frame where it is first used."""
    needs = []
    if raw:
        needs.append("the person tracker")
    if builds_detector and config.detector == "pose":
        needs.append("the pose action detector")
    if builds_reasoner and config.reasoner.name == "local":
        needs.append("the local reasoner")
    if not needs:
        return
    import importlib.util

    try:
        found = importlib.util.find_spec("mediapipe") is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise ConfigError(
            f"{', '.join(needs)} need{'s' if len(needs) == 1 else ''} MediaPipe, which is not installed: "
            "pip install 'carma-hri[perception]'"
        )


def check_input(config: RunConfig, raw: bool, builds_reasoner: bool = True, builds_detector: bool = True) -> RunConfig:
    """All of the module docstring's checks; returns the config with its detector resolved."""
    config = resolve_detector(config, raw)
    given = source_options(config)  # also checks --start-time
    if given and not raw:
        flags = ", ".join("--" + k.replace("_", "-") for k in sorted(given))
        raise ConfigError(f"{config.scene}: {flags} only for raw input (a video, images, a bag), not a dataset scene")
    check_extras(config, raw, builds_reasoner, builds_detector)
    if raw:
        check_source(str(config.scene), given)
    return config


def check_source(spec: str, options: dict[str, Any]) -> None:
    """Open the input once, so that a dead one is one line before anything runs: a file input
    (its errors: a bag without the topic, a bad ``timestamps.txt``), a camera that does not
    open, a rosbridge that does not answer (within a few seconds)."""
    from carma.perception.sources import open_source, source_options_of

    kind, given = source_options_of(spec, **options)
    if kind == "rosbridge":  # opened, it would subscribe: only asked whether it answers
        from carma.perception.rosbridge_source import check_bridge

        check_bridge(spec, given.get("topic"))
        return
    open_source(spec, **options).close()
