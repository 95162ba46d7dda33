"""rmdata's rosbag2 export against the floor: a plain, hand-written rosbags Writer loop over the same episodes.

``run(source_dir, work)`` exports the kept episodes of ``source_dir`` with ``export_rosbag(kind="rosbag2")`` and
writes the same messages (same topics, types, fields, JSON, stamps, one bag per episode, MCAP storage with zstd
chunks, metadata version 8, the episode's metadata as custom data and a latched first message) with a loop that uses
rosbags and numpy/scipy only; rmdata is used just to read the episodes back (``episode_files`` + ``load_episode``),
which both sides do. What the plain loop leaves out is what the export adds: the source-id hash of each file, the
fsync of each bag and the rename into place, the export marker and the skip check. Each side runs once untimed (the
typestore's serialisers compile on first use), then the two take turns ``repeats`` times into fresh folders; each
side's best time counts. After
timing, both outputs are read back with rosbags' AnyReader and must hold byte-identical messages, or ``run`` raises.

    .venv/bin/python benchmarks/_export_rosbag.py   # ~5 test episodes of ~6 rounds, prints the dict
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def _frame(x_axis: np.ndarray, y_hint: np.ndarray) -> np.ndarray:
    """Rotation with local x along ``x_axis``, local y as near ``y_hint`` as orthogonality allows (any perpendicular
    when they are parallel)."""
    x = x_axis / np.linalg.norm(x_axis)
    y = y_hint - x * float(x @ y_hint)
    if np.linalg.norm(y) < 1e-9:
        y = np.cross(x, np.eye(3)[int(np.argmin(np.abs(x)))])
    y = y / np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def _plain_export(episodes: list[Any], out: Path, ts: Any) -> int:
    """The floor: every message built field by field with the Humble classes, written with rosbags' Writer."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from scipy.spatial.transform import Rotation

    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Vector3, Point, Quaternion = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"], \
        T["geometry_msgs/msg/Quaternion"]
    Marker, ColorRGBA, String = T["visualization_msgs/msg/Marker"], T["std_msgs/msg/ColorRGBA"], \
        T["std_msgs/msg/String"]
    zero = QosTime(0, 0)
    latched = [Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
                   QosLiveliness.AUTOMATIC, zero, False)]
    part_rgb = ((0.95, 0.75, 0.20), (0.55, 0.35, 0.85), (0.20, 0.75, 0.80), (0.85, 0.45, 0.30))
    axis_rgb = {"longitudinal": (0.90, 0.15, 0.15), "normal": (0.20, 0.35, 0.95), "binormal": (0.15, 0.75, 0.20)}

    def quat(R: np.ndarray) -> Any:
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        return Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))

    def header(t: int, frame: str) -> Any:
        return Header(stamp=Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000), frame_id=frame)

    def tcp(t: int, child: str, pos: np.ndarray, l: np.ndarray, b: np.ndarray) -> Any:
        zy = _frame(l, b)
        R = np.stack([np.cross(zy[:, 1], zy[:, 0]), zy[:, 1], zy[:, 0]], axis=1)  # z = pointing, y = fingers
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(t, "world"), child_frame_id=child, transform=T["geometry_msgs/msg/Transform"](
                translation=Vector3(x=float(pos[0]), y=float(pos[1]), z=float(pos[2])), rotation=quat(R)))

    def marker(t: int, ns: str, i: int, kind: int, c: np.ndarray, R: np.ndarray, s: np.ndarray, rgba: tuple) -> Any:
        return Marker(
            header=header(t, "world"), ns=ns, id=i, type=kind, action=0,
            pose=T["geometry_msgs/msg/Pose"](position=Point(x=float(c[0]), y=float(c[1]), z=float(c[2])),
                                             orientation=quat(R)),
            scale=Vector3(x=float(s[0]), y=float(s[1]), z=float(s[2])), color=ColorRGBA(*rgba),
            lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False, points=[],
            colors=[], texture_resource="", texture=T["sensor_msgs/msg/CompressedImage"](
                header=header(0, ""), format="", data=np.zeros(0, np.uint8)),
            uv_coordinates=[], text="", mesh_resource="",
            mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
            mesh_use_embedded_materials=False)

    def dumps(obj: Any) -> Any:
        return String(data=json.dumps(obj, ensure_ascii=False))

    def bag(ep: Any) -> int:
        n = 0
        meta = ep.meta.to_dict()
        writer = Writer(out / ep.meta.episode_id, version=8, storage_plugin=StoragePlugin.MCAP)
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.set_custom_data("rmdata.episode", json.dumps(meta, ensure_ascii=False))
        conns: dict[str, Any] = {}

        def write(topic: str, t: int, msg: Any, **qos: Any) -> None:
            nonlocal n
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=ts, **qos)
            writer.write(conns[topic], t, ts.serialize_cdr(msg, msg.__msgtype__))
            n += 1

        # The same clock as the export on these episodes: each round's start, +1 ns where it does not advance.
        times: list[int] = []
        for r in ep.rounds:
            t = int(round(r.started * 1e9))
            times.append(t if not times or t > times[-1] else times[-1] + 1)
        with writer:
            write("/rmdata/episode", times[0], dumps(meta), offered_qos_profiles=latched)
            for r, t in zip(ep.rounds, times, strict=True):
                im = r.image
                if im is not None:
                    write("/camera/image/compressed", t, T["sensor_msgs/msg/CompressedImage"](
                        header=header(t, im.camera), format=im.format, data=np.frombuffer(im.data, np.uint8)))
                    if im.intrinsic is None:  # uncalibrated: ROS's zeros
                        model, d, k, rr, p = "", np.zeros(0), np.zeros(9), np.zeros(9), np.zeros(12)
                    else:  # an ideal pinhole: K, R = I, P = [K | 0]
                        k = np.asarray(im.intrinsic, dtype=np.float64)
                        model, d, rr = "plumb_bob", np.zeros(5), np.eye(3).reshape(-1)
                        p = np.hstack([k.reshape(3, 3), np.zeros((3, 1))]).reshape(-1)
                    write("/camera/camera_info", t, T["sensor_msgs/msg/CameraInfo"](
                        header=header(t, im.camera), height=im.height, width=im.width, distortion_model=model,
                        d=d, k=k, r=rr, p=p, binning_x=0, binning_y=0,
                        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                  do_rectify=False)))
                g, a = r.scene.gripper, r.action
                tfs = [tcp(t, "gripper", g.position, g.longitudinal, g.binormal)]
                if a is not None:
                    tfs.append(tcp(t, "goal", a.position, a.longitudinal, a.binormal))
                write("/tf", t, T["tf2_msgs/msg/TFMessage"](transforms=tfs))
                markers = []
                for i, p in enumerate(r.scene.parts):
                    size = np.abs(p.size)
                    markers.append(marker(t, p.name, 0, 1, p.center, _frame(p.longitudinal, p.binormal), size,
                                          (*part_rgb[i % 4], 0.35)))
                    length = max(0.03, 0.5 * float(size.max()) + 0.02)
                    for k, axis in enumerate(("longitudinal", "normal", "binormal"), start=1):
                        R = _frame(getattr(p, axis), np.array([0.0, 0.0, 1.0]))
                        markers.append(marker(t, p.name, k, 0, p.center, R,
                                              np.array([length, 0.06 * length, 0.14 * length]),
                                              (*axis_rgb[axis], 1.0)))
                write("/scene/parts", t, T["visualization_msgs/msg/MarkerArray"](markers=markers))
                desc = None if im is None else {"format": im.format, "width": im.width, "height": im.height,
                                                "camera": im.camera}
                if im is not None and im.intrinsic is not None:
                    desc["intrinsic"] = list(im.intrinsic)
                if im is not None and im.extrinsic is not None:
                    desc["extrinsic"] = list(im.extrinsic)
                write("/rmdata/user", t, dumps({"round": r.index, "text": r.user_text, "hint": r.hint,
                                                "feedback": r.feedback, "started": r.started, "image": desc}))
                if r.hint is not None:
                    write("/rmdata/hint", t, dumps({"round": r.index, "hint": r.hint, "self_talk": r.hint_self_talk}))
                write("/rmdata/assistant", t, dumps({"round": r.index, "text": r.assistant_text,
                                                     "mistake": r.teacher_mistake}))
                write("/rmdata/action", t, dumps({"round": r.index, "action": None if a is None else a.to_dict(),
                                                  "parse_error": r.parse_error}))
                write("/rmdata/outcome", t, dumps({"round": r.index,
                                                   "outcome": None if r.outcome is None else r.outcome.to_dict(),
                                                   "timings": dict(r.timings)}))
        return n

    out.mkdir(parents=True)
    return sum(bag(ep) for ep in episodes)


