"""Parallel collection (rmdata.collect.pool) on MetaWorld's drawer task (3 rounds, a fraction of a second per
episode): the serial run's seeds and results, resume, the teacher's latency overlapped across workers, failures that
are reported rather than fatal, and Ctrl-C. Worker processes are real (spawn), so is the stub server's socket."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

import rmdata
from rmdata.collect.collector import plan_seeds, run_collect, run_parallel
from rmdata.collect.config import CollectConfig
from rmdata.collect.pool import ParallelSummary
from rmdata.errors import ConfigError
from rmdata.format.store import existing_seeds, partial_files, validate_path
from rmdata.testing.stub_server import launch

pytestmark = pytest.mark.timeout(240)

TASK = "mw_close_drawer"


@pytest.fixture(autouse=True)
def _no_proxies(monkeypatch):
    # Workers inherit the environment; a proxy would route 127.0.0.1 away from the stub (httpx trusts it).
    for name in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy", "all_proxy"):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture
def oracle_stub(tmp_path):
    """An OpenAI-compatible stub process answering as the oracle after 1 s; must exit cleanly at teardown."""
    s = launch(None, tmp_path / "stub", oracle=True, latency=1.0, lifetime=200)
    yield s
    assert s.stop() == 0, s.log_path.read_text()


def config(out: Path, **kw) -> CollectConfig:
    return CollectConfig(**{"task": TASK, "out": out, "image_size": 64, "progress": False, **kw})


def by_seed(out: Path, include_failed: bool = False) -> dict:
    return {ep.meta.seed: ep for ep in rmdata.iter_episodes(out, include_failed=include_failed)}


def live_workers(pgid: int) -> list[str]:
    """Command lines of live (not zombie) worker processes in a process group, from /proc. Multiprocessing's
    resource tracker may briefly outlive the parent by design; it is not a worker."""
    found = []
    for d in Path("/proc").iterdir():
        try:
            stat = (d / "stat").read_text()
            args = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, ValueError):
            continue  # not a process, or gone meanwhile
        state, _ppid, group = stat.rsplit(")", 1)[1].split()[:3]
        if int(group) == pgid and state != "Z" and "spawn_main" in args:
            found.append(args)
    return found


# ---------------------------------------------------------------------- fault injection through wrap_sim
@dataclass
class Faults:
    """wrap_sim for tests: reset(seed) raises for ``raise_on``, SIGKILLs its own worker for ``kill_on`` and takes a
    second longer for ``slow_on``. Module-level, so it pickles by reference into the spawned workers."""

    raise_on: tuple[int, ...] = ()
    kill_on: tuple[int, ...] = ()
    slow_on: tuple[int, ...] = ()

    def __call__(self, sim):
        return _FaultySim(sim, self)


class _FaultySim:
    def __init__(self, sim, faults: Faults):
        self._sim, self._faults = sim, faults

    def __getattr__(self, name):
        return getattr(self._sim, name)

    def reset(self, seed):
        if seed in self._faults.kill_on:
            os.kill(os.getpid(), signal.SIGKILL)  # as the OOM killer would: no cleanup, no goodbye
        if seed in self._faults.raise_on:
            raise RuntimeError(f"injected fault at seed {seed}")
        if seed in self._faults.slow_on:
            time.sleep(1.0)
        return self._sim.reset(seed)


# ---------------------------------------------------------------------- no simulator
def test_plan_seeds_is_the_serial_order_skipping_collected_ones():
    assert plan_seeds(5, 3, set()) == ([5, 6, 7], [])
    assert plan_seeds(0, 3, {0, 2, 9}) == ([1, 3, 4], [0, 2])


@pytest.mark.proc
def test_a_bad_teacher_config_fails_every_worker_and_raises_it(tmp_path):
    # openai without a URL: every worker fails while building its teacher (before any simulator), so the
    # run raises the same ConfigError the serial run would, instead of "succeeding" with nothing collected.
    with pytest.raises(ConfigError, match="(?i)url"):
        run_parallel(config(tmp_path / "ds", teacher="openai", episodes=2, workers=2))
    assert not list((tmp_path / "ds").glob("*.mcap"))


# ---------------------------------------------------------------------- the real simulator
@pytest.mark.sim
@pytest.mark.proc
def test_parallel_gives_the_serial_runs_episodes_and_resumes(tmp_path):
    serial_out, par_out = tmp_path / "serial", tmp_path / "parallel"
    serial = run_collect(config(serial_out, episodes=6))
    par = run_collect(config(par_out, episodes=6, workers=3))
    assert isinstance(par, ParallelSummary) and par.workers == 3 and not par.errors and not par.lost_seeds
    assert (par.attempted, par.kept, par.rounds) == (serial.attempted, serial.kept, serial.rounds) == (6, 6, 18)
    assert par.startup_seconds > 0 and 0 < par.collect_seconds < par.seconds
    assert par.timings["teacher"] > 0 and par.timings["sim"] > 0  # the workers' timings, summed

    a, b = by_seed(serial_out), by_seed(par_out)
    assert sorted(a) == sorted(b) == list(range(6))
    for seed in a:  # the same dialogue, round by round: per-episode random streams make the order irrelevant
        assert b[seed].meta.success == a[seed].meta.success
        assert [m.text for m in b[seed].folded] == [m.text for m in a[seed].folded]
    assert len({ep.meta.episode_id for ep in b.values()}) == 6
    assert sorted(p.stem for p in par.paths) == sorted(ep.meta.episode_id for ep in b.values())
    report = validate_path(par_out)
    assert report.ok and report.valid == 6 and not report.ignored_partials

    again = run_parallel(config(par_out, episodes=3, workers=2))  # resume: the next three seeds, new ids
    assert again.skipped_seeds == list(range(6)) and again.kept == 3
    assert sorted(seed for _, seed in existing_seeds(par_out)) == list(range(9))
    assert validate_path(par_out).valid == 9 and not partial_files(par_out)


@pytest.mark.sim
@pytest.mark.proc
def test_workers_overlap_a_slow_teacher(tmp_path, oracle_stub):
    # 1 s per reply: the serial run takes at least rounds x 1 s; four workers should take about a quarter of it.
    cfg = config(tmp_path / "ds", episodes=4, workers=4, teacher="openai", teacher_url=oracle_stub.url,
                 teacher_model="stub-model")
    s = run_parallel(cfg)
    assert (s.attempted, s.kept) == (4, 4) and not s.errors
    serial_floor = s.rounds * 1.0
    # A sanity bound, not a benchmark (bench_concurrency.py measures): four workers at least 2.2x the serial floor.
    assert s.collect_seconds < 0.45 * serial_floor, (s.collect_seconds, serial_floor)
    assert all(ep.meta.teacher.get("model") == "stub-model" for ep in by_seed(cfg.out).values())


@pytest.mark.sim
@pytest.mark.proc
def test_a_dead_teacher_server_fails_the_episodes_and_the_run_goes_on(tmp_path):
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    cfg = config(tmp_path / "ds", episodes=3, workers=2, keep_failed=True, teacher="openai",
                 teacher_url=f"http://127.0.0.1:{port}/v1", teacher_model="m",
                 teacher_options={"max_retries": 0, "timeout": 2.0})
    s = run_parallel(cfg)
    assert (s.attempted, s.kept, s.failed_kept) == (3, 0, 3) and not s.lost_seeds
    assert sorted(e.split(":")[0] for e in s.errors) == ["seed 0", "seed 1", "seed 2"]
    failed = by_seed(cfg.out, include_failed=True)
    assert sorted(failed) == [0, 1, 2] and all(ep.meta.n_rounds == 0 for ep in failed.values())


@pytest.mark.sim
@pytest.mark.proc
def test_an_episode_that_raises_and_a_killed_worker_are_reported_not_fatal(tmp_path):
    out = tmp_path / "ds"
    # Seeds 5 and 6 are slow, so seeds are still waiting when the death is noticed: a SIGKILLed process with
    # renderer threads can take most of a second to become reapable on a busy machine.
    faults = Faults(raise_on=(1,), kill_on=(4,), slow_on=(5, 6))
    s = run_parallel(config(out, episodes=8, workers=2), wrap_sim=faults)
    assert sorted(s.lost_seeds) == [1, 4] and s.attempted == s.kept == 6
    assert any(e.startswith("seed 1: the episode raised RuntimeError: injected fault") for e in s.errors)
    assert any(e.startswith("seed 4: worker") and "killed by SIGKILL" in e for e in s.errors)
    # Seeds go out in order, so whichever worker gets seed 4 has finished one of 0, 2, 3 before: its death was
    # about that seed, not its start-up, and with seeds still to do it was replaced.
    assert s.restarts == 1
    assert sorted(by_seed(out)) == [0, 2, 3, 5, 6, 7]
    report = validate_path(out)
    assert report.ok and report.valid == 6
    assert len(report.ignored_partials) <= 1  # at most the killed worker's reservation, which readers ignore



@pytest.mark.sim
@pytest.mark.proc
def test_more_workers_than_cores_share_cpu_slots_and_a_killed_holder_gives_its_back(tmp_path, monkeypatch):
    import rmdata.collect.pool as workers

    monkeypatch.setattr(workers, "available_cores", lambda: 1)  # the parent decides: one slot for two workers
    out = tmp_path / "ds"
    # Seed 2 kills its worker inside the episode, holding the only slot. A leaked slot would make every later
    # acquire wait SLOT_WAIT_S (10 s) before going on without one.
    s = run_parallel(config(out, episodes=6, workers=2), wrap_sim=Faults(kill_on=(2,), slow_on=(3, 4)))
    assert s.cpu_slots == 1 and s.lost_seeds == [2] and s.attempted == s.kept == 5, s.errors
    waits = [rd.timings["cpu_wait"] for ep in by_seed(out).values() for rd in ep.rounds]
    assert waits and max(waits) < 5.0, waits
    assert validate_path(out).valid == 5
    assert run_parallel(config(tmp_path / "few", episodes=2, workers=1)).cpu_slots == 0  # no more workers than cores

@pytest.mark.sim
@pytest.mark.proc
def test_ctrl_c_stops_the_workers_and_leaves_only_whole_episodes(tmp_path, oracle_stub):
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "rmdata", "collect", "--task", TASK, "--episodes", "20", "--workers", "2",
           "--out", str(out), "--image-size", "64", "--teacher", "openai", "--teacher-url", oracle_stub.url,
           "--teacher-model", "stub-model", "--no-progress"]
    # Its own session: Ctrl-C in a terminal signals the whole foreground process group, parent and workers alike.
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list(out.glob("*.mcap")):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.1)
        assert len(live_workers(proc.pid)) == 2  # the helper below sees them while they run
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130 and "interrupted" in err, err
    assert live_workers(proc.pid) == []  # no worker outlived the parent
    report = validate_path(out)
    assert report.ok and 1 <= report.valid < 20
    assert not partial_files(out)  # the episodes in flight unwound and removed their reservations
