"""The crash safety of the LeRobot export: the staging folder, the journal, the commit by renames and the
recovery after a kill (``rmdata.format.lerobot_export`` describes the protocol), and the side file of episode
metadata. Nothing here imports LeRobot: recovery stays cheap."""

from __future__ import annotations

import contextlib
import fcntl
import filecmp
import json
import os
import re
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rmdata.errors import ConfigError, RmdataError
from rmdata.format.durable import fsync_path, write_text_atomic
from rmdata.format.export import SourceEpisode

SIDE_FILE = "meta/rmdata_episodes.jsonl"
INFO, STATS, TASKS = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
STAGING = ".rmdata_staging"
PARTS = ".rmdata_parts"  # the parallel writers' part exports (lerobot_parts)
JOURNAL, BEFORE = "journal.json", "before"
TEST_PAUSE_ENV = "RMDATA_TEST_LEROBOT_PAUSE"


def side_line(src: SourceEpisode, index: int) -> dict[str, Any]:
    """The side file's entry of ``src`` as LeRobot episode ``index``."""
    return {"episode_index": index, "source_id": src.source_id, "source_file": src.path.name,
            "frames": len(src.episode.rounds), **src.episode.meta.to_dict()}


# ------------------------------------------------------------------------------------------------ files
def read_side_file(out: Path) -> list[dict[str, Any]]:
    """The side file's entries (none when there is no side file yet)."""
    path = Path(out) / SIDE_FILE
    if not path.exists():
        return []
    try:
        return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    except json.JSONDecodeError as e:
        raise ConfigError(f"{path} is not the rmdata side file of a LeRobot export: {e}") from None


def write_side_file(out: Path, lines: list[dict[str, Any]]) -> None:
    (out / SIDE_FILE).parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / SIDE_FILE, "".join(json.dumps(x, ensure_ascii=False) + "\n" for x in lines))