def _messages(bags: list[Path]) -> dict[str, list[tuple[str, int, bytes]]]:
    """episode id -> every (topic, stamp, serialised bytes) of its bag, in order, read back with AnyReader."""
    from rosbags.highlevel import AnyReader

    out = {}
    for path in bags:
        with AnyReader([path]) as reader:
            msgs = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
            first = next(c for c in reader.connections if c.topic == "/rmdata/episode")
            meta = reader.deserialize(next(raw for c, _, raw in reader.messages([first])), first.msgtype)
        out[json.loads(meta.data)["episode_id"]] = msgs
    return out


def run(source_dir: Path, work: Path, repeats: int = 5) -> dict:
    """Messages per second of ``export_rosbag`` (rosbag2) and of the plain loop on the same episodes, and their
    ratio (rmdata / plain; 1.0 = no cost over the floor). ``work`` receives the bags (fresh folders per run)."""
    from rosbags.typesys import Stores, get_typestore

    from rmdata.format.export import ExportSelection
    from rmdata.format.rosbag_export import RosbagExportConfig, export_rosbag
    from rmdata.format.store import episode_files, load_episode

    source_dir, work = Path(source_dir), Path(work)
    ts = get_typestore(Stores.ROS2_HUMBLE)  # one store for every plain run, as the export caches its own

    def rmdata_run(out: Path) -> int:
        return export_rosbag(RosbagExportConfig(ExportSelection(source_dir), out, "rosbag2")).items

    def plain_run(out: Path) -> int:
        episodes = [ep for ep in (load_episode(p) for p in episode_files(source_dir)) if ep.meta.success]
        return _plain_export(episodes, out, ts)

    sides = (("rmdata", rmdata_run), ("plain", plain_run))
    for name, fn in sides:
        fn(work / f"{name}-warmup")
    best: dict[str, tuple[float, int]] = {}
    for i in range(repeats):  # taking turns, so that a slow moment of a shared machine falls on both sides
        for name, fn in sides:
            start = time.perf_counter()
            n = fn(work / f"{name}-{i}")
            elapsed = time.perf_counter() - start
            if name not in best or elapsed < best[name][0]:
                best[name] = (elapsed, n)
    (t_r, n_r), (t_p, n_p) = best["rmdata"], best["plain"]
    # Honesty check, untimed: both sides wrote the very same bytes on the same topics at the same stamps.
    if _messages([p for p in (work / "rmdata-0").iterdir() if p.is_dir()]) != _messages(
            list((work / "plain-0").iterdir())):
        raise RuntimeError("the export and the plain loop did not write the same messages")
    rmdata_rate, plain_rate = n_r / t_r, n_p / t_p
    return {"rmdata_msgs_per_s": rmdata_rate, "plain_msgs_per_s": plain_rate, "ratio": rmdata_rate / plain_rate,
            "messages": n_r, "rmdata_s": t_r, "plain_s": t_p}


def main() -> None:
    from rmdata.format.store import write_episode
    from rmdata.testing.episodes import make_test_episode

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "dataset"
        for i in range(5):
            write_episode(src, make_test_episode(6, episode_id=f"ep_{i + 1:06d}", tag=f"b{i}", image_format="jpeg",
                                                 image_size=(256, 192), noise_images=True))
        print(run(src, Path(tmp) / "work"))


if __name__ == "__main__":
    main()
