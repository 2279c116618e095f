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

from carma.config import RunConfig
from carma.errors import ConfigError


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
    if builds_reasoner and config.reasoner.parsed.traits.needs_mediapipe:
        needs.append(f"the {config.reasoner.name} reasoner")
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


def check_input(config: RunConfig, builds_reasoner: bool = True, builds_detector: bool = True) -> RunConfig:
    """All of the module docstring's checks; returns the config with its detector resolved.
    The input is resolved once (:attr:`RunConfig.input`, whose errors are one line) and, for raw
    input, checked (:meth:`~carma.perception.sources.Input.check`) before anything runs."""
    source = config.input
    config = resolve_detector(replace(config, scene=source), source.raw)  # resolved, carried on
    check_extras(config, source.raw, builds_reasoner, builds_detector)
    if source.raw:
        source.check()
    return config
