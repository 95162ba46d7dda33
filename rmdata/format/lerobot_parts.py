"""Parallel writers for a new LeRobot export: the episode files split into contiguous parts, each written by a
forked process into a LeRobot dataset of its own, the parts joined by LeRobot's own ``aggregate_datasets``.

Why processes: LeRobot's ``save_episode`` spends most of an episode in Python (``datasets``' fingerprinting and
row maps, statistics, metadata), so threads share one core; a second process doubles the cores at work. Joining the
parts costs LeRobot's metadata load of each (~0.3 s a part), so writers are used only for enough files
(``auto_writers``) and only into an export that holds no episode yet: ``aggregate_datasets`` makes a new dataset,
and cannot append to one.

Crash safety. Each part is itself an rmdata LeRobot export (``<out>/.rmdata_parts/<k>``, with its own batches,
staging, journal and side file), so a part loses at most its batch being written. ``plan.json`` lists the files and
their parts. After a kill, the next export of the same files resumes the parts (each skips the episodes it holds),
joins and publishes them; with other files it publishes what the parts hold and writes the rest in one process.
The joined dataset is published into ``<out>`` through the staging folder and journal of ``lerobot_staging``, as one
batch, so ``<out>`` never holds a half-joined dataset. The writers are forked before any thread of the export starts
(LeRobot is imported already, ~6 s saved per writer) and die with the exporting thread (``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import json
import multiprocessing
import os
import shutil
import signal
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from rmdata.errors import ConfigError, EpisodeFormatError, RmdataError
from rmdata.format.durable import write_text_atomic
from rmdata.format.export import file_id
from rmdata.format.lerobot_staging import PARTS, STAGING, publish, read_side_file

PLAN = "plan.json"
MIN_FILES_PER_WRITER = 16  # a second writer saves ~40 % of the work; joining costs ~0.7 s: ~2 s of work, 16 episodes
MAX_AUTO_WRITERS = 4
PR_SET_PDEATHSIG = 1
_ERRORS: dict[str, type[RmdataError]] = {e.__name__: e for e in (ConfigError, EpisodeFormatError, RmdataError)}

# write(files, part folder, report): the one-process export of ``files`` into a part; report(kind, n) after each
# file ("file", episodes skipped) and each episode written ("episode", its frames).
Report = Callable[[str, int], None]
WritePart = Callable[[list[Path], Path, Report], Any]


@dataclass(frozen=True)
class Plan:
    files: list[Path]  # the export's files, in order
    parts: list[list[Path]]  # contiguous runs of ``files`` (duplicates by content left out), one per writer
    resume: bool  # the parts hold (some of) these files: write the rest of them, then join


def auto_writers(n_files: int) -> int:
    """Writer processes for ``n_files`` files: one per core, at most MAX_AUTO_WRITERS, each with at least
    MIN_FILES_PER_WRITER files (fewer files are written faster by one process than joined)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cores, MAX_AUTO_WRITERS, n_files // MIN_FILES_PER_WRITER))


