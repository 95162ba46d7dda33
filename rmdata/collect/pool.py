"""The process-pool executor: ``cfg.workers`` processes, each holding its own simulator, teacher and annotator for
its whole life (an ``InProcessExecutor`` of its own), collect the seeds ``run_collect`` plans, handed out one at a
time by the parent.

Why processes: CPU simulators (MuJoCo, SAPIEN) allow one env per process and hold the GIL while they step; and a
remote teacher's latency (seconds per round) overlaps across processes, so N workers approach N times the
episodes per minute. Why warm workers fed from a queue: creating a ManiSkill env costs ~8 s, an episode a few.

The protocol, over one duplex pipe per worker (the parent therefore always knows which seed each worker is on):
  worker → ("ready", pid)          simulator built      parent → seed (int)   collect this seed next
  worker → ("done", seed, result)  episode finished    parent → None         no more seeds: close and exit
  worker → ("error", seed, text)   the episode raised
  worker → ("fatal", text, exc)    start-up failed, or three episodes in a row raised: the worker exits
Each episode is one ``InProcessExecutor.collect`` call with the worker's warm seams, so writing, keeping, failure
accounting and the store's crash safety are exactly the serial run's; only its ``SeedResult`` crosses the pipe.
The parent hands out no seed until every worker is ready
(a barrier): all start together, and ``collect_seconds`` is a window free of start-up, which benchmarks rely on.

Failures: an episode that raises is reported and the worker goes on with the next seed; a worker that dies
(killed, segfault) loses only the seed it was on, reported in ``errors``, and is replaced if it had finished an
episode before (its death was about that seed, not systematic). Ctrl-C: workers ignore SIGINT (the terminal sends
it to the whole process group; an interrupt inside a simulator step or a pipe write could leave either half-done);
the parent terminates them with SIGTERM, which each turns into SystemExit, so the executor's ``finally`` removes the
``.partial`` of the episode in flight; then the KeyboardInterrupt goes on up, as in the serial run.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import pickle  # only for its error class: multiprocessing pipes between our own processes pickle
import signal
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Any

from rmdata import errors
from rmdata.collect.config import CollectConfig, CollectPlan, as_plan
from rmdata.collect.cpu_slots import CpuSlot, available_cores, free_slot
from rmdata.collect.executor import InProcessExecutor
from rmdata.collect.summary import CollectSummary, SeedResult
from rmdata.errors import RmdataError

MAX_CONSECUTIVE_ERRORS = 3  # episodes in a row that raise before a worker gives up (its simulator is likely broken)
STOP_GRACE_S = 30.0  # a worker told to stop may still be closing its simulator (ManiSkill takes seconds)
TERM_GRACE_S = 10.0  # after SIGTERM: time to unwind (remove its partial file, close the env) before SIGKILL


@dataclass
class ParallelSummary(CollectSummary):
    """A CollectSummary (merged over the workers) plus how the parallel run went."""

    workers: int = 0  # worker processes started at first (replacements not counted)
    startup_seconds: float = 0.0  # from the start until every first worker was ready (process + simulator)
    collect_seconds: float = 0.0  # from all workers ready to the last episode's result: the throughput window
    restarts: int = 0  # replacement workers started after a crash
    cpu_slots: int = 0  # workers doing CPU work at once (rmdata.collect.cpu_slots); 0: no limit (workers <= cores)


# ------------------------------------------------------------------------------------------------ worker side
def _on_sigterm(signum, frame):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # one unwind only, even if the parent repeats itself
    raise SystemExit(128 + signum)


def _portable(exc: BaseException) -> tuple[str, str]:
    """What crosses the pipe of a start-up failure: its class name and message, plain strings (no exception object,
    so the parent never unpickles anything a library put into one)."""
    return type(exc).__name__, str(exc)


def _rebuild(kind: str, message: str) -> RmdataError:
    """The parent's copy of a worker's start-up error: the same rmdata error class when it is one, else RmdataError."""
    cls = getattr(errors, kind, None)
    if isinstance(cls, type) and issubclass(cls, RmdataError) and cls is not errors.EpisodeFormatError:
        return cls(message)
    return RmdataError(f"{kind}: {message}")


def _worker(plan: CollectPlan, conn, wrap_sim: Callable | None, slots: Any = None, held: Any = None) -> None:
    """A worker process's main: build the seams of the parent's checked plan once, then collect one seed at a time
    until told to stop.

    ``slots``/``held``: the shared CPU slots and this worker's "I hold one" byte, when there are more workers than
    cores; an episode runs holding a slot except while it waits for the teacher.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # already inherited as ignored; kept explicit
    # A closing terminal hangs up the whole process group: the parent ends, and a worker finishes (and writes) the
    # episode in flight, then finds the pipe broken and ends too, rather than dying mid-write.
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    cpu_slot = CpuSlot(slots, held) if slots is not None else None
    executor = InProcessExecutor(plan, cpu_slot=cpu_slot, wrap_sim=wrap_sim, recheck_store=True)
    try:
        try:
            executor.open()
        except Exception as e:
            if not isinstance(e, RmdataError):  # a bug, not a user's mistake: keep where it happened
                e.add_note(f"in worker pid {os.getpid()}:\n{traceback.format_exc()}")
            conn.send(("fatal", f"start-up failed: {type(e).__name__}: {e}", _portable(e)))
            return
        conn.send(("ready", os.getpid()))
        errors_in_row = 0
        while True:
            seed = conn.recv()  # EOFError when the parent is gone: this process ends with it
            if seed is None:
                return
            try:
                if cpu_slot:
                    cpu_slot.acquire()
                try:
                    result = executor.collect(seed)
                finally:
                    if cpu_slot:
                        cpu_slot.release()
            except Exception as e:
                conn.send(("error", seed, f"{type(e).__name__}: {e}"))
                errors_in_row += 1
                if errors_in_row >= MAX_CONSECUTIVE_ERRORS:
                    conn.send(("fatal", f"stopped after {errors_in_row} episodes in a row raised", None))
                    return
                continue
            errors_in_row = 0
            conn.send(("done", seed, result))
    except (EOFError, OSError):
        pass  # the pipe broke: the parent went away, nobody is left to report to
    finally:
        executor.close()  # the simulator, a remote teacher's connection pool, an annotator's resources


