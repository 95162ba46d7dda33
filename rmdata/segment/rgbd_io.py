"""RGB-D frames from files and ROS bags, as ``rmdata.segment.rgbd.RgbdFrame``: what ``rmdata scene`` reads.

Files (``load_frame_files``; each loader also alone):
- RGB: any image cv2 reads, returned in RGB order;
- depth: a 16-bit PNG (or TIFF) of integer units, ``depth_scale`` metres each (RealSense's default: 0.001, i.e.
  millimetres), or a ``.npy`` of float metres or of integer units (x ``depth_scale``); aligned to the RGB image, so
  of its size; 0 = no return;
- intrinsics JSON: ``{"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]}``, ``{"fx": .., "fy": .., "cx": .., "cy": ..}``
  or a ROS camera_info ``{"k": [9 numbers]}`` (ROS 1: "K"); optional "width"/"height" are checked against the image,
  non-zero distortion ("d"/"D") is noted as ignored (the pinhole model);
- extrinsics JSON: ``{"T_world_camera": 4x4}``, the camera's pose in the world (p_world = T p_camera), or
  ``{"T_camera_world": 4x4 or 3x4}``, world to camera; either becomes the 3x4 world-to-camera the code uses, after a
  check that it is rigid. Without one, the world is the camera frame.

ROS bags (``read_bag_frame``; ROS 1 ``.bag`` files and ROS 2 bag folders, through rosbags' ``AnyReader``): the colour
frame (sensor_msgs/Image rgb8/bgr8/rgba8/bgra8/mono8, or CompressedImage), the depth aligned to it (Image 16UC1 in
units of ``depth_scale``, or 32FC1 metres) and CameraInfo, RealSense's topics by default. The depth and camera_info
messages paired with the colour frame are those nearest to it by header stamp (the capture time; the bag's own time
adds transport delays), within ``max_offset_s``; the frame's notes say how far apart they were.

Every user mistake (a missing file, a wrong shape, a missing topic) is a ConfigError saying what is wrong, all of a
file set's problems at once. Files are data: JSON and .npy (``allow_pickle=False``) only, never pickle.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rmdata.errors import ConfigError
from rmdata.segment.defaults import COLOR_TOPIC, DEPTH_SCALE, DEPTH_TOPIC, INFO_TOPIC
from rmdata.segment.images import read_rgb
from rmdata.segment.rgbd import IDENTITY_EXTRINSIC, RgbdFrame, as_world_to_camera, intrinsic_problems, rigid_problems

# A float depth whose median is beyond this is no depth in metres (no RGB-D camera reaches it): millimetres, surely.
MAX_METRES = 20.0
# The colour and depth frames of one RealSense frame carry (near) the same stamp; at 30 fps the next one is 33 ms
# away. 20 ms: within one frame, and a hand moving at 0.5 m/s moves 1 cm in it.
MAX_OFFSET_S = 0.02
IMAGE_T, COMPRESSED_T, INFO_T = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo"
_COLOUR_ENCODINGS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True),
                     "mono8": (1, False)}  # channels, BGR order
_DEPTH_ENCODINGS = {"16uc1": np.uint16, "mono16": np.uint16, "32fc1": np.float32}


def _raise(what: str, problems: list[str]) -> None:
    if problems:
        raise ConfigError(f"{what}: " + "; ".join(problems))


# ------------------------------------------------------------------------------------------------ files
def _rgb(path: Path) -> tuple[np.ndarray | None, list[str]]:
    if not path.is_file():
        return None, [f"RGB image {path}: no such file"]
    rgb, problems = read_rgb(path)
    return rgb, [f"RGB image {path}: {p.split(': ', 1)[-1]}" for p in problems]


def load_rgb(path: str | Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 in RGB order (grey expanded, alpha dropped)."""
    rgb, problems = _rgb(Path(path))
    _raise("cannot load the RGB image", problems)
    return rgb


