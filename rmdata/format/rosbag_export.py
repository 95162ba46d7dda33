"""ROS bag exports: one bag per episode, written with rosbags' own writers, for ROS tools (rviz, ros2 bag, rqt).

Two kinds: ``rosbag2`` (a bag folder per episode, MCAP storage with zstd-compressed chunks, ROS 2 Humble types, the
episode's metadata also in the bag's ``custom_data``) and ``rosbag1`` (a ``.bag`` file per episode, LZ4-compressed
chunks, ROS 1 Noetic types). Both start with the metadata (``EpisodeMeta.to_dict()`` as JSON) as a latched
``/rmdata/episode`` std_msgs/String.

Every round is one stamp (the store's log times: ``foxglove_msgs.round_times_ns``), carried as the bag timestamp and
every header stamp of the round, on these topics (one message per round each, unless said otherwise):

- ``/camera/image/compressed`` sensor_msgs/CompressedImage: the stored JPEG/PNG bytes unchanged (rounds with an image);
- ``/camera/camera_info`` sensor_msgs/CameraInfo: the image's size only (rounds with an image; see ``camera_info``);
- ``/tf`` tf2_msgs/TFMessage: world -> gripper (the round's gripper pose) and world -> goal (its parsed ACTION, if any);
- ``/scene/parts`` visualization_msgs/MarkerArray: per part a CUBE and ARROWs for its three axes (``marker_array``);
- ``/rmdata/user``, ``/rmdata/assistant``, ``/rmdata/action``, ``/rmdata/outcome`` and (rounds with a hint only)
  ``/rmdata/hint`` std_msgs/String: the JSON the episode file's own channels carry (``foxglove_msgs.round_json``).

Bags are named ``<task>-<episode id>-<source id[:8]>`` so that two folders' ``ep_000001`` never collide. Each is
written inside a hidden ``.partial-...`` folder of the output, fsynced, and renamed into place when complete: a killed
export leaves at worst that hidden leftover (safe to delete), never a half bag under a final name, so any bag under a
final name is complete and a rerun skips it (incremental export). The output folder holds a ``rmdata_export.json``
marker, so that an export never writes into (or, with ``overwrite``, replaces bags in) a folder that is not one.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rmdata.errors import ConfigError
from rmdata.format import foxglove_msgs as fm
from rmdata.format.durable import fsync_path, fsync_tree, write_text_atomic
from rmdata.format.export import (
    ExportSelection,
    ExportSummary,
    SourceEpisode,
    iter_selected,
    progress_bar,
    selected_files,
)
from rmdata.records import Episode, GripperPose, Image, Part, Round

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

KINDS = ("rosbag2", "rosbag1")
IMAGE_TOPIC, CAMERA_INFO_TOPIC = "/camera/image/compressed", "/camera/camera_info"
TF_TOPIC, PARTS_TOPIC = fm.TF_TOPIC, fm.PARTS_TOPIC
# rmdata's JSON channel -> its bag topic (the scene's numbers are in the markers, so /rmdata/scene is not repeated)
STRING_TOPICS = {fm.USER: "/rmdata/user", fm.ASSISTANT: "/rmdata/assistant", fm.HINT: "/rmdata/hint",
                 fm.ACTION: "/rmdata/action", fm.OUTCOME: "/rmdata/outcome"}
# The episode's metadata, first in every bag and latched: a ROS 1 bag has no metadata of its own, and rosbag2's
# custom_data (where rosbag2 bags carry it too) came with metadata version 6, newer than what Humble's rosbag2 writes,
# so Humble's tools may not show it; every player replays a topic.
EPISODE_TOPIC = "/rmdata/episode"
META_KEY, SOURCE_KEY = "rmdata.episode", "rmdata.source_id"  # rosbag2 custom_data keys (values are strings)
WORLD_FRAME, GRIPPER_FRAME, GOAL_FRAME = fm.WORLD_FRAME, fm.GRIPPER_FRAME, "goal"
MARKER_NAME, MARKER_EXPORT = "rmdata_export.json", "rmdata ROS bags"  # the marker file, and what it says
PARTIAL_PREFIX = ".partial-"

IMAGE_T, CAMERA_INFO_T = "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo"
TF_T, MARKERS_T, STRING_T = "tf2_msgs/msg/TFMessage", "visualization_msgs/msg/MarkerArray", "std_msgs/msg/String"
# A part's markers: (ns = part name, id) with id 0 its box, 1-3 its axes in the paper's order.
PART_AXES = ("longitudinal", "normal", "binormal")
CUBE, ARROW = 1, 0  # visualization_msgs/Marker type constants (the same in ROS 1 and ROS 2)
_COMPRESSION = {"rosbag2": "zstd", "rosbag1": "lz4"}


@dataclass(frozen=True)
class RosbagExportConfig:
    """One ROS bag export.

    selection: which episodes of which dataset folder (tasks, success only).
    out: the output folder: new, empty, or an earlier export of the same kind (its bags are kept; reruns add).
    kind: "rosbag2" (MCAP storage, zstd, ROS 2 Humble types) or "rosbag1" (.bag, LZ4, ROS 1 Noetic types).
    overwrite: rewrite the bags of the selected episodes that are already there (default: skip them).
    progress: show a progress bar (rich) on the terminal.
    """

    selection: ExportSelection
    out: Path
    kind: str
    overwrite: bool = False
    progress: bool = False


# ------------------------------------------------------------------------------------------------ typestores
@cache
def typestore(kind: str) -> Typestore:
    """The typestore of ``kind`` (cached: building one parses hundreds of message definitions)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if kind == "rosbag2":
        return get_typestore(Stores.ROS2_HUMBLE)
    ts = get_typestore(Stores.ROS1_NOETIC)
    # rosbags' Noetic store lacks tf2_msgs. Registered from its one-line definition, it hashes to the md5 of the real
    # tf2_msgs/TFMessage (94810edda583a504dfda3829e70d7eec), so ROS 1 tools accept the /tf connection.
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_T))
    return ts


