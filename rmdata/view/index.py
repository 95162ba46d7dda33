"""The viewer's episode index: one row per episode file under a folder, from the files' MCAP summaries only (no
message, no image is decoded to list them), kept in memory and refreshed when files change.

``refresh`` walks the folder (``os.scandir``: names and stat results only), re-reads the summary of a file only when
it is new or its size or mtime changed, and drops rows of files gone. So the first build reads every summary once and
every later listing of thousands of episodes costs a directory walk. A file that cannot be read becomes an error row
(its path and why), never an exception.

Only regular ``.mcap`` files are listed, hidden names and ``.partial`` files skipped, and a symlink (file or folder)
only when its target lies inside the folder: the viewer serves files by their index key, never by a path a request
spells, so what is not in the index cannot be reached.
"""

from __future__ import annotations

import os
import threading
from dataclasses import asdict, dataclass
from pathlib import Path

from rmdata.errors import EpisodeFormatError
from rmdata.format.foxglove_msgs import HINT
from rmdata.format.store import FAILED_DIR, read_listing


@dataclass(frozen=True)
class Row:
    """One episode file as the list shows it (``error`` set: the file could not be read; the rest is empty)."""

    key: str  # its path relative to the folder, with "/" separators: the id requests use
    folder: str  # the sub-folder it lies in ("" at the top; eval runs: episodes/<cell>)
    failed_dir: bool  # under a failed/ folder (kept failures)
    episode_id: str = ""
    task: str = ""
    success: bool = False
    teacher: str = ""  # the teacher's or policy's label (name, model)
    annotator: str = ""
    verdict: str = ""  # a person's verdict (terminal annotator), else ""
    rounds: int = 0
    hints: int = 0
    seed: int = 0
    failure: str = ""
    created: str = ""
    error: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


def _label(d: dict) -> str:
    for key in ("model", "name", "kind"):
        if d.get(key):
            return str(d[key])
    return ""


def _row(key: str, path: Path) -> Row:
    parts = key.split("/")
    folder, failed = "/".join(parts[:-1]), FAILED_DIR in parts[:-1]
    try:
        meta, topics = read_listing(path)
    except EpisodeFormatError as e:
        return Row(key, folder, failed, error=str(e))
    except OSError as e:
        return Row(key, folder, failed, error=f"cannot read: {e.strerror or e}")
    teacher = meta.teacher if isinstance(meta.teacher, dict) else {}
    annotator = meta.annotator if isinstance(meta.annotator, dict) else {}
    return Row(key, folder, failed, episode_id=meta.episode_id, task=meta.task, success=bool(meta.success),
               teacher=_label(teacher), annotator=_label(annotator), verdict=str(annotator.get("verdict", "") or ""),
               rounds=int(meta.n_rounds), hints=int(topics.get(HINT, 0)), seed=int(meta.seed),
               failure=meta.failure, created=meta.created)


class EpisodeIndex:
    """The rows of every episode file under ``root``, in path order (see the module docstring)."""

    def __init__(self, root: Path | str):
        self.root = Path(root).resolve()
        self._rows: dict[str, Row] = {}
        self._stamps: dict[str, tuple[int, int]] = {}
        self._paths: dict[str, Path] = {}
        self._lock = threading.Lock()
        self.reads = 0  # summaries read so far (the benchmark's and the tests' view of the cache)

    def _inside(self, path: str) -> bool:
        real = os.path.realpath(path)
        return real == str(self.root) or real.startswith(str(self.root) + os.sep)

    def _walk(self) -> dict[str, tuple[Path, tuple[int, int]]]:
        found: dict[str, tuple[Path, tuple[int, int]]] = {}
        stack = [(str(self.root), "")]
        seen_dirs = {os.path.realpath(self.root)}
        while stack:
            folder, prefix = stack.pop()
            try:
                entries = list(os.scandir(folder))
            except OSError:
                continue
            for e in entries:
                if e.name.startswith("."):
                    continue
                try:
                    if e.is_symlink() and not self._inside(e.path):
                        continue  # pointing out of the folder: not listed, so never served
                    if e.is_dir():
                        real = os.path.realpath(e.path)
                        if real not in seen_dirs:  # a link loop is walked once
                            seen_dirs.add(real)
                            stack.append((e.path, f"{prefix}{e.name}/"))
                    elif e.is_file() and e.name.endswith(".mcap"):
                        st = e.stat()
                        found[prefix + e.name] = (Path(e.path), (st.st_size, st.st_mtime_ns))
                except OSError:
                    continue
        return found

    def refresh(self) -> list[Row]:
        """The rows now, in path order, re-reading only the files that changed since the last call."""
        with self._lock:
            found = self._walk()
            for key in set(self._rows) - set(found):
                del self._rows[key], self._stamps[key], self._paths[key]
            for key, (path, stamp) in found.items():
                if self._stamps.get(key) != stamp:
                    self._rows[key] = _row(key, path)
                    self._stamps[key], self._paths[key] = stamp, path
                    self.reads += 1
            return [self._rows[k] for k in sorted(self._rows)]

    def path(self, key: str) -> Path | None:
        """The file of an index key, or None for anything the index does not hold (the only way to a file)."""
        with self._lock:
            return self._paths.get(key)

    def neighbours(self, key: str) -> tuple[str | None, str | None]:
        """The keys before and after ``key`` in path order (episode-to-episode navigation)."""
        with self._lock:
            keys = sorted(self._rows)
        if key not in keys:
            return None, None
        i = keys.index(key)
        return (keys[i - 1] if i else None), (keys[i + 1] if i + 1 < len(keys) else None)


__all__ = ["EpisodeIndex", "Row"]
