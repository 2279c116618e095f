"""ROS 2 bags (MCAP and sqlite3 storage) as frame sources, written here with rosbags itself."""

from __future__ import annotations

import numpy as np
import pytest

from carma.errors import ConfigError, PerceptionError
from carma.perception.rosbag import RosbagSource
from carma.perception.sources import open_source

pytest.importorskip("rosbags")
from fakes.ros_recordings import T0, TS, StoragePlugin, write_bag
from fakes.ros_recordings import camera_info_msg as _info
from fakes.ros_recordings import compressed_msg as _compressed
from fakes.ros_recordings import depth_msg as _depth
from fakes.ros_recordings import header as _header
from fakes.ros_recordings import image_msg as _image


def _frames(n: int = 4) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(n)]


@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
@pytest.mark.parametrize(
    "make",
    [
        _image,  # raw bgr8
        lambda img, t: _image(img, t, "rgb8", pad=8),  # rgb8 with padded rows
        _compressed,  # CompressedImage (PNG)
    ],
)
def test_bag_frames_decode_with_their_header_times(tmp_path, storage, make):
    images = _frames()
    messages = [make(im, T0 + i / 15) for i, im in enumerate(images)]
    bag = write_bag(tmp_path / "bag", {"/camera/color/image_raw": messages}, storage)
    with open_source(bag) as source:
        assert isinstance(source, RosbagSource)
        assert source.total == 4  # from the bag's index, before a message is read (progress bars)
        frames = list(source)
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert [f.timestamp for f in frames] == pytest.approx([T0 + i / 15 for i in range(4)], abs=1e-6)
    for frame, image in zip(frames, images, strict=True):
        assert np.array_equal(frame.image, image)
        assert frame.depth is None


def test_bare_storage_file_depth_and_camera_info(tmp_path):
    images = _frames(3)
    mm = np.full((48, 64), 1200, np.uint16)
    bag = write_bag(
        tmp_path / "rgbd",
        {
            "/camera/color/image_raw": [_image(im, T0 + i / 10) for i, im in enumerate(images)],
            "/camera/depth/image_rect_raw": [_depth(mm + i, T0 + i / 10 - 0.01) for i in range(3)],
            "/camera/color/camera_info": [_info(64, 48, T0)],
        },
    )
    storage_file = next(bag.glob("*.mcap"))
    with open_source(storage_file) as source:  # the .mcap file alone, without metadata.yaml
        frames = list(source)
        k = source.intrinsics
    assert k is not None and (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (500.0, 501.0, 32.0, 24.0, 64, 48)
    assert [f.depth is not None for f in frames] == [True, True, True]
    assert [float(f.depth[0, 0]) for f in frames] == pytest.approx([1.2, 1.201, 1.202])  # metres


@pytest.mark.parametrize(
    ("topic", "message"),
    [
        (None, "several image topics"),  # two colour topics: --topic must choose
        ("/nope", "no image topic '/nope'"),  # a topic the bag does not have: the ones it has are listed
    ],
)
def test_topic_choice_errors_list_the_topics(tmp_path, topic, message):
    images = _frames(1)
    bag = write_bag(tmp_path / "two", {"/left/image": [_image(images[0], T0)], "/right/image": [_image(images[0], T0)]})
    with pytest.raises(PerceptionError, match=message) as err:
        open_source(bag, topic=topic)
    assert "/left/image (Image)" in str(err.value) and "/right/image" in str(err.value)


def test_topic_chooses_among_several(tmp_path):
    a, b = _frames(2)
    bag = write_bag(tmp_path / "two", {"/left/image": [_image(a, T0)], "/right/image": [_compressed(b, T0)]})
    with open_source(bag, topic="/right/image") as source:
        assert source.total == 1  # the chosen topic's messages, not the bag's
        (frame,) = list(source)
    assert np.array_equal(frame.image, b)


def test_undecodable_message_is_skipped_with_a_warning(tmp_path, caplog):
    images = _frames(3)
    broken = TS.types["sensor_msgs/msg/CompressedImage"](header=_header(T0 + 0.05), format="jpeg",
                                                         data=np.frombuffer(b"not a jpeg", np.uint8))  # fmt: skip
    bag = write_bag(tmp_path / "b", {"/cam/image/compressed": [_compressed(images[0], T0), broken,
                                                              _compressed(images[2], T0 + 0.1)]})  # fmt: skip
    with open_source(bag) as source:
        frames = list(source)
    assert len(frames) == 2
    assert any("does not decode" in r.message for r in caplog.records)


@pytest.mark.parametrize(
    ("content", "options", "error", "message"),
    [
        (b"garbage", {}, PerceptionError, "not a readable rosbag2 bag"),  # a .mcap that is not one
        (None, {"start_time": 5.0}, ConfigError, "own times"),  # a bag has its clock
    ],
)
def test_bad_bags_are_clear_errors(tmp_path, content, options, error, message):
    if content is None:
        path = write_bag(tmp_path / "ok", {"/cam/image": [_image(_frames(1)[0], T0)]})
    else:
        path = tmp_path / "x.mcap"
        path.write_bytes(content)
    with pytest.raises(error, match=message):
        open_source(path, **options)


def test_topic_on_a_video_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="topic: not an option of a video; its options: fps, start_time, max_frames"):
        open_source(tmp_path / "clip.mp4", topic="/camera")