def depth_from_array(raw: np.ndarray, depth_scale: float = DEPTH_SCALE, what: str = "depth") -> tuple[
        np.ndarray | None, list[str]]:
    """A depth image as (H, W) float64 metres: integers times ``depth_scale``, floats as metres; (problems)."""
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        return None, [f"depth_scale is {depth_scale}; it is the metres per depth unit (0.001 for millimetres)"]
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[..., 0]
    if raw.ndim != 2:
        extra = f" ({raw.shape[2]} channels: a colour picture of depth?)" if raw.ndim == 3 else ""
        return None, [f"{what} has shape {raw.shape}{extra}; a depth image is one channel (H, W)"]
    if raw.dtype == np.uint8:
        return None, [f"{what} is 8-bit, too coarse for depth (an 8-bit depth image is usually a picture of it); "
                      "save the camera's 16-bit depth"]
    if np.issubdtype(raw.dtype, np.integer):
        return np.where(raw > 0, raw, 0).astype(np.float64) * depth_scale, []
    if np.issubdtype(raw.dtype, np.floating):
        depth = raw.astype(np.float64)
        with np.errstate(invalid="ignore"):
            seen = depth[np.isfinite(depth) & (depth > 0)]
        if seen.size and float(np.median(seen)) > MAX_METRES:
            return None, [f"{what} holds floats read as metres, but their median is {float(np.median(seen)):.0f} m: "
                          "millimetres? divide by 1000, or save them as integers (uint16)"]
        return depth, []
    return None, [f"{what} is {raw.dtype}; depth is integers (units of depth_scale) or floats (metres)"]


def _depth(path: Path, depth_scale: float) -> tuple[np.ndarray | None, list[str]]:
    what = f"depth {path}"
    if not path.is_file():
        return None, [f"{what}: no such file"]
    if path.suffix.lower() == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)  # data, never code: an object array is refused
        except ValueError as e:
            reason = "it holds Python objects" if "pickle" in str(e) else str(e)
            return None, [f"{what}: not a numeric .npy array ({reason})"]
        except OSError as e:
            return None, [f"{what}: cannot be read ({e})"]
    else:
        import cv2

        data = np.fromfile(path, np.uint8)
        raw = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None  # UNCHANGED: 16 bits stay 16
        if raw is None:
            return None, [f"{what}: not a readable image (depth is a 16-bit PNG or a .npy)"]
    return depth_from_array(raw, depth_scale, what)


def load_depth(path: str | Path, depth_scale: float = DEPTH_SCALE) -> np.ndarray:
    """A depth file (16-bit PNG/TIFF of units, or .npy of float metres or integer units) as (H, W) float metres."""
    depth, problems = _depth(Path(path), depth_scale)
    _raise("cannot load the depth", problems)
    return depth


def _json(path: Path, what: str) -> tuple[dict | None, list[str]]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None, [f"{what} {path}: no such file"]
    except (OSError, UnicodeDecodeError) as e:
        return None, [f"{what} {path}: cannot be read ({e})"]
    except json.JSONDecodeError as e:
        return None, [f"{what} {path}: not JSON ({e.msg} at line {e.lineno}, column {e.colno})"]
    if not isinstance(data, dict):
        return None, [f"{what} {path}: a JSON object ({{...}}) is expected, not a {type(data).__name__}"]
    return data, []


def _matrix(value: Any, shapes: tuple[tuple[int, int], ...], what: str) -> tuple[np.ndarray | None, list[str]]:
    """A JSON list of numbers (nested rows, or flat) as a matrix of one of ``shapes``."""
    def numbers(v: Any) -> bool:
        if isinstance(v, list):
            return all(numbers(x) for x in v)
        return isinstance(v, int | float) and not isinstance(v, bool)

    if not isinstance(value, list) or not numbers(value):
        return None, [f"{what} must be a list of numbers (rows of a matrix, or flat), got {json.dumps(value)[:60]}"]
    try:
        a = np.array(value, dtype=np.float64)
    except ValueError:
        return None, [f"{what}: rows of different lengths"]
    for shape in shapes:
        if a.shape == shape or (a.ndim == 1 and a.size == shape[0] * shape[1]):
            return a.reshape(shape), []
    wanted = " or ".join(f"{r}x{c} ({r * c} numbers)" for r, c in shapes)
    return None, [f"{what} has shape {a.shape}; expected {wanted}"]


def _size_problems(info_size: tuple[int, int] | None, image_size: tuple[int, int] | None, what: str) -> list[str]:
    if info_size is None or image_size is None or tuple(info_size) == tuple(image_size):
        return []
    return [f"{what} is for a {info_size[0]}x{info_size[1]} image, the image is {image_size[0]}x{image_size[1]}: "
            "take the calibration of this stream and resolution (or scale fx, fy, cx, cy with the image)"]


def _distortion_note(d: Any, what: str) -> list[str]:
    try:
        coeffs = np.asarray(d, dtype=np.float64).reshape(-1) if d is not None else np.zeros(0)
    except (TypeError, ValueError):
        return [f"{what} gives distortion coefficients that are not numbers, ignored"]
    if coeffs.size and not np.all(np.abs(coeffs) <= 1e-6):  # NaN counts as non-zero
        return [f"{what} gives non-zero distortion coefficients, ignored (pinhole model): points near the image "
                "border are off; undistort the images for the best accuracy"]
    return []


