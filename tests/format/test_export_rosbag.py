"""ROS bag exports, read back with rosbags' own AnyReader only (never with the exporting module), for both kinds.

The source dataset holds three kept episodes and one failed one, built to cover every path of a round: hints or
none, PNG and JPEG, a round with no image, a parse error (no action, no goal frame), increasing ``started`` times,
none at all (the creation-time clock) and all equal (the +1 ns clock). One test kills an export in a subprocess.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections import defaultdict
from dataclasses import dataclass, replace
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from scipy.spatial.transform import Rotation

from rmdata.errors import ConfigError
from rmdata.format.export import ExportSelection, file_id
from rmdata.format.rosbag_export import RosbagExportConfig, export_rosbag
from rmdata.format.store import write_episode
from rmdata.records import Episode
from rmdata.testing.episodes import make_test_episode

KINDS = ("rosbag2", "rosbag1")
ROUND_TOPICS = {  # topic -> type; one message per round (the image topics: per round with an image)
    "/camera/image/compressed": "sensor_msgs/msg/CompressedImage",
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/scene/parts": "visualization_msgs/msg/MarkerArray",
    "/rmdata/user": "std_msgs/msg/String",
    "/rmdata/assistant": "std_msgs/msg/String",
    "/rmdata/action": "std_msgs/msg/String",
    "/rmdata/outcome": "std_msgs/msg/String",
}
HINT, EPISODE = "/rmdata/hint", "/rmdata/episode"
REPO = Path(__file__).resolve().parents[2]


# ------------------------------------------------------------------------------------------------ data
def _source_episodes() -> tuple[list[Episode], Episode]:
    a = make_test_episode(4, episode_id="ep_000001", tag="a", image_format="png")
    b = make_test_episode(3, episode_id="ep_000002", tag="b", image_format="jpeg", started=None,
                          missing_image_round=1)
    c = make_test_episode(3, episode_id="ep_000003", tag="c", with_hints=False, task="stack_cube")
    c = replace(c, rounds=tuple(replace(r, started=1_700_000_100.0) for r in c.rounds))  # no round comes later
    failed = make_test_episode(2, episode_id="ep_000004", tag="f")
    failed = replace(failed, meta=replace(failed.meta, success=False))
    return [a, b, c], failed


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Episode], Episode]:
    folder = tmp_path_factory.mktemp("dataset")
    kept, failed = _source_episodes()
    for ep in kept:
        write_episode(folder, ep)
    write_episode(folder / "failed", failed)
    return folder, {ep.meta.episode_id: ep for ep in kept}, failed


@dataclass
class Bag:
    path: Path
    types: dict[str, str]
    messages: dict[str, list[tuple[int, Any]]]  # topic -> [(bag timestamp, decoded message)] in time order
    custom: dict[str, str] | None  # rosbag2 custom_data

    @property
    def meta(self) -> dict[str, Any]:
        return json.loads(self.messages[EPISODE][0][1].data)

    def json(self, topic: str) -> list[dict[str, Any]]:
        return [json.loads(m.data) for _, m in self.messages[topic]]


def read_bag(path: Path) -> Bag:
    messages: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, t, raw in reader.messages():
            messages[conn.topic].append((t, reader.deserialize(raw, conn.msgtype)))
        custom = reader.readers[0].storage.metadata.custom if reader.is2 else None
    return Bag(path, types, dict(messages), custom)


def bag_paths(out: Path) -> list[Path]:
    """Every entry of an export folder that is neither hidden nor the export marker: what a user takes for bags."""
    return sorted(p for p in out.iterdir() if not p.name.startswith(".") and p.name != "rmdata_export.json")


def export(src: Path, out: Path, kind: str, **kw: Any):
    sel_kw = {k: kw.pop(k) for k in ("tasks", "success_only") if k in kw}
    return export_rosbag(RosbagExportConfig(ExportSelection(src, **sel_kw), out, kind, **kw))


@pytest.fixture(scope="module", params=KINDS)
def exported(request: pytest.FixtureRequest, source, tmp_path_factory) -> tuple[str, dict[str, Bag], Any]:
    """Each kind exported once; the bags keyed by the episode id their metadata names."""
    folder, _, _ = source
    out = tmp_path_factory.mktemp(request.param) / "bags"
    summary = export(folder, out, request.param)
    bags = {(bag := read_bag(p)).meta["episode_id"]: bag for p in bag_paths(out)}
    return request.param, bags, summary


def _quat_xyzw(q: Any) -> list[float]:
    return [q.x, q.y, q.z, q.w]


def _stamp_ns(header: Any) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


# ------------------------------------------------------------------------------------------------ contents
def test_one_bag_per_kept_episode_named_after_it(exported, source):
    kind, bags, summary = exported
    folder, episodes, _ = source
    assert sorted(bags) == sorted(episodes)
    assert (summary.episodes, summary.skipped, summary.target) == (3, 0, kind)
    assert summary.items == sum(sum(len(v) for v in bag.messages.values()) for bag in bags.values())
    for eid, bag in bags.items():
        ep = episodes[eid]
        src_id = file_id(folder / f"{eid}.mcap")
        assert bag.path.name == f"{ep.meta.task}-{eid}-{src_id[:8]}" + (".bag" if kind == "rosbag1" else "")
        assert bag.path.is_dir() == (kind == "rosbag2")


def test_topics_types_and_counts_match_the_rounds(exported, source):
    _, bags, _ = exported
    _, episodes, _ = source
    for eid, bag in bags.items():
        ep = episodes[eid]
        n, n_img, n_hint = (len(ep.rounds), sum(r.image is not None for r in ep.rounds),
                            sum(r.hint is not None for r in ep.rounds))
        expected = {**ROUND_TOPICS, EPISODE: "std_msgs/msg/String", **({HINT: "std_msgs/msg/String"} if n_hint else {})}
        assert bag.types == expected, eid
        counts = {t: len(m) for t, m in bag.messages.items()}
        assert counts == {**{t: n for t in ROUND_TOPICS}, "/camera/image/compressed": n_img,
                          "/camera/camera_info": n_img, EPISODE: 1, **({HINT: n_hint} if n_hint else {})}, eid
    assert any(r.image is None for ep in episodes.values() for r in ep.rounds)  # the data covers the case
    assert any(r.hint is None for ep in episodes.values() for r in ep.rounds)


def test_images_are_the_stored_bytes_and_camera_info_their_size(exported, source):
    _, bags, _ = exported
    _, episodes, _ = source
    for eid, bag in bags.items():
        images = [r.image for r in episodes[eid].rounds if r.image is not None]
        msgs = [m for _, m in bag.messages["/camera/image/compressed"]]
        assert [bytes(m.data) for m in msgs] == [im.data for im in images]
        assert [(m.format, m.header.frame_id) for m in msgs] == [(im.format, im.camera) for im in images]
        infos = [m for _, m in bag.messages["/camera/camera_info"]]
        assert [(i.width, i.height, i.header.frame_id) for i in infos] == [(im.width, im.height, im.camera)
                                                                          for im in images]
        for info, im in zip(infos, images, strict=True):  # the recorded K, or an uncalibrated camera (all zero)
            k = info.k if hasattr(info, "k") else info.K
            p = info.p if hasattr(info, "p") else info.P
            if im.intrinsic is None:
                assert k.shape == (9,) and not k.any() and not p.any()
            else:
                assert k.tolist() == list(im.intrinsic) and p.reshape(3, 4)[:, :3].reshape(-1).tolist() == k.tolist()
    assert {m.format for bag in bags.values() for _, m in bag.messages["/camera/image/compressed"]} == {"png", "jpeg"}


def test_stamps_strictly_increase_and_each_round_shares_one(exported, source):
    _, bags, _ = exported
    _, episodes, _ = source
    for eid, bag in bags.items():
        ep = episodes[eid]
        for topic, msgs in bag.messages.items():
            times = [t for t, _ in msgs]
            assert all(b > a for a, b in pairwise(times)), (eid, topic)
        round_times = [t for t, _ in bag.messages["/rmdata/user"]]
        assert len(round_times) == len(ep.rounds)
        # every per-round topic uses exactly the round's stamps, and headers carry the bag timestamp
        for topic in ("/tf", "/scene/parts", "/rmdata/assistant", "/rmdata/action", "/rmdata/outcome"):
            assert [t for t, _ in bag.messages[topic]] == round_times, (eid, topic)
        image_rounds = [t for t, r in zip(round_times, ep.rounds, strict=True) if r.image is not None]
        for topic in ("/camera/image/compressed", "/camera/camera_info"):
            assert [_stamp_ns(m.header) for t, m in bag.messages[topic]] == image_rounds, (eid, topic)
        assert [_stamp_ns(m.transforms[0].header) for _, m in bag.messages["/tf"]] == round_times
        if all(r.started > 0 for r in ep.rounds) and all(b.started > a.started for a, b in pairwise(ep.rounds)):
            assert round_times == [int(round(r.started * 1e9)) for r in ep.rounds]
        assert bag.messages[EPISODE][0][0] <= round_times[0]  # the metadata comes first


def test_markers_are_a_cube_and_three_axis_arrows_per_part(exported, source):
    _, bags, _ = exported
    _, episodes, _ = source
    for eid, bag in bags.items():
        for (_, arr), r in zip(bag.messages["/scene/parts"], episodes[eid].rounds, strict=True):
            parts = r.scene.parts
            assert len(arr.markers) == 4 * len(parts)
            assert [(m.ns, m.id) for m in arr.markers] == [(p.name, k) for p in parts for k in range(4)]
            for p, (cube, *arrows) in zip(parts, [arr.markers[i:i + 4] for i in range(0, len(arr.markers), 4)],
                                          strict=True):
                assert cube.type == 1 and all(a.type == 0 for a in arrows)  # CUBE, ARROW
                assert cube.header.frame_id == "world"
                pos = [cube.pose.position.x, cube.pose.position.y, cube.pose.position.z]
                np.testing.assert_allclose(pos, p.center, atol=1e-12)
                np.testing.assert_allclose([cube.scale.x, cube.scale.y, cube.scale.z], p.size, atol=1e-12)
                R = Rotation.from_quat(_quat_xyzw(cube.pose.orientation)).as_matrix()
                np.testing.assert_allclose(R[:, 0], p.longitudinal, atol=1e-9)  # the box lies along its axes
                np.testing.assert_allclose(R[:, 1], p.binormal, atol=1e-9)
                for arrow, axis in zip(arrows, (p.longitudinal, p.normal, p.binormal), strict=True):
                    # a pose-based ARROW points along its local +x
                    direction = Rotation.from_quat(_quat_xyzw(arrow.pose.orientation)).apply([1.0, 0.0, 0.0])
                    np.testing.assert_allclose(direction, axis, atol=1e-9)
                    assert arrow.scale.x > 0.0


def test_tf_gives_the_gripper_and_the_goal(exported, source):
    _, bags, _ = exported
    _, episodes, _ = source
    for eid, bag in bags.items():
        rounds = episodes[eid].rounds
        for (_, msg), r in zip(bag.messages["/tf"], rounds, strict=True):
            frames = {(t.header.frame_id, t.child_frame_id): t.transform for t in msg.transforms}
            expected = {("world", "gripper")} | ({("world", "goal")} if r.action is not None else set())
            assert set(frames) == expected
            poses = [(frames["world", "gripper"], r.scene.gripper)]
            if r.action is not None:
                poses.append((frames["world", "goal"], r.action))
            for tf, pose in poses:
                tr = tf.translation
                np.testing.assert_allclose([tr.x, tr.y, tr.z], pose.position, atol=1e-12)
                R = Rotation.from_quat(_quat_xyzw(tf.rotation)).as_matrix()
                np.testing.assert_allclose(R[:, 2], pose.longitudinal, atol=1e-9)  # TCP z: pointing
                np.testing.assert_allclose(R[:, 1], pose.binormal, atol=1e-9)  # TCP y: finger opening
        assert any(r.action is None for r in rounds)  # a parse error: no goal that round


def test_strings_carry_rmdatas_json(exported, source):
    _, bags, _ = exported
    _, episodes, _ = source
    for eid, bag in bags.items():
        rounds = episodes[eid].rounds
        assert [(m["round"], m["text"]) for m in bag.json("/rmdata/assistant")] == [
            (r.index, r.assistant_text) for r in rounds]
        assert [m["text"] for m in bag.json("/rmdata/user")] == [r.user_text for r in rounds]
        assert [m["action"] for m in bag.json("/rmdata/action")] == [
            None if r.action is None else r.action.to_dict() for r in rounds]
        assert [m["parse_error"] for m in bag.json("/rmdata/action")] == [r.parse_error for r in rounds]
        assert [m["outcome"] for m in bag.json("/rmdata/outcome")] == [
            None if r.outcome is None else r.outcome.to_dict() for r in rounds]
        hints = [(r.index, r.hint) for r in rounds if r.hint is not None]
        got = [(m["round"], m["hint"]) for m in bag.json(HINT)] if HINT in bag.messages else []
        assert got == hints


def test_episode_metadata_is_in_the_bag(exported, source):
    kind, bags, _ = exported
    folder, episodes, _ = source
    for eid, bag in bags.items():
        assert bag.meta == episodes[eid].meta.to_dict()
        first_time = min(t for msgs in bag.messages.values() for t, _ in msgs)
        assert bag.messages[EPISODE][0][0] == first_time
        if kind == "rosbag2":
            assert bag.custom is not None
            assert json.loads(bag.custom["rmdata.episode"]) == episodes[eid].meta.to_dict()
            assert bag.custom["rmdata.source_id"] == file_id(folder / f"{eid}.mcap")


# ------------------------------------------------------------------------------------------------ reruns, selection
def _listing(out: Path) -> dict[str, int]:
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in out.rglob("*")}


@pytest.mark.parametrize("kind", KINDS)
def test_rerun_skips_every_bag_and_writes_nothing(kind, source, tmp_path):
    folder, episodes, _ = source
    out = tmp_path / "bags"
    first = export(folder, out, kind)
    before = _listing(out)
    counts = {p.name: sum(len(v) for v in read_bag(p).messages.values()) for p in bag_paths(out)}
    again = export(folder, out, kind)
    assert (again.episodes, again.skipped, again.items) == (0, first.episodes, 0)
    assert first.episodes == len(episodes)
    assert _listing(out) == before  # nothing rewritten, nothing added (no duplicate bags, no leftovers)
    assert {p.name: sum(len(v) for v in read_bag(p).messages.values()) for p in bag_paths(out)} == counts


@pytest.mark.parametrize("kind", KINDS)
def test_overwrite_rewrites_the_bags_in_place(kind, source, tmp_path):
    folder, episodes, _ = source
    out = tmp_path / "bags"
    export(folder, out, kind)
    names = [p.name for p in bag_paths(out)]
    again = export(folder, out, kind, overwrite=True)
    assert (again.episodes, again.skipped) == (len(episodes), 0)
    assert [p.name for p in bag_paths(out)] == names
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no partial or replaced bag left
    assert sorted(read_bag(p).meta["episode_id"] for p in bag_paths(out)) == sorted(episodes)


@pytest.mark.parametrize("kind", KINDS)
def test_selection_success_only_and_tasks(kind, source, tmp_path):
    folder, episodes, failed = source
    everything = export(folder, tmp_path / "all", kind, success_only=False, progress=True)
    ids = sorted(read_bag(p).meta["episode_id"] for p in bag_paths(tmp_path / "all"))
    assert ids == sorted([*episodes, failed.meta.episode_id]) and everything.episodes == 4
    stack = export(folder, tmp_path / "stack", kind, tasks=("stack_cube",))
    metas = [read_bag(p).meta for p in bag_paths(tmp_path / "stack")]
    assert [(m["task"], m["episode_id"]) for m in metas] == [("stack_cube", "ep_000003")] and stack.episodes == 1
    none = export(folder, tmp_path / "none", kind, tasks=("no_such_task",))
    assert none.episodes == 0 and bag_paths(tmp_path / "none") == []


def test_two_datasets_with_the_same_episode_ids_do_not_collide(tmp_path):
    out = tmp_path / "bags"
    for tag in ("x", "y"):
        write_episode(tmp_path / tag, make_test_episode(2, episode_id="ep_000001", tag=tag))
        export(tmp_path / tag, out, "rosbag2")
    bags = [read_bag(p) for p in bag_paths(out)]
    assert len(bags) == 2
    assert sorted(json.loads(b.messages["/rmdata/assistant"][0][1].data)["text"] for b in bags) == [
        "Reasoning x#0. ACTION: [0.1, 0.0, 0.05, ...]", "Reasoning y#0. ACTION: [0.1, 0.0, 0.05, ...]"]


# ------------------------------------------------------------------------------------------------ errors
def test_clear_errors_and_foreign_folders_untouched(source, tmp_path):
    folder, _, _ = source
    with pytest.raises(ConfigError, match="unknown ROS bag kind"):
        export(folder, tmp_path / "x", "rosbag3")
    assert not (tmp_path / "x").exists()
    with pytest.raises(ConfigError, match="not a dataset folder"):
        export(tmp_path / "missing", tmp_path / "y", "rosbag2")
    assert not (tmp_path / "y").exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="not a folder"):
        export(folder, tmp_path / "file", "rosbag2")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    for overwrite in (False, True):
        with pytest.raises(ConfigError, match="not a ROS bag export"):
            export(folder, foreign, "rosbag1", overwrite=overwrite)
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]
    export(folder, tmp_path / "ros2", "rosbag2")
    with pytest.raises(ConfigError, match="'rosbag2' export, not 'rosbag1'"):
        export(folder, tmp_path / "ros2", "rosbag1")
    with pytest.raises(ConfigError, match="not a dataset folder"):
        export(folder / "ep_000001.mcap", tmp_path / "z", "rosbag2")
    sft = tmp_path / "sft"  # another export's folder: its marker has the same name
    sft.mkdir()
    (sft / "rmdata_export.json").write_text(json.dumps({"target": "trl"}))
    with pytest.raises(ConfigError, match="another rmdata export"):
        export(folder, sft, "rosbag2")
    assert [p.name for p in sft.iterdir()] == ["rmdata_export.json"]


_KILLED = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from rmdata.format import rosbag_export as rx
    from rmdata.format.export import ExportSelection

    src, out, kind, flag = sys.argv[1:]
    plain = rx.round_messages

    def stalled(b, r, t):  # the second round of the first bag never ends: the export is killed inside a bag
        yield from plain(b, r, t)
        if r.index == 1:
            Path(flag).touch()
            time.sleep(120)

    rx.round_messages = stalled
    rx.export_rosbag(rx.RosbagExportConfig(ExportSelection(Path(src)), Path(out), kind))
""")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.proc
def test_a_killed_export_leaves_no_bag_and_a_rerun_completes(kind, source, tmp_path):
    folder, episodes, _ = source
    out, flag = tmp_path / "bags", tmp_path / "inside-a-bag"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED, str(folder), str(out), kind, str(flag)], cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        deadline = time.monotonic() + 60
        while not flag.exists():
            assert proc.poll() is None, "the export ended before it was killed"
            assert time.monotonic() < deadline, "the export never reached its second round"
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert bag_paths(out) == []  # killed mid-bag: nothing under a final name...
    assert [p.name for p in out.iterdir() if p.name.startswith(".partial-")]  # ...only the hidden work folder
    summary = export(folder, out, kind)
    assert (summary.episodes, summary.skipped) == (len(episodes), 0)
    assert sorted(read_bag(p).meta["episode_id"] for p in bag_paths(out)) == sorted(episodes)
