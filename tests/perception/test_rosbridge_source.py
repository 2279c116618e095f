"""A live ROS 2 image topic through rosbridge (the loopback rosbridge v2 fake) as a frame source."""

from __future__ import annotations

import base64
import time

import cv2
import numpy as np
import pytest

from carma.errors import ConfigError
from carma.perception.sources import open_source

pytest.importorskip("websockets")
from fakes.rosbridge_server import FakeRosbridge

TOPIC = "/camera/color/image_raw/compressed"
T0 = 1742756700.5


def _compressed(image: np.ndarray, t: float) -> dict:
    """rosbridge's JSON for a sensor_msgs/CompressedImage (uint8[] as base64)."""
    ok, buf = cv2.imencode(".png", image)
    assert ok
    stamp = {"sec": int(t), "nanosec": round((t % 1) * 1e9)}
    return {"header": {"stamp": stamp, "frame_id": "camera"}, "format": "png",
            "data": base64.b64encode(buf.tobytes()).decode()}  # fmt: skip


def _raw(image: np.ndarray, t: float) -> dict:
    h, w = image.shape[:2]
    stamp = {"sec": int(t), "nanosec": round((t % 1) * 1e9)}
    return {"header": {"stamp": stamp, "frame_id": "camera"}, "height": h, "width": w, "encoding": "bgr8",
            "is_bigendian": 0, "step": 3 * w, "data": base64.b64encode(image.tobytes()).decode()}  # fmt: skip


def _wait(predicate, seconds: float = 10.0) -> None:
    deadline = time.monotonic() + seconds
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def _images(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    return [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(n)]


@pytest.mark.parametrize("encode", [_compressed, _raw])
def test_topic_frames_with_header_times(encode):
    images = _images(3)
    with FakeRosbridge() as bridge:
        source = open_source(f"rosbridge://127.0.0.1:{bridge.port}", topic=TOPIC, max_frames=3)
        try:
            _wait(lambda: bridge.subscribed(TOPIC) == 1)
            frames = []
            for i, image in enumerate(images):
                bridge.send(TOPIC, encode(image, T0 + i))
                frames.append(next(iter(source)))  # a consumer as fast as the camera
        finally:
            source.close()
        assert not bridge.problems, bridge.problems
    assert [f.timestamp for f in frames] == pytest.approx([T0, T0 + 1, T0 + 2])
    assert all(np.array_equal(f.image, im) for f, im in zip(frames, images, strict=True))


def test_a_slow_consumer_gets_the_newest_image_not_a_backlog():
    images = _images(5)
    with FakeRosbridge() as bridge:
        source = open_source(f"rosbridge://127.0.0.1:{bridge.port}", topic=TOPIC, idle_s=0.5)
        try:
            _wait(lambda: bridge.subscribed(TOPIC) == 1)
            for i, image in enumerate(images):
                bridge.send(TOPIC, _compressed(image, T0 + i))
            _wait(lambda: source.received == 5)
            frames = list(source)  # ends after 0.5 s without a message
        finally:
            source.close()
    assert len(frames) == 1 and np.array_equal(frames[0].image, images[-1])
    assert source.replaced == 4


def test_a_queue_keeps_a_backlog_in_order_and_counts_what_it_replaced():
    images = _images(7)
    with FakeRosbridge() as bridge:
        source = open_source(f"rosbridge://127.0.0.1:{bridge.port}", topic=TOPIC, idle_s=0.5, queue=5)
        try:
            _wait(lambda: bridge.subscribed(TOPIC) == 1)
            for i, image in enumerate(images):
                bridge.send(TOPIC, _compressed(image, T0 + i))
            _wait(lambda: source.received == 7)
            frames = list(source)
        finally:
            source.close()
    # the five newest, oldest first; the two oldest were replaced before anyone read them
    assert [f.timestamp for f in frames] == pytest.approx([T0 + i for i in range(2, 7)])
    assert all(np.array_equal(f.image, im) for f, im in zip(frames, images[2:], strict=True))
    assert source.replaced == 2


def test_bridge_restart_subscribes_again():
    images = _images(2)
    bridge = FakeRosbridge().start()
    source = open_source(f"rosbridge://127.0.0.1:{bridge.port}", topic=TOPIC, max_frames=2, idle_s=10)
    try:
        _wait(lambda: bridge.subscribed(TOPIC) == 1)
        bridge.send(TOPIC, _compressed(images[0], T0))
        stream = iter(source)
        first = next(stream)
        bridge.stop()
        restarted = FakeRosbridge(port=bridge.port).start()
        try:
            _wait(lambda: restarted.subscribed(TOPIC) == 1)
            restarted.send(TOPIC, _compressed(images[1], T0 + 1))
            second = next(stream)
        finally:
            restarted.stop()
    finally:
        source.close()
    assert np.array_equal(first.image, images[0]) and np.array_equal(second.image, images[1])


@pytest.mark.parametrize(
    ("spec", "options", "message"),
    [
        ("rosbridge://127.0.0.1:9090", {}, "--topic"),  # which topic?
        ("rosbridge://robot", {"topic": TOPIC}, "HOST:PORT"),  # no port
        ("rosbridge://127.0.0.1:9090", {"topic": TOPIC, "start_time": 5}, "own times"),  # a topic has its clock
    ],
)
def test_bad_rosbridge_input_is_a_config_error(spec, options, message):
    with pytest.raises(ConfigError, match=message):
        open_source(spec, **options)
