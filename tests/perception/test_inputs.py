"""What an input spec is, decided once: ``resolve_input`` and the sources' own recognisers."""

from __future__ import annotations

import pickle
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from carma.config import Configuration, RunConfig
from carma.errors import ConfigError, PerceptionError
from carma.perception.sources import SOURCES, FrameSource, Input, SourceTraits, is_live_input, resolve_input
from carma.pipeline.inputs import check_input
from carma.types import Frame


def _images(folder: Path, n: int = 2) -> Path:
    folder.mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((8, 8, 3), i, np.uint8))
    return folder


@pytest.mark.parametrize(
    ("spec", "kind", "live"),
    [
        ("camera:0", "camera", True),
        ("rosbridge://127.0.0.1:9090", "rosbridge", True),
        ("rtsp://cam.local:8554/stream", "stream", True),
        ("http://127.0.0.1:8080/video.mjpg", "stream", True),
        ("clip.mp4", "video", False),
        ("a/b/clip.MKV", "video", False),
    ],
)
def test_a_spec_is_what_its_recogniser_says(spec: str, kind: str, live: bool) -> None:
    found = resolve_input(spec)
    assert (found.kind, found.live, found.raw, found.spec) == (kind, live, True, spec)
    assert is_live_input(spec) is live


def test_an_input_goes_to_another_process_by_what_it_names() -> None:
    found = resolve_input("clip.mp4", fps=12.5)
    again = pickle.loads(pickle.dumps(found))
    assert again == found and again.traits == found.traits and again.options == {"fps": 12.5}


def test_folders_are_told_apart_by_their_layout(tmp_path: Path) -> None:
    images = _images(tmp_path / "images")
    rgbd = tmp_path / "rgbd"
    _images(rgbd / "color")
    _images(rgbd / "depth")
    assert resolve_input(images).kind == "images"
    found = resolve_input(rgbd)
    assert (found.kind, found.depth, found.raw) == ("rgbd", True, True)


def test_a_dataset_scene_is_not_raw(scene_dir: Path) -> None:
    found = resolve_input(scene_dir)
    assert (found.kind, found.raw, found.live) == ("dataset", False, False)
    with pytest.raises(ConfigError, match=r"--fps only for raw input .*not a dataset scene folder"):
        resolve_input(scene_dir, fps=10)


def test_what_no_source_knows_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(PerceptionError, match=r"missing.xyz: no such file or folder"):
        resolve_input(tmp_path / "missing.xyz")
    odd = tmp_path / "notes.txt"
    odd.write_text("hello")
    with pytest.raises(
        PerceptionError, match=r"notes.txt: not an input carma reads \(a camera \(camera:N\), .*a video"
    ):
        resolve_input(odd)


def test_the_config_carries_the_resolved_input(tmp_path: Path) -> None:
    config = RunConfig(
        scene=_images(tmp_path / "images"),
        configuration=Configuration.TRIGGER,
        reasoner="test",
        source_options={"fps": 2.0},
    )
    checked = check_input(config, builds_reasoner=False, builds_detector=False)
    assert isinstance(checked.scene, Input) and checked.input is checked.scene
    assert checked.detector == "pose"  # raw input gets the pose detector
    assert checked.input.options == {"fps": 2.0}
    assert checked.to_json()["scene"] == str(tmp_path / "images")


@dataclass(frozen=True)
class _NoOptions:
    pass


class _Countdown(FrameSource):
    """A made-up live source: ``countdown://N`` gives N black frames."""

    def __init__(self, spec: str) -> None:
        self.name, self.n = spec, int(spec.removeprefix("countdown://"))

    def _frames(self) -> Iterator[Frame]:
        for i in range(self.n):
            yield Frame(timestamp=1.0 + i, persons=(), index=i, image=np.zeros((4, 4, 3), np.uint8))


def test_a_new_source_needs_only_its_registration() -> None:
    traits = SourceTraits(lambda s: s.startswith("countdown://"), "a countdown", live=True, priority=5)
    SOURCES.register("countdown", options=_NoOptions, traits=traits)(lambda spec, options: _Countdown(spec))
    try:
        found = resolve_input("countdown://3")
        assert (found.kind, found.live) == ("countdown", True)
        assert is_live_input("countdown://3")
        with found.open() as source:
            assert [f.index for f in source] == [0, 1, 2]
        config = RunConfig(scene="countdown://3", configuration=Configuration.TRIGGER)
        assert config.input.kind == "countdown"  # the pipeline's view of it, with no edit elsewhere
    finally:
        SOURCES._entries.pop("countdown")
