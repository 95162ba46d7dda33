"""The episode store, through the real foxglove-sdk writer and the real mcap reader. Two tests inject a fault
(a reservation race, a failing message builder) with monkeypatch; nothing else is mocked."""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from rmdata.errors import EpisodeFormatError
from rmdata.format import store
from rmdata.format.store import (
    EpisodeExistsError,
    iter_episodes,
    load_episode,
    reserve_episode_id,
    summarize,
    validate_path,
    write_episode,
)
from rmdata.records import SCHEMA_VERSION, Episode
from rmdata.testing.episodes import as_plain, make_test_episode

REPO = Path(__file__).resolve().parents[2]


def _write(directory: Path, **kw) -> tuple[Path, Episode]:
    eid, partial = reserve_episode_id(directory)
    ep = make_test_episode(episode_id=eid, **kw)
    return write_episode(directory, ep, partial), ep


def _messages(path: Path, topics=None, decode=False):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()] if decode else ())
        if decode:
            return [(s, c, m, d) for s, c, m, d in reader.iter_decoded_messages(topics=topics)]
        return [(s, c, m) for s, c, m in reader.iter_messages(topics=topics, log_time_order=False)]


def _rewrite(src: Path, dst: Path, *, keep=lambda topic, obj: True, metadata=lambda name, md: md) -> Path:
    """Copy an episode with the plain mcap writer, dropping messages or editing metadata: a "foreign writer"."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = list(reader.iter_messages(log_time_order=False))
        mds = list(reader.iter_metadata())
    with open(dst, "wb") as out:
        w = Writer(out)
        w.start()
        sids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        cids = {cid: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id])
                for cid, c in summary.channels.items()}
        for md in mds:
            if (data := metadata(md.name, dict(md.metadata))) is not None:  # None drops the record
                w.add_metadata(md.name, data)
        for _, ch, m in msgs:
            obj = json.loads(m.data) if ch.message_encoding == "json" else None
            if keep(ch.topic, obj):
                w.add_message(cids[ch.id], m.log_time, m.data, m.publish_time)
        w.finish()
    return dst


# ------------------------------------------------------------------------------------------------ round trip
@pytest.mark.parametrize("image_format", ["jpeg", "png"])
@pytest.mark.parametrize("with_hints", [True, False])
def test_round_trip_every_field(tmp_path: Path, image_format: str, with_hints: bool) -> None:
    path, ep = _write(tmp_path, n_rounds=3, image_format=image_format, with_hints=with_hints)
    assert path == tmp_path / "ep_000001.mcap"
    back = load_episode(path)
    assert as_plain(back) == as_plain(ep)
    # The fields the comparison must not gloss over, spelled out.
    assert [r.image.data for r in back.rounds] == [r.image.data for r in ep.rounds]
    assert back.rounds[0].image.format == image_format
    assert back.rounds[1].parse_error and back.rounds[1].action is None and back.rounds[1].outcome is None
    assert [r.hint is not None for r in back.rounds] == ([True, False, True] if with_hints else [False] * 3)
    # Both forms of a hint come back: the typed one and its self-talk (round 2's), None where it has none.
    assert [r.hint_self_talk for r in back.rounds] == [r.hint_self_talk for r in ep.rounds]
    assert (back.rounds[2].hint_self_talk is not None) == with_hints and back.rounds[0].hint_self_talk is None
    assert back.dialogue == ep.dialogue and back.folded == ep.folded
    assert back.meta == ep.meta
    assert not list(tmp_path.glob(".*.partial"))


def test_round_trip_missing_image_zero_started_and_empty_episode(tmp_path: Path) -> None:
    path, ep = _write(tmp_path, n_rounds=4, started=None, missing_image_round=2)
    back = load_episode(path)
    assert as_plain(back) == as_plain(ep) and back.rounds[2].image is None
    # started == 0: log times are creation time + index seconds.
    times = [m.log_time for _, _, m in _messages(path, ["/rmdata/user_turn"])]
    created = 1714564800 * 10**9  # 2024-05-01T12:00:00+00:00
    assert times == [created + i * 10**9 for i in range(4)]
    path0, ep0 = _write(tmp_path, n_rounds=0)
    assert as_plain(load_episode(path0)) == as_plain(ep0)


def test_log_times_strictly_increasing_even_for_equal_starts(tmp_path: Path) -> None:
    ep = make_test_episode(3)
    ep = replace(ep, rounds=tuple(replace(r, started=1_700_000_000.0) for r in ep.rounds))
    path = write_episode(tmp_path, ep)
    times = [m.log_time for _, _, m in _messages(path, ["/rmdata/user_turn"])]
    assert times[0] == 1_700_000_000 * 10**9 and all(b > a for a, b in pairwise(times))
    assert as_plain(load_episode(path)) == as_plain(ep)
    episode_msg = _messages(path)[-1]
    assert episode_msg[1].topic == "/rmdata/episode" and episode_msg[2].log_time > times[-1]


def test_round_trip_mistakes_and_a_failed_episode(tmp_path: Path) -> None:
    # The read-back check compares bytes, not decoded episodes: the decoding of every kind of field is held here.
    ep = make_test_episode(3, image_format="jpeg")
    rounds = list(ep.rounds)
    rounds[2] = replace(rounds[2], teacher_mistake="too_low")
    ep = replace(ep, rounds=tuple(rounds),
                 meta=replace(ep.meta, success=False, failure="round 4: the server gave up after 3 attempts"))
    back = load_episode(write_episode(tmp_path, ep))
    assert as_plain(back) == as_plain(ep)
    assert back.rounds[2].teacher_mistake == "too_low" and back.meta.failure.startswith("round 4")


def test_read_back_compares_every_message_and_metadata_record(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real_scan = store._scan

    def flip_last_image_byte(path):
        scan, fatal = real_scan(path)
        k = max(i for i, m in enumerate(scan.messages) if scan.topic(m) == "/camera/image")
        m = scan.messages[k]
        scan.messages[k] = replace(m, data=m.data[:-1] + bytes([m.data[-1] ^ 1]))
        return scan, fatal

    monkeypatch.setattr(store, "_scan", flip_last_image_byte)
    with pytest.raises(EpisodeFormatError, match="did not read back.*first to differ is number"):
        write_episode(tmp_path, make_test_episode(3, image_format="jpeg"))
    assert list(tmp_path.iterdir()) == []  # neither a published file nor a partial one

    def drop_metadata(path):
        scan, fatal = real_scan(path)
        scan.metadata.pop(store.SCHEMA_META_NAME)
        return scan, fatal

    monkeypatch.setattr(store, "_scan", drop_metadata)
    with pytest.raises(EpisodeFormatError, match="metadata records read back differ"):
        write_episode(tmp_path, make_test_episode(3))
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(store, "_scan", real_scan)
    assert load_episode(write_episode(tmp_path, make_test_episode(3))).meta.n_rounds == 3


# ------------------------------------------------------------------------------------------------ ids
def test_ids_resume_and_never_clobber(tmp_path: Path) -> None:
    assert reserve_episode_id(tmp_path)[0] == "ep_000001"
    path, ep = _write(tmp_path)  # ep_000002
    assert path.name == "ep_000002.mcap"
    (tmp_path / ".ep_000005.mcap.partial").write_bytes(b"half")  # a killed writer's leftover
    (tmp_path / "failed").mkdir()
    (tmp_path / "failed" / "ep_000007.mcap").write_bytes(b"x")
    eid, partial = reserve_episode_id(tmp_path)
    assert (eid, partial.name) == ("ep_000008", ".ep_000008.mcap.partial") and partial.exists()
    assert reserve_episode_id(tmp_path, prefix="sim")[0] == "sim_000001"

    before = path.read_bytes()
    with pytest.raises(EpisodeExistsError):
        write_episode(tmp_path, ep)
    partial_2 = store.partial_path(tmp_path, ep.meta.episode_id)
    with pytest.raises(FileExistsError):  # also a FileExistsError, for callers that do not know rmdata's errors
        write_episode(tmp_path, ep, partial_2)
    assert path.read_bytes() == before and not partial_2.exists()


def test_reservation_skips_an_id_published_meanwhile(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Simulate the race: the scan sees nothing, but ep_000001 is already finished (its partial renamed away).
    (tmp_path / "ep_000001.mcap").write_bytes(b"done")
    monkeypatch.setattr(store.os, "listdir", lambda folder: [])
    eid, partial = reserve_episode_id(tmp_path)
    assert eid == "ep_000002" and not store.partial_path(tmp_path, "ep_000001").exists()


def test_failed_subfolder_and_summary(tmp_path: Path) -> None:
    _write(tmp_path, n_rounds=2)
    eid, partial = reserve_episode_id(tmp_path)
    ep = make_test_episode(3, episode_id=eid, task="open_drawer")
    failed = replace(ep, meta=replace(ep.meta, success=False))
    fpath = write_episode(tmp_path / "failed", failed, partial)
    assert fpath == tmp_path / "failed" / "ep_000002.mcap" and not partial.exists()
    _write(tmp_path, n_rounds=4)
    assert [e.meta.episode_id for e in iter_episodes(tmp_path)] == ["ep_000001", "ep_000003"]
    assert [e.meta.episode_id for e in iter_episodes(tmp_path, include_failed=True)] == \
        ["ep_000001", "ep_000002", "ep_000003"]
    (tmp_path / ".ep_000004.mcap.partial").write_bytes(b"")
    s = summarize(tmp_path)
    assert (s["episodes"], s["failed"], s["partial"], s["successes"]) == (2, 1, 1, 2)
    assert (s["total_rounds"], s["mean_rounds"]) == (6, 3.0)
    assert s["tasks"] == {"open_drawer": {"episodes": 0, "successes": 0, "failed": 1},
                          "pick_cube": {"episodes": 2, "successes": 2, "failed": 0}}
    assert s["teachers"] == {"scripted": 3} and s["unreadable"] == []
    assert store.existing_seeds(tmp_path) == {("pick_cube", 42), ("open_drawer", 42)}
    report = validate_path(tmp_path)
    assert report.ok and (report.files_checked, report.valid) == (3, 3) and len(report.ignored_partials) == 1


# ------------------------------------------------------------------------------------------------ concurrency
def test_two_threads_write_into_one_directory(tmp_path: Path) -> None:
    barrier = threading.Barrier(2)
    written: dict[str, list[Path]] = {"A": [], "B": []}
    errors: list[BaseException] = []

    def work(tag: str, n_rounds: int) -> None:
        try:
            barrier.wait()
            for _ in range(4):
                eid, partial = reserve_episode_id(tmp_path)
                ep = make_test_episode(n_rounds, episode_id=eid, tag=tag, image_size=(64, 48), noise_images=True)
                written[tag].append(write_episode(tmp_path, ep, partial))
        except BaseException as e:  # re-raised in the main thread
            errors.append(e)

    threads = [threading.Thread(target=work, args=("A", 2)), threading.Thread(target=work, args=("B", 5))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    paths = written["A"] + written["B"]
    assert len({p.name for p in paths}) == 8
    for tag, n_rounds in (("A", 2), ("B", 5)):
        for p in written[tag]:
            ep = load_episode(p)
            assert ep.meta.episode_id == p.stem and len(ep.rounds) == n_rounds
            other = "B" if tag == "A" else "A"
            assert all(f"of {tag}:" in r.user_text and f"of {other}:" not in r.user_text for r in ep.rounds)
            # Only its own messages, none of the other thread's: counts per topic match this episode exactly.
            topics = [c.topic for _, c, _ in _messages(p)]
            assert topics.count("/camera/image") == n_rounds and topics.count("/rmdata/episode") == 1


@pytest.mark.proc
def test_two_processes_reserve_distinct_ids(tmp_path: Path) -> None:
    code = ("import sys; from pathlib import Path; from rmdata.format.store import reserve_episode_id\n"
            "for _ in range(25): print(reserve_episode_id(Path(sys.argv[1]))[0])")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True,
                              cwd=REPO) for _ in range(2)]
    ids = [line for p in procs for line in p.communicate(timeout=60)[0].split()]
    assert all(p.returncode == 0 for p in procs)
    assert len(ids) == 50 and len(set(ids)) == 50


def test_private_context_keeps_the_global_one_clean(tmp_path: Path) -> None:
    import foxglove
    import foxglove.channel

    global_file = tmp_path / "global.mcap"
    with foxglove.open_mcap(global_file):  # a sink on the process-wide default context
        _write(tmp_path / "eps")
        registered = len(foxglove.channel._channels_by_id)
        _write(tmp_path / "eps")
        assert len(foxglove.channel._channels_by_id) == registered  # no per-episode leak in foxglove's registry
    assert _messages(global_file) == []


def test_a_failing_write_leaves_nothing_behind(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    eid, partial = reserve_episode_id(tmp_path)

    def boom(*a, **k):
        raise RuntimeError("renderer exploded")

    monkeypatch.setattr(store.fm, "scene_update", boom)
    with pytest.raises(RuntimeError, match="exploded"):
        write_episode(tmp_path, make_test_episode(2, episode_id=eid), partial)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------------------ bad files
def test_truncated_file_is_rejected(tmp_path: Path) -> None:
    path, _ = _write(tmp_path)
    data = path.read_bytes()
    cut = tmp_path / "ep_000002.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(EpisodeFormatError) as e:
        load_episode(cut)
    assert "ep_000002.mcap" in str(e.value) and any("truncated" in p for p in e.value.problems)
    report = validate_path(tmp_path)
    assert (report.files_checked, report.valid) == (2, 1)
    assert [(Path(f).name, "truncated" in m) for f, m in report.problems] == [("ep_000002.mcap", True)]
    # A corrupted byte inside a chunk is caught by the CRCs, not silently read.
    bad = bytearray(data)
    bad[len(bad) // 3] ^= 0xFF
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(bad))
    with pytest.raises(EpisodeFormatError, match="flipped.mcap"):
        load_episode(flipped)


def test_foreign_mcap_and_text_file_are_problems_not_crashes(tmp_path: Path) -> None:
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("Random", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/random", "json", sid)
        for i in range(3):
            w.add_message(cid, i, json.dumps({"x": random.random()}).encode(), i)
        w.finish()
    text = tmp_path / "notes.mcap"
    text.write_text("this is not MCAP\n")
    with pytest.raises(EpisodeFormatError) as e:
        load_episode(foreign)
    assert "foreign.mcap" in str(e.value)
    assert any("'rmdata.episode' metadata" in p for p in e.value.problems)
    assert any("/rmdata/episode" in p for p in e.value.problems)
    with pytest.raises(EpisodeFormatError) as e:
        load_episode(text)
    assert e.value.problems == ["not an MCAP file (wrong magic bytes at the start)"]
    report = validate_path(tmp_path)
    assert report.files_checked == 2 and report.valid == 0
    assert {Path(f).name for f, _ in report.problems} == {"foreign.mcap", "notes.mcap"}
    assert report.unreadable == [str(text)]  # the foreign file is MCAP, just not rmdata
    assert validate_path(text).problems == [(str(text), "not an MCAP file (wrong magic bytes at the start)")]
    with pytest.raises(EpisodeFormatError):
        list(iter_episodes(tmp_path))


def test_empty_or_missing_directory_is_a_problem(tmp_path: Path) -> None:
    report = validate_path(tmp_path)
    assert not report.ok and report.files_checked == 0 and "no episode files" in report.problems[0][1]
    assert "no such file" in validate_path(tmp_path / "nope").problems[0][1]


def test_partial_leftover_is_ignored_and_reported(tmp_path: Path) -> None:
    path, _ = _write(tmp_path)
    leftover = tmp_path / ".ep_000002.mcap.partial"
    leftover.write_bytes(path.read_bytes()[:1000])
    assert [e.meta.episode_id for e in iter_episodes(tmp_path)] == ["ep_000001"]
    report = validate_path(tmp_path)
    assert report.ok and report.valid == 1 and report.ignored_partials == [str(leftover)]
    with pytest.raises(EpisodeFormatError, match="truncated"):
        load_episode(leftover)


def test_incomplete_or_inconsistent_files_list_every_problem(tmp_path: Path) -> None:
    path, _ = _write(tmp_path, n_rounds=3)
    no_end = _rewrite(path, tmp_path / "no_end.mcap", keep=lambda t, o: t != "/rmdata/episode")
    with pytest.raises(EpisodeFormatError) as e:
        load_episode(no_end)
    assert e.value.problems == ["no /rmdata/episode message: the episode is incomplete (its writer did not finish)"]

    holes = _rewrite(path, tmp_path / "holes.mcap",
                     keep=lambda t, o: not (t == "/rmdata/assistant_turn" and o["round"] == 1))
    with pytest.raises(EpisodeFormatError) as e:
        load_episode(holes)
    assert any("inconsistent round indices" in p and "lacks rounds [1]" in p for p in e.value.problems)

    v2 = _rewrite(path, tmp_path / "v2.mcap",
                  metadata=lambda n, md: {**md, "schema_version": "2"} if n == "rmdata.schema" else md)
    with pytest.raises(EpisodeFormatError) as e:
        load_episode(v2)
    assert e.value.problems == [f"schema version '2', but this rmdata reads version {SCHEMA_VERSION}"]

    no_meta = _rewrite(path, tmp_path / "no_meta.mcap", keep=lambda t, o: t != "/rmdata/episode",
                       metadata=lambda n, md: None)
    with pytest.raises(EpisodeFormatError) as e:
        load_episode(no_meta)
    assert len(e.value.problems) == 3 and "(+2 more problems)" in str(e.value)


def test_write_refuses_inconsistent_episodes(tmp_path: Path) -> None:
    ep = make_test_episode(3)
    dup = replace(ep, rounds=(ep.rounds[0], ep.rounds[0], ep.rounds[2]))
    with pytest.raises(EpisodeFormatError, match="duplicate round indices"):
        write_episode(tmp_path, dup)
    with pytest.raises(EpisodeFormatError, match="n_rounds"):
        write_episode(tmp_path, replace(ep, meta=replace(ep.meta, n_rounds=5)))
    assert list(tmp_path.iterdir()) == []  # neither a finished file nor a partial leftover


# ------------------------------------------------------------------------------------------------ file layout
def test_foxglove_channels_read_with_plain_mcap_and_protobuf(tmp_path: Path) -> None:
    path, ep = _write(tmp_path, n_rounds=2, image_format="jpeg")
    msgs = _messages(path, ["/camera/image", "/scene/parts", "/tf"], decode=True)
    assert {c.topic: (s.name, s.encoding, c.message_encoding) for s, c, _, _ in msgs} == {
        "/camera/image": ("foxglove.CompressedImage", "protobuf", "protobuf"),
        "/scene/parts": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
        "/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
    }
    by = {}
    for _, c, m, d in msgs:
        by.setdefault(c.topic, []).append((m.log_time, d))
    r0 = ep.rounds[0]
    t0, img = by["/camera/image"][0]
    assert t0 == int(r0.started * 1e9) and (img.timestamp.seconds, img.timestamp.nanos) == (1_700_000_000, 0)
    assert (img.frame_id, img.format, img.data) == ("base_camera", "jpeg", r0.image.data)

    def R(q):
        return Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()

    _, update = by["/scene/parts"][0]
    assert [e.id for e in update.entities] == [p.name for p in r0.scene.parts]
    for ent, part in zip(update.entities, r0.scene.parts, strict=True):
        assert ent.frame_id == "world" and len(ent.cubes) == 1 and len(ent.arrows) == 3
        cube = ent.cubes[0]
        Rc = R(cube.pose.orientation)
        # Cube local x, y, z = longitudinal, binormal, -normal (the right-handed completion).
        np.testing.assert_allclose(Rc, np.stack([part.longitudinal, part.binormal, -part.normal], 1), atol=1e-6)
        np.testing.assert_allclose([cube.size.x, cube.size.y, cube.size.z], part.size, atol=1e-9)
        np.testing.assert_allclose([cube.pose.position.x, cube.pose.position.y, cube.pose.position.z], part.center)
        for arrow, axis in zip(ent.arrows, (part.longitudinal, part.binormal, part.normal), strict=True):
            np.testing.assert_allclose(R(arrow.pose.orientation)[:, 0], axis, atol=1e-6)
        assert len({(a.color.r, a.color.g, a.color.b) for a in ent.arrows}) == 3
    _, tfs = by["/tf"][0]
    (tf,) = tfs.transforms
    g = r0.scene.gripper
    assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "gripper")
    np.testing.assert_allclose([tf.translation.x, tf.translation.y, tf.translation.z], g.position)
    Rg = R(tf.rotation)
    np.testing.assert_allclose(Rg[:, 2], g.longitudinal, atol=1e-6)
    np.testing.assert_allclose(Rg[:, 1], g.binormal, atol=1e-6)


def test_json_channels_and_metadata_records(tmp_path: Path) -> None:
    path, ep = _write(tmp_path, n_rounds=3, with_hints=True)
    msgs = _messages(path)
    names = {c.topic: (s.name, s.encoding, c.message_encoding) for s, c, _ in msgs if c.topic.startswith("/rmdata")}
    assert names == {f"/rmdata/{t}": (f"rmdata.{n}.v{SCHEMA_VERSION}", "jsonschema", "json") for t, n in [
        ("user_turn", "UserTurn"), ("assistant_turn", "AssistantTurn"), ("hint", "Hint"), ("action", "Action"),
        ("outcome", "Outcome"), ("scene", "Scene"), ("episode", "Episode")]}
    hints = [json.loads(m.data) for _, c, m in msgs if c.topic == "/rmdata/hint"]
    assert [h["round"] for h in hints] == [0, 2]
    assert msgs[-1][1].topic == "/rmdata/episode"
    with open(path, "rb") as f:
        md = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert md["rmdata.schema"]["schema_version"] == str(SCHEMA_VERSION)
    assert {k: json.loads(v) for k, v in md["rmdata.episode"].items()} == ep.meta.to_dict()
    assert store.read_meta(path) == ep.meta


# ------------------------------------------------------------------------------------------------ crash safety
_KILL_LOOP = """
import itertools, sys
from pathlib import Path
from rmdata.format.store import reserve_episode_id, write_episode
from rmdata.testing.episodes import make_test_episode
d = Path(sys.argv[1])
for _ in itertools.count():
    eid, partial = reserve_episode_id(d)
    ep = make_test_episode(6, episode_id=eid, tag=eid, image_size=(160, 120), noise_images=True)
    write_episode(d, ep, partial)
    print(eid, flush=True)
