"""LeRobot v3 export: one LeRobot frame per dialogue round, written through LeRobot 0.6.1's own ``LeRobotDataset``.

Each round becomes one frame (timestamp = round index / ``fps``) with these features:

- ``observation.images.<camera>``: the round's decoded RGB image, as a ``video`` (AV1 mp4, LeRobot's default encoder,
  encoded while the frames come in: ``streaming_encoding``) or as an ``image`` (PNG frames inside the parquet);
- ``observation.state`` float32 (10,): the round's gripper pose: position, longitudinal axis, binormal axis, and 1.0 if
  the gripper is closed else 0.0 (names ``POSE_NAMES``: x, y, z, lx, ly, lz, bx, by, bz, gripper);
- ``action`` float32 (10,), the same names: the goal the round's ACTION parsed to (position, longitudinal, binormal,
  gripper 0/1). LeRobot needs numbers in every frame, so a round whose ACTION did not parse gets its own state (no
  move) and ``rmdata.action_parsed`` False: filter on that column rather than on the numbers;
- per-frame strings (never None: LeRobot rejects it; "" stands for none): ``rmdata.user`` (the user turn, as folded:
  the hint moved out of it), ``rmdata.assistant`` (the assistant turn as folded: the hint that opened the round is the
  first line of its reasoning), ``rmdata.hint``, ``rmdata.outcome`` ("<status>: <message>" of the move, or
  "parse_error: <why>" for an ACTION that did not parse) and ``rmdata.teacher_mistake`` (the kind, when known);
- per-frame bools: ``rmdata.action_parsed`` and ``rmdata.camera_missing`` (a round without an image gets a black frame);
- ``task``: the episode's instruction.
The extra columns are named ``rmdata.*`` because LeRobot's policies take every key starting with ``observation`` or
``action`` as an input or a target.

Episode metadata LeRobot has no place for (info.json drops unknown keys) goes in ``meta/rmdata_episodes.jsonl``: one
JSON object per exported episode, in LeRobot episode order, holding ``episode_index`` (the LeRobot index),
``source_id`` (content hash of the episode file: ``rmdata.format.export``), ``source_file`` (its name), ``frames``,
and every field of ``EpisodeMeta.to_dict()`` (episode id, task, instruction, seed, reset kwargs, teacher, annotator,
env id and version, rmdata and schema versions, success, failure, n_rounds, timings, created). It is rewritten
atomically (temp file, fsync, rename) after each commit. It is also what marks a folder as this export's, and what an
incremental export reads: episodes whose source id it holds are skipped.

Crash safety. LeRobot's own sequence (save_episode then finalize) is not safe against SIGKILL at every moment: from
save_episode to finalize the dataset holds a parquet file without its footer, and info.json, stats.json and
tasks.parquet are rewritten in place. So episodes are written in batches (``batch_episodes``, ``batch_seconds``), each
into a staging dataset ``<out>/.rmdata_staging``: created for the first batch, for later ones a copy of info.json,
stats.json, tasks.parquet and the last episodes-metadata file reopened with ``LeRobotDataset.resume`` (which starts new
data, video and episodes files and needs only the last episode's row); then add_frame/save_episode per episode as in
LeRobot's own loop, one ``finalize``, and the batch's new files are published into ``<out>`` by rename: videos, data,
episodes metadata, tasks.parquet, then info.json, whose episode count is the commit point (LeRobot ignores data and
episode rows beyond ``total_episodes``/``total_frames``), then stats.json (renamed before the commit, the stats would
count episodes not committed). Before the first rename a journal (``journal.json`` in the staging folder: the batch's
first LeRobot index, its side-file lines, the files it adds) is written, and the replaced stats.json and tasks.parquet
are kept as hard links. The next export (under an flock on ``<out>``, so that two never write at once) reconciles:

- journal and LeRobot one batch ahead of the side file (killed after the commit): stats.json is moved in if it is
  still staged, and the journal's lines are appended;
- journal, commit not reached: the files it added are removed, stats.json and tasks.parquet restored;
- no journal (killed before publishing): the staging folder is dropped, ``<out>`` was never touched;
- anything else (the counts disagree some other way): ConfigError, nothing is changed.
So after a kill at any moment ``<out>`` loads with the episodes of every batch committed before it, and a rerun
completes the export with no episode twice; a kill loses at most the batch being written (by default the episodes of
the last ``batch_seconds``, 30 s). A commit costs a reopened writer (~0.2 s) and one data, video and episodes-metadata
file. Each episode file is read, checked and decoded whole before its first frame goes to LeRobot (``_episodes``); a
file that fails to load or check is found before any of its frames is written: the batch's earlier episodes are
committed, then the error raised. An error inside LeRobot drops the batch.

The staging, journal, commit and recovery live in ``lerobot_staging``. A new export of many files is written by
several processes at once, each an export of this kind into a part folder, joined by LeRobot's ``aggregate_datasets``
and published as one batch (``lerobot_parts``, ``writers``); appends to an export that holds episodes use one.

``RMDATA_TEST_LEROBOT_PAUSE`` is a test-only hook: ``<point>[:<n>]``, point ``frame`` (after the first frame of a
batch's second or later episode), ``commit`` (all files but info.json and stats.json published) or ``side``
(committed, side file not written): the export prints ``paused at <point>`` and sleeps there, in the first batch that
starts at LeRobot episode ``n`` (default 1) or later, so that a test can SIGKILL it at that point.

LeRobot's streaming encoder drops frames, with a warning, when it falls behind by a full queue (it was made for live
cameras); the export gives it an unbounded queue (``ENCODER_QUEUE``) and fails the batch should a drop still be
reported, so that no video is ever shorter than its data.

LeRobot's default encoder (SVT-AV1) kills the process (SIGFPE) on frames narrower than 25 pixels and fails below 4
pixels high: video mode refuses images under ``MIN_VIDEO_SIZE`` with a ConfigError (images mode has no limit).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rmdata.errors import ConfigError, RmdataError
from rmdata.format import lerobot_parts
from rmdata.format.export import (
    ExportSelection,
    ExportSummary,
    SourceEpisode,
    iter_selected,
    progress_bar,
    selected_files,
)
from rmdata.format.lerobot_frames import (
    IMAGE_MODES,
    MIN_VIDEO_SIZE,
    POSE_NAMES,
    episode_frames,
    first_image,
    lerobot_features,
)
from rmdata.format.lerobot_staging import (
    EPISODES_DIR,
    INFO,
    SIDE_FILE,
    STAGING,
    STATS,
    TASKS,
    TEST_PAUSE_ENV,
    check_out,
    index_key,
    locked,
    pause,
    publish,
    read_side_file,
    recover,
    side_line,
)
from rmdata.records import Episode

if TYPE_CHECKING:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

VIDEO_BACKEND = "pyav"  # torchcodec's wheel needs system FFmpeg libraries; pyav ships its own
# LeRobot's streaming encoder drops a frame (a warning, nothing more) when its queue stays full for 0.1 s: made for
# live cameras, where a late frame is worthless. An export must keep every frame, and it holds the episode decoded
# in memory anyway, so the queue is unbounded (0) and a drop, should LeRobot still report one, fails the batch.
ENCODER_QUEUE = 0


@dataclass(frozen=True)
class LeRobotExportConfig:
    """One LeRobot v3 export.

    selection: which episodes of which dataset folder (tasks, success only).
    out: the LeRobot dataset folder (the ``root`` to load it from): new, empty, or an earlier export of this kind
        with the same features (its episodes are kept; only episodes whose source id it lacks are added).
    repo_id: the LeRobot repository id the dataset is created with (and loaded or pushed under).
    image_mode: "video" (AV1 mp4 per camera) or "images" (PNG frames in the parquet files).
    fps: frames per second of the dataset: one frame per round, so rounds are 1/fps seconds apart.
    progress: show a progress bar (rich) on the terminal.
    batch_episodes, batch_seconds: a batch of episodes is written into one staging dataset and committed at once;
        it closes at the first episode end ``batch_seconds`` after it opened, after ``batch_episodes`` episodes if
        set, and at the end. A kill loses at most the batch being written: by default the last ~30 s of work. The
        bound is time rather than a count because a commit's cost is fixed (~0.2 s for a reopened writer): batches of
        30 s keep it under 1 %, where batches of 16 short episodes (~1.6 s) cost 8-10 % of the export.
    writers: processes writing a new export in parallel (``lerobot_parts``); None: one per core, up to 4, each with
        at least 16 episode files; 1 writes in this process. An export that holds episodes already is appended to by
        one writer.
    """

    selection: ExportSelection
    out: Path
    repo_id: str = "rmdata/episodes"
    image_mode: str = "video"
    fps: int = 1
    progress: bool = False
    batch_episodes: int | None = None
    batch_seconds: float = 30.0
    writers: int | None = None


# ------------------------------------------------------------------------------------------------ writing
def _spec(features: dict[str, dict]) -> dict[str, tuple]:
    return {k: (v["dtype"], tuple(v["shape"]), v["names"] and list(v["names"])) for k, v in features.items()}


def _check_features(out: Path, expected: dict[str, dict], fps: int) -> None:
    from lerobot.datasets.io_utils import load_info
    from lerobot.utils.constants import DEFAULT_FEATURES

    info = load_info(out)
    held = {k: v for k, v in info.features.items() if k not in DEFAULT_FEATURES}
    have, want = _spec(held), _spec(expected)
    if have != want:
        diff = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
        shown = "; ".join(f"{k}: export {have.get(k)}, episode {want.get(k)}" for k in diff)
        raise ConfigError(f"{out} holds other features than this export writes ({shown}); export into a new folder")
    if info.fps != fps:
        raise ConfigError(f"{out} holds a dataset at {info.fps} fps, not {fps}")


def _open_staging(cfg: LeRobotExportConfig, out: Path, features: dict[str, dict], index: int) -> LeRobotDataset:
    """A writable LeRobot dataset in the staging folder, continuing ``out`` (which holds ``index`` episodes)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    staging = out / STAGING
    video = cfg.image_mode == "video"
    if index == 0:
        return LeRobotDataset.create(cfg.repo_id, cfg.fps, features, root=staging, use_videos=video,
                                     video_backend=VIDEO_BACKEND, streaming_encoding=video,
                                     encoder_queue_maxsize=ENCODER_QUEUE)
    last = max(out.glob(f"{EPISODES_DIR}/*/*.parquet"), key=index_key)
    for src in (out / INFO, out / STATS, out / TASKS, last):
        dst = staging / src.relative_to(out)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst)
    ds = LeRobotDataset.resume(cfg.repo_id, root=staging, video_backend=VIDEO_BACKEND, streaming_encoding=video,
                               encoder_queue_maxsize=ENCODER_QUEUE)
    if ds.meta.total_episodes != index or int(ds.meta.episodes[-1]["episode_index"]) != index - 1:
        ds.finalize()
        raise ConfigError(f"{out}: its last episodes file ({last.relative_to(out)}) does not end with episode "
                          f"{index - 1}; the folder was changed by something else than this export")
    return ds


