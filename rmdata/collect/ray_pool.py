"""The Ray executor (``--executor ray``): the process pool's workers as Ray actors, on a cluster or on a local Ray
instance started for the run.

Each actor holds one warm ``InProcessExecutor`` (its own simulator, teacher and annotator, built once) and collects
one seed at a time, handed out by the driver as the process pool does: no two actors ever hold the same seed, the
driver knows at every moment which seed each actor is on. An actor that dies (killed, its node lost) costs the seed
it was on one retry on another actor; a second death on that seed records it as lost, and the run goes on with the
actors left. Episodes are written by the actor that collected them, atomically through the store, into ``cfg.out``
(a path every node sees: a shared filesystem); with ``transfer`` the actor writes into a private temporary folder,
sends the finished file's bytes back, and the driver validates them (the store's reader) and writes the episode into
``cfg.out`` under an id of its own reservation (clusters without a shared filesystem).

Where: ``address`` (or ``RAY_ADDRESS``) joins a running cluster; without one, a local instance is started on
127.0.0.1 with ``available_cores()`` CPUs and no dashboard, and shut down at the end. On a one-machine instance with
more actors than cores (fractional ``num_cpus``, for actors that mostly wait for a remote teacher) they share CPU
slots as the process pool's workers do (``rmdata.collect.cpu_slots``), through a small semaphore actor. ``num_cpus``
per actor is what Ray reserves for each (1 by default: one simulator per core, as CPU simulators need). Ctrl-C: the
actors are killed (a killed actor's unfinished ``.partial`` is ignored by every reader, and every finished episode
is on disk), then the KeyboardInterrupt goes on up.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rmdata.collect.config import CollectConfig, CollectPlan, as_plan, check_writable
from rmdata.collect.cpu_slots import CpuSlot, available_cores
from rmdata.collect.executor import InProcessExecutor
from rmdata.collect.summary import CollectSummary, SeedResult
from rmdata.errors import ConfigError, RmdataError

RETRIES = 1  # times a seed whose actor died is handed to another actor before it counts as lost
POLL_S = 1.0
READY_TIMEOUT_S = 600.0  # an actor builds its simulator in seconds; a cluster may need to scale up first


class _Slots:
    """The CPU slots of a local instance with more actors than cores (``rmdata.collect.cpu_slots`` says why), as a
    Ray actor: a counting semaphore that knows its holders, so that the driver can give back a dead actor's slot."""

    def __init__(self, n: int):
        import asyncio

        self.free, self.holders, self.cond = n, set(), asyncio.Condition()

    async def acquire(self, wid: int, timeout: float) -> bool:
        import asyncio

        async with self.cond:
            if wid in self.holders:
                return True
            try:
                await asyncio.wait_for(self.cond.wait_for(lambda: self.free > 0), timeout)
            except TimeoutError:
                return False
            self.free -= 1
            self.holders.add(wid)
            return True

    async def release(self, wid: int) -> bool:
        async with self.cond:
            if wid not in self.holders:
                return False
            self.holders.discard(wid)
            self.free += 1
            self.cond.notify()
            return True


class _SlotClient:
    """An actor's side of ``_Slots``, shaped like the multiprocessing semaphore ``CpuSlot`` wraps."""

    def __init__(self, slots: Any, wid: int):
        self.slots, self.wid = slots, wid

    def acquire(self, timeout: float) -> bool:
        import ray

        return bool(ray.get(self.slots.acquire.remote(self.wid, timeout)))

    def release(self) -> None:
        import ray

        ray.get(self.slots.release.remote(self.wid))


class _Held:
    value = 0


class _Worker:
    """The actor's body (wrapped with ``ray.remote`` at run time, so that importing this module needs no Ray)."""

    def __init__(self, plan: CollectPlan, transfer: bool, slots: Any = None, wid: int = 0):
        self.transfer = transfer
        self.tmp = Path(tempfile.mkdtemp(prefix="rmdata-ray-")) if transfer else None
        if transfer:
            plan = plan.derive(out=self.tmp)
        else:
            # The one check made again: the driver found OUT writable on its machine, an actor's node must too (a
            # shared filesystem); here a start-up error, else every seed of this actor would be lost writing.
            check_writable(plan.out)
        self.cpu_slot = CpuSlot(_SlotClient(slots, wid), _Held()) if slots is not None else None
        # Transfer: the actor's folder is private, so there is nobody else's episode to look for.
        self.executor = InProcessExecutor(plan, recheck_store=not transfer, cpu_slot=self.cpu_slot)
        self.executor.open()

    def ready(self) -> int:
        return os.getpid()

    def collect(self, seed: int) -> tuple[SeedResult, bytes | None, str]:
        if self.cpu_slot:
            self.cpu_slot.acquire()
        try:
            res = self.executor.collect(seed)
        finally:
            if self.cpu_slot:
                self.cpu_slot.release()
        if not (self.transfer and res.path is not None):
            return res, None, ""
        data = Path(res.path).read_bytes()
        sub = "failed" if res.failed_kept else ""
        Path(res.path).unlink()
        return res, data, sub

    def close(self) -> None:
        self.executor.close()
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)


