"""The LeRobot v3 export, read back only through LeRobot's own ``LeRobotDataset`` (plus the documented side file, which
is plain JSON lines). Expected values come from the source episodes as the store loads them, never from the export
module. The kill tests stop real export processes at three points of a batch (the module's test-only pause hook: in
the middle of it, at its commit, after it) and SIGKILL them there."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rmdata.errors import ConfigError, RmdataError
from rmdata.format import store
from rmdata.format.export import ExportSelection, file_id
from rmdata.format.lerobot_export import TEST_PAUSE_ENV, LeRobotExportConfig, export_lerobot
from rmdata.records import Episode
from rmdata.testing.episodes import make_test_episode

REPO_ID = "rmdata/episodes"
NAMES = ["x", "y", "z", "lx", "ly", "lz", "bx", "by", "bz", "gripper"]
SMALL, VIDEO_SIZE = (8, 6), (64, 64)  # SVT-AV1 cannot encode 8 px wide frames
CAMERA = "observation.images.base_camera"
STRINGS = ("rmdata.user", "rmdata.assistant", "rmdata.hint", "rmdata.outcome", "rmdata.teacher_mistake")


@pytest.fixture(scope="module")
def lerobot():
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset


def write_source(folder: Path, first: int, n: int, size: tuple[int, int] = SMALL, camera: str = "base_camera") -> None:
    """Episodes ``first``..``first + n - 1`` of 2-4 rounds: hints, a parse error, a missing image (episode 2), and a
    teacher mistake with a closed gripper in the first round of every odd episode."""
    for k in range(first, first + n):
        ep = make_test_episode(2 + k % 3, episode_id=f"ep_{k:06d}", tag=f"s{k}", image_size=size,
                               missing_image_round=1 if k == 2 else None)
        rounds = list(ep.rounds)
        rounds = [replace(r, image=replace(r.image, camera=camera)) if r.image else r for r in rounds]
        if k % 2:
            r0 = rounds[0]
            rounds[0] = replace(r0, teacher_mistake="wrong_axis",
                                scene=replace(r0.scene, gripper=replace(r0.scene.gripper, closed=True)))
        store.write_episode(folder, replace(ep, rounds=tuple(rounds)))


def source_episodes(folder: Path) -> list[Episode]:
    return [store.load_episode(p) for p in store.episode_files(folder)]


def expected_frames(episodes: list[Episode]) -> list[dict]:
    """What each frame must hold, straight from the records (the spec, written out independently)."""
    rows = []
    for ep in episodes:
        users = [m.text for m in ep.folded if m.role == "user"]
        answers = [m.text for m in ep.folded if m.role == "assistant"]
        for r, user, answer in zip(ep.rounds, users, answers, strict=True):
            g = r.scene.gripper
            state = [*g.position, *g.longitudinal, *g.binormal, 1.0 if g.closed else 0.0]
            action = state if r.action is None else [*r.action.position, *r.action.longitudinal,
                                                     *r.action.binormal, float(r.action.gripper)]
            if r.parse_error:
                outcome = f"parse_error: {r.parse_error}"
            elif r.outcome:
                outcome = f"{r.outcome.status}: {r.outcome.message}" if r.outcome.message else r.outcome.status
            else:
                outcome = ""
            pixels = None
            if r.image is not None:
                import cv2

                pixels = cv2.imdecode(np.frombuffer(r.image.data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
            rows.append({"state": state, "action": action, "parsed": r.action is not None, "pixels": pixels,
                         "rmdata.user": user, "rmdata.assistant": answer, "rmdata.hint": r.hint or "",
                         "rmdata.outcome": outcome, "rmdata.teacher_mistake": r.teacher_mistake or "",
                         "task": ep.meta.instruction, "frame_index": r.index})
    return rows


def load(lerobot, out: Path):
    return lerobot(REPO_ID, root=out, video_backend="pyav")


def side_lines(out: Path) -> list[dict]:
    path = out / "meta" / "rmdata_episodes.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def check_dataset(lerobot, out: Path, source: Path, video: bool, n_episodes: int | None = None,
                  finished: bool = True) -> None:
    """``out`` holds exactly the first ``n_episodes`` (default: all) source episodes, frame by frame; ``finished``:
    and no staging leftover (a killed export leaves one, for the next run to reconcile)."""
    episodes = source_episodes(source)[:n_episodes]
    want = expected_frames(episodes)
    ds = load(lerobot, out)
    assert ds.num_episodes == len(episodes)
    assert len(ds) == len(want) == sum(len(e.rounds) for e in episodes)
    assert ds.features["action"]["names"] == NAMES and ds.features["observation.state"]["names"] == NAMES
    assert ds.features[CAMERA]["dtype"] == ("video" if video else "image")
    assert int(ds.meta.stats["action"]["count"][0]) == len(want)  # every frame counted once in the stats
    for i, w in enumerate(want):
        got = ds[i]
        assert got["frame_index"].item() == w["frame_index"]
        np.testing.assert_allclose(got["observation.state"].numpy(), w["state"], atol=1e-6)
        np.testing.assert_allclose(got["action"].numpy(), w["action"], atol=1e-6)
        assert bool(got["rmdata.action_parsed"]) is w["parsed"]
        assert got["task"] == w["task"]
        for key in STRINGS:
            assert got[key] == w[key], (i, key)
        img = got[CAMERA].permute(1, 2, 0).numpy() * 255  # CHW floats in [0, 1]
        assert bool(got["rmdata.camera_missing"]) is (w["pixels"] is None)
        target = np.zeros_like(img) if w["pixels"] is None else w["pixels"].astype(np.float32)
        if video:  # AV1 is lossy; flat colours come back within a few levels
            assert np.abs(img - target).mean() < 6, i
        else:
            np.testing.assert_array_equal(np.rint(img), target)
    lines = side_lines(out)
    files = store.episode_files(source)[:len(episodes)]
    assert [x["episode_index"] for x in lines] == list(range(len(episodes)))
    assert [x["source_id"] for x in lines] == [file_id(p) for p in files]  # no duplicates, in source order
    assert [(x["source_file"], x["seed"], x["teacher"], x["env_id"], x["n_rounds"], x["frames"]) for x in lines] == [
        (p.name, e.meta.seed, e.meta.teacher, e.meta.env_id, len(e.rounds), len(e.rounds))
        for p, e in zip(files, episodes, strict=True)]
    assert (out / ".rmdata_staging").exists() is not finished


def data_files(out: Path) -> int:
    """LeRobot's data files: ``resume`` starts a new one, so one per committed batch."""
    return len(list((out / "data").rglob("*.parquet")))


