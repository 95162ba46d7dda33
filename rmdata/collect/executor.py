"""The executor seam: "run these seeds, hand back what each one gave". ``run_collect`` plans the seeds, picks an
executor and gathers the results; an executor runs episodes and writes each finished one itself (atomically, through
the store), so that only small ``SeedResult`` records travel back up. Work flows down, results flow back up: the
loop imports the executors, never the other way round.

Two executors: ``InProcessExecutor`` (here: one simulator, teacher and annotator in this process, one seed after
another) and ``ProcessPoolExecutor`` (``pool.py``: warm worker processes, each an in-process executor of its own).
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Protocol

from rmdata.collect.annotators.base import Annotator, EpisodeDropped
from rmdata.collect.config import CollectConfig, CollectPlan, as_plan
from rmdata.collect.cpu_slots import CpuSlot
from rmdata.collect.episode import TIMING_KEYS, HintRewriter, run_episode
from rmdata.collect.summary import CollectSummary, SeedResult
from rmdata.collect.teachers.base import Teacher
from rmdata.sim.simulator import Simulator


class Executor(Protocol):
    """Runs seeds. ``run`` pulls seeds from ``seeds`` only when it has room for one (so the caller may hand it a lazy
    stream) and yields one SeedResult per seed pulled, in the order they finish. ``report`` adds what the executor
    knows of the whole run to the gathered summary; ``close`` ends whatever the executor started (idempotent)."""

    def run(self, seeds: Iterable[int]) -> Iterator[SeedResult]: ...

    def report(self, summary: CollectSummary) -> CollectSummary: ...

    def describe(self) -> str: ...

    def close(self) -> None: ...


@contextlib.contextmanager
def interrupts_deferred():
    """Hold Ctrl-C (SIGINT) and a closing terminal (SIGHUP) while a finished episode is written, then act on them:
    a person who presses Ctrl-C right after accepting an episode gets it on disk, not a removed partial file."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread; a thread's caller owns its signals
        return
    caught: list[int] = []
    held = (signal.SIGINT, signal.SIGHUP)
    previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in held}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if caught:
            handler = previous[caught[0]]
            if callable(handler):
                handler(caught[0], None)  # Python's own SIGINT handler raises KeyboardInterrupt here
            elif handler in (signal.SIG_DFL, None):
                signal.raise_signal(caught[0])  # e.g. SIGHUP's default: end the process, now that the file is whole