def _write_transferred(out: Path, data: bytes, sub: str) -> Path:
    """An actor's episode file, validated by the store's reader, written into ``out`` under a fresh id."""
    from rmdata.format import store

    eid, partial = store.reserve_episode_id(out)
    try:
        with tempfile.NamedTemporaryFile(dir=out, prefix=".rmdata-transfer-", suffix=".mcap") as f:
            f.write(data)
            f.flush()
            ep = store.load_episode(f.name)  # an EpisodeFormatError if the bytes are not a whole, valid episode
        ep = replace(ep, meta=replace(ep.meta, episode_id=eid))
        return store.write_episode(out / sub if sub else out, ep, partial)
    finally:
        partial.unlink(missing_ok=True)


@dataclass
class _Actor:
    handle: Any
    wid: int = 0
    seed: int | None = None
    ref: Any = None
    done: int = 0


@dataclass
class RaySummary(CollectSummary):
    """A CollectSummary plus how the Ray run went."""

    actors: int = 0
    startup_seconds: float = 0.0  # Ray's start (when started here) and every actor ready
    ray_start_seconds: float = 0.0  # of that, ray.init alone
    collect_seconds: float = 0.0
    deaths: int = 0
    retried_seeds: list[int] = field(default_factory=list)
    cpu_slots: int = 0  # actors doing CPU work at once (a local instance with more actors than cores); 0: no limit