def export(source: Path, out: Path, mode: str = "images", **kw):
    return export_lerobot(LeRobotExportConfig(ExportSelection(source), out, image_mode=mode, **kw))


@pytest.fixture(scope="module")
def images_export(tmp_path_factory, lerobot) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("images")
    write_source(root / "src", 1, 3)
    summary = export(root / "src", root / "out", progress=True)
    assert (summary.episodes, summary.skipped, summary.items) == (3, 0, 9)
    return root / "src", root / "out"


def test_images_mode_frames_equal_the_source(lerobot, images_export):
    check_dataset(lerobot, images_export[1], images_export[0], video=False)


def test_video_mode_frames_equal_the_source(lerobot, tmp_path):
    write_source(tmp_path / "src", 1, 3, size=VIDEO_SIZE)
    summary = export(tmp_path / "src", tmp_path / "out", "video")
    assert summary.items == 9
    check_dataset(lerobot, tmp_path / "out", tmp_path / "src", video=True)


def test_incremental_export_adds_only_new_episodes(lerobot, tmp_path):
    src, out = tmp_path / "src", tmp_path / "out"
    write_source(src, 1, 2)
    assert export(src, out, batch_seconds=0).episodes == 2  # every episode a batch of its own
    assert data_files(out) == 2
    write_source(src, 3, 3)
    summary = export(src, out, batch_episodes=2)
    assert (summary.episodes, summary.skipped, summary.items) == (3, 2, 2 + 3 + 4)
    assert summary.extra["total_episodes"] == 5
    assert data_files(out) == 2 + 2  # a batch of two, and the last episode's
    check_dataset(lerobot, out, src, video=False)
    again = export(src, out)
    assert (again.episodes, again.skipped) == (0, 5)
    assert load(lerobot, out).num_episodes == 5


def test_one_batch_by_default(lerobot, images_export):
    assert data_files(images_export[1]) == 1


