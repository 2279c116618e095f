"""Frame sources: what open_source picks, and how each copes with bad input."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from carma.errors import PerceptionError
from carma.perception.sources import (
    DatasetSource,
    ImageFolderSource,
    Intrinsics,
    RGBDSource,
    VideoSource,
    open_source,
    write_rgbd_recording,
)
from carma.perception.synthetic import TableScene


def _video(path: Path, n: int = 5, size: tuple[int, int] = (64, 48)) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, size)
    for i in range(n):
        writer.write(np.full((size[1], size[0], 3), 20 * i, np.uint8))
    writer.release()
    return path


def _images(folder: Path, n: int = 3) -> Path:
    folder.mkdir()
    for i in range(n):
        cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((8, 8, 3), i, np.uint8))
    return folder


def _rgbd(folder: Path, n: int = 3) -> Path:
    rendered = TableScene.random(0).render(0)
    k = rendered.intrinsics
    return write_rgbd_recording(folder, [(rendered.image, rendered.depth)] * n, k, [10.0 + i for i in range(n)])


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda p: _video(p / "clip.avi"), VideoSource),  # a video suffix
        (lambda p: _images(p / "imgs"), ImageFolderSource),  # a folder of images
        (lambda p: _rgbd(p / "rec"), RGBDSource),  # color/ + depth/
    ],
)
def test_open_source_picks_by_what_the_path_is(tmp_path, make, expected):
    with open_source(make(tmp_path)) as source:
        assert isinstance(source, expected)
        frames = list(source)
    assert frames and all(f.image is not None for f in frames)


def test_dataset_scene_gives_person_crops(scene_dir):
    with open_source(scene_dir) as source:
        assert isinstance(source, DatasetSource)
        first = next(iter(source))
    assert first.persons and first.persons[0].crop.ndim == 3


def test_video_frames_and_timestamps(tmp_path):
    with VideoSource(_video(tmp_path / "clip.avi", n=5)) as source:
        frames = list(source)
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    assert frames[-1].timestamp > frames[0].timestamp


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"not a video at all", "clip.mp4"),  # garbage bytes: named in the error
        (b"", "clip.mp4"),  # an empty file
        (None, "no such"),  # a missing file
    ],
)
def test_unreadable_video_is_a_perception_error_naming_the_file(tmp_path, content, message):
    path = tmp_path / "clip.mp4"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(PerceptionError, match=message), open_source(path) as source:
        list(source)


class _UnpluggedCamera(VideoSource):
    """A camera whose driver stops delivering frames after ``after`` reads (the hardware fails,
    not our code: everything else is the real VideoSource reading a real video)."""

    def __init__(self, path: Path, after: int) -> None:
        super().__init__(path)
        self.is_camera = True
        self.name = "camera:7"
        self._left = after

    def read(self):
        self._left -= 1
        return super().read() if self._left >= 0 else (False, None)


def test_camera_that_disconnects_ends_the_stream_with_a_warning(tmp_path, caplog):
    source = _UnpluggedCamera(_video(tmp_path / "c.avi", n=10), after=3)
    with caplog.at_level(logging.WARNING, logger="carma.perception.sources"), source:
        frames = list(source)
    assert len(frames) == 3
    assert any("camera:7" in r.message and "stopped" in r.message for r in caplog.records)


def test_missing_camera_is_a_perception_error():
    with pytest.raises(PerceptionError, match="camera:97"):
        VideoSource("camera:97")


def test_depth_of_the_wrong_size_is_skipped_with_a_warning(tmp_path, caplog):
    folder = _rgbd(tmp_path / "rec", n=3)
    cv2.imwrite(str(folder / "depth" / "000001.png"), np.zeros((240, 320), np.uint16))
    with caplog.at_level(logging.WARNING, logger="carma.perception.sources"), RGBDSource(folder) as source:
        frames = list(source)
    assert [f.index for f in frames] == [0, 2]
    assert [f.timestamp for f in frames] == [10.0, 12.0]
    warnings = [r.message for r in caplog.records if "000001.png" in r.message]
    assert len(warnings) == 1 and "320x240" in warnings[0]
    depth = frames[0].depth
    assert depth.dtype == np.float32 and 0.5 < float(np.median(depth[depth > 0])) < 2.0


@pytest.mark.parametrize(
    ("intrinsics", "message"),
    [
        ("{", "malformed"),  # broken JSON
        ('{"fx": 1}', "lack"),  # fields missing
        (None, "intrinsics"),  # no file
    ],
)
def test_bad_intrinsics_are_clear_errors(tmp_path, intrinsics, message):
    folder = _rgbd(tmp_path / "rec", n=1)
    if intrinsics is None:
        (folder / "intrinsics.json").unlink()
    else:
        (folder / "intrinsics.json").write_text(intrinsics)
    with pytest.raises(PerceptionError, match=message):
        RGBDSource(folder)


def test_image_folder_is_sorted_with_fps_timestamps_and_skips_broken_files(tmp_path, caplog):
    folder = _images(tmp_path / "imgs", n=3)
    (folder / "001b.png").write_bytes(b"broken")
    with caplog.at_level(logging.WARNING), ImageFolderSource(folder, fps=4.0) as source:
        frames = list(source)
    assert [Path(f.source).name for f in frames] == ["000.png", "001.png", "002.png"]
    assert [f.timestamp for f in frames] == [0.0, 0.25, 0.75]
    assert any("001b.png" in r.message for r in caplog.records)


def test_intrinsics_round_trip(tmp_path):
    k = Intrinsics(500.0, 501.0, 320.0, 240.0, 640, 480, 0.001)
    (tmp_path / "k.json").write_text(__import__("json").dumps(k.to_dict()))
    assert Intrinsics.load(tmp_path / "k.json") == k