class MessageBuilder:
    """Builds the messages of one typestore by field name, every field not given at its zero value (ROS's default).

    One builder thus serves ROS 1 and ROS 2, whose messages differ in fields left at zero here (ROS 1's Header.seq,
    ROS 2's Marker.texture and mesh_file). Field names match case-insensitively, because ROS 1 spells CameraInfo's
    D, K, R, P in capitals where ROS 2 has d, k, r, p. The zero fields are built once per type and shared between
    messages: nothing here mutates a message after building it.
    """

    def __init__(self, ts: Typestore):
        self.ts = ts
        self._zeros: dict[str, dict[str, Any]] = {}
        self._names: dict[str, dict[str, str]] = {}
        self._classes: dict[str, type] = {}

    def new(self, msgtype: str, **values: Any) -> Any:
        zeros = self._zeros.get(msgtype)
        if zeros is None:
            fields = self.ts.fielddefs[msgtype][1]
            self._names[msgtype] = {name.lower(): name for name, _ in fields}
            self._classes[msgtype] = self.ts.types[msgtype]
            zeros = self._zeros[msgtype] = {name: self._zero(desc) for name, desc in fields}
        if not values.keys() <= zeros.keys():  # a ROS 1 capital (CameraInfo's D, K, R, P): map the spelling
            names = self._names[msgtype]
            values = {names[k.lower()]: v for k, v in values.items()}
        return self._classes[msgtype](**{**zeros, **values})

    def _zero(self, desc: tuple[Any, Any]) -> Any:
        from rosbags.interfaces import Nodetype

        node, spec = desc
        if node == Nodetype.BASE:
            if spec[0] in ("string", "wstring"):
                return ""
            return False if spec[0] == "bool" else 0.0 if spec[0].startswith("float") else 0
        if node == Nodetype.NAME:
            return self.new(spec)
        sub, length = spec
        n = length if node == Nodetype.ARRAY else 0
        if sub[0] == Nodetype.BASE and sub[1][0] not in ("string", "wstring"):
            # rosbags holds numeric arrays as numpy arrays (byte/char/octet as uint8)
            return np.zeros(n, dtype=np.uint8 if sub[1][0] in ("byte", "char", "octet") else np.dtype(sub[1][0]))
        return [self._zero(sub) for _ in range(n)]


@cache
def builder(kind: str) -> MessageBuilder:
    return MessageBuilder(typestore(kind))