@pytest.fixture
def slow_encoder(monkeypatch):
    """LeRobot's streaming encoder taking 0.12 s per frame: longer than the 0.1 s its feeder waits on a full queue."""
    from lerobot.datasets import video_utils

    init = video_utils._CameraEncoderThread.__init__

    def slow_init(self, *args, **kwargs):
        init(self, *args, **kwargs)
        get = self.frame_queue.get

        def slow_get(*a, **kw):
            item = get(*a, **kw)
            time.sleep(0.12)
            return item

        self.frame_queue.get = slow_get

    monkeypatch.setattr(video_utils._CameraEncoderThread, "__init__", slow_init)


def test_a_slow_encoder_loses_no_frame(lerobot, tmp_path, slow_encoder):
    write_source(tmp_path / "src", 1, 3, size=VIDEO_SIZE)
    assert export(tmp_path / "src", tmp_path / "out", "video").items == 9
    check_dataset(lerobot, tmp_path / "out", tmp_path / "src", video=True)


def test_a_frame_dropped_by_the_encoder_fails_the_batch(tmp_path, slow_encoder, monkeypatch):
    """With LeRobot's own bounded queue, shrunk to one frame, the slow encoder drops frames: the export refuses to
    commit a video shorter than its data."""
    from rmdata.format import lerobot_export

    monkeypatch.setattr(lerobot_export, "ENCODER_QUEUE", 1)
    write_source(tmp_path / "src", 1, 3, size=VIDEO_SIZE)
    with pytest.raises(RmdataError, match="dropped frames"):
        export(tmp_path / "src", tmp_path / "out", "video")
    assert not list((tmp_path / "out").glob("meta/info.json"))  # nothing committed
    assert not (tmp_path / "out" / ".rmdata_staging").exists()


# ------------------------------------------------------------------------------------------------ kills
N_KILL = 4  # source episodes of the kill tests
# (kill point, batch_episodes) -> episodes LeRobot holds after the kill. Batches of 2: killed in the second batch, in
# its second episode ("frame"), at its commit, or after it; the default batch (all 4 episodes): killed in it.
KILLS = {("frame", 2): 2, ("commit", 2): 2, ("side", 2): 4, ("frame", 16): 0, ("commit", 16): 0, ("side", 16): 4}
_EXPORT = ("import sys; from pathlib import Path; from rmdata.format.export import ExportSelection; "
           "from rmdata.format.lerobot_export import LeRobotExportConfig, export_lerobot; "
           "export_lerobot(LeRobotExportConfig(ExportSelection(Path(sys.argv[1])), Path(sys.argv[2]), "
           "batch_episodes=int(sys.argv[3]), batch_seconds=1e9))")  # batches by count alone, however loaded the machine


@pytest.fixture(scope="module")
def killed(tmp_path_factory) -> tuple[Path, dict[tuple[str, int], Path]]:
    """One video export per kill, all started at once, each SIGKILLed where it paused in its last batch."""
    root = tmp_path_factory.mktemp("kill")
    write_source(root / "src", 1, N_KILL, size=VIDEO_SIZE)
    outs = {kill: root / f"{kill[0]}-{kill[1]}" for kill in KILLS}
    logs = {kill: open(out.with_suffix(".log"), "w") for kill, out in outs.items()}
    # ":2": pause in the batch that starts at LeRobot episode 2; ":0": in the first
    procs = {(point, batch): subprocess.Popen(
        [sys.executable, "-c", _EXPORT, str(root / "src"), str(out), str(batch)], stdout=subprocess.PIPE,
        stderr=logs[point, batch], text=True, env={**os.environ, TEST_PAUSE_ENV: f"{point}:{2 if batch == 2 else 0}"})
        for (point, batch), out in outs.items()}
    deadline = time.monotonic() + 240
    try:
        for kill, p in procs.items():
            ready, _, _ = select.select([p.stdout], [], [], max(deadline - time.monotonic(), 0))
            line = p.stdout.readline() if ready else ""
            assert line.strip() == f"paused at {kill[0]}", outs[kill].with_suffix(".log").read_text()[-3000:]
            assert len(side_lines(outs[kill])) == (2 if kill[1] == 2 else 0)  # the batches before are finished
            p.send_signal(signal.SIGKILL)
            assert p.wait(30) == -signal.SIGKILL
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
            p.stdout.close()
        for f in logs.values():
            f.close()
    return root / "src", outs


