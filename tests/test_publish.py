"""--publish: triplets to rosbridge (a loopback rosbridge v2 server) and to MCAP files."""

from __future__ import annotations

import base64
import socket
import time

import cv2
import numpy as np
import pytest

from carma.errors import ConfigError
from carma.publish import McapPublisher, RosbridgePublisher, open_publisher
from carma.types import TimedTriplet, Triplet

pytest.importorskip("websockets")
from fakes.ros_recordings import read_mcap
from fakes.rosbridge_server import FakeRosbridge


def _tt(i: int) -> TimedTriplet:
    return TimedTriplet(t=1742756700.0 + i, actor="person_1", triplet=Triplet(action="grasp", object=f"object_{i}"))


def _wait(predicate, seconds: float = 10.0) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def test_triplets_reach_the_bridge_as_std_msgs_string_json():
    with FakeRosbridge() as bridge:
        pub = open_publisher(bridge.url)
        for i in range(5):
            pub.publish(_tt(i))
        pub.close()
        _wait(lambda: len(bridge.published()) >= 5)  # sent is not yet read by the bridge's own thread
        assert not bridge.problems, bridge.problems
        got = bridge.published()
    assert [m["object"] for m in got] == [f"object_{i}" for i in range(5)]
    assert got[0] == {"t": 1742756700.0, "actor": "person_1", "action": "grasp", "object": "object_0",
                      "robot_interaction": False}  # fmt: skip
    assert bridge.connections[0][0] == {"op": "advertise", "topic": "/carma/triplets", "type": "std_msgs/String"}
    assert pub.stats == {"sent": 5, "dropped": 0, "unsent": 0, "reconnects": 0}


def test_bridge_restart_reconnects_readvertises_and_loses_nothing():
    bridge = FakeRosbridge().start()
    pub = RosbridgePublisher(bridge.url, max_backoff_s=0.2, flush_s=10.0)
    pub.publish(_tt(0))
    pub.publish(_tt(1))
    assert _wait(lambda: len(bridge.published()) == 2)
    bridge.stop()  # the bridge goes away ...
    for i in range(2, 5):
        pub.publish(_tt(i))  # ... publishing goes on, queued
    restarted = FakeRosbridge(port=bridge.port).start()
    try:
        assert _wait(lambda: len(restarted.published()) == 3)
        pub.close()
        assert not restarted.problems, restarted.problems  # advertised again before publishing
    finally:
        restarted.stop()
    assert [m["object"] for m in bridge.published() + restarted.published()] == [f"object_{i}" for i in range(5)]
    assert pub.stats["reconnects"] >= 1 and pub.stats["unsent"] == 0


def test_no_bridge_never_blocks_and_the_queue_is_bounded():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    pub = RosbridgePublisher(f"rosbridge://127.0.0.1:{port}", queue_size=3, flush_s=0.5)
    for i in range(10):
        pub.publish(_tt(i))
    pub.close()
    assert pub.stats == {"sent": 0, "dropped": 7, "unsent": 3, "reconnects": 0}


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("rosbridge://localhost", "HOST:PORT"),  # no port
        ("ftp://x", "rosbridge://HOST:PORT or mcap://FILE"),  # unknown scheme
        ("mcap://", "rosbridge://HOST:PORT or mcap://FILE"),  # no file
    ],
)
def test_bad_publish_specs_are_config_errors(spec, message):
    with pytest.raises(ConfigError, match=message):
        open_publisher(spec)


def test_mcap_holds_triplets_and_crops_foxglove_reads(tmp_path):
    crop = np.zeros((40, 30, 3), np.uint8)
    crop[:, :15] = 200
    with McapPublisher(tmp_path / "run.mcap") as pub:
        pub.publish(_tt(0), crop)
        pub.publish(_tt(1), None)
    topics = read_mcap(tmp_path / "run.mcap")
    triplets = topics["/carma/triplets"]
    assert [(name, t) for name, t, _ in triplets] == [
        ("carma.Triplet", 1742756700 * 10**9),
        ("carma.Triplet", 1742756701 * 10**9),
    ]
    assert triplets[1][2]["object"] == "object_1"
    ((name, _t, image),) = topics["/carma/crops"]
    assert name == "foxglove.CompressedImage" and image["format"] == "jpeg" and image["frame_id"] == "person_1"
    assert image["timestamp"] == {"sec": 1742756700, "nsec": 0}
    decoded = cv2.imdecode(np.frombuffer(base64.b64decode(image["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == crop.shape and abs(int(decoded[20, 5, 0]) - 200) < 10
