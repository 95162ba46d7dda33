"""``refold_dataset``: a dataset's episodes folded again, into new files in another folder.

Folding is the last step of collection (``rmdata.dialogue.folding.fold_hints``), and its rule can change after the
data was collected (self-talk forms, dropping a teacher's quote of its hint); an episode's dialogue as collected is
kept in the file, so the folded one can be computed again from it. With a ``HintRewriter``, each typed hint that has
no self-talk form gets one first (``--fold-rewrite`` after the fact: ``Round.hint_self_talk`` and the user
``Message.fold``), a failed rewrite keeping the typed form.

A finished episode is never rewritten in place: the source folder is only read, the output folder may not be it or
lie inside it, and an episode file already in the output is never replaced (the store's EpisodeExistsError).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from rmdata.collect.episode import HintRewriter
from rmdata.dialogue.folding import fold_hints
from rmdata.errors import ConfigError
from rmdata.format import store
from rmdata.records import Episode, Message, Round


@dataclass
class RefoldReport:
    """What ``refold_dataset`` did: episodes written, typed hints given a self-talk form, rewrites that failed (those
    hints fold as typed), and hints that had a self-talk form already."""

    src: Path
    dst: Path
    episodes: int = 0
    rewritten: int = 0
    failed: int = 0
    kept: int = 0

    def line(self) -> str:
        hints = (f"; {self.rewritten} hint(s) rewritten, {self.failed} rewrite(s) failed (folded as typed)"
                 + (f", {self.kept} had a self-talk form already" if self.kept else "")
                 if self.rewritten or self.failed or self.kept else "")
        return f"refolded {self.episodes} episode(s) from {self.src} into {self.dst}{hints}"


def check_folders(src: Path, dst: Path) -> None:
    """Refuse a source that is no dataset folder, and an output that is the source or inside it."""
    if not src.is_dir():
        raise ConfigError(f"{src} is not a dataset folder" + (" (it does not exist)" if not src.exists() else ""))
    s, d = src.resolve(), dst.resolve()
    if d == s or s in d.parents:
        raise ConfigError(f"the output {dst} is {'the source folder' if d == s else 'inside the source folder'} "
                          f"{src}: refolding writes new files into another folder, never beside the originals")


def refold_targets(src: Path | str, dst: Path | str) -> list[tuple[Path, Path]]:
    """(source file, folder its new file goes to) for the kept episodes and those kept apart under failed/, after
    every refusal (``check_folders``, an episode already in ``dst``): what ``refold_dataset`` will write."""
    src, dst = Path(src), Path(dst)
    check_folders(src, dst)
    failed = (src / store.FAILED_DIR).resolve()
    targets = [(p, dst / store.FAILED_DIR if p.parent.resolve() == failed else dst)
               for p in store.episode_files(src, include_failed=True)]
    _refuse_existing(targets)
    return targets


def _refuse_existing(targets: list[tuple[Path, Path]]) -> None:
    # Checked for all files before the first is written, so that a rerun into a used folder writes nothing; the
    # store's own refusal (a file appearing meanwhile) still guards each write.
    there = [folder / p.name for p, folder in targets if (folder / p.name).exists()]
    if there:
        which = f"{there[0]} and {len(there) - 1} more already exist" if len(there) > 1 else \
            f"{there[0]} already exists"
        raise store.EpisodeExistsError(f"{which}: refold writes new files only and never replaces an episode; "
                                       "choose a new or empty output folder")


def rewrite_hints(ep: Episode, rewriter: HintRewriter, report: RefoldReport) -> Episode:
    """``ep`` with a self-talk form for each typed hint that has none (``rewriter``; None keeps the typed form):
    on the round (``hint_self_talk``) and on its user message (``fold``), which folding reads."""
    asked = failed = 0
    rounds: list[Round] = []
    for r in ep.rounds:
        if r.hint and r.hint.strip() and not r.hint_self_talk:
            asked += 1
            self_talk = rewriter.rewrite(r.hint)
            failed += self_talk is None
            r = replace(r, hint_self_talk=self_talk) if self_talk else r
        elif r.hint and r.hint_self_talk:
            report.kept += 1
        rounds.append(r)
    # The k-th user message is the k-th round's user turn (run_episode appends one per kept round); the hints must
    # agree, so that a message never gets another round's self-talk.
    dialogue: list[Message] = []
    users = iter(rounds)
    for m in ep.dialogue:
        if m.role == "user":
            r = next(users, None)
            if m.hint and m.fold is None and r is not None and r.hint == m.hint and r.hint_self_talk:
                m = replace(m, fold=r.hint_self_talk)
        dialogue.append(m)
    report.rewritten += asked - failed
    report.failed += failed
    meta = ep.meta
    if asked:  # beside the collection's own "rewrite" record, if any: where these forms came from
        meta = replace(meta, annotator={**meta.annotator,
                                        "refold": {**rewriter.identity(), "asked": asked, "failed": failed}})
    return replace(ep, meta=meta, rounds=tuple(rounds), dialogue=tuple(dialogue))


def refold_dataset(src: Path | str, dst: Path | str, *, rewriter: HintRewriter | None = None,
                   on_episode: Callable[[int, int], None] | None = None) -> RefoldReport:
    """Fold every episode of ``src`` (and its failed/) again and write each as a new file in ``dst`` (failed/
    likewise), with the same id, through the store's crash-safe writer; ``src`` is only read.

    ``rewriter``: first give each typed hint without a self-talk form one (``rewrite_hints``). ``on_episode(done,
    total)`` is called after each file (a progress bar). Raises ConfigError for a ``dst`` that is ``src`` or inside
    it, EpisodeExistsError (before writing anything) when ``dst`` holds one of the episodes already, and
    EpisodeFormatError for a source file that does not load.
    """
    src, dst = Path(src), Path(dst)
    targets = refold_targets(src, dst)
    report = RefoldReport(src, dst)
    for i, (path, folder) in enumerate(targets, 1):
        ep = store.load_episode(path)
        if rewriter is not None:
            ep = rewrite_hints(ep, rewriter, report)
        ep = replace(ep, folded=fold_hints(ep.dialogue))
        try:
            store.write_episode(folder, ep)
        except store.EpisodeExistsError as e:
            raise store.EpisodeExistsError(f"{e}; nothing was replaced ({report.episodes} episode(s) written "
                                           f"before it)") from None
        report.episodes += 1
        if on_episode is not None:
            on_episode(i, len(targets))
    return report