def _intrinsics(path: Path, image_size: tuple[int, int] | None) -> tuple[np.ndarray | None, list[str], list[str]]:
    """(K, problems, notes) of an intrinsics JSON; ``image_size`` (width, height) to check it against."""
    what = f"intrinsics {path}"
    data, problems = _json(path, "intrinsics")
    if data is None:
        return None, problems, []
    matrix_keys = [k for k in ("K", "k") if k in data]
    focal = ("fx", "fy", "cx", "cy")
    given = [k for k in focal if k in data]
    if len(matrix_keys) + bool(given) != 1:
        found = ", ".join(sorted(map(str, data))) or "none"
        return None, [f"{what}: expected one of \"K\" (3x3), \"k\" (9 numbers, ROS camera_info) or \"fx\", \"fy\", "
                      f"\"cx\", \"cy\"; the file has keys: {found}"], []
    if matrix_keys:
        K, problems = _matrix(data[matrix_keys[0]], ((3, 3),), f"{what}: \"{matrix_keys[0]}\"")
    else:
        missing = [k for k in focal if k not in data]
        bad = [k for k in given if not isinstance(data[k], int | float) or isinstance(data[k], bool)]
        problems = ([f"{what}: missing {', '.join(missing)}"] if missing else []) + [
            f"{what}: {k} is {data[k]!r}, not a number" for k in bad]
        K = None if problems else np.array([[data["fx"], 0, data["cx"]], [0, data["fy"], data["cy"]], [0, 0, 1]],
                                           dtype=np.float64)
    if K is None:
        return None, problems, []
    problems = [f"{what}: {p}" for p in intrinsic_problems(K)]
    w, h = data.get("width"), data.get("height")
    if (w is not None or h is not None) and not all(isinstance(x, int) and x > 0 for x in (w, h)):
        problems.append(f"{what}: width and height, when given, are both positive integers (got {w!r}, {h!r})")
    else:
        problems += _size_problems(None if w is None else (w, h), image_size, what)
    notes = _distortion_note(data.get("d", data.get("D")), what)
    return (None if problems else K), problems, notes


def load_intrinsics(path: str | Path, image_size: tuple[int, int] | None = None) -> np.ndarray:
    """K (3x3) from an intrinsics JSON (the three forms above); ``image_size`` (width, height) checks its
    "width"/"height" when it gives them."""
    K, problems, _ = _intrinsics(Path(path), image_size)
    _raise("cannot load the intrinsics", problems)
    return K


def _extrinsics(path: Path) -> tuple[np.ndarray | None, list[str]]:
    what = f"extrinsics {path}"
    data, problems = _json(path, "extrinsics")
    if data is None:
        return None, problems
    keys = [k for k in ("T_world_camera", "T_camera_world") if k in data]
    if len(keys) != 1:
        found = ", ".join(sorted(map(str, data))) or "none"
        return None, [f"{what}: expected one of \"T_world_camera\" (the camera's pose in the world, 4x4) or "
                      f"\"T_camera_world\" (world to camera, 4x4 or 3x4); the file has keys: {found}"]
    key = keys[0]
    T, problems = _matrix(data[key], ((4, 4), (3, 4)), f"{what}: \"{key}\"")
    if T is None:
        return None, problems
    problems = [f"{what}: {p}" for p in rigid_problems(T, f'"{key}"')]
    if problems:
        return None, problems
    T = as_world_to_camera(T)
    if key == "T_world_camera":  # camera -> world; its inverse [R^T | -R^T t] is world -> camera
        R, t = T[:, :3], T[:, 3]
        T = np.hstack([R.T, (-R.T @ t)[:, None]])
    return T, []


def load_extrinsics(path: str | Path) -> np.ndarray:
    """The 3x4 world-to-camera transform from an extrinsics JSON (either form above)."""
    T, problems = _extrinsics(Path(path))
    _raise("cannot load the extrinsics", problems)
    return T


