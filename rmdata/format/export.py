"""What every export shares: which episodes of a dataset folder it takes (``ExportSelection``), each read back
through the store with a stable source id (``SourceEpisode``), and the summary it returns (``ExportSummary``).

Exports read episodes back from their files (``episode_files`` + ``load_episode``, as ``iter_episodes`` does), never
from the collector's memory, so what is exported is what was stored and validated. The source id is the content hash
of the episode file: the same episode copied into another folder keeps its id, two folders' ``ep_000001`` do not
collide, and an incremental export can tell which episodes it already holds.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from rmdata.errors import ConfigError
from rmdata.format.store import episode_files, load_episode
from rmdata.records import Episode


@dataclass(frozen=True)
class ExportSelection:
    """The episodes an export takes from ``source`` (an rmdata dataset folder): ``tasks`` (empty: all),
    ``success_only`` (default) or every episode, failed/ included."""

    source: Path
    tasks: tuple[str, ...] = ()
    success_only: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "source", Path(self.source))
        object.__setattr__(self, "tasks", tuple(t for t in self.tasks if t))


@dataclass(frozen=True)
class SourceEpisode:
    path: Path
    episode: Episode
    source_id: str  # content hash of the episode file (16 hex digits)


def file_id(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def selected_files(sel: ExportSelection) -> list[Path]:
    """The episode files ``sel`` may take, in id order (the task and success filters need the episode itself)."""
    if not sel.source.is_dir():
        raise ConfigError(f"{sel.source} is not a dataset folder (a folder of rmdata episode .mcap files)")
    return episode_files(sel.source, include_failed=not sel.success_only)


def iter_selected(sel: ExportSelection, files: list[Path] | None = None) -> Iterator[SourceEpisode]:
    """Each selected episode, loaded and validated by the store (a malformed file raises EpisodeFormatError)."""
    for path in files if files is not None else selected_files(sel):
        ep = load_episode(path)
        if sel.success_only and not ep.meta.success:
            continue
        if sel.tasks and ep.meta.task not in sel.tasks:
            continue
        yield SourceEpisode(path, ep, file_id(path))


def progress_bar(enabled: bool, *, stderr: bool = True):
    """rmdata's one bar style for long runs (collection and exports): the description, the bar, done / total, a
    ``rate`` field the caller sets (``add_task(..., rate="")``), elapsed time. A disabled bar is a silent no-op, so
    callers need no branches."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), console=Console(stderr=stderr),
                    transient=False, disable=not enabled)


@dataclass
class ExportSummary:
    """What an export did: episodes written (and skipped as already held), frames or samples, the output."""

    target: str
    out: Path
    episodes: int = 0
    skipped: int = 0
    items: int = 0  # frames (LeRobot), messages (bags) or samples (SFT)
    item_name: str = "frames"
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)

    def line(self) -> str:
        held = f", {self.skipped} already there" if self.skipped else ""
        return (f"{self.target}: {self.episodes} episodes exported{held}, {self.items} {self.item_name}, in "
                f"{self.seconds:.1f} s -> {self.out}")


__all__ = ["ExportSelection", "ExportSummary", "SourceEpisode", "file_id", "iter_selected", "progress_bar",
           "selected_files"]