# ------------------------------------------------------------------------------------------------ messages
def header(b: MessageBuilder, t_ns: int, frame_id: str) -> Any:
    stamp = b.new("builtin_interfaces/msg/Time", sec=int(t_ns) // 1_000_000_000, nanosec=int(t_ns) % 1_000_000_000)
    return b.new("std_msgs/msg/Header", stamp=stamp, frame_id=frame_id)


def _vector(b: MessageBuilder, v: np.ndarray, msgtype: str = "geometry_msgs/msg/Vector3") -> Any:
    return b.new(msgtype, x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quaternion(b: MessageBuilder, q_xyzw: np.ndarray) -> Any:
    x, y, z, w = (float(c) for c in q_xyzw)
    return b.new("geometry_msgs/msg/Quaternion", x=x, y=y, z=z, w=w)


def quaternions(rotations: list[np.ndarray]) -> np.ndarray:
    """(x, y, z, w) of each rotation matrix, in one scipy call: its per-call cost is most of a marker's, and the
    values are those of one call per matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.stack(rotations)).as_quat() if rotations else np.zeros((0, 4))


def compressed_image(b: MessageBuilder, image: Image, hdr: Any) -> Any:
    """The stored bytes, not re-encoded; format "jpeg"/"png" as stored; ``hdr`` framed in the camera's name."""
    return b.new(IMAGE_T, header=hdr, format=image.format, data=np.frombuffer(image.data, dtype=np.uint8))


def camera_info(b: MessageBuilder, image: Image, hdr: Any) -> Any:
    """The camera's image size and, when the episode recorded it, its intrinsics.

    A calibrated frame (``Image.intrinsic``, the simulator's K: an ideal pinhole) gets K, R = identity, P = [K | 0]
    and "plumb_bob" with zero distortion. Episodes written before calibrations were recorded get ROS's convention
    for an uncalibrated camera: D, K, R, P left zero and no distortion model, rather than made-up numbers. (The
    camera's pose is not a CameraInfo field; the extrinsic stays in the episode file.)
    """
    if image.intrinsic is None:
        return b.new(CAMERA_INFO_T, header=hdr, height=int(image.height), width=int(image.width),
                     distortion_model="", d=np.zeros(0), k=np.zeros(9), r=np.zeros(9), p=np.zeros(12))
    k = np.asarray(image.intrinsic, dtype=np.float64)
    p = np.hstack([k.reshape(3, 3), np.zeros((3, 1))]).reshape(-1)
    return b.new(CAMERA_INFO_T, header=hdr, height=int(image.height), width=int(image.width),
                 distortion_model="plumb_bob", d=np.zeros(5), k=k, r=np.eye(3).reshape(-1), p=p)


def _tf_poses(r: Round) -> list[tuple[str, GripperPose]]:
    """world -> gripper (where the gripper is this round) and, when the ACTION parsed, world -> goal (where it was
    told to go: a goal pose has the gripper's axes, so it gets the same frame convention)."""
    poses = [(GRIPPER_FRAME, r.scene.gripper)]
    if r.action is not None:
        a = r.action
        poses.append((GOAL_FRAME, GripperPose(a.position, a.longitudinal, a.binormal, bool(a.gripper))))
    return poses


def transforms(b: MessageBuilder, poses: list[tuple[str, GripperPose]], quats: np.ndarray, world: Any) -> Any:
    """The TFMessage of ``poses`` (child frame, pose), ``quats`` their rotations' quaternions. The TCP frame:
    z = longitudinal (pointing), y = binormal (finger opening), x = y × z, as axes.frame_from_axes;
    gripper_rotation builds the same frame but orthogonalises y and survives a degenerate axis."""
    return b.new(TF_T, transforms=[
        b.new("geometry_msgs/msg/TransformStamped", header=world, child_frame_id=child,
              transform=b.new("geometry_msgs/msg/Transform", translation=_vector(b, pose.position),
                              rotation=_quaternion(b, q)))
        for (child, pose), q in zip(poses, quats, strict=True)])


def _part_marker_specs(part: Part, index: int) -> list[tuple[int, int, np.ndarray, np.ndarray, tuple]]:
    """(id, type, rotation, scale, colour) of a part's markers: its translucent CUBE (centre, size (l, w, h), frame
    (l, b, l × b) as the episode file draws it) and one ARROW from its centre along each of its longitudinal, normal
    and binormal axes."""
    size = np.abs(np.nan_to_num(part.size, nan=0.0))
    r, g, bl = fm.PART_COLOURS[index % len(fm.PART_COLOURS)]
    out = [(0, CUBE, fm.part_rotation(part), size, (r, g, bl, 0.35))]
    # As the episode file's arrows: out of the box by a little, and visible (>= 3 cm) on thin parts. A pose-based
    # ARROW points along its local +x; scale = (length, shaft diameter, head diameter).
    length = max(0.03, 0.5 * float(np.max(size)) + 0.02)
    scale = np.array([length, 0.06 * length, 0.14 * length])
    up = np.array([0.0, 0.0, 1.0])
    for k, axis in enumerate(PART_AXES, start=1):
        out.append((k, ARROW, fm.rotation_xy(getattr(part, axis), up), scale, (*fm.AXIS_COLOURS[axis], 1.0)))
    return out


def marker_array(b: MessageBuilder, specs: list[tuple[Part, tuple]], quats: np.ndarray, world: Any) -> Any:
    """Every part's markers (ns = part name, ids 0-3: the same part keeps its markers from round to round, so rviz
    updates them in place); ``specs`` are (part, ``_part_marker_specs`` row), ``quats`` their rotations'."""
    markers = []
    for (part, (mid, kind, _, scale, rgba)), q in zip(specs, quats, strict=True):
        pose = b.new("geometry_msgs/msg/Pose", position=_vector(b, part.center, "geometry_msgs/msg/Point"),
                     orientation=_quaternion(b, q))
        markers.append(b.new("visualization_msgs/msg/Marker", header=world, ns=part.name, id=mid, type=kind,
                             action=0, pose=pose, scale=_vector(b, scale),
                             color=b.new("std_msgs/msg/ColorRGBA", r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])))
    return b.new(MARKERS_T, markers=markers)


def json_text(payload: Any) -> str:
    return json.dumps(payload, ensure_ascii=False)  # as the store writes its JSON channels


def round_messages(b: MessageBuilder, r: Round, t_ns: int) -> Iterator[tuple[str, str, Any]]:
    """(topic, type, message) of one round, every one stamped ``t_ns``."""
    # Messages are never changed once built, so the round's messages share one header per frame.
    if r.image is not None:
        camera = header(b, t_ns, r.image.camera)
        yield IMAGE_TOPIC, IMAGE_T, compressed_image(b, r.image, camera)
        yield CAMERA_INFO_TOPIC, CAMERA_INFO_T, camera_info(b, r.image, camera)
    world = header(b, t_ns, WORLD_FRAME)
    poses = _tf_poses(r)
    specs = [(p, spec) for i, p in enumerate(r.scene.parts) for spec in _part_marker_specs(p, i)]
    quats = quaternions([fm.gripper_rotation(pose) for _, pose in poses] + [spec[2] for _, spec in specs])
    yield TF_TOPIC, TF_T, transforms(b, poses, quats[:len(poses)], world)
    yield PARTS_TOPIC, MARKERS_T, marker_array(b, specs, quats[len(poses):], world)
    for channel, payload in fm.round_json(r):
        if channel in STRING_TOPICS:
            yield STRING_TOPICS[channel], STRING_T, b.new(STRING_T, data=json_text(payload))


def bag_messages(episode: Episode, kind: str) -> Iterator[tuple[str, str, int, Any]]:
    """(topic, type, stamp ns, message) of a whole bag, in time order."""
    b = builder(kind)
    # The stamps are the episode file's log times: each round's ``started`` time, or, for rounds that have none,
    # creation time + index seconds; either is made strictly increasing by +1 ns where a round does not come later
    # than the one before. So rounds order and pair by stamp alone, and the bag agrees with the episode file.
    times = fm.round_times_ns(episode)
    first = times[0] if times else (fm.created_ns(episode.meta.created) or 0)
    yield EPISODE_TOPIC, STRING_T, first, b.new(STRING_T, data=json_text(episode.meta.to_dict()))
    for r, t in zip(episode.rounds, times, strict=True):
        for topic, msgtype, msg in round_messages(b, r, t):
            yield topic, msgtype, t, msg


# ------------------------------------------------------------------------------------------------ writing a bag
def _open_writer(kind: str, path: Path, src: SourceEpisode) -> tuple[Any, dict[str, Any]]:
    """An unopened rosbags writer for ``path`` and the connection options that latch a topic in that kind."""
    if kind == "rosbag2":
        from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        # Version 8, the oldest rosbags writes: its QoS profiles are the YAML string that Humble's reader expects
        # (version 9 changed their layout).
        w2 = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
        w2.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)  # zstd inside the MCAP chunks
        w2.set_custom_data(META_KEY, json_text(src.episode.meta.to_dict()))
        w2.set_custom_data(SOURCE_KEY, src.source_id)
        # ROS 2's "latched": transient-local durability, depth 1 (zero times: the middleware's defaults).
        zero = QosTime(0, 0)
        latched = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
                      QosLiveliness.AUTOMATIC, zero, False)
        return w2, {"offered_qos_profiles": [latched]}
    from rosbags.rosbag1 import Writer as Writer1

    w1 = Writer1(path)
    w1.set_compression(Writer1.CompressionFormat.LZ4)
    return w1, {"latching": 1}


