"""ROS 2 recordings as a robot's camera driver writes them, made with the real ``rosbags`` writer."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_HUMBLE)
T0 = 1742756700.25  # header stamps: the camera's clock (the bag's receive times are later)


def header(t: float):
    Header, Time = TS.types["std_msgs/msg/Header"], TS.types["builtin_interfaces/msg/Time"]
    return Header(stamp=Time(sec=int(t), nanosec=round((t % 1) * 1e9)), frame_id="camera")


def image_msg(bgr: np.ndarray, t: float, encoding: str = "bgr8", pad: int = 0):
    pixels = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if encoding == "rgb8" else bgr
    h, w = pixels.shape[:2]
    row = pixels.reshape(h, -1)
    data = np.hstack([row, np.zeros((h, pad), np.uint8)]) if pad else row  # padded rows, as drivers do
    return TS.types["sensor_msgs/msg/Image"](
        header=header(t), height=h, width=w, encoding=encoding, is_bigendian=0, step=row.shape[1] + pad,
        data=np.ascontiguousarray(data).reshape(-1),
    )  # fmt: skip


def depth_msg(mm: np.ndarray, t: float):
    h, w = mm.shape
    return TS.types["sensor_msgs/msg/Image"](
        header=header(t), height=h, width=w, encoding="16UC1", is_bigendian=0, step=2 * w,
        data=np.frombuffer(mm.astype("<u2").tobytes(), np.uint8),
    )  # fmt: skip


def compressed_msg(bgr: np.ndarray, t: float):
    ok, buf = cv2.imencode(".png", bgr)  # lossless, so pixels can be compared
    assert ok
    return TS.types["sensor_msgs/msg/CompressedImage"](header=header(t), format="png", data=buf.reshape(-1))


def camera_info_msg(w: int, h: int, t: float):
    k = np.array([500.0, 0, w / 2, 0, 501.0, h / 2, 0, 0, 1])
    return TS.types["sensor_msgs/msg/CameraInfo"](
        header=header(t), height=h, width=w, distortion_model="plumb_bob", d=np.zeros(5), k=k,
        r=np.eye(3).reshape(-1), p=np.zeros(12), binning_x=0, binning_y=0,
        roi=TS.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )  # fmt: skip


def write_bag(path: Path, topics: dict[str, list], storage: StoragePlugin = StoragePlugin.MCAP) -> Path:
    """``topics``: name -> messages, written interleaved in stamp order with receive times 0.5 s later."""
    with Writer(path, version=9, storage_plugin=storage) as writer:
        entries = []
        for topic, messages in topics.items():
            conn = writer.add_connection(topic, messages[0].__msgtype__, typestore=TS)
            for msg in messages:
                t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                entries.append((t, conn, msg))
        for t, conn, msg in sorted(entries, key=lambda e: e[0]):
            writer.write(conn, int((t + 0.5) * 1e9), TS.serialize_cdr(msg, conn.msgtype))
    return path


def read_mcap(path: Path) -> dict[str, list[tuple[str, int, dict]]]:
    """Topic -> (schema name, log time, decoded JSON) as the mcap library reads the file."""
    from mcap.reader import make_reader

    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            out.setdefault(channel.topic, []).append((schema.name, message.log_time, json.loads(message.data)))
    return out
