"""What a collection run reports: ``SeedResult`` (what one seed gave, as an executor hands it back),
``CollectSummary`` (counts, rounds, seconds per round by stage, where the files went, what failed), its one-screen
text, and the progress bar of a run."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path

from rmdata.collect.episode import TIMING_KEYS


@dataclass
class SeedResult:
    """What one seed gave. Exactly one of: an attempted episode (``attempted``; kept, kept apart or not kept), a
    ``dropped`` one (the person's /skip or /quit: nothing kept, not counted), a ``lost`` one (the episode raised or
    its worker died: why), or a ``skipped`` seed (already in the dataset when its turn came)."""

    seed: int
    attempted: bool = False
    kept: bool = False
    failed_kept: bool = False
    path: Path | None = None
    rounds: int = 0
    timings: dict[str, float] = field(default_factory=dict)  # TIMING_KEYS + reset + write, seconds
    failure: str = ""  # why an attempted episode failed ("" on success)
    dropped: str | None = None  # "skip" | "quit"
    lost: str | None = None
    skipped: bool = False


@dataclass
class CollectSummary:
    task: str
    attempted: int = 0
    kept: int = 0
    failed_kept: int = 0
    skipped_seeds: list[int] = field(default_factory=list)
    rounds: int = 0
    timings: dict[str, float] = field(default_factory=lambda: {k: 0.0 for k in TIMING_KEYS + ("write", "reset")})
    seconds: float = 0.0
    paths: list[Path] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    lost_seeds: list[int] = field(default_factory=list)  # seeds whose episode raised, or whose worker died
    dropped: int = 0  # episodes the annotator dropped (/skip, /quit): neither kept nor counted as attempted

    @property
    def success_rate(self) -> float:
        return self.kept / self.attempted if self.attempted else 0.0

    def add(self, r: SeedResult) -> None:
        """Count one seed's result (an executor's ``SeedResult``) in."""
        if r.lost is not None:
            self.errors.append(f"seed {r.seed}: {r.lost}")
            self.lost_seeds.append(r.seed)
        if r.skipped:
            self.skipped_seeds.append(r.seed)
            self.errors.append(f"seed {r.seed} appeared in the dataset during the run (another collector?); "
                               "not collected again")
        if r.dropped is not None:
            self.dropped += 1
        if not r.attempted:
            return
        self.attempted += 1
        self.kept += int(r.kept)
        self.failed_kept += int(r.failed_kept)
        self.rounds += r.rounds
        if r.failure and not r.failure.startswith("no success"):
            self.errors.append(f"seed {r.seed}: {r.failure}")
        for k, v in r.timings.items():
            self.timings[k] = self.timings.get(k, 0.0) + v
        if r.path is not None:
            self.paths.append(r.path)


def progress_bar(enabled: bool):
    """The collector's bar (the exports' style, on stdout), or None when there is none to draw."""
    if not enabled:
        return contextlib.nullcontext(None)
    from rmdata.format.export import progress_bar as bar

    return bar(True, stderr=False)


def format_summary(s: CollectSummary) -> str:
    lines = [f"{s.task}: kept {s.kept} of {s.attempted} episodes ({100 * s.success_rate:.0f} % success)"
             + (f", {s.failed_kept} failed kept apart" if s.failed_kept else "")
             + f" in {s.seconds:.1f} s"]
    if s.skipped_seeds:
        lines.append(f"resumed: seeds {s.skipped_seeds[0]}..{s.skipped_seeds[-1]} were already in the dataset")
    if s.rounds:
        # cpu_wait is only ever spent by parallel workers with more workers than cores: not shown when it is nil.
        per = {k: v / s.rounds for k, v in s.timings.items() if k != "reset" and (k != "cpu_wait" or v > 0)}
        lines.append(f"rounds: {s.rounds} ({s.rounds / max(1, s.attempted):.1f} per episode); seconds per round: "
                     + ", ".join(f"{k} {v:.3f}" for k, v in per.items()))
    for err in s.errors:
        lines.append(f"failed: {err}")
    if s.paths:
        lines.append(f"written to {s.paths[0].parent}")
    return "\n".join(lines)