def prepare(out: Path, files: list[Path], held: int, writers: int | None) -> Plan | None:
    """The parallel plan for exporting ``files`` into ``out`` (holding ``held`` episodes), or None to write in one
    process. Parts a killed export left are resumed when they were planned for the same files."""
    parts_dir = out / PARTS
    if held:  # parts of an export that holds episodes were published before a kill: leftovers
        shutil.rmtree(parts_dir, ignore_errors=True)
        return None
    if (parts_dir / PLAN).exists():
        try:
            plan = json.loads((parts_dir / PLAN).read_text(encoding="utf-8"))
            planned = [[Path(p) for p in part] for part in plan["parts"]]
            listed = [Path(p) for p in plan["files"]]
        except (ValueError, KeyError, TypeError) as e:
            raise ConfigError(f"{parts_dir / PLAN} is not the plan of a parallel LeRobot export: {e}") from None
        return Plan(files, planned, resume=listed == files)
    shutil.rmtree(parts_dir, ignore_errors=True)  # killed before its plan was written: nothing in it counts
    n = auto_writers(len(files)) if writers is None else writers
    if n <= 1 or len(files) < 2:
        return None
    unique, seen = [], set()
    for path in files:  # a file twice in the source (same content) is written once, as in one process
        fid = file_id(path)
        if fid not in seen:
            seen.add(fid)
            unique.append(path)
    n = min(n, len(unique))
    parts = [unique[k * len(unique) // n:(k + 1) * len(unique) // n] for k in range(n)]
    parts_dir.mkdir(parents=True)
    write_text_atomic(parts_dir / PLAN, json.dumps({"files": [str(p) for p in files],
                                                    "parts": [[str(p) for p in part] for part in parts]}))
    return Plan(files, parts, resume=True)


@dataclass
class Writers:
    procs: list[Any]
    conns: list[Connection]


def start(plan: Plan, out: Path, write: WritePart) -> Writers:
    """Fork one writer per part (none when the plan does not resume its parts). Call before starting threads."""
    if not plan.resume:
        return Writers([], [])
    from lerobot.datasets.aggregate import aggregate_datasets  # noqa: F401  (imported once here, not per writer)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: F401

    ctx = multiprocessing.get_context("fork")
    parent = os.getpid()
    procs, conns = [], []
    for k, part in enumerate(plan.parts):
        recv, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_writer, args=(write, part, out / PARTS / str(k), send, parent),
                           name=f"rmdata-lerobot-writer-{k}", daemon=True)
        with warnings.catch_warnings():
            # Python warns on forking a process with threads. Those here are idle pools of native libraries
            # (OpenBLAS, jemalloc), which guard fork with their own at-fork handlers; no Python thread of the
            # export runs yet, and the writer starts no pool of the parent's.
            warnings.filterwarnings("ignore", message=r".*multi-threaded, use of fork\(\)", category=DeprecationWarning)
            proc.start()
        send.close()
        procs.append(proc)
        conns.append(recv)
    return Writers(procs, conns)


def _writer(write: WritePart, files: list[Path], part: Path, conn: Connection, parent: int) -> None:
    with contextlib.suppress(Exception):  # Linux: die with the exporting thread, even when it is SIGKILLed
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:
        os._exit(1)
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not when the export ignores Ctrl-C
        signal.signal(signal.SIGINT, _interrupt_once)
    def send(kind: str, value: Any) -> None:  # JSON, not Connection.send's pickle: plain data crosses, nothing else
        conn.send_bytes(json.dumps([kind, value]).encode())

    try:
        write(files, part, send)
        send("done", 0)
    except KeyboardInterrupt:
        send("interrupted", 0)
    except BaseException as e:  # the parent raises it; only its kind and message cross, never the object
        send("error", [type(e).__name__, str(e)])
    finally:
        conn.close()


def _interrupt_once(signum: int, frame: Any) -> None:
    # Ctrl-C reaches a writer twice (from the terminal, to the whole process group, and from the parent, which
    # passes it on for the case it alone got it): the second must not cut short the dropping of the open batch.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def finish(plan: Plan, writers: Writers, out: Path, repo_id: str, lines: list[dict[str, Any]],
           report: Report) -> None:
    """Wait for the writers (``report`` gets their progress), then join the parts into ``out`` and extend
    ``lines`` with their side-file lines. A writer's error is raised after the episodes written before it are
    published. On KeyboardInterrupt the writers are stopped and the parts kept for the next export."""
    error: BaseException | None = None
    interrupted = False
    live = dict(zip(writers.conns, writers.procs, strict=True))
    try:
        while live:
            for conn in wait(list(live)):
                try:
                    kind, value = json.loads(conn.recv_bytes())
                except EOFError:
                    proc = live.pop(conn)
                    proc.join()
                    if proc.exitcode and error is None:
                        error = RmdataError(f"a LeRobot writer process ended with exit code {proc.exitcode}")
                    continue
                if kind == "error":
                    name, message = value
                    error = error or _ERRORS.get(name, RmdataError)(message if name in _ERRORS else
                                                                    f"a LeRobot writer failed: {name}: {message}")
                elif kind == "interrupted":
                    interrupted = True
                elif kind != "done":
                    report(kind, value)
    except KeyboardInterrupt:
        for proc in writers.procs:
            if proc.is_alive():
                os.kill(proc.pid, signal.SIGINT)
        for proc in writers.procs:
            proc.join()
        raise
    if interrupted:
        raise KeyboardInterrupt
    _join(out, plan, repo_id, lines)
    if error is not None:
        raise error


def _join(out: Path, plan: Plan, repo_id: str, lines: list[dict[str, Any]]) -> None:
    """Aggregate the parts that hold episodes into the staging folder and publish it as ``out``'s first batch."""
    parts_dir = out / PARTS
    roots, staged = [], []
    for k in range(len(plan.parts)):
        part_lines = read_side_file(parts_dir / str(k))
        if part_lines:
            roots.append(parts_dir / str(k))
            staged += [{**x, "episode_index": len(staged) + i} for i, x in enumerate(part_lines)]
    if roots:
        from lerobot.datasets.aggregate import aggregate_datasets

        shutil.rmtree(out / STAGING, ignore_errors=True)
        with contextlib.redirect_stderr(io.StringIO()):  # its tqdm bars, one line per part
            aggregate_datasets([repo_id] * len(roots), repo_id, roots=roots, aggr_root=out / STAGING,
                               concatenate_videos=False, concatenate_data=False)
        publish(out, staged, 0, lines)
    shutil.rmtree(parts_dir)


__all__ = ["MIN_FILES_PER_WRITER", "PARTS", "Plan", "Writers", "auto_writers", "finish", "prepare", "start"]