class _Batch:
    """One staging session: episodes written into the staging dataset one after the other, committed together."""

    def __init__(self, cfg: LeRobotExportConfig, out: Path, features: dict[str, dict], first: int) -> None:
        self.cfg, self.out, self.first = cfg, out, first
        self.sources: list[SourceEpisode] = []
        try:
            self.ds = _open_staging(cfg, out, features, first)
        except BaseException:
            shutil.rmtree(out / STAGING, ignore_errors=True)
            raise
        self.opened = time.monotonic()  # after the open: its first LeRobot import takes seconds

    def write(self, src: SourceEpisode, frames: list[dict[str, Any]]) -> None:
        from lerobot.utils.utils import SuppressProgressBars

        with SuppressProgressBars():  # `datasets` prints a bar per episode otherwise
            for i, frame in enumerate(frames):
                self.ds.add_frame(frame)
                if i == 0 and self.sources:  # in the middle of the batch: an episode of it is saved already
                    pause("frame", self.first)
            self.ds.save_episode()
        dropped = _dropped_frames(self.ds)
        if dropped:
            raise RmdataError(f"{src.path.name}: LeRobot's video encoder dropped frames ({dropped}); the batch is "
                              "not committed")
        self.sources.append(src)

    def full(self) -> bool:
        count = self.cfg.batch_episodes
        return ((count is not None and len(self.sources) >= count)
                or time.monotonic() - self.opened >= self.cfg.batch_seconds)

    def commit(self, lines: list[dict[str, Any]]) -> None:
        """Finalize the staging dataset and publish its episodes into ``out`` (see ``publish``)."""
        self.ds.finalize()  # if it fails, the staging folder has no journal yet: the next recovery drops it
        publish(self.out, [side_line(src, self.first + i) for i, src in enumerate(self.sources)], self.first, lines)

    def abandon(self) -> None:
        """Drop the batch: nothing of it reached ``out`` yet (called only before ``publish``)."""
        with contextlib.suppress(Exception):
            self.ds.clear_episode_buffer()  # stops the streaming encoder's threads
            self.ds.finalize()
        # Drop it here rather than leave it to the next run's recovery.
        shutil.rmtree(self.out / STAGING, ignore_errors=True)