def load_frame_files(rgb: str | Path, depth: str | Path, intrinsics: str | Path, extrinsics: str | Path | None = None,
                     depth_scale: float = DEPTH_SCALE, camera: str = "camera") -> RgbdFrame:
    """An RgbdFrame from its files; every problem of every file in one ConfigError."""
    image, problems = _rgb(Path(rgb))
    d, p = _depth(Path(depth), depth_scale)
    problems += p
    size = None if image is None else (image.shape[1], image.shape[0])
    K, p, notes = _intrinsics(Path(intrinsics), size)
    problems += p
    T = IDENTITY_EXTRINSIC
    if extrinsics is not None:
        T, p = _extrinsics(Path(extrinsics))
        problems += p
    if image is not None and d is not None and d.shape != image.shape[:2]:
        problems.append(f"depth {depth} is {d.shape[1]}x{d.shape[0]}, the RGB image {image.shape[1]}x"
                        f"{image.shape[0]}: give depth aligned to the colour camera (RealSense: align_depth, or "
                        "the aligned_depth_to_color stream)")
    _raise("cannot load the RGB-D frame", problems)
    return RgbdFrame(image, d, K, T, camera, notes=tuple(notes))


# ------------------------------------------------------------------------------------------------ ROS bags
@dataclass(frozen=True)
class _Stamped:
    """One message of a bag, located: its header stamp (capture time) and its bag time (to read it again)."""

    stamp_ns: int
    log_ns: int


def header_stamp_ns(raw: bytes | memoryview, ros2: bool) -> int:
    """The header stamp of a serialized message whose first field is a std_msgs/Header (Image, CompressedImage,
    CameraInfo), read from its bytes: finding the frames to pair needs every message's time, not its pixels.

    ROS 2 (CDR): a 4-byte encapsulation header (its second byte 1 = little-endian, 0 = big), then the stamp's int32
    sec and uint32 nanosec. ROS 1: Header.seq (uint32), then the stamp's uint32 secs and nsecs, little-endian."""
    if ros2:
        sec, nsec = struct.unpack_from("<iI" if raw[1] & 1 else ">iI", raw, 4)
    else:
        sec, nsec = struct.unpack_from("<II", raw, 4)
    return sec * 1_000_000_000 + nsec


def _topics_text(reader) -> str:
    return ", ".join(f"{c.topic} ({c.msgtype.replace('/msg/', '/')})"
                     for c in sorted(reader.connections, key=lambda c: c.topic)) or "none"


def _connections(reader, topics: dict[str, str], types: dict[str, tuple[str, ...]]) -> dict[str, list]:
    """role -> the bag's connections of its topic, checked for type; every missing or mistyped topic at once."""
    problems, out = [], {}
    for role, topic in topics.items():
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            problems.append(f"no {role} topic {topic!r}")
        elif bad := [c.msgtype for c in conns if c.msgtype not in types[role]]:
            problems.append(f"the {role} topic {topic} holds {bad[0].replace('/msg/', '/')}, not "
                            f"{' or '.join(t.replace('/msg/', '/') for t in types[role])}")
        out[role] = conns
    if problems:
        raise ConfigError(f"ROS bag {reader.paths[0]}: {'; '.join(problems)}. The bag holds: {_topics_text(reader)}")
    return out


def _pick(found: list[_Stamped], role: str, topic: str, index: int, stamp: float | None,
          slack_s: float) -> _Stamped:
    if not found:
        raise ConfigError(f"the {role} topic {topic} holds no message")
    if stamp is None:
        if not -len(found) <= index < len(found):
            raise ConfigError(f"frame index {index}: the {role} topic {topic} holds {len(found)} frames "
                              f"(0 to {len(found) - 1}, or negative from the end)")
        return found[index]
    t_ns = round(stamp * 1e9)
    first, last = found[0].stamp_ns, found[-1].stamp_ns
    if not first - slack_s * 1e9 <= t_ns <= last + slack_s * 1e9:
        raise ConfigError(f"stamp {stamp:.6f} s is outside the {role} frames of {topic}, which run from "
                          f"{first / 1e9:.6f} to {last / 1e9:.6f} s")
    return min(found, key=lambda m: abs(m.stamp_ns - t_ns))


def _nearest(found: list[_Stamped], t_ns: int, role: str, topic: str, limit_s: float | None) -> _Stamped:
    if not found:
        raise ConfigError(f"the {role} topic {topic} holds no message")
    best = min(found, key=lambda m: abs(m.stamp_ns - t_ns))
    offset = abs(best.stamp_ns - t_ns) / 1e9
    if limit_s is not None and offset > limit_s:
        raise ConfigError(f"the nearest {role} message ({topic}) is {offset * 1e3:.1f} ms from the colour frame, "
                          f"more than the {limit_s * 1e3:.0f} ms allowed (max_offset_s): not the same moment")
    return best