@pytest.mark.parametrize("kill", list(KILLS), ids=[f"{p}-batch{b}" for p, b in KILLS])
@pytest.mark.proc
def test_a_killed_export_loads_and_a_rerun_completes_it(lerobot, killed, kill):
    src, outs = killed
    out, held = outs[kill], KILLS[kill]
    committed = len(side_lines(out))
    if kill[0] == "side":  # LeRobot committed the batch, the side file does not list it yet
        ds = load(lerobot, out)
        frames = sum(len(e.rounds) for e in source_episodes(src)[:held])
        assert ds.num_episodes == held and len(ds) == frames == int(ds.meta.stats["action"]["count"][0])
        assert committed == held - (2 if kill[1] == 2 else 4)
    elif held:
        check_dataset(lerobot, out, src, video=True, n_episodes=held, finished=False)
    else:  # killed in the first batch: no commit yet, nothing for LeRobot to load
        assert not (out / "meta" / "info.json").exists() and committed == 0
    summary = export(src, out, "video")
    # the rerun adopts what the journal proves committed, and writes the rest, each episode once
    assert summary.skipped == held and summary.episodes == N_KILL - held
    check_dataset(lerobot, out, src, video=True)


# ------------------------------------------------------------------------------------------------ errors
def test_refuses_a_folder_that_is_no_export(tmp_path, images_export):
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not a LeRobot export"):
        export(images_export[0], tmp_path / "other")
    foreign = tmp_path / "foreign"
    (foreign / "meta").mkdir(parents=True)
    (foreign / "meta" / "info.json").write_text((images_export[1] / "meta" / "info.json").read_text())
    with pytest.raises(ConfigError, match="rmdata did not export"):
        export(images_export[0], foreign)
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_refuses_other_features(lerobot, tmp_path, images_export):
    src, out = images_export
    before = (out / "meta" / "info.json").read_bytes()
    write_source(tmp_path / "more", 10, 1)
    with pytest.raises(ConfigError, match="other features"):
        export(tmp_path / "more", out, "video")  # another image mode (checked before the frame size)
    write_source(tmp_path / "wrist", 10, 1, camera="wrist")
    with pytest.raises(ConfigError, match="observation.images.wrist"):
        export(tmp_path / "wrist", out)
    write_source(tmp_path / "big", 10, 1, size=VIDEO_SIZE)
    with pytest.raises(ConfigError, match="other features"):
        export(tmp_path / "big", out)
    with pytest.raises(ConfigError, match="fps"):
        export(tmp_path / "more", out, fps=5)
    assert (out / "meta" / "info.json").read_bytes() == before
    assert load(lerobot, out).num_episodes == 3


def test_refuses_bad_settings_and_frames_too_small_for_video(tmp_path, images_export):
    with pytest.raises(ConfigError, match="image mode"):
        export(images_export[0], tmp_path / "a", "gif")
    with pytest.raises(ConfigError, match="too small"):
        export(images_export[0], tmp_path / "b", "video")
    assert not any((tmp_path / "b").iterdir())


def test_refuses_a_second_writer(tmp_path, images_export):
    import fcntl

    out = tmp_path / "out"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        with pytest.raises(ConfigError, match="another export"):
            export(images_export[0], out)
    finally:
        os.close(fd)


# ------------------------------------------------------------------------------------------------ parallel writers
def test_how_many_writers_by_default():
    from rmdata.format.lerobot_parts import MIN_FILES_PER_WRITER, auto_writers

    cores = len(os.sched_getaffinity(0))
    assert auto_writers(MIN_FILES_PER_WRITER - 1) == 1  # too few files to pay for the join
    assert auto_writers(2 * MIN_FILES_PER_WRITER) == min(cores, 2)
    assert auto_writers(10**6) == min(cores, 4)