class InProcessExecutor:
    """One simulator, teacher and annotator in this process, kept warm across seeds, which run one after another.

    ``plan``: the checked run (``CollectPlan``; a config is checked here). The seams may be passed in (tests,
    benchmarks); those built here from the plan are closed by ``close``. So is ``--fold-rewrite``'s hint rewriter
    (``plan.rewriter()``, one per executor: the process pool's and Ray's workers each build their own here).
    ``wrap_sim`` is applied to the simulator built here (instrumentation, fault injection). ``recheck_store``: look
    at the dataset again before each seed (a pool worker's guard against another collector writing into the same
    folder meanwhile). ``cpu_slot``: a pool worker's share of the cores, held except while the teacher is asked.
    """

    def __init__(self, plan: CollectPlan | CollectConfig, *, sim: Simulator | None = None,
                 teacher: Teacher | None = None, annotator: Annotator | None = None, cpu_slot: CpuSlot | None = None,
                 wrap_sim: Callable | None = None, recheck_store: bool = False, rewriter: HintRewriter | None = None):
        self.plan = as_plan(plan)
        self.cfg, self.out = self.plan.cfg, self.plan.out
        self.cpu_slot, self.wrap_sim, self.recheck_store = cpu_slot, wrap_sim, recheck_store
        self.sim, self.teacher, self.annotator, self.rewriter = sim, teacher, annotator, rewriter
        self._own = {"sim": sim is None, "teacher": teacher is None, "annotator": annotator is None,
                     "rewriter": rewriter is None}
        self.main_part = self.plan.main_part
        self._opened = False

    def open(self) -> InProcessExecutor:
        """Build the seams the plan describes and were not passed in: teacher first (a wrong option fails in a second,
        not after a renderer start), then the hint rewriter (None without --fold-rewrite), then the annotator (the
        terminal one checks for a terminal), then the simulator. Nothing is checked again: the plan was."""
        self._opened = True
        if self.teacher is None:
            self.teacher = self.plan.teacher()
        if self.rewriter is None:
            self.rewriter = self.plan.rewriter()
        if self.annotator is None:
            self.annotator = self.plan.annotator()
        if self.sim is None:
            sim = self.plan.simulator()
            self.sim = self.wrap_sim(sim) if self.wrap_sim is not None else sim
        return self

    @property
    def interactive(self) -> bool:
        return bool(getattr(self.annotator, "interactive", False))

    def run(self, seeds: Iterable[int]) -> Iterator[SeedResult]:
        if not self._opened:
            self.open()
        for seed in seeds:
            yield self.collect(seed)

    def collect(self, seed: int) -> SeedResult:
        """Run the episode of ``seed`` and write it (kept, or under failed/ with keep_failed) under a reserved id."""
        from rmdata.format import store

        cfg = self.cfg
        if self.recheck_store and (self.sim.task.name, seed) in store.existing_seeds(self.out):
            return SeedResult(seed, skipped=True)
        episode_id, partial = store.reserve_episode_id(self.out)
        try:
            try:
                ep = run_episode(self.sim, self.teacher, self.annotator, seed=seed, max_rounds=cfg.max_rounds,
                                 episode_id=episode_id, image_format=cfg.image_format, main_part=self.main_part,
                                 cpu_slot=self.cpu_slot, representation=self.plan.representation,
                                 end_on_parse_error=cfg.end_on_parse_error, rewriter=self.rewriter)
            except EpisodeDropped as e:  # the person's /skip (next seed, not counted) or /quit
                return SeedResult(seed, dropped=e.command)
            res = SeedResult(seed, attempted=True, rounds=ep.meta.n_rounds, failure=ep.meta.failure,
                             timings={k: ep.meta.timings.get(k, 0.0) for k in TIMING_KEYS + ("reset",)})
            hinted = sum(bool(r.hint and r.hint.strip()) for r in ep.rounds)
            if ep.meta.success and hinted < cfg.min_hints:
                # Successful but not user-guided enough: not kept, and not a failure to keep apart either.
                res.failure = f"{hinted} hints, fewer than --min-hints {cfg.min_hints}"
                return res
            t = time.perf_counter()
            with interrupts_deferred():
                if ep.meta.success:
                    res.path, res.kept = store.write_episode(self.out, ep, partial), True
                elif cfg.keep_failed:
                    res.path, res.failed_kept = store.write_episode(self.out / "failed", ep, partial), True
            res.timings["write"] = time.perf_counter() - t
        finally:
            partial.unlink(missing_ok=True)  # gone already when the episode was written
        note = getattr(self.annotator, "note", None) if self.interactive else None
        if callable(note):
            note(f"kept: {res.path} ({res.rounds} rounds)" if res.kept else
                 f"kept apart: {res.path} ({res.failure})" if res.path else
                 f"not kept: {res.failure} (--keep-failed keeps failed episodes under failed/)")
        return res

    def report(self, summary: CollectSummary) -> CollectSummary:
        return summary

    def describe(self) -> str:
        return ""

    def close(self) -> None:
        # Only what was built here, each once: a second close (the context's exit after an explicit one) is a no-op.
        # The annotator's live-view server, the teacher's and the rewriter's HTTP pools.
        for name in ("sim", "annotator", "teacher", "rewriter"):
            party = getattr(self, name)
            if self._own[name] and party is not None:
                setattr(self, name, None)
                if callable(getattr(party, "close", None)):
                    party.close()

    def __enter__(self) -> InProcessExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