def _image_rows(msg, dtype: np.dtype, channels: int, what: str) -> np.ndarray:
    """An Image message's pixels (H, W[, C]), honouring its row ``step`` (rows may be padded) and byte order."""
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    row = msg.width * channels * dt.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.step < row or data.size < msg.step * msg.height:
        raise ConfigError(f"{what}: {data.size} bytes for a {msg.width}x{msg.height} image of step {msg.step}: "
                          "a truncated or inconsistent message")
    rows = data[:msg.step * msg.height].reshape(msg.height, msg.step)[:, :row]
    pixels = np.ascontiguousarray(rows).view(dt).astype(dt.newbyteorder("="))
    return pixels.reshape(msg.height, msg.width, channels) if channels > 1 else pixels.reshape(msg.height, msg.width)


def _colour(msg, msgtype: str, what: str) -> np.ndarray:
    import cv2

    if msgtype == COMPRESSED_T:
        bgr = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ConfigError(f"{what}: its compressed image ({msg.format!r}) does not decode")
        return np.ascontiguousarray(bgr[..., ::-1])
    enc = msg.encoding.lower()
    if enc not in _COLOUR_ENCODINGS:
        raise ConfigError(f"{what}: encoding {msg.encoding!r}; a colour image is one of "
                          f"{', '.join(_COLOUR_ENCODINGS)}")
    channels, bgr_order = _COLOUR_ENCODINGS[enc]
    px = _image_rows(msg, np.uint8, channels, what)
    if channels == 1:
        return np.repeat(px[..., None], 3, axis=2)
    px = px[..., :3]
    return np.ascontiguousarray(px[..., ::-1] if bgr_order else px)


def _depth_msg(msg, depth_scale: float, what: str) -> np.ndarray:
    enc = msg.encoding.lower()
    if enc not in _DEPTH_ENCODINGS:
        raise ConfigError(f"{what}: encoding {msg.encoding!r}; depth is 16UC1 (units of depth_scale) or 32FC1 "
                          "(metres)")
    depth, problems = depth_from_array(_image_rows(msg, _DEPTH_ENCODINGS[enc], 1, what), depth_scale, what)
    _raise("cannot use the depth", problems)
    return depth


def _camera_matrix(msg, what: str, image_size: tuple[int, int]) -> tuple[np.ndarray, list[str]]:
    k = getattr(msg, "k", None)
    k = getattr(msg, "K", None) if k is None else k  # ROS 1 spells CameraInfo's fields in capitals
    K = np.asarray(k if k is not None else [], dtype=np.float64)
    if K.size != 9:
        raise ConfigError(f"{what}: its K holds {K.size} numbers, not 9")
    K = K.reshape(3, 3)
    problems = [f"{what}: {p}" for p in intrinsic_problems(K)]
    problems += _size_problems((msg.width, msg.height) if msg.width and msg.height else None, image_size, what)
    _raise("cannot use the camera_info", problems)
    d = getattr(msg, "d", None)
    return K, _distortion_note(getattr(msg, "D", None) if d is None else d, what)