def _dropped_frames(ds: LeRobotDataset) -> dict[str, int]:
    """Frames LeRobot's streaming encoder dropped in the episode just saved, per camera (its count is private,
    kept until the next episode starts; absent in other LeRobot versions or without streaming)."""
    encoder = getattr(getattr(ds, "writer", None), "_streaming_encoder", None)
    counts = getattr(encoder, "_dropped_frames", None) or {}
    return {key: n for key, n in counts.items() if n}


def export_lerobot(cfg: LeRobotExportConfig) -> ExportSummary:
    """Export the selected episodes of ``cfg.selection.source`` into the LeRobot v3 dataset ``cfg.out``.

    Episodes the export already holds (same source id) are skipped and counted in ``skipped``; what a killed export
    left is reconciled first. Raises ConfigError for a bad setting, a source that is no dataset folder, an output
    that is no export of this kind or holds other features (camera, image size or mode, fps), or images too small for
    video; EpisodeFormatError for a malformed episode file (the episodes finished before it stay).
    """
    if cfg.image_mode not in IMAGE_MODES:
        raise ConfigError(f"unknown image mode {cfg.image_mode!r}; expected one of {', '.join(IMAGE_MODES)}")
    if not isinstance(cfg.fps, int) or cfg.fps < 1:
        raise ConfigError(f"fps must be a positive whole number, not {cfg.fps!r}")
    if not cfg.repo_id or "/" not in cfg.repo_id:
        raise ConfigError(f"repo_id must read <owner>/<name>, not {cfg.repo_id!r}")
    if cfg.batch_episodes is not None and (not isinstance(cfg.batch_episodes, int) or cfg.batch_episodes < 1):
        raise ConfigError(f"batch_episodes must be a positive whole number or None, not {cfg.batch_episodes!r}")
    if not isinstance(cfg.batch_seconds, (int, float)) or not cfg.batch_seconds >= 0:
        raise ConfigError(f"batch_seconds must be a number of seconds >= 0, not {cfg.batch_seconds!r}")
    if cfg.writers is not None and (not isinstance(cfg.writers, int) or cfg.writers < 1):
        raise ConfigError(f"writers must be a positive whole number or None, not {cfg.writers!r}")
    files = selected_files(cfg.selection)
    out = Path(cfg.out)
    check_out(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"cannot create the export folder {out}: {e}") from None
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints a banner per video otherwise; errors only
    summary = ExportSummary(target="lerobot", out=out, extra={"image_mode": cfg.image_mode, "repo_id": cfg.repo_id})
    start = time.perf_counter()

    def report(kind: str, n: int) -> None:
        if kind == "episode":
            summary.episodes += 1
            summary.items += n
            return
        summary.skipped += n  # one mark per file, so that the bar moves over episodes the filters drop too
        bar.update(task, advance=1, rate=f"{summary.items / max(time.perf_counter() - start, 1e-9):.1f} frames/s")

    with locked(out):
        lines = recover(out)
        plan = lerobot_parts.prepare(out, files, len(lines), cfg.writers)
        # The writers are forked before the progress bar's thread starts: a fork copies no other thread.
        writers = lerobot_parts.start(plan, out, partial(_write_part, cfg)) if plan else None
        with progress_bar(cfg.progress) as bar:
            task = bar.add_task("lerobot", total=len(files), rate="")
            if plan is not None and writers is not None:
                lerobot_parts.finish(plan, writers, out, cfg.repo_id, lines, report)
            if plan is None or not plan.resume:
                _write(cfg, out, files, lines, report)
        summary.extra.update(writers=len(plan.parts) if plan is not None and plan.resume else 1,
                             total_episodes=len(lines), total_frames=sum(int(x["frames"]) for x in lines))
    summary.seconds = time.perf_counter() - start
    return summary


