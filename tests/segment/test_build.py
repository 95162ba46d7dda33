"""Building the support database from the simulators: the Simulator seam's ``part_masks`` hook in both adapters, a
tiny build over one ManiSkill and one MetaWorld task (both views) checked against the hook, and the bookkeeping
(skips, held-out parts, queries.json, refusals) on the fake simulator, registered as a task for the test."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rmdata.errors import ConfigError
from rmdata.segment.build import (
    QUERIES_NAME,
    TOO_SMALL,
    BuildConfig,
    build_database,
    synonyms,
    synonyms_of,
)
from rmdata.segment.database import load_database, validate_database
from rmdata.segment.text import match_key
from rmdata.sim.entry import TaskEntry
from rmdata.sim.tasks import TASKS, get_task
from rmdata.testing.fake_sim import FakeStackSim

MS, MW = "open_drawer", "mw_close_drawer"  # three parts each, a small handle among them
SEEDS = 2


def _views(task: str) -> tuple[str, ...]:
    return get_task(task).views


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("support_db")
    # PNG: the test below compares the stored pixels with a fresh render, exactly
    summary = build_database(BuildConfig(out=out, tasks=(MS, MW), seeds=SEEDS, image_format="png", progress=False))
    return out, summary


@pytest.fixture(scope="module")
def sims(built):
    # Made after the build (which closes its own): ManiSkill's CPU simulation holds one env per process.
    made = {(t, v): get_task(t).make(view=v) for t in (MS, MW) for v in _views(t)}
    yield made
    for sim in made.values():
        sim.close()


@pytest.mark.sim
def test_part_masks_give_every_part_of_a_frame(sims):
    for (task, _), sim in sims.items():
        obs = sim.reset(0)
        masks = sim.part_masks(obs)
        assert tuple(masks) == get_task(task).parts
        for name, mask in masks.items():
            assert mask.dtype == bool and mask.shape == obs.rgb.shape[:2], name
            assert mask.sum() > 0, f"{task}: {name} is not in view"
        stacked = np.stack(list(masks.values()))
        assert stacked.sum(axis=0).max() == 1  # no pixel belongs to two parts


@pytest.mark.sim
def test_a_tiny_build_is_a_clean_database_of_the_tasks_parts(built):
    out, summary = built
    assert validate_database(out) == []
    db = load_database(out)
    parts = set(get_task(MS).parts) | set(get_task(MW).parts)
    assert set(db.descriptions) == parts
    assert {e.description: len(e.pairs) for e in db} == summary.pairs
    # Every frame gives a pair of every part or says why not: a reset frame and a hover frame per seed and view.
    for name in parts:
        frames = sum(2 * SEEDS * len(_views(t)) for t in (MS, MW) if name in get_task(t).parts)
        assert summary.pairs.get(name, 0) + sum(summary.skipped.get(name, {}).values()) == frames, name
    assert summary.frames == 2 * SEEDS * (len(_views(MS)) + len(_views(MW)))
    handle = db.get("drawer handle")
    assert handle.synonyms == ("handle of the drawer", "drawer's handle")
    assert {(p.source, p.camera) for p in handle.pairs} == {(MS, "default"), (MW, "1"), (MW, "2")}


@pytest.mark.sim
def test_the_stored_masks_are_the_simulators_own(built, sims):
    out, _ = built
    db = load_database(out)
    for (task, view), sim in sims.items():
        for seed in range(SEEDS):
            obs = sim.reset(seed)  # the build's reset frame again: the same seed gives the same frame
            for name, truth in sim.part_masks(obs).items():
                stored = [p.load() for p in db.get(name).pairs if (p.source, p.camera, p.seed) == (task, view, seed)]
                same = [mask for rgb, mask in stored if np.array_equal(rgb, obs.rgb)]
                assert len(same) == 1, f"{task} view {view} seed {seed}: {name} has no pair of the reset frame"
                assert np.array_equal(same[0], truth)


@pytest.mark.sim
def test_queries_list_held_out_seeds_only(built):
    out, _ = built
    queries = json.loads((out / QUERIES_NAME).read_text())
    assert queries["kind"] == "rmdata.support_queries" and queries["held_out_parts"] == []
    support = {(p.source, p.camera, p.seed) for e in load_database(out) for p in e.pairs}
    asked = {(q["task"], q["view"], q["seed"]) for q in queries["queries"]}
    assert asked and not asked & support
    assert {(t, v) for t, v, _ in asked} == {(t, v) for t in (MS, MW) for v in _views(t)}


# -- the bookkeeping, on the fake simulator --------------------------------------------------------------------


@pytest.fixture
def fake_task(monkeypatch):
    entry = TaskEntry("fake_stack", "fake", "stack the red cube on top of the green cube",
                      ("red cube", "green cube"), lambda **options: FakeStackSim(), views=("a", "b"))
    monkeypatch.setitem(TASKS, "fake_stack", entry)
    return entry


def _fake_config(out: Path, **kw) -> BuildConfig:
    options = {"tasks": ("fake_stack",), "seeds": 3, "query_seeds": 2, "min_pixels": 16, **kw}
    return BuildConfig(out=out, progress=False, **options)


def test_held_out_parts_keep_their_supports_and_are_listed_in_the_queries(fake_task, tmp_path):
    summary = build_database(_fake_config(tmp_path, held_out_parts=("green cube",)))
    db = load_database(tmp_path)
    assert set(db.descriptions) == {"red cube", "green cube"}  # a few-shot test hands a held-out part's supports
    assert summary.pairs == {"red cube": 3 * 2 * 2, "green cube": 12}  # seeds x views x (reset, hover)
    assert summary.skipped == {}
    queries = json.loads((tmp_path / QUERIES_NAME).read_text())
    assert queries["held_out_parts"] == ["green cube"]
    assert [(q["view"], q["seed"]) for q in queries["queries"]] == [("a", 10000), ("a", 10001), ("b", 10000),
                                                                      ("b", 10001)]
    assert all(q["parts"] == ["red cube", "green cube"] for q in queries["queries"])


def test_support_images_are_jpeg_by_default_and_masks_png(fake_task, tmp_path):
    build_database(_fake_config(tmp_path, seeds=1, hover=False))
    pairs = [p for e in load_database(tmp_path, check_pixels=True) for p in e.pairs]
    assert pairs and {(p.image.suffix, p.mask.suffix) for p in pairs} == {(".jpg", ".png")}
    rgb, mask = pairs[0].load()
    assert rgb.shape == (*mask.shape, 3) and set(np.unique(mask)) <= {False, True}
    with pytest.raises(ConfigError, match="image_format"):
        build_database(_fake_config(tmp_path / "bad", image_format="webp"))


def test_a_part_under_min_pixels_is_skipped_and_views_and_hover_choose_the_frames(fake_task, tmp_path):
    # The fake paints each cube as a 4x4 square: 16 pixels.
    summary = build_database(_fake_config(tmp_path / "small", min_pixels=17))
    assert summary.pairs == {} and summary.skipped == {"red cube": {TOO_SMALL: 12}, "green cube": {TOO_SMALL: 12}}
    summary = build_database(_fake_config(tmp_path / "one", min_pixels=16, views=("b",), hover=False))
    assert summary.pairs == {"red cube": 3, "green cube": 3} and summary.frames == 3
    assert {p.camera for e in load_database(tmp_path / "one") for p in e.pairs} == {"b"}


def test_a_rebuild_is_refused_unless_appending_and_appending_keeps_the_split(fake_task, tmp_path):
    build_database(_fake_config(tmp_path, seeds=1, hover=False))
    with pytest.raises(ConfigError, match="holds a support database already"):
        build_database(_fake_config(tmp_path, seeds=1))
    with pytest.raises(ConfigError, match="query seeds are support seeds"):
        build_database(_fake_config(tmp_path, seeds=1, first_seed=5, append=True, query_first_seed=0))
    summary = build_database(_fake_config(tmp_path, seeds=1, first_seed=5, append=True, hover=False))
    assert summary.pairs == {"red cube": 2, "green cube": 2}
    assert len(load_database(tmp_path).get("red cube").pairs) == 4


@pytest.mark.parametrize("change, message", [
    (dict(tasks=("no_such_task",)), "unknown task 'no_such_task'"),
    (dict(views=("c",)), "none of the views c"),
    (dict(held_out_parts=("blue cube",)), "parts of none of the chosen tasks"),
    (dict(query_first_seed=2), "overlap the support seeds"),
    (dict(seeds=0), "seeds must be at least 1"),
    (dict(image_size=8), "image_size must be between"),
])
def test_a_bad_config_is_refused_before_any_simulator_starts(fake_task, tmp_path, change, message):
    with pytest.raises(ConfigError, match=message):
        build_database(_fake_config(tmp_path / "db", **change))
    assert not (tmp_path / "db").exists()


def test_synonyms_follow_the_object_part_rule_and_never_name_another_part():
    assert synonyms("drawer handle") == ("handle of the drawer", "drawer's handle")
    assert synonyms("can body") == ("body of the can", "can's body", "can")
    assert synonyms("green cube") == () and synonyms("carrot") == ()
    assert synonyms("drawer body", frozenset({("drawer",)})) == ("body of the drawer", "drawer's body")
    for entry in TASKS.values():  # the build's synonyms read like no other part of the registry
        for name in entry.parts:
            others = {match_key(n) for e in TASKS.values() for n in e.parts if n != name}
            assert not {match_key(s) for s in synonyms_of(name)} & others