@cache
def _definition(kind: str, msgtype: str) -> dict[str, str]:
    """The message definition and hash rosbags' ``add_connection`` would derive from the typestore, derived once per
    type instead of once per connection of every bag (they are the same strings: rosbags' own functions)."""
    ts = typestore(kind)
    if kind == "rosbag2":
        return {"msgdef": ts.generate_msgdef(msgtype, ros_version=2)[0], "rihs01": ts.hash_rihs01(msgtype)}
    msgdef, md5sum = ts.generate_msgdef(msgtype)
    return {"msgdef": msgdef, "md5sum": md5sum}


def write_bag(kind: str, path: Path, src: SourceEpisode) -> int:
    """Write the bag of ``src`` at ``path`` (which must not exist); returns the number of messages."""
    ts = typestore(kind)
    serialize = ts.serialize_cdr if kind == "rosbag2" else ts.serialize_ros1
    writer, latched = _open_writer(kind, path, src)
    connections: dict[str, Any] = {}
    n = 0
    with writer:  # on an exception rosbags aborts the bag (no metadata): it is then never published
        for topic, msgtype, t, msg in bag_messages(src.episode, kind):
            conn = connections.get(topic)
            if conn is None:
                # The episode message is latched, so that a player hands it to late subscribers too.
                opts = latched if topic == EPISODE_TOPIC else {}
                conn = connections[topic] = writer.add_connection(topic, msgtype, **_definition(kind, msgtype),
                                                                  **opts)
            writer.write(conn, t, serialize(msg, msgtype))
            n += 1
    return n


