"""The bundled support database (datasets/support_db): it validates, covers every task's parts, keeps its held-out
split, and retrieval finds parts in it by description, by synonym, and refuses a miss with suggestions."""

from __future__ import annotations

import json

import pytest

from rmdata.errors import PartNotFound
from rmdata.segment.database import load_database, validate_database
from rmdata.segment.defaults import DEFAULT_DATABASE
from rmdata.segment.retrieval import find_part
from rmdata.sim.tasks import TASKS


@pytest.fixture(scope="module")
def db():
    return load_database(DEFAULT_DATABASE)


def test_it_validates_and_holds_every_tasks_parts(db):
    assert validate_database(DEFAULT_DATABASE) == []
    assert set(db.descriptions) == {p for t in TASKS.values() for p in t.parts}
    assert all(len(e.pairs) >= 6 for e in db), {e.description: len(e.pairs) for e in db}
    sizes = {(p.width, p.height) for e in db for p in e.pairs}
    assert sizes == {(256, 256)}
    total = sum(f.stat().st_size for f in DEFAULT_DATABASE.rglob("*") if f.is_file())
    assert total < 40e6  # "tens of MB at most"


def test_its_held_out_split_never_reuses_a_support_seed(db):
    queries = json.loads((DEFAULT_DATABASE / "queries.json").read_text())
    supports = {(p.source, p.camera, p.seed) for e in db for p in e.pairs}
    scenes = {(q["task"], q["view"], q["seed"]) for q in queries["queries"]}
    assert scenes and not scenes & supports
    assert set(queries["held_out_parts"]) <= set(db.descriptions) and queries["held_out_parts"]


@pytest.mark.parametrize("query, expected", [
    ("drawer handle", "drawer handle"),  # the description itself
    ("the handle of the drawer", "drawer handle"),  # a synonym, with a stop word
    ("Drawer's handle", "drawer handle"),
    ("spoon handles", "spoon handle"),  # plural
    ("basketball", "basketball"),
])
def test_retrieval_hits_descriptions_and_synonyms(db, query, expected):
    assert find_part(db, query).description == expected


def test_a_miss_names_the_nearest_descriptions(db):
    with pytest.raises(PartNotFound) as err:
        find_part(db, "teapot handle")
    assert "handle" in " ".join(err.value.suggestions) and "teapot handle" in str(err.value)