"""


@pytest.mark.proc
def test_sigkill_mid_run_leaves_only_whole_files(tmp_path: Path) -> None:
    rng = random.Random(0)
    for _cycle in range(3):
        with subprocess.Popen([sys.executable, "-c", _KILL_LOOP, str(tmp_path)], stdout=subprocess.PIPE,
                              text=True, cwd=REPO) as proc:
            try:
                for _ in range(2):  # let it finish a couple of episodes, then kill it at a random moment
                    assert proc.stdout.readline(), "the writer loop died on its own"
                time.sleep(rng.uniform(0.0, 0.05))
            finally:
                proc.send_signal(signal.SIGKILL)
                proc.wait(30)
        assert proc.returncode == -signal.SIGKILL
    finished = sorted(tmp_path.glob("ep_*.mcap"))
    partials = store.partial_files(tmp_path)
    assert len(finished) >= 6 and len(partials) <= 3
    for p in finished:  # every finished name holds a whole, valid episode of its own id
        ep = load_episode(p)
        assert ep.meta.episode_id == p.stem and len(ep.rounds) == 6
    finished_ids = {p.stem for p in finished}
    assert not finished_ids & {p.name[1:].removesuffix(".mcap.partial") for p in partials}
    assert len(list(iter_episodes(tmp_path))) == len(finished)
    report = validate_path(tmp_path)
    assert report.ok and report.valid == len(finished) and len(report.ignored_partials) == len(partials)


def test_camera_calibration_round_trips_and_is_optional(tmp_path: Path) -> None:
    from rmdata.testing.episodes import make_image

    ep = make_test_episode(2, image_size=(32, 24))
    back = load_episode(write_episode(tmp_path / "a", ep))
    for r, b in zip(ep.rounds, back.rounds, strict=True):
        assert r.image.intrinsic is not None and len(r.image.extrinsic) == 12
        assert (b.image.intrinsic, b.image.extrinsic) == (r.image.intrinsic, r.image.extrinsic)
    # A frame without calibration (files written before it was recorded read the same way): None, no problem.
    bare = replace(ep, rounds=tuple(replace(r, image=make_image("png", 32, 24, calibrated=False)) for r in ep.rounds))
    again = load_episode(write_episode(tmp_path / "b", bare))
    assert all(r.image.intrinsic is None and r.image.extrinsic is None for r in again.rounds)
    with pytest.raises(ValueError, match="9 numbers"):
        replace(ep.rounds[0].image, intrinsic=(1.0, 2.0))