def _write_part(cfg: LeRobotExportConfig, files: list[Path], part: Path, report: lerobot_parts.Report) -> None:
    """One parallel writer's export of ``files`` into its part folder (an export of its own: see ``lerobot_parts``)."""
    part.mkdir(parents=True, exist_ok=True)
    with locked(part):
        lines = recover(part)
        _write(replace(cfg, out=part, progress=False), part, files, lines, report)


def _write(cfg: LeRobotExportConfig, out: Path, files: list[Path], lines: list[dict[str, Any]],
           report: lerobot_parts.Report) -> None:
    """Write the episodes of ``files`` that ``out`` (whose side file holds ``lines``) lacks, in batches, in this
    process; ``lines`` grows with each commit."""
    batch: _Batch | None = None
    items = _episodes(cfg, out, files, {x["source_id"] for x in lines}, bool(lines))
    try:
        for kind, value in items:
            if kind == "file":
                report("file", value)
                continue
            if kind == "episode":
                src, features, frames = value
                batch = batch or _Batch(cfg, out, features, len(lines))
                batch.write(src, frames)
                report("episode", len(frames))
            # Commit a full batch, at the end, and before a bad file's error (it was found before any of its
            # frames was written: the episodes finished before it stay).
            if batch is not None and (kind != "episode" or batch.full()):
                batch, done = None, batch  # from here on a failure is the journal's to reconcile
                done.commit(lines)
            if kind == "error":
                raise value
    except BaseException:
        if batch is not None:
            batch.abandon()
        raise
    finally:
        items.close()


