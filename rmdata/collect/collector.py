"""``run_collect``: collect ``cfg.episodes`` episodes into ``cfg.out``. It checks the config, plans the seeds (the
first ``cfg.seed`` upward that the dataset does not hold yet), picks an executor (in this process, or a pool of
``cfg.workers`` processes), and gathers the executor's results into one summary with a progress bar. The executors
run the episodes and write them (``executor.py``, ``pool.py``); nothing they import comes from here.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

from rmdata.collect.annotators.base import Annotator
from rmdata.collect.config import CollectConfig, check_writable, validate_config
from rmdata.collect.cpu_slots import CpuSlot
from rmdata.collect.executor import Executor, InProcessExecutor
from rmdata.collect.pool import ParallelSummary, ProcessPoolExecutor
from rmdata.collect.ray_pool import RayExecutor
from rmdata.collect.summary import CollectSummary, progress_bar
from rmdata.collect.teachers.base import Teacher
from rmdata.errors import ConfigError
from rmdata.sim.simulator import Simulator
from rmdata.sim.tasks import get_task


def plan_seeds(first: int, episodes: int, done: set[int]) -> tuple[list[int], list[int]]:
    """(seeds to collect, seeds skipped): ``first`` upward, skipping the seeds the dataset holds already.

    >>> plan_seeds(0, 3, {1, 2, 7})
    ([0, 3, 4], [1, 2])
    """
    seeds, skipped, s = [], [], first
    while len(seeds) < episodes:
        (skipped if s in done else seeds).append(s)
        s += 1
    return seeds, skipped


def _seed_stream(cfg: CollectConfig, done: set[int], summary: CollectSummary) -> Iterator[int]:
    """``plan_seeds``'s seeds, lazily: one more for each episode the annotator dropped (/skip) meanwhile, which
    counts as nothing. Executors pull a seed only when they have room for it, so the count is read in time."""
    s, issued = cfg.seed, 0
    while issued - summary.dropped < cfg.episodes:
        if s in done:
            summary.skipped_seeds.append(s)
        else:
            issued += 1
            yield s
        s += 1


def run_collect(cfg: CollectConfig, *, sim: Simulator | None = None, teacher: Teacher | None = None,
                annotator: Annotator | None = None, cpu_slot: CpuSlot | None = None,
                executor: Executor | None = None) -> CollectSummary:
    """Collect ``cfg.episodes`` episodes into ``cfg.out``; a rerun into the same folder resumes.

    The seams can be passed in (tests, benchmarks: they then run in this process); else each executor builds its
    own from cfg. ``executor`` overrides the choice (``ProcessPoolExecutor(cfg, wrap_sim=...)`` in tests).

    With an interactive annotator (the terminal one) no progress bar is drawn (the person's screen is the round),
    an episode the person skips is not counted as attempted, and /quit ends the run after the episodes finished.
    """
    from rmdata.format import store

    validate_config(cfg)
    interactive = cfg.annotator == "terminal" or bool(getattr(annotator, "interactive", False))
    if cfg.live_view is not None and not interactive:
        raise ConfigError("--live-view shows the rounds to a person: it needs --annotator terminal")
    if cfg.live_view is not None and not 0 <= cfg.live_view <= 65535:
        raise ConfigError(f"--live-view {cfg.live_view}: a port is between 0 and 65535")
    if cfg.workers > 1 and interactive:
        raise ConfigError("the terminal annotator is one person answering one round at a time: it cannot run with "
                          f"--workers {cfg.workers}; use --workers 1")
    out = Path(cfg.out)
    check_writable(out)
    entry = get_task(cfg.task)
    if executor is None and cfg.executor == "ray":
        if interactive:
            raise ConfigError("the terminal annotator answers at this terminal: it cannot run on Ray actors")
        executor = RayExecutor(cfg, address=cfg.ray_address, num_cpus=cfg.ray_num_cpus, transfer=cfg.transfer)
    if executor is None:
        if cfg.workers > 1 and sim is None:
            # Parallel episodes: one simulator per process (CPU simulators allow one env per process), the
            # teacher's latency overlapped across them.
            executor = ProcessPoolExecutor(cfg)
        else:
            executor = InProcessExecutor(cfg, sim=sim, teacher=teacher, annotator=annotator, cpu_slot=cpu_slot)
    summary = CollectSummary(task=entry.name)
    task_name = sim.task.name if sim is not None else entry.name  # a passed-in simulator names its own task
    done = {s for (task, s) in store.existing_seeds(out) if task == task_name}
    t0 = time.perf_counter()
    try:
        with executor, progress_bar(cfg.progress and not interactive) as bar:
            label = executor.describe()
            job = bar.add_task(f"{entry.name}: {label}" if label else entry.name, total=cfg.episodes, rate="") \
                if bar else None
            for result in executor.run(_seed_stream(cfg, done, summary)):
                summary.add(result)
                if result.dropped == "quit":
                    break
                if bar:
                    label = executor.describe()
                    bar.update(job, completed=summary.attempted + len(summary.lost_seeds),
                               description=f"{entry.name} · {label}" if label else entry.name,
                               rate=f"kept {summary.kept}/{summary.attempted} ({100 * summary.success_rate:.0f} %)")
    finally:
        summary.seconds = time.perf_counter() - t0
    return executor.report(summary)


def run_parallel(cfg: CollectConfig, *, wrap_sim: Callable | None = None) -> ParallelSummary:
    """``run_collect`` on a process pool of ``cfg.workers`` workers, each simulator wrapped by ``wrap_sim`` (a
    picklable callable: instrumentation, fault injection). Raises the start-up error when no worker could start."""
    validate_config(cfg)
    if cfg.annotator == "terminal":  # run_collect says so too, for workers > 1; here even for one worker
        raise ConfigError("the terminal annotator is one person answering one round at a time: it cannot run "
                          "with several workers; use --workers 1")
    return run_collect(cfg, executor=ProcessPoolExecutor(cfg, wrap_sim=wrap_sim))  # its report: a ParallelSummary
