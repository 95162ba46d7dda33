"""``--executor ray``: the collector's workers as Ray actors on a local Ray instance (127.0.0.1, 2 CPUs, nothing
external), in the real MetaWorld simulator."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from rmdata.collect.collector import run_collect
from rmdata.collect.config import CollectConfig
from rmdata.collect.ray_pool import RayExecutor
from rmdata.errors import ConfigError
from rmdata.format import store

TASK = "mw_close_drawer"


@pytest.fixture(scope="module")
def ray_local():
    # ray is in the dev extra the tests run with: a missing ray is a broken set-up, never a reason to skip.
    try:
        import ray
    except ImportError as e:
        pytest.fail(f"--executor ray's tests need ray, part of rmdata[dev] (./scripts/setup.sh installs it): {e}")
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", configure_logging=False)
    yield ray
    ray.shutdown()


def _cfg(out: Path, **kw) -> CollectConfig:
    base = dict(task=TASK, episodes=4, out=out, seed=10, image_size=64, progress=False, keep_failed=True)
    return CollectConfig(**{**base, **kw})


def _by_seed(folder: Path) -> dict[int, tuple]:
    out = {}
    for p in store.episode_files(folder, include_failed=True):
        e = store.load_episode(p)
        assert e.meta.seed not in out, f"seed {e.meta.seed} twice"
        out[e.meta.seed] = (e.meta.success, len(e.rounds), tuple(m.text for m in e.folded),
                            tuple(None if r.action is None else tuple(r.action.position.round(6)) for r in e.rounds))
    return out


@pytest.mark.proc
@pytest.mark.sim
def test_ray_collects_the_same_episodes_as_the_local_executor(ray_local, tmp_path):
    local = run_collect(_cfg(tmp_path / "local"))
    summary = run_collect(_cfg(tmp_path / "ray", executor="ray", workers=2))
    assert summary.attempted == 4 and not summary.lost_seeds and summary.actors == 2
    report = store.validate_path(tmp_path / "ray")
    assert report.ok and report.valid == summary.kept, report.problems
    got, want = _by_seed(tmp_path / "ray"), _by_seed(tmp_path / "local")
    assert sorted(got) == [10, 11, 12, 13] and got == want  # disjoint seeds, the same episodes
    assert local.kept == summary.kept
    names = [p.name for p in store.episode_files(tmp_path / "ray", include_failed=True)]
    assert len(set(names)) == len(names) == 4


@pytest.mark.proc
@pytest.mark.sim
def test_transfer_writes_the_actors_episodes_here(ray_local, tmp_path):
    summary = run_collect(_cfg(tmp_path / "t", executor="ray", workers=2, episodes=2, transfer=True))
    assert summary.attempted == 2 and not summary.lost_seeds
    files = store.episode_files(tmp_path / "t", include_failed=True)
    assert sorted(store.load_episode(p).meta.seed for p in files) == [10, 11]
    assert [p.stem for p in files] == [store.load_episode(p).meta.episode_id for p in files]
    assert not [p for p in (tmp_path / "t").rglob("*") if p.name.startswith(".")]  # no temporary leftovers


@pytest.mark.proc
@pytest.mark.sim
def test_an_actor_killed_mid_episode_costs_only_its_seed(ray_local, tmp_path):
    """A slow teacher (a stub server answering after 1 s) keeps episodes in flight; one actor is killed while it
    holds a seed: that seed is retried on the other actor, the run finishes, no seed is collected twice."""
    from rmdata.testing.stub_server import launch

    stub = launch(None, tmp_path / "stub", oracle=True, latency=1.0, lifetime=600)
    try:
        cfg = _cfg(tmp_path / "k", executor="ray", workers=2, episodes=4, teacher="openai", teacher_url=stub.url,
                   teacher_model="stub")
        ex = RayExecutor(cfg)
        result: dict = {}
        t = threading.Thread(target=lambda: result.update(s=run_collect(cfg, executor=ex)))
        t.start()
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not any(a.seed is not None for a in ex.actors):
            time.sleep(0.1)
        time.sleep(1.5)  # inside its episode: the teacher has been asked
        victim = next(a for a in ex.actors if a.seed is not None)
        killed_seed = victim.seed
        ray_local.kill(victim.handle)
        t.join(timeout=600)
        assert not t.is_alive()
    finally:
        stub.stop()
    s = result["s"]
    assert s.deaths == 1 and s.retried_seeds == [killed_seed]
    seeds = _by_seed(tmp_path / "k")
    assert sorted(seeds) == [10, 11, 12, 13]  # the killed seed too, on the other actor
    assert s.attempted == 4 and not s.lost_seeds


def test_ray_options_are_checked(tmp_path):
    with pytest.raises(ConfigError, match="for --executor ray"):
        run_collect(_cfg(tmp_path / "x", transfer=True))
    with pytest.raises(ConfigError, match="known executors: local, ray"):
        run_collect(_cfg(tmp_path / "x", executor="slurm"))


@pytest.mark.proc
def test_the_cpu_slots_actor_counts_its_holders(ray_local):
    from rmdata.collect.ray_pool import _Slots

    slots = ray_local.remote(num_cpus=0)(_Slots).remote(1)
    get = ray_local.get
    assert get(slots.acquire.remote(1, 1.0)) and get(slots.acquire.remote(1, 1.0))  # a holder asking again: held
    assert not get(slots.acquire.remote(2, 0.2))  # the one slot is taken: gives up after the timeout
    assert get(slots.release.remote(1)) and not get(slots.release.remote(1))  # a dead holder's slot back, once
    assert get(slots.acquire.remote(2, 1.0))
    ray_local.kill(slots)
