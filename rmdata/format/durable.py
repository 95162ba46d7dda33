"""Getting files onto the disk before a name says they are complete: ``fsync_path`` (a file or a folder) and
``fsync_tree`` (everything under a folder). The store, the bags and the SFT exports publish by renaming a finished
temporary file or folder into place; without these, a crash right after the rename could leave a final name over
data still in the page cache (rosbags and datasets close their files without fsync)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path


def fsync_path(path: Path | str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(path: Path | str) -> None:
    """fsync ``path`` and, for a folder, every file and folder under it."""
    path = Path(path)
    for p in [*path.rglob("*"), path] if path.is_dir() else [path]:
        fsync_path(p)


def write_atomic(path: Path | str, write: Callable[[Path], object]) -> None:
    """Have ``write`` write the file at the temporary path it is given (a library's own save function, say), fsync
    it, rename it to ``path``: a reader sees the old file or the whole new one, never half of it."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial")
    write(tmp)
    fsync_path(tmp)
    os.replace(tmp, path)
    fsync_path(path.parent)


def write_text_atomic(path: Path | str, text: str) -> None:
    """Write ``text`` to ``path`` atomically (``write_atomic``)."""
    write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


__all__ = ["fsync_path", "fsync_tree", "write_atomic", "write_text_atomic"]