def bag_name(src: SourceEpisode, kind: str) -> str:
    """``<task>-<episode id>-<source id[:8]>`` (+ ``.bag`` for rosbag1), file-name safe and never hidden."""
    def safe(s: str) -> str:
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", s).lstrip(".") or "_"

    stem = f"{safe(src.episode.meta.task)}-{safe(src.episode.meta.episode_id)}-{src.source_id[:8]}"
    return stem + (".bag" if kind == "rosbag1" else "")


def _write_partial(cfg: RosbagExportConfig, src: SourceEpisode) -> tuple[Path, Path, int] | None:
    """Write one episode's bag inside a hidden work folder of the output: (work folder, final path, messages), or
    None when the bag is already there (and not overwritten)."""
    out = Path(cfg.out)
    final = out / bag_name(src, cfg.kind)
    if final.exists() and not cfg.overwrite:
        return None
    # A folder of its own per bag and process: the bag is built inside it under its final name (a rosbag2 folder
    # names its .mcap after itself), and an overwritten bag is moved into it before being deleted.
    work = out / f"{PARTIAL_PREFIX}{final.name}-{os.getpid()}"
    shutil.rmtree(work, ignore_errors=True)  # a leftover of this very process id: nothing else writes there
    work.mkdir()
    try:
        return work, final, write_bag(cfg.kind, work / final.name, src)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise


