"""Frame sources: what open_source picks, and how each copes with bad input."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from carma.errors import ConfigError, PerceptionError
from carma.perception.sources import (
    DatasetSource,
    ImageFolderSource,
    Intrinsics,
    RGBDSource,
    VideoSource,
    mp4_creation_time,
    open_source,
    write_rgbd_recording,
)
from carma.testing.synthetic import TableScene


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


def _timed(folder: Path) -> Path:
    """The folder with its clock: a ``timestamps.txt`` of one epoch time per image."""
    n = sum(1 for p in folder.iterdir() if p.suffix == ".png")
    (folder / "timestamps.txt").write_text("".join(f"{1742756700.0 + i / 4}\n" for i in range(n)))
    return folder


def _rgbd(folder: Path, n: int = 3) -> Path:
    rendered = TableScene.random(0).render(0)
    k = rendered.intrinsics
    return write_rgbd_recording(folder, [(rendered.image, rendered.depth)] * n, k, [10.0 + i for i in range(n)])


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda p: _video(p / "clip.avi"), VideoSource),  # a video suffix
        (lambda p: _timed(_images(p / "imgs")), ImageFolderSource),  # a folder of images (and its clock)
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
    with (
        caplog.at_level(logging.WARNING, logger="carma.perception.sources"),
        RGBDSource(folder, start_time=10.0) as source,
    ):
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
    with caplog.at_level(logging.WARNING), ImageFolderSource(folder, fps=4.0, start_time=0.0) as source:
        frames = list(source)
    assert [Path(f.source).name for f in frames] == ["000.png", "001.png", "002.png"]
    assert [f.timestamp for f in frames] == [0.0, 0.25, 0.75]
    assert any("001b.png" in r.message for r in caplog.records)


def test_intrinsics_round_trip(tmp_path):
    k = Intrinsics(500.0, 501.0, 320.0, 240.0, 640, 480, 0.001)
    (tmp_path / "k.json").write_text(__import__("json").dumps(k.to_dict()))
    assert Intrinsics.load(tmp_path / "k.json") == k


# -- clocks: every source's frames carry real times (issue 12) ---------------------------------


def _mp4(path: Path, n: int = 8, fps: float = 4.0, created: float | None = None) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), fps, (64, 48))
    for i in range(n):
        writer.write(np.full((48, 64, 3), 20 * i, np.uint8))
    writer.release()
    if created is not None:  # what a camera writes into the movie header (OpenCV leaves 0)
        data = bytearray(path.read_bytes())
        at = data.find(b"mvhd")
        data[at + 8 : at + 12] = int(created + 2082844800).to_bytes(4, "big")
        path.write_bytes(bytes(data))
    return path


CREATED = 1742756700.0  # 2025-03-23, scene_009's day


@pytest.mark.parametrize(
    ("created", "mtime", "start_time", "first"),
    [
        (CREATED, 1.8e9, None, CREATED),  # the container's creation time wins over the file's
        (None, 1.8e9, None, 1.8e9 - 2.0),  # no creation time: modification time minus 8 frames at 4 fps
        (CREATED, 1.8e9, "1750000000.5", 1750000000.5),  # --start-time as epoch seconds
        (CREATED, 1.8e9, "2025-03-23T19:45:00+00:00", 1742759100.0),  # or as ISO 8601
    ],
)
def test_video_clock(tmp_path, created, mtime, start_time, first):
    path = _mp4(tmp_path / "clip.mp4", created=created)
    os.utime(path, (mtime, mtime))
    with open_source(path, start_time=start_time) as source:
        frames = list(source)
    assert frames[0].timestamp == pytest.approx(first, abs=1e-3)
    assert frames[-1].timestamp - frames[0].timestamp == pytest.approx(7 / 4.0, abs=1e-3)


def test_mp4_creation_time_absent_or_not_mp4(tmp_path):
    assert mp4_creation_time(_mp4(tmp_path / "a.mp4")) is None  # OpenCV writes 0
    assert mp4_creation_time(_mp4(tmp_path / "b.mp4", created=CREATED)) == CREATED
    assert mp4_creation_time(_video(tmp_path / "c.avi")) is None  # no MP4 boxes at all
    (tmp_path / "d.mp4").write_bytes(b"\x00\x00\x00\x01moov" + b"\x00" * 4)  # a torn 64-bit size
    assert mp4_creation_time(tmp_path / "d.mp4") is None


@pytest.mark.parametrize(
    ("timestamps", "fps", "start_time", "expected"),
    [
        ([1742756700.0, 1742756700.1, 1742756700.3], None, None, [1742756700.0, 1742756700.1, 1742756700.3]),  # epoch
        ([5.0, 5.5, 7.0], None, 1000.0, [1000.0, 1000.5, 1002.0]),  # relative times placed at --start-time
        ([5.0, 5.5, 7.0], None, None, [1.7e9, 1.7e9 + 0.5, 1.7e9 + 2.0]),  # ... or at the first image's file time
        (None, 2.0, 1000.0, [1000.0, 1000.5, 1001.0]),  # no timestamps.txt: --fps
    ],
)
def test_image_folder_clock(tmp_path, timestamps, fps, start_time, expected):
    folder = _images(tmp_path / "imgs", n=3)
    for i, p in enumerate(sorted(folder.iterdir())):
        os.utime(p, (1.7e9 + 60 * i, 1.7e9 + 60 * i))
    if timestamps is not None:
        (folder / "timestamps.txt").write_text("".join(f"{t!r}\n" for t in timestamps))
    with open_source(folder, fps=fps, start_time=start_time) as source:
        assert [f.timestamp for f in source] == pytest.approx(expected)


@pytest.mark.parametrize(
    ("setup", "options", "error", "message"),
    [
        (lambda f: (f / "timestamps.txt").write_text("0.0\n0.1\n"), {}, PerceptionError, "2 timestamps for 3"),
        (lambda f: (f / "timestamps.txt").write_text("0.0\nnan\n1\n"), {}, PerceptionError, "finite"),
        (lambda f: (f / "timestamps.txt").write_text("a\nb\nc\n"), {}, PerceptionError, "numbers"),
        (lambda f: None, {"fps": -3.0}, ConfigError, "--fps"),
        # neither timestamps.txt nor --fps: no rate is guessed, the error names both ways to give the clock
        (lambda f: None, {}, ConfigError, r"imgs: no clock for these 3 images: add timestamps.txt .* or pass --fps N"),
        (lambda f: None, {"start_time": "yesterday"}, ConfigError, "yesterday"),
    ],
)
def test_bad_clock_input_is_a_clear_error(tmp_path, setup, options, error, message):
    folder = _images(tmp_path / "imgs", n=3)
    setup(folder)
    with pytest.raises(error, match=message):
        open_source(folder, **options)


def test_sources_that_know_their_length_say_it(tmp_path):
    """For progress bars with a total (``124/124``, not ``124/?``)."""
    with open_source(_mp4(tmp_path / "a.mp4", n=8)) as video:
        assert video.total == 8 == len(list(video))
    with open_source(_mp4(tmp_path / "b.mp4", n=8), max_frames=3) as video:
        assert video.total == 3 == len(list(video))
    with open_source(_images(tmp_path / "imgs", n=3), fps=2.0) as folder:
        assert folder.total == 3 == len(list(folder))