@pytest.mark.proc
def test_parallel_writers_give_the_one_writer_export(lerobot, tmp_path):
    src, par, one = tmp_path / "src", tmp_path / "par", tmp_path / "one"
    write_source(src, 1, 5, size=VIDEO_SIZE)
    summary = export(src, par, "video", writers=2, batch_episodes=2)  # parts of 2 and 3 episodes, 2 batches each
    assert (summary.episodes, summary.skipped, summary.items) == (5, 0, 3 + 4 + 2 + 3 + 4)
    assert summary.extra["writers"] == 2
    check_dataset(lerobot, par, src, video=True)
    assert not (par / ".rmdata_parts").exists()
    export(src, one, "video", writers=1)
    a, b = load(lerobot, one).meta.stats, load(lerobot, par).meta.stats
    for key in ("action", "observation.state", CAMERA):
        for stat in ("min", "max", "mean", "std", "count"):
            np.testing.assert_allclose(np.asarray(b[key][stat]), np.asarray(a[key][stat]), rtol=1e-5, atol=1e-6)
    # an export that holds episodes is appended to by one writer
    write_source(src, 6, 2, size=VIDEO_SIZE)
    more = export(src, par, "video", writers=2)
    assert (more.episodes, more.skipped, more.extra["writers"]) == (2, 5, 1)
    check_dataset(lerobot, par, src, video=True)


_EXPORT_PARALLEL = _EXPORT.replace("batch_seconds=1e9", "batch_seconds=1e9, writers=2")


def _lock_free(folder: Path) -> bool:
    import fcntl

    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False
    finally:
        os.close(fd)


@pytest.mark.parametrize("how", ["sigkill", "ctrl-c"])
@pytest.mark.proc
def test_a_killed_parallel_export_is_resumed_or_published(lerobot, tmp_path, how):
    """Two writers of 4 episodes each, in batches of 2, stopped in their second batches: SIGKILL to the parent
    alone (the writers die with it) or Ctrl-C (SIGINT to the whole process group: each writer drops its batch and
    exits, then the parent). Each part keeps its first batch; a rerun of the same files resumes the parts, a rerun
    of other files publishes what they hold and writes the rest in one process."""
    import shutil

    src, out = tmp_path / "src", tmp_path / "out"
    write_source(src, 1, 8, size=VIDEO_SIZE)
    log = open(tmp_path / "kill.log", "w")
    p = subprocess.Popen([sys.executable, "-c", _EXPORT_PARALLEL, str(src), str(out), "2"], stdout=subprocess.PIPE,
                         stderr=log, text=True, env={**os.environ, TEST_PAUSE_ENV: "frame:2"},
                         start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 240
        for _ in range(2):  # one line per writer
            ready, _, _ = select.select([p.stdout], [], [], max(deadline - time.monotonic(), 0))
            line = p.stdout.readline() if ready else ""
            assert line.strip() == "paused at frame", (tmp_path / "kill.log").read_text()[-3000:]
        parts = out / ".rmdata_parts"
        assert [len(side_lines(parts / k)) for k in ("0", "1")] == [2, 2]
        if how == "sigkill":
            p.send_signal(signal.SIGKILL)
            assert p.wait(30) == -signal.SIGKILL
        else:
            os.killpg(p.pid, signal.SIGINT)
            assert p.wait(60) == 1  # KeyboardInterrupt, raised once the writers stopped
            assert "KeyboardInterrupt" in (tmp_path / "kill.log").read_text()
            assert not any((parts / k / ".rmdata_staging").exists() for k in ("0", "1"))  # their batches dropped
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        p.stdout.close()
        log.close()
    deadline = time.monotonic() + 30
    while not all(_lock_free(parts / k) for k in ("0", "1")):  # the writers die with their parent
        assert time.monotonic() < deadline, "a writer outlived the export that forked it"
        time.sleep(0.1)
    assert not (out / "meta" / "info.json").exists()  # nothing published: out is as before the export
    src2, out2 = tmp_path / "src2", tmp_path / "out2"
    shutil.copytree(src, src2)
    shutil.copytree(out, out2)

    summary = export(src, out, "video", writers=2)
    assert (summary.skipped, summary.episodes) == (4, 4)
    check_dataset(lerobot, out, src, video=True)
    assert not parts.exists()

    write_source(src2, 9, 1, size=VIDEO_SIZE)
    summary = export(src2, out2, "video", writers=2)
    assert (summary.skipped, summary.episodes) == (4, 5)
    ids = [x["source_id"] for x in side_lines(out2)]
    assert sorted(ids) == sorted(file_id(f) for f in store.episode_files(src2)) and len(set(ids)) == 9
    ds = load(lerobot, out2)
    assert ds.num_episodes == 9 and len(ds) == sum(len(e.rounds) for e in source_episodes(src2))
    assert not (out2 / ".rmdata_parts").exists()