def _publish(work: Path, final: Path) -> None:
    """Make the finished bag in ``work`` durable and rename it to ``final`` (atomic), then drop ``work``."""
    try:
        fsync_tree(work / final.name)
        if final.is_dir():  # overwrite of a bag folder: no folder can be renamed over a non-empty one
            os.rename(final, work / "replaced")
        os.replace(work / final.name, final)  # atomic; for a .bag file it also replaces the old one in one step
        fsync_path(final.parent)
    finally:
        shutil.rmtree(work, ignore_errors=True)


# ------------------------------------------------------------------------------------------------ the export
def prepare_out(out: Path, kind: str) -> None:
    """Make ``out`` an export folder of ``kind``, or check that it is one; never touches a folder that is not."""
    marker = out / MARKER_NAME
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out} exists and is not a folder; a ROS bag export needs a folder")
    if marker.is_file():
        try:
            info = json.loads(marker.read_text(encoding="utf-8"))
            held = info.get("kind") if info.get("export") == MARKER_EXPORT else None
        except (OSError, ValueError, AttributeError) as e:
            raise ConfigError(f"{marker} is not a readable export marker ({e}); move it away or pick another "
                              "folder") from None
        if held is None:  # the other exports write a marker of this name too
            raise ConfigError(f"{out} holds another rmdata export, not ROS bags; pick another output folder")
        if held != kind:
            raise ConfigError(f"{out} holds a {held!r} export, not {kind!r}; pick another output folder")
        return
    if out.is_dir() and any(out.iterdir()):
        raise ConfigError(f"{out} exists, is not empty and is not a ROS bag export (it has no {MARKER_NAME}); "
                          "pick a new or empty output folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(marker, json.dumps({"export": MARKER_EXPORT, "kind": kind}) + "\n")
    except OSError as e:
        raise ConfigError(f"cannot create the export folder {out}: {e}") from None


def export_rosbag(cfg: RosbagExportConfig) -> ExportSummary:
    """Export the selected episodes of ``cfg.selection.source``, one bag each, into ``cfg.out``.

    Bags already there (same source id) are skipped and counted in ``skipped``, unless ``overwrite``. Raises
    ConfigError for an unknown kind, a source that is no dataset folder, or an output that is no export of this kind;
    EpisodeFormatError for a malformed episode file (the bags finished before it stay).
    """
    if cfg.kind not in KINDS:
        raise ConfigError(f"unknown ROS bag kind {cfg.kind!r}; expected one of {', '.join(KINDS)}")
    files = selected_files(cfg.selection)
    out = Path(cfg.out)
    prepare_out(out, cfg.kind)
    summary = ExportSummary(target=cfg.kind, out=out, item_name="messages",
                            extra={"compression": _COMPRESSION[cfg.kind]})
    start = time.perf_counter()
    # The bags are built in this thread, one after another: building is Python, and threads building bags side by
    # side only took turns at the GIL (measured slower than one). What waits on the disk, the fsync and rename that
    # publish a finished bag, runs in one background thread meanwhile, at most two bags behind.
    publishing: deque[tuple[Future, int]] = deque()

    def settle(bar, task) -> None:
        future, n = publishing.popleft()
        future.result()  # re-raises a publishing error here
        summary.episodes += 1
        summary.items += n
        bar.update(task, advance=1, rate=f"{summary.items / max(time.perf_counter() - start, 1e-9):.0f} msg/s")

    with progress_bar(cfg.progress) as bar, ThreadPoolExecutor(max_workers=1) as publisher:
        task = bar.add_task(cfg.kind, total=len(files), rate="")
        try:
            # One file at a time through iter_selected, so that the bar moves over episodes the filters drop too.
            for path in files:
                srcs = list(iter_selected(cfg.selection, [path]))
                if not srcs:
                    bar.update(task, advance=1)
                for src in srcs:
                    written = _write_partial(cfg, src)
                    if written is None:
                        summary.skipped += 1
                        bar.update(task, advance=1)
                        continue
                    work, final, n = written
                    publishing.append((publisher.submit(_publish, work, final), n))
                    if len(publishing) > 2:
                        settle(bar, task)
        finally:
            while publishing:  # every bag written is published (or its error raised) before the export returns
                settle(bar, task)
    summary.seconds = time.perf_counter() - start
    return summary


__all__ = ["KINDS", "RosbagExportConfig", "bag_messages", "bag_name", "export_rosbag", "write_bag"]
