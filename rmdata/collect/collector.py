"""``run_collect``: collect ``cfg.episodes`` episodes into ``cfg.out``. It checks the config once (a ``CollectPlan``:
every problem at once, the task resolved, the folder writable), plans the seeds (the
first ``cfg.seed`` upward that the dataset does not hold yet), picks an executor (in this process, or a pool of
``cfg.workers`` processes), and gathers the executor's results into one summary with a progress bar. The executors
run the episodes and write them (``executor.py``, ``pool.py``); nothing they import comes from here.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

from rmdata.collect.annotators.base import Annotator
from rmdata.collect.config import CollectConfig, CollectPlan
from rmdata.collect.cpu_slots import CpuSlot
from rmdata.collect.executor import Executor, InProcessExecutor
from rmdata.collect.pool import ParallelSummary, ProcessPoolExecutor
from rmdata.collect.ray_pool import RayExecutor
from rmdata.collect.summary import CollectSummary, progress_bar
from rmdata.collect.teachers.base import Teacher
from rmdata.sim.simulator import Simulator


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


def run_collect(cfg: CollectConfig | CollectPlan, *, sim: Simulator | None = None, teacher: Teacher | None = None,
                annotator: Annotator | None = None, cpu_slot: CpuSlot | None = None,
                executor: Executor | None = None) -> CollectSummary:
    """Collect ``cfg.episodes`` episodes into ``cfg.out``; a rerun into the same folder resumes.

    ``cfg`` is checked here (a ConfigError lists every problem), unless it is a plan that was. The seams can be
    passed in (tests, benchmarks: they then run in this process); else each executor builds its own from the plan.
    ``executor`` overrides the choice (``ProcessPoolExecutor(cfg, wrap_sim=...)`` in tests).

    With an interactive annotator (the terminal one) no progress bar is drawn (the person's screen is the round),
    an episode the person skips is not counted as attempted, and /quit ends the run after the episodes finished.
    """
    from rmdata.format import store

    plan = cfg if isinstance(cfg, CollectPlan) else \
        CollectPlan.make(cfg, interactive=bool(getattr(annotator, "interactive", False)))
    cfg, entry = plan.cfg, plan.entry
    if executor is None and cfg.executor == "ray":
        executor = RayExecutor(plan)
    elif executor is None and cfg.workers > 1 and sim is None:
        # Parallel episodes: one simulator per process (CPU simulators allow one env per process), the teacher's
        # latency overlapped across them.
        executor = ProcessPoolExecutor(plan)
    elif executor is None:
        executor = InProcessExecutor(plan, sim=sim, teacher=teacher, annotator=annotator, cpu_slot=cpu_slot)
    summary = CollectSummary(task=entry.name)
    task_name = sim.task.name if sim is not None else entry.name  # a passed-in simulator names its own task
    done = {s for (task, s) in store.existing_seeds(plan.out) if task == task_name}
    t0 = time.perf_counter()
    try:
        with executor, progress_bar(cfg.progress and not plan.interactive) as bar:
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
    plan = CollectPlan.make(cfg, pool=True)  # pool: even one worker is a process apart, no terminal for a person
    return run_collect(plan, executor=ProcessPoolExecutor(plan, wrap_sim=wrap_sim))  # its report: a ParallelSummary
