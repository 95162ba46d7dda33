"""CPU slots (rmdata.collect.cpu_slots) with real multiprocessing semaphores and real processes."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from itertools import pairwise
from pathlib import Path

import pytest

from rmdata.collect import cpu_slots
from rmdata.collect.cpu_slots import CpuSlot, available_cores, free_slot

CTX = mp.get_context("spawn")


def new_slot(sem) -> CpuSlot:
    return CpuSlot(sem, CTX.RawValue("b", 0))


def free_count(sem) -> int:
    n = 0
    while sem.acquire(block=False):
        n += 1
    for _ in range(n):
        sem.release()
    return n


def test_acquire_release_and_the_teachers_wait():
    sem = CTX.Semaphore(2)
    a, b = new_slot(sem), new_slot(sem)
    assert a.acquire() and a.held and free_count(sem) == 1
    assert a.acquire() and free_count(sem) == 1  # taking it twice takes one slot
    assert b.acquire() and free_count(sem) == 0
    with a.released():
        assert not a.held and free_count(sem) == 1  # while the teacher is asked, another worker may run
    assert a.held and free_count(sem) == 0
    with pytest.raises(RuntimeError):
        with b.released():
            raise RuntimeError("the teacher failed")
    assert b.held  # taken back also when the wait raised: the episode goes on to record the failure
    a.release()
    a.release()  # releasing what it does not hold gives nothing back twice
    b.release()
    assert free_count(sem) == 2


def test_a_full_house_waits_a_bounded_time_then_goes_on(monkeypatch):
    monkeypatch.setattr(cpu_slots, "SLOT_WAIT_S", 0.2)
    sem = CTX.Semaphore(1)
    holder, late = new_slot(sem), new_slot(sem)
    holder.acquire()
    t = time.perf_counter()
    assert late.acquire() is False and not late.held
    assert 0.15 < time.perf_counter() - t < 2.0 and late.last_wait >= 0.15
    late.release()  # went on without one: nothing to give back
    assert free_count(sem) == 0


def test_the_parent_gives_back_a_dead_workers_slot():
    sem = CTX.Semaphore(1)
    dead = new_slot(sem)
    dead.acquire()
    assert free_count(sem) == 0
    assert free_slot(sem, dead._held) is True and free_count(sem) == 1
    assert free_slot(sem, dead._held) is False and free_count(sem) == 1  # never twice


def _busy_section(sem, held, log: str, rounds: int) -> None:
    slot = CpuSlot(sem, held)
    for _ in range(rounds):
        slot.acquire()
        start = time.time()
        while time.time() - start < 0.05:  # CPU work
            pass
        with open(log, "a") as f:
            f.write(f"{start} {time.time()}\n")
        with slot.released():
            time.sleep(0.02)  # the teacher's wait
    slot.release()


@pytest.mark.proc
def test_slot_holders_in_different_processes_never_overlap(tmp_path: Path):
    sem = CTX.Semaphore(1)
    logs = [tmp_path / f"w{i}.log" for i in range(3)]
    procs = [CTX.Process(target=_busy_section, args=(sem, CTX.RawValue("b", 0), str(log), 4)) for log in logs]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0, 0]
    spans = sorted(tuple(map(float, line.split())) for log in logs for line in log.read_text().splitlines())
    assert len(spans) == 12
    assert all(prev[1] <= nxt[0] for prev, nxt in pairwise(spans)), spans  # one at a time


def test_available_cores_are_the_affinity_mask_not_the_machine(monkeypatch):
    # This process's own mask, which taskset and container CPU sets narrow below os.cpu_count().
    assert available_cores() == len(os.sched_getaffinity(0))
    monkeypatch.setattr(cpu_slots.os, "cpu_count", lambda: 64)
    monkeypatch.setattr(cpu_slots.os, "sched_getaffinity", lambda pid: {2, 5})  # pinned to two of 64 cores
    assert available_cores() == 2
    monkeypatch.setattr(cpu_slots.os, "sched_getaffinity", lambda pid: set())
    assert available_cores() == 1  # never zero slots


@pytest.mark.parametrize("error", [AttributeError, OSError])
def test_without_an_affinity_mask_available_cores_are_the_machines(monkeypatch, error):
    def no_mask(pid):
        raise error("no sched_getaffinity here")

    monkeypatch.setattr(cpu_slots.os, "sched_getaffinity", no_mask)  # not on Linux, or the call refused
    monkeypatch.setattr(cpu_slots.os, "cpu_count", lambda: 6)
    assert available_cores() == 6
    monkeypatch.setattr(cpu_slots.os, "cpu_count", lambda: None)  # cpu_count may not know
    assert available_cores() == 1