class RayExecutor:
    """``cfg.workers`` actors (see the module docstring); the Executor protocol of ``run_collect``. ``address``,
    ``num_cpus`` and ``transfer`` default to the config's ``ray_address``, ``ray_num_cpus`` and ``transfer``."""

    def __init__(self, plan: CollectPlan | CollectConfig, *, address: str | None = None,
                 num_cpus: float | None = None, transfer: bool | None = None):
        self.plan = plan = as_plan(plan)  # a config (older callers) is checked here, once
        cfg = plan.cfg
        self.transfer = cfg.transfer if transfer is None else transfer
        self.num_cpus = float(cfg.ray_num_cpus if num_cpus is None else num_cpus)
        self.address = address or cfg.ray_address or os.environ.get("RAY_ADDRESS") or None
        self.n_actors = max(1, min(cfg.workers, cfg.episodes))
        self.actors: list[_Actor] = []
        self.errors: list[str] = []
        self.deaths = 0
        self.retried: list[int] = []
        self.started_ray = False
        self.ray_start_seconds = self.startup_seconds = self.collect_seconds = 0.0
        self._ready = False
        self._closed = False
        self.slots: Any = None
        self.n_slots = 0

    def describe(self) -> str:
        where = self.address or "local Ray"
        return f"{len(self.actors)} Ray actors ({where})" if self._ready else f"starting {self.n_actors} Ray actors"

    def _start(self) -> Any:
        try:
            import ray
        except ImportError:
            raise ConfigError("--executor ray needs Ray: pip install 'rmdata[ray]'") from None
        t = time.perf_counter()
        if not ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True,
                                  "configure_logging": False}
            if self.address:
                ray.init(address=self.address, **kw)
            else:
                ray.init(num_cpus=available_cores(), _node_ip_address="127.0.0.1", **kw)
            self.started_ray = True
        self.ray_start_seconds = time.perf_counter() - t
        cpus = float(ray.cluster_resources().get("CPU", 0.0))
        if self.started_ray and self.n_actors * self.num_cpus > cpus + 1e-9:
            # Ray would leave the actors that do not fit pending forever.
            raise ConfigError(f"{self.n_actors} actors x {self.num_cpus:g} CPU do not fit the local Ray instance's "
                              f"{cpus:g} CPUs: use --ray-cpus-per-actor {cpus / self.n_actors:g} (actors waiting "
                              "for a remote teacher need little CPU) or fewer --workers")
        remote = ray.remote(num_cpus=self.num_cpus, max_restarts=0)(_Worker)
        cores = available_cores()
        single = len([n for n in ray.nodes() if n.get("Alive")]) == 1
        if single and self.n_actors > cores:  # more actors than this machine's cores: CPU slots, one per core
            self.slots = ray.remote(num_cpus=0)(_Slots).remote(cores)
            self.n_slots = cores
        self.actors = [_Actor(remote.remote(self.plan, self.transfer, self.slots, i), wid=i)
                       for i in range(self.n_actors)]
        ready, failures = [], []
        pings = {a.handle.ready.remote(): a for a in self.actors}
        done, pending = ray.wait(list(pings), num_returns=len(pings), timeout=READY_TIMEOUT_S)
        for ref in done:
            try:
                ray.get(ref)
                ready.append(pings[ref])
            except Exception as e:  # a start-up failure: the simulator, the teacher's options...
                failures.append(_start_error(e))
        for ref in pending:  # never scheduled (the cluster lacks the CPUs) or stuck starting
            ray.kill(pings[ref].handle)
            failures.append(RmdataError(f"an actor was not ready within {READY_TIMEOUT_S:g} s (the cluster has "
                                        f"{cpus:g} CPUs for {self.n_actors} actors x {self.num_cpus:g})"))
        self.actors = ready
        if not ready:
            raise failures[0] if failures else RmdataError("no Ray actor started")
        self.errors += [f"an actor did not start: {e}" for e in failures]
        self.startup_seconds = time.perf_counter() - t
        self._ready = True
        return ray

    def run(self, seeds: Iterable[int]) -> Iterator[SeedResult]:
        ray = self._start()
        source, again = iter(seeds), deque()
        tries: dict[int, int] = {}
        exhausted = False
        t0 = time.perf_counter()
        t_last = t0
        try:
            while True:
                if not exhausted:
                    for a in self.actors:
                        if a.seed is None:
                            seed = again.popleft() if again else next(source, None)
                            if seed is None:
                                exhausted = True
                                break
                            a.seed, a.ref = seed, a.handle.collect.remote(seed)
                busy = [a for a in self.actors if a.seed is not None]
                if not busy:
                    if again and self.actors:
                        exhausted = False
                        continue
                    break
                done, _ = ray.wait([a.ref for a in busy], num_returns=1, timeout=POLL_S)
                for ref in done:
                    a = next(x for x in busy if x.ref == ref)
                    seed, a.seed, a.ref = a.seed, None, None
                    try:
                        res, data, sub = ray.get(ref)
                    except ray.exceptions.RayActorError as e:
                        self.deaths += 1
                        self.actors.remove(a)
                        if self.slots is not None:  # the slot it may have held, back to the others
                            ray.get(self.slots.release.remote(a.wid))
                        tries[seed] = tries.get(seed, 0) + 1
                        why = f"its Ray actor died ({type(e).__name__})"
                        if tries[seed] <= RETRIES and self.actors:
                            self.retried.append(seed)
                            again.append(seed)
                            exhausted = False
                            self.errors.append(f"seed {seed}: {why}; retried on another actor")
                            continue
                        t_last = time.perf_counter()
                        yield SeedResult(seed, lost=f"{why} during the episode; seed not collected")
                        continue
                    except ray.exceptions.RayTaskError as e:
                        t_last = time.perf_counter()
                        yield SeedResult(seed, lost=f"the episode raised {_cause(e)}")
                        continue
                    a.done += 1
                    if data is not None:
                        res.path = _write_transferred(self.plan.out, data, sub)
                    t_last = time.perf_counter()
                    yield res
            left = list(again) + ([] if exhausted else list(source))
            if left:
                self.errors.append(f"seeds {left} not attempted: no Ray actor left")
        finally:
            self.collect_seconds = t_last - t0
            self.close()

    def report(self, summary: CollectSummary) -> RaySummary:
        merged = RaySummary(**vars(summary), actors=self.n_actors, startup_seconds=self.startup_seconds,
                            ray_start_seconds=self.ray_start_seconds, collect_seconds=self.collect_seconds,
                            deaths=self.deaths, retried_seeds=list(self.retried), cpu_slots=self.n_slots)
        merged.errors.extend(self.errors)
        merged.paths.sort(key=lambda p: p.name)
        return merged

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            import ray
        except ImportError:
            return
        if not ray.is_initialized():
            return
        for a in self.actors:
            try:
                if a.seed is None:
                    ray.get(a.handle.close.remote(), timeout=30)
            except Exception:
                pass
            ray.kill(a.handle)
        self.actors = []
        if self.slots is not None:
            ray.kill(self.slots)
            self.slots = None
        if self.started_ray:
            ray.shutdown()

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _cause(e: BaseException) -> str:
    cause = getattr(e, "cause", None)
    return f"{type(cause).__name__}: {cause}" if cause is not None else str(e).splitlines()[0]


def _start_error(e: BaseException) -> RmdataError:
    """An actor's start-up failure as an rmdata error (its own class when it was one)."""
    cause = getattr(e, "cause", None) or e
    if isinstance(cause, RmdataError):
        return cause
    return RmdataError(f"{type(cause).__name__}: {cause}")


__all__ = ["RETRIES", "RayExecutor", "RaySummary"]
