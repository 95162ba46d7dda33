"""ROS bags as an Intel RealSense driver records them (colour, depth aligned to it, camera_info), built with rosbags'
own writers, for the tests of the RGB-D path (``rmdata.segment.rgbd_io``) and ``rmdata scene``."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from rmdata.format.rosbag_export import builder, header, typestore

RS_COLOR, RS_DEPTH, RS_INFO = ("/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw",
                               "/camera/color/camera_info")
T0 = 1_700_000_000 * 10**9


def image_msg(b, t_ns, frame_id, pixels: np.ndarray, encoding: str):
    channels = pixels.shape[2] if pixels.ndim == 3 else 1
    return b.new("sensor_msgs/msg/Image", header=header(b, t_ns, frame_id), height=pixels.shape[0],
                 width=pixels.shape[1], encoding=encoding, is_bigendian=0,
                 step=pixels.shape[1] * channels * pixels.dtype.itemsize,
                 data=np.frombuffer(np.ascontiguousarray(pixels).tobytes(), np.uint8))


def write_realsense_bag(path: Path, kind: str, data, K: np.ndarray, *, colour: str = "rgb8", depth: str = "16UC1",
                        depth_dt_ms: float = 3.0, skip: tuple[str, ...] = (), mcap: bool = False) -> Path:
    """A bag of RealSense's three topics from ``data`` ((rgb uint8 HxWx3, depth uint16 mm HxW) per frame) and the
    intrinsics ``K``: one colour frame every 100 ms from ``T0``, its depth ``depth_dt_ms`` later (``depth`` "16UC1"
    mm or "32FC1" m), camera_info with the colour frame's stamp; bag times 1 ms after the stamps (transport).
    ``colour``: "rgb8", "bgr8" (Image) or "png" (CompressedImage on ``RS_COLOR``/compressed); ``skip``: topics left
    out; ``mcap``: MCAP storage instead of sqlite3 (rosbag2)."""
    b, ts = builder(kind), typestore(kind)
    messages = []
    for i, (rgb, mm) in enumerate(data):
        t = T0 + i * 100_000_000
        if colour == "png":
            ok, buf = cv2.imencode(".png", rgb[..., ::-1])
            cmsg = b.new("sensor_msgs/msg/CompressedImage", header=header(b, t, "color_optical"), format="png",
                         data=np.frombuffer(buf.tobytes(), np.uint8))
            messages.append((RS_COLOR + "/compressed", "sensor_msgs/msg/CompressedImage", t, cmsg))
        else:
            pixels = rgb[..., ::-1] if colour == "bgr8" else rgb
            messages.append((RS_COLOR, "sensor_msgs/msg/Image", t, image_msg(b, t, "color_optical", pixels, colour)))
        td = t + round(depth_dt_ms * 1e6)
        dpx = (mm / 1000.0).astype(np.float32) if depth == "32FC1" else mm
        messages.append((RS_DEPTH, "sensor_msgs/msg/Image", td, image_msg(b, td, "color_optical", dpx, depth)))
        info = b.new("sensor_msgs/msg/CameraInfo", header=header(b, t, "color_optical"), height=mm.shape[0],
                     width=mm.shape[1], distortion_model="plumb_bob", d=np.zeros(5), k=np.asarray(K, float).reshape(-1),
                     r=np.eye(3).reshape(-1), p=np.zeros(12))
        messages.append((RS_INFO, "sensor_msgs/msg/CameraInfo", t, info))
    if kind == "rosbag2":
        from rosbags.rosbag2 import StoragePlugin, Writer
        storage = StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3
        writer, serialize = Writer(path, version=8, storage_plugin=storage), ts.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer
        writer, serialize = Writer(path), ts.serialize_ros1
    with writer:
        conns = {}
        for topic, msgtype, t, msg in sorted(messages, key=lambda m: m[2]):
            if topic in skip:
                continue
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], t + 1_000_000, serialize(msg, msgtype))
    return path


__all__ = ["RS_COLOR", "RS_DEPTH", "RS_INFO", "T0", "image_msg", "write_realsense_bag"]