def _episodes(cfg: LeRobotExportConfig, out: Path, files: list[Path], held: set[str],
              existing: bool) -> Iterator[tuple[str, Any]]:
    """What the writer needs, in file order: ("episode", (source, features, frames)) for each episode to write,
    ("file", episodes skipped) after each file, and last ("end", None), or ("error", exception) for a file that does
    not load or check.

    Each episode is read (MCAP, hashing), checked and decoded whole before it is handed over, so that a bad image
    never leaves half an episode in LeRobot's buffer. In this thread: reading in a thread of its own, one episode
    ahead, cost more of LeRobot's time than it hid (LeRobot's writing holds the interpreter lock most of the time;
    rm65 in one process, 8.4 s with the reading thread, 7.6 s without).
    """
    features: dict[str, dict] | None = None
    seen = set(held)  # and the episodes written: a file twice in the source is written once
    try:
        for path in files:
            skipped = 0
            for src in iter_selected(cfg.selection, [path]):
                if src.source_id in seen:
                    skipped += 1
                    continue
                if features is None:
                    features = _features_for(cfg, out, src.episode, existing)
                _check_video_size(cfg, src.episode)
                frames = list(episode_frames(src.episode, features))
                seen.add(src.source_id)
                yield "episode", (src, features, frames)
            yield "file", skipped
    except Exception as e:  # handed to the writer, which commits the batch before it and raises it
        yield "error", e
        return
    yield "end", None


def _features_for(cfg: LeRobotExportConfig, out: Path, episode: Episode, existing: bool) -> dict[str, dict]:
    features = lerobot_features(episode, cfg.image_mode)
    if existing:
        _check_features(out, features, cfg.fps)
    return features


def _check_video_size(cfg: LeRobotExportConfig, episode: Episode) -> None:
    image = first_image(episode)
    if cfg.image_mode == "video" and image is not None and (
            image.width < MIN_VIDEO_SIZE[0] or image.height < MIN_VIDEO_SIZE[1]):
        raise ConfigError(f"episode {episode.meta.episode_id}: {image.width}x{image.height} images are too small for "
                          f"LeRobot's AV1 video encoder (at least {MIN_VIDEO_SIZE[0]}x{MIN_VIDEO_SIZE[1]}); "
                          "use image_mode='images'")


__all__ = ["IMAGE_MODES", "POSE_NAMES", "SIDE_FILE", "TEST_PAUSE_ENV", "LeRobotExportConfig", "episode_frames",
           "export_lerobot", "lerobot_features", "read_side_file", "recover", "side_line"]