# ------------------------------------------------------------------------------------------------ parent side
@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored for a moment (signal handlers can only be changed from the main thread; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@dataclass
class _Worker:
    wid: int
    proc: Any
    conn: Any
    ready: bool = False
    seed: int | None = None  # the seed it is collecting now
    done: int = 0  # episodes it finished
    fatal: bool = False  # it said why it stops
    open: bool = True  # its pipe still delivers (EOF seen: only its exit is left to wait for)
    stopping: bool = False  # it was told to stop
    held: Any = None  # its shared "holds a CPU slot" byte (None: no slots in this run)
    reaped: bool = False  # its exit was collected (reap)


class _Pool:
    """The worker processes and their start-up errors; the event loop lives in ProcessPoolExecutor.run."""

    def __init__(self, plan: CollectPlan, wrap_sim: Callable | None):
        self.plan, self.wrap_sim = plan, wrap_sim
        self.ctx = mp.get_context("spawn")  # fork would copy the parent's threads, GL and CUDA state
        self.workers: dict[int, _Worker] = {}
        self.start_errors: list[RmdataError] = []
        self.ever_ready = False
        cores = available_cores()
        # More workers than cores: one CPU slot per core (why: rmdata.collect.cpu_slots). Fewer: no slot ever waits.
        self.n_slots = cores if plan.cfg.workers > cores else 0
        self.slots = self.ctx.Semaphore(cores) if self.n_slots else None

    def start(self) -> _Worker:
        wid = len(self.workers)
        parent_end, child_end = self.ctx.Pipe(duplex=True)
        held = self.ctx.RawValue("b", 0) if self.slots is not None else None
        proc = self.ctx.Process(target=_worker, args=(self.plan, child_end, self.wrap_sim, self.slots, held),
                                name=f"rmdata-worker-{wid}")  # not daemonic: a simulator may start children
        with _sigint_ignored():  # inherited across fork+exec: the child never sees Ctrl-C, not even while it imports
            proc.start()
        child_end.close()  # the parent's copy; otherwise a dead child's pipe would never report EOF
        self.workers[wid] = w = _Worker(wid, proc, parent_end, held=held)
        return w

    def alive(self) -> list[_Worker]:
        # Every worker not reaped yet, not "running or still open": a killed worker's pipe can report EOF a moment
        # before waitpid reports its exit, and it would then drop out without ever being reaped (its seed never
        # reported lost, its CPU slot never given back).
        return [w for w in self.workers.values() if not w.reaped]

    def messages(self, w: _Worker) -> list[tuple]:
        out = []
        try:
            while w.open and w.conn.poll():
                out.append(w.conn.recv())
        except (EOFError, OSError, pickle.UnpicklingError):
            w.open = False  # closed, or cut mid-message by a kill: nothing more will come
        return out

    def reap(self, w: _Worker) -> str | None:
        """Collect a worker that exited; a description of its death when it was unexpected."""
        w.proc.join()
        w.reaped = True
        w.open = False
        w.conn.close()
        if w.held is not None:
            free_slot(self.slots, w.held)  # killed inside an episode: its slot would be gone for good
        code = w.proc.exitcode
        if w.fatal or (w.stopping and code == 0):
            return None
        if code < 0:
            try:
                how = f"was killed by {signal.Signals(-code).name}"
            except ValueError:
                how = f"was killed by signal {-code}"
        else:
            how = f"exited with code {code}"
        return f"worker {w.wid} (pid {w.proc.pid}) {how}" + ("" if w.ready else " during start-up")

    def stop(self, force: bool) -> None:
        """End every worker: told to stop when idle (normal end), SIGTERM when busy or ``force``, SIGKILL at last."""
        with _sigint_ignored():  # a second Ctrl-C must not leave workers unsignalled or unreaped
            self._stop(force)

    def _stop(self, force: bool) -> None:
        live = [w for w in self.workers.values() if w.proc.exitcode is None]
        for w in live:
            if force or w.seed is not None or not w.ready:
                w.proc.terminate()
            else:
                try:
                    w.conn.send(None)
                except OSError:
                    w.proc.terminate()
            w.stopping = True
        deadline = time.monotonic() + (TERM_GRACE_S if force else STOP_GRACE_S)
        for w in live:
            w.proc.join(max(0.0, deadline - time.monotonic()))
            if w.proc.exitcode is None:
                w.proc.terminate()
                w.proc.join(TERM_GRACE_S)
            if w.proc.exitcode is None:
                w.proc.kill()
                w.proc.join()
        for w in self.workers.values():
            w.conn.close()


class ProcessPoolExecutor:
    """The executor of ``cfg.workers`` worker processes (see the module's docstring for the protocol).

    Every seed pulled is attempted once. ``wrap_sim`` is applied to each worker's simulator (instrumentation, fault
    injection in tests); it must be picklable: a module-level function or an instance of a module-level class.
    ``run`` raises the start-up error when no worker could start.

    ``persistent``: the workers outlive a ``run`` that ends normally, warm for the next one (GRPO's rollouts: one
    run per optimisation step, into the same folder, without a simulator start-up each time); ``close`` ends them.
    A run cut short (an exception, Ctrl-C) still closes the pool.
    """

    def __init__(self, plan: CollectPlan | CollectConfig, *, wrap_sim: Callable | None = None,
                 persistent: bool = False):
        plan = as_plan(plan)  # a config (older callers) is checked here, once
        self.n_workers = max(1, min(plan.cfg.workers, plan.cfg.episodes))  # never more workers than seeds
        self.persistent = persistent
        self.pool = _Pool(plan.derive(workers=self.n_workers), wrap_sim)
        self.errors: list[str] = []  # what no seed's result says: deaths between episodes, seeds left over
        self.restarts = 0
        self.startup_seconds = self.collect_seconds = 0.0
        self._ready = False
        self._closed = False
        self._pending_stop = False

    def describe(self) -> str:
        return f"{self.n_workers} workers" if self._ready else f"starting {self.n_workers} workers"

    def run(self, seeds: Iterable[int]) -> Iterator[SeedResult]:
        pool, source = self.pool, iter(seeds)
        pending: deque[int] = deque()  # seeds pulled but handed back (their worker died before taking them)

        def next_seed() -> int | None:
            return pending.popleft() if pending else next(source, None)

        t0 = time.perf_counter()
        t_ready = t_last = None
        exhausted = False
        ended = False
        try:
            if not pool.alive():  # a persistent pool's warm workers carry over from the last run
                for _ in range(self.n_workers):
                    pool.start()
            while True:
                live = pool.alive()
                busy = [w for w in live if w.seed is not None]
                if not busy and (exhausted or not live):
                    break
                if t_ready is None and all(w.ready for w in live):  # the barrier: everyone starts together
                    t_ready = time.perf_counter()
                    self.startup_seconds, self._ready = t_ready - t0, True
                if t_ready is not None:
                    for w in live:
                        if w.ready and w.seed is None and not w.stopping and w.open and not exhausted:
                            seed = next_seed()
                            if seed is None:
                                exhausted = True
                                break
                            w.seed = seed
                            try:
                                w.conn.send(w.seed)
                            except OSError:  # it died just now: the seed goes back, its death is seen below
                                pending.appendleft(w.seed)
                                w.seed, w.open = None, False
                waitables = [w.conn for w in live if w.open] + [w.proc.sentinel for w in live]
                wait(waitables, timeout=1.0)
                for w in live:
                    msgs = pool.messages(w)
                    if w.proc.exitcode is not None:
                        msgs += pool.messages(w)  # what it sent just before it died
                    for msg in msgs:
                        result = self._handle(msg, w)
                        if result is not None:
                            t_last = time.perf_counter()
                            yield result
                    if w.proc.exitcode is None:
                        continue
                    death = pool.reap(w)
                    if death:
                        if w.seed is not None:
                            t_last = time.perf_counter()
                            yield SeedResult(w.seed, lost=f"{death} during the episode; seed not collected")
                        else:
                            self.errors.append(death)
                        if w.done and not exhausted:  # it had worked: this death was about one seed, carry on
                            pool.start()
                            self.restarts += 1
                    w.seed = None
            left = list(pending) + ([] if exhausted else list(source))
            if left:
                self.errors.append(f"seeds {left} not attempted: no worker left")
                self._pending_stop = bool(pool.alive())
            ended = True
        finally:
            if t_ready is not None:
                self.collect_seconds = (t_last or t_ready) - t_ready
            if not (self.persistent and ended and not self._pending_stop):
                self.close()
        if not pool.ever_ready and pool.start_errors:
            raise pool.start_errors[0]  # nothing ran: as in the serial run, the configuration error is the result

    def _handle(self, msg: tuple, w: _Worker) -> SeedResult | None:
        """Apply one worker message to the pool's state; the seed's result when it finished one."""
        kind = msg[0]
        if kind == "ready":
            w.ready = self.pool.ever_ready = True
            return None
        if kind == "fatal":
            w.fatal = True
            self.errors.append(f"worker {w.wid}: {msg[1]}")
            if msg[2] is not None:
                self.pool.start_errors.append(_rebuild(*msg[2]))
            return None
        seed, w.seed = msg[1], None
        if kind == "error":
            return SeedResult(seed, lost=f"the episode raised {msg[2]}")
        w.done += 1
        return msg[2]

    def report(self, summary: CollectSummary) -> ParallelSummary:
        merged = ParallelSummary(**vars(summary), workers=self.n_workers, startup_seconds=self.startup_seconds,
                                 collect_seconds=self.collect_seconds, restarts=self.restarts,
                                 cpu_slots=self.pool.n_slots)
        merged.errors.extend(self.errors)
        merged.paths.sort(key=lambda p: p.name)
        return merged

    def close(self) -> None:
        """Stop every worker: politely when the run ended normally, SIGTERM (then SIGKILL) when it was cut short."""
        if self._closed:
            return
        self._closed = True
        busy = any(w.seed is not None for w in self.pool.workers.values() if w.proc.exitcode is None)
        self.pool.stop(force=busy or self._pending_stop)

    def __enter__(self) -> ProcessPoolExecutor:
        return self

    def __exit__(self, exc_type, *_) -> None:
        if not self.persistent or exc_type is not None:
            self.close()
