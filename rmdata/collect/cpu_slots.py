"""CPU slots: with more workers than cores, at most one worker per core does CPU work at a time; the teacher's
wait holds no slot.

Why: N workers against a remote teacher spend most of each round waiting for the reply; their CPU bursts
(simulate, render, scene, prompt) are short. A server that answers them all at the same moment (a fixed latency,
or one batch decoded together, as vLLM does) wakes them together, and the kernel then shares the cores among all
N: every burst ends only at N·c/cores instead of c, and since they all end at the same instant, the workers stay
in lock-step round after round, paying that contention every round. With slots they queue instead: the first
round they finish one after another, so their next requests leave staggered, and from then on the bursts
interleave and nobody waits. Slots are work-conserving (a worker only waits while every core runs a slot
holder), so CPU-bound runs lose nothing.

Never a lock that could stall a run: a worker killed while holding a slot would leak it, so each worker marks in
a shared byte whether it holds one and the parent gives back the slot of a worker it reaps; and ``acquire``
gives up after ``SLOT_WAIT_S`` and goes on without one.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from typing import Any

SLOT_WAIT_S = 10.0  # longer than any honest wait (a few CPU bursts of the other workers); then go on without


def available_cores() -> int:
    """Cores this process may run on (its affinity mask, which containers and taskset narrow)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not on Linux
        return max(1, os.cpu_count() or 1)


class CpuSlot:
    """One worker's handle on the shared slots: a counting semaphore plus this worker's "I hold one" byte."""

    def __init__(self, semaphore: Any, held: Any):
        self._sem, self._held = semaphore, held  # multiprocessing Semaphore, RawValue("b")
        self.last_wait = 0.0  # seconds the last acquire waited

    @property
    def held(self) -> bool:
        return bool(self._held.value)

    def acquire(self) -> bool:
        """Take a slot (waits at most SLOT_WAIT_S; False when it went on without one)."""
        if self.held:
            return True
        t = time.perf_counter()
        got = self._sem.acquire(timeout=SLOT_WAIT_S)
        if got:
            self._held.value = 1
        self.last_wait = time.perf_counter() - t
        return got

    def release(self) -> None:
        if self.held:
            self._held.value = 0
            self._sem.release()

    @contextlib.contextmanager
    def released(self) -> Iterator[None]:
        """No slot for the duration (the teacher's wait), a slot again afterwards, also when the wait raised."""
        self.release()
        try:
            yield
        finally:
            self.acquire()


def free_slot(semaphore: Any, held: Any) -> bool:
    """The parent's clean-up for a worker that is gone: give back the slot it held, if it held one."""
    slot = CpuSlot(semaphore, held)
    was_held = slot.held
    slot.release()
    return was_held