def total_episodes(out: Path) -> int:
    # info.json is LeRobot's commit record; read without importing LeRobot (~10 s) so that recovery stays cheap.
    path = out / INFO
    if not path.exists():
        return 0
    try:
        return int(json.loads(path.read_text(encoding="utf-8"))["total_episodes"])
    except (ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{path} is not a LeRobot info.json: {e}") from None


def index_key(path: Path) -> tuple[int, ...]:
    return tuple(int(n) for n in re.findall(r"\d+", path.relative_to(path.parents[1]).as_posix()))


def check_out(out: Path) -> None:
    """Refuse an output folder that is neither new/empty nor this export's (side file or staging folder)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out} is a file; the LeRobot export needs a folder")
    if (not out.is_dir() or not any(out.iterdir()) or (out / SIDE_FILE).exists() or (out / STAGING).exists()
            or (out / PARTS).exists()):
        return
    if (out / INFO).exists():
        raise ConfigError(f"{out} is a LeRobot dataset that rmdata did not export (it has no {SIDE_FILE}); "
                          "pick a new or empty output folder")
    raise ConfigError(f"{out} exists, is not empty and is not a LeRobot export; pick a new or empty output folder")


@contextlib.contextmanager
def locked(out: Path) -> Iterator[None]:
    # An flock on the folder itself: released by the kernel when the holder dies, and it leaves no file behind.
    fd = os.open(out, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"another export is writing into {out}") from None
        yield
    finally:
        os.close(fd)


def recover(out: Path) -> list[dict[str, Any]]:
    """Finish or undo what a killed export left in ``out`` (see the module docstring); return the side file's lines.

    Idempotent: a recovery killed half-way is completed by the next one. Raises ConfigError when LeRobot's episode
    count and the side file disagree in a way no journal explains.
    """
    lines = read_side_file(out)
    staging = out / STAGING
    journal_path = staging / JOURNAL
    total = total_episodes(out)
    if journal_path.exists():
        journal = json.loads(journal_path.read_text(encoding="utf-8"))
        # "episode_index"/"line": a journal of the per-episode commits of rmdata before batches
        first = int(journal.get("first", journal.get("episode_index", -1)))
        staged = journal["lines"] if "lines" in journal else [journal["line"]]
        end = first + len(staged)
        if total == end and len(lines) == first:  # committed, the side file not written yet
            if (staging / STATS).exists():  # killed between info.json and stats.json
                move(staging / STATS, out / STATS)
            lines.extend(staged)
            write_side_file(out, lines)
        elif total == first and len(lines) == first:  # not committed: undo what was published
            for rel in journal["adds"]:
                (out / rel).unlink(missing_ok=True)
            for rel in (STATS, TASKS):
                backup = staging / BEFORE / Path(rel).name
                if backup.exists():
                    os.replace(backup, out / rel)
                elif rel not in journal["before"]:
                    (out / rel).unlink(missing_ok=True)
        elif not (total == len(lines) == end):
            raise ConfigError(f"{out}: LeRobot holds {total} episodes, {SIDE_FILE} {len(lines)}, and the staged "
                              f"batch is episodes {first} to {end - 1}; the folder was changed by something else "
                              "than this export")
    if staging.exists():
        shutil.rmtree(staging)
    if total != len(lines):
        raise ConfigError(f"{out}: LeRobot holds {total} episodes but {SIDE_FILE} lists {len(lines)}; the folder was "
                          "changed by something else than this export")
    return lines


def pause(point: str, first: int) -> None:
    """Test-only (``RMDATA_TEST_LEROBOT_PAUSE=<point>[:<n>]``): wait at ``point`` of a batch starting at LeRobot
    episode ``first`` >= n (default 1: any batch but LeRobot's first), to be killed there."""
    want, _, at = os.environ.get(TEST_PAUSE_ENV, "").partition(":")
    if want == point and first >= int(at or 1):
        print(f"paused at {point}", flush=True)
        while True:
            # Short sleeps: a SIGINT the kernel hands to another thread (LeRobot's encoder, a native pool) only sets
            # Python's flag, which the main thread reads when its sleep ends; a long one would delay Ctrl-C by it.
            time.sleep(0.1)


def publish(out: Path, staged: list[dict[str, Any]], first: int, lines: list[dict[str, Any]]) -> None:
    """Move the staged batch's files into ``out``, info.json last, then record its episodes (``staged``: their side
    file lines, LeRobot episodes ``first`` on) in the side file after ``lines``."""
    staging = out / STAGING
    seeded = {Path(INFO), Path(STATS), Path(TASKS)}
    new = sorted(p.relative_to(staging) for p in staging.rglob("*") if p.is_file())
    # Files before the metadata that points at them, so that no published row names a file not there yet.
    adds = sorted((p for p in new if p not in seeded and not (out / p).exists()),
                  key=lambda p: (p.parts[0] == "meta", p))
    for p in new:
        if p not in seeded and p not in adds and not filecmp.cmp(staging / p, out / p, shallow=False):
            raise RmdataError(f"LeRobot rewrote {p} of an earlier episode; this export cannot append safely")
    replaces = [p for p in (Path(TASKS), Path(STATS)) if (staging / p).exists()]
    (staging / BEFORE).mkdir()
    before = []
    for p in replaces:
        if (out / p).exists():  # a hard link keeps the old content once the new file is renamed over it
            os.link(out / p, staging / BEFORE / p.name)
            before.append(p.as_posix())
    write_text_atomic(staging / JOURNAL, json.dumps({"first": first, "lines": staged, "before": before,
                                                  "adds": [p.as_posix() for p in adds]}, ensure_ascii=False))
    for p in [*adds, *replaces]:
        if p != Path(STATS):
            move(staging / p, out / p)
    pause("commit", first)
    move(staging / INFO, out / INFO)
    # stats.json after the commit: renamed before it, the stats would count episodes LeRobot does not hold yet
    if Path(STATS) in replaces:
        move(staging / STATS, out / STATS)
    pause("side", first)
    lines.extend(staged)
    write_side_file(out, lines)
    shutil.rmtree(staging)


def move(src: Path, dst: Path) -> None:
    fsync_path(src)
    dst.parent.mkdir(parents=True, exist_ok=True)
    os.replace(src, dst)
    fsync_path(dst.parent)


__all__ = ["BEFORE", "EPISODES_DIR", "INFO", "JOURNAL", "PARTS", "SIDE_FILE", "STAGING", "STATS", "TASKS",
           "TEST_PAUSE_ENV", "check_out", "index_key", "locked", "move", "pause", "publish", "read_side_file",
           "recover", "side_line", "total_episodes", "write_side_file"]