def read_bag_frame(path: str | Path, color_topic: str = COLOR_TOPIC, depth_topic: str = DEPTH_TOPIC,
                   info_topic: str = INFO_TOPIC, *, index: int = 0, stamp: float | None = None,
                   max_offset_s: float = MAX_OFFSET_S, info_max_offset_s: float | None = None,
                   depth_scale: float = DEPTH_SCALE, extrinsic: np.ndarray | None = None,
                   camera: str | None = None) -> RgbdFrame:
    """One RGB-D frame of a ROS bag (a ROS 1 ``.bag`` file or a ROS 2 bag folder).

    The colour frame is the ``index``-th on ``color_topic`` (negative counts from the end), or, when ``stamp`` (header
    time, seconds) is given, the one nearest to it. The depth frame paired with it is the nearest by header stamp,
    refused beyond ``max_offset_s``; camera_info too, with no limit unless ``info_max_offset_s`` (a camera's
    calibration does not change while it records, and a bag may hold one camera_info only). ``extrinsic``, the 3x4
    world-to-camera (``load_extrinsics``), identity when None; ``camera``, the frame's name (default: the colour
    header's frame_id). The frame's notes give the time offsets."""
    from rosbags.highlevel import AnyReader, AnyReaderError

    from rmdata.format.rosbag_export import typestore

    path = Path(path)
    if not path.exists():
        raise ConfigError(f"no ROS bag at {path} (a ROS 1 .bag file or a ROS 2 bag folder)")
    topics = {"colour": color_topic, "depth": depth_topic, "camera_info": info_topic}
    types = {"colour": (IMAGE_T, COMPRESSED_T), "depth": (IMAGE_T,), "camera_info": (INFO_T,)}
    try:
        # Humble's types for ROS 2 bags that carry no message definitions (ros2 bag's sqlite3 storage); ROS 1 bags
        # always carry theirs.
        with AnyReader([path], default_typestore=typestore("rosbag2")) as reader:
            conns = _connections(reader, topics, types)
            role_of = {c.id: role for role, cs in conns.items() for c in cs}
            found: dict[str, list[_Stamped]] = {role: [] for role in topics}
            for conn, log_ns, raw in reader.messages(connections=[c for cs in conns.values() for c in cs]):
                # A driver that leaves stamps at zero: the bag's time is the best capture time there is.
                found[role_of[conn.id]].append(_Stamped(header_stamp_ns(raw, reader.is2) or log_ns, log_ns))
            for msgs in found.values():
                msgs.sort(key=lambda m: m.stamp_ns)
            colour = _pick(found["colour"], "colour", color_topic, index, stamp, max_offset_s)
            chosen = {"colour": colour,
                      "depth": _nearest(found["depth"], colour.stamp_ns, "depth", depth_topic, max_offset_s),
                      "camera_info": _nearest(found["camera_info"], colour.stamp_ns, "camera_info", info_topic,
                                              info_max_offset_s)}
            msgs = _read_chosen(reader, conns, chosen)
    except (AnyReaderError, OSError) as e:  # rosbags says FileNotFoundError for a folder without metadata.yaml
        raise ConfigError(f"cannot read the ROS bag {path}: {e}") from None
    what = {role: f"{topic} in {path.name}" for role, topic in topics.items()}
    rgb = _colour(msgs["colour"][0], msgs["colour"][1], what["colour"])
    depth = _depth_msg(msgs["depth"][0], depth_scale, what["depth"])
    if depth.shape != rgb.shape[:2]:
        raise ConfigError(f"{what['depth']} is {depth.shape[1]}x{depth.shape[0]}, the colour image {rgb.shape[1]}x"
                          f"{rgb.shape[0]}: take the depth aligned to the colour camera "
                          f"({DEPTH_TOPIC}, realsense-ros's align_depth)")
    K, notes = _camera_matrix(msgs["camera_info"][0], what["camera_info"], (rgb.shape[1], rgb.shape[0]))
    for role in ("depth", "camera_info"):
        dt = (chosen[role].stamp_ns - colour.stamp_ns) / 1e6
        notes.append(f"{topics[role]}: {abs(dt):.1f} ms {'after' if dt >= 0 else 'before'} the colour frame")
    T = IDENTITY_EXTRINSIC if extrinsic is None else np.asarray(extrinsic, dtype=np.float64)
    name = camera or msgs["colour"][0].header.frame_id or "camera"
    return RgbdFrame(rgb, depth, K, T, name, stamp_ns=colour.stamp_ns, notes=tuple(notes))


def _read_chosen(reader, conns: dict[str, list], chosen: dict[str, _Stamped]) -> dict[str, tuple[Any, str]]:
    """The chosen messages, deserialized: role -> (message, type). Only the span of their bag times is read again."""
    start = min(m.log_ns for m in chosen.values())
    stop = max(m.log_ns for m in chosen.values()) + 1
    role_of = {c.id: role for role, cs in conns.items() for c in cs}
    out: dict[str, tuple[Any, str]] = {}
    for conn, log_ns, raw in reader.messages(connections=[c for cs in conns.values() for c in cs], start=start,
                                             stop=stop):
        role = role_of[conn.id]
        want = chosen[role]
        same = log_ns == want.log_ns and (header_stamp_ns(raw, reader.is2) or log_ns) == want.stamp_ns
        if role not in out and same:
            out[role] = (reader.deserialize(raw, conn.msgtype), conn.msgtype)
    if len(out) != len(chosen):  # the first pass found them at these times: a bag that changed while being read
        raise ConfigError(f"ROS bag {reader.paths[0]}: the messages found could not be read again")
    return out


__all__ = ["COLOR_TOPIC", "DEPTH_SCALE", "DEPTH_TOPIC", "INFO_TOPIC", "MAX_OFFSET_S", "depth_from_array",
           "header_stamp_ns", "load_depth", "load_extrinsics", "load_frame_files", "load_intrinsics", "load_rgb",
           "read_bag_frame"]
