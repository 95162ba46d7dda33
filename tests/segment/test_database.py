"""The support database: its on-disk format, loading and validation (every problem at once), retrieval by
description (the paper's naive strategy and the token one), and crash-safe adding of pairs. Databases are built in
tmp_path from 32x32 synthetic images with a rectangle mask."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from rmdata.errors import ConfigError, DatabaseError, PartNotFound
from rmdata.segment import database as database_module
from rmdata.segment.database import (
    add_pair,
    add_pair_arrays,
    load_database,
    validate_database,
)
from rmdata.segment.retrieval import find_part, naive_match, rank_parts
from rmdata.segment.text import slugify, tokens


def _pair(h: int = 32, w: int = 32, box: tuple[int, int, int, int] = (8, 20, 4, 28), seed: int = 0):
    rgb = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    mask = np.zeros((h, w), bool)
    y0, y1, x0, x1 = box
    mask[y0:y1, x0:x1] = True
    return rgb, mask


def _add(root: Path, description: str, **kw):
    rgb, mask = _pair(seed=len(description))
    return add_pair_arrays(root, description, rgb, mask, **kw)


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


def _write_png(path: Path, array: np.ndarray) -> None:
    assert cv2.imwrite(str(path), array)


# -- the format and add_pair --------------------------------------------------------------------------------------


def test_a_new_part_is_written_in_the_documented_format(tmp_path):
    rgb, mask = _pair()
    pair = add_pair_arrays(tmp_path, "Drawer handle", rgb, mask, synonyms=["drawer pull"], source="open_drawer",
                           camera="base_camera", seed=7)
    assert _files(tmp_path) == {"database.json", "drawer_handle/manifest.json", "drawer_handle/0000.png",
                                "drawer_handle/0000_mask.png"}
    index = json.loads((tmp_path / "database.json").read_text())
    assert index == {"schema_version": 1, "kind": "rmdata.support_database",
                     "parts": [{"description": "Drawer handle", "folder": "drawer_handle"}]}
    manifest = json.loads((tmp_path / "drawer_handle" / "manifest.json").read_text())
    assert manifest == {"schema_version": 1, "description": "Drawer handle", "synonyms": ["drawer pull"],
                        "pairs": [{"image": "0000.png", "mask": "0000_mask.png", "source": "open_drawer",
                                   "camera": "base_camera", "seed": 7, "width": 32, "height": 32}]}
    stored = cv2.imread(str(pair.mask), cv2.IMREAD_UNCHANGED)
    assert stored.ndim == 2 and stored.dtype == np.uint8 and set(np.unique(stored)) == {0, 255}

    db = load_database(tmp_path)
    entry = db.get("Drawer handle")
    assert entry.synonyms == ("drawer pull",) and entry.pairs == (pair,)
    got_rgb, got_mask = entry.pairs[0].load()
    np.testing.assert_array_equal(got_rgb, rgb)  # RGB order kept through cv2's BGR files
    np.testing.assert_array_equal(got_mask, mask)
    assert validate_database(tmp_path) == []


def test_a_second_pair_takes_the_next_number_and_new_synonyms_are_merged(tmp_path):
    _add(tmp_path, "drawer handle", synonyms=["drawer pull"])
    second = _add(tmp_path, "drawer handle", synonyms=["drawer pull", "drawer grip"], seed=3)
    assert (second.image.name, second.mask.name, second.seed) == ("0001.png", "0001_mask.png", 3)
    entry = load_database(tmp_path).get("drawer handle")
    assert [p.image.name for p in entry.pairs] == ["0000.png", "0001.png"]
    assert entry.synonyms == ("drawer pull", "drawer grip")
    assert len(json.loads((tmp_path / "database.json").read_text())["parts"]) == 1


def test_add_pair_from_files_thresholds_a_grey_mask_at_127(tmp_path):
    rgb, _ = _pair()
    grey = np.zeros((32, 32), np.uint8)
    grey[4:10, 4:10] = 255
    grey[10:12, 4:10] = 200  # anti-aliased edge: part
    grey[12:14, 4:10] = 127  # at the threshold: not part
    _write_png(tmp_path / "in.png", rgb[..., ::-1])
    _write_png(tmp_path / "in_mask.png", np.dstack([grey] * 3))  # a grey mask saved as RGB is still grey
    pair = add_pair(tmp_path / "db", "mug handle", tmp_path / "in.png", tmp_path / "in_mask.png")
    got_rgb, got_mask = pair.load()
    np.testing.assert_array_equal(got_rgb, rgb)
    np.testing.assert_array_equal(got_mask, grey > 127)
    assert got_mask[10:12, 4:10].all() and not got_mask[12:14, 4:10].any()


def _colour_mask_file(tmp_path: Path) -> tuple[Path, Path]:
    rgb, mask = _pair()
    colour = np.zeros((32, 32, 3), np.uint8)
    colour[mask] = (0, 0, 255)  # a red part on black, as a segmentation viewer exports it
    _write_png(tmp_path / "in.png", rgb)
    _write_png(tmp_path / "in_mask.png", colour)
    return tmp_path / "in.png", tmp_path / "in_mask.png"


@pytest.mark.parametrize("case, expected", [
    ("sizes", "mask is 16x16, the image is 32x32"),
    ("empty", "mask is empty"),
    ("dark grey", "thresholded at 127"),  # every pixel at or below 127: empty once thresholded
    ("float", "pass bool, or uint8 grey"),
    ("colour file", "a colour mask"),
])
def test_add_refuses_a_bad_pair_and_leaves_the_database_as_it_was(tmp_path, case, expected):
    root = tmp_path / "db"
    _add(root, "drawer handle")
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    rgb, mask = _pair()
    with pytest.raises(DatabaseError) as e:
        if case == "sizes":
            add_pair_arrays(root, "drawer handle", rgb, _pair(16, 16, (2, 8, 2, 8))[1])
        elif case == "empty":
            add_pair_arrays(root, "drawer handle", rgb, np.zeros((32, 32), bool))
        elif case == "dark grey":
            add_pair_arrays(root, "drawer handle", rgb, mask.astype(np.uint8) * 127)
        elif case == "float":
            add_pair_arrays(root, "drawer handle", rgb, mask.astype(np.float32))
        else:
            add_pair(root, "drawer handle", *_colour_mask_file(tmp_path))
    assert expected in str(e.value) and "\n" not in str(e.value)
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == before
    assert validate_database(root) == []


def test_add_reports_every_problem_of_a_pair_at_once(tmp_path):
    rgb, _ = _pair()
    with pytest.raises(DatabaseError) as e:
        add_pair_arrays(tmp_path, "the", rgb.astype(np.float32), np.zeros((16, 16), bool), source="", seed=True)
    text = " | ".join(e.value.problems)
    for expected in ("no words to match", "source ''", "seed True", "uint8", "mask is empty", "mask is 16x16"):
        assert expected in text, text
    assert not (tmp_path / "database.json").exists()
    with pytest.raises(DatabaseError, match="not one string"):
        add_pair_arrays(tmp_path, "mug", *_pair(), synonyms="cup")


def test_add_refuses_a_name_another_part_answers_to(tmp_path):
    _add(tmp_path, "drawer handle", synonyms=["drawer pull"])
    with pytest.raises(DatabaseError, match="add the pair to 'drawer handle' instead"):
        _add(tmp_path, "the drawer handles")  # reads the same once normalised
    with pytest.raises(DatabaseError, match="'drawer pulls' reads the same as 'drawer pull'"):
        _add(tmp_path, "cabinet door", synonyms=["drawer pulls"])
    assert load_database(tmp_path).descriptions == ("drawer handle",)


def test_descriptions_sharing_a_slug_get_their_own_folders(tmp_path):
    _add(tmp_path, "handle")
    other = _add(tmp_path, "抽屉 handle")  # the slug drops the Chinese word: the same slug, another part
    assert other.image.parent.name.startswith("handle_") and other.image.parent.name != "handle"
    db = load_database(tmp_path)
    assert db.get("抽屉 handle").folder == other.image.parent.name and db.get("handle").folder == "handle"


def test_add_refuses_a_listed_part_whose_manifest_is_gone(tmp_path):
    _add(tmp_path, "drawer handle")
    (tmp_path / "drawer_handle" / "manifest.json").unlink()
    with pytest.raises(DatabaseError, match="drawer_handle/manifest.json: missing"):
        _add(tmp_path, "drawer handle")  # rewriting it would drop 0000 from the database for good
    assert not (tmp_path / "drawer_handle" / "0001.png").exists()


def test_temporary_and_unreferenced_files_are_ignored_and_numbered_past(tmp_path):
    _add(tmp_path, "drawer handle")
    part = tmp_path / "drawer_handle"
    for name in (".0001.png.partial", ".0001_mask.png.partial", ".manifest.json.partial", "0002.png", "notes.txt"):
        (part / name).write_bytes(b"half written")
    (tmp_path / ".database.json.partial").write_text("{")
    db = load_database(tmp_path)
    assert [p.image.name for p in db.get("drawer handle").pairs] == ["0000.png"]
    assert validate_database(tmp_path) == []
    assert _add(tmp_path, "drawer handle").image.name == "0003.png"  # past the unreferenced 0002.png


def test_a_crash_before_the_manifest_leaves_the_database_as_it_was(tmp_path, monkeypatch):
    _add(tmp_path, "drawer handle")

    def crash(*_):
        raise OSError("power cut")

    monkeypatch.setattr(database_module, "_write_manifest", crash)
    with pytest.raises(OSError):
        _add(tmp_path, "drawer handle")
    monkeypatch.undo()
    assert (tmp_path / "drawer_handle" / "0001.png").exists()  # renamed into place, but nothing names it
    assert len(load_database(tmp_path).get("drawer handle").pairs) == 1
    assert validate_database(tmp_path) == []
    assert _add(tmp_path, "drawer handle").image.name == "0002.png"


def test_a_new_part_whose_index_update_crashed_is_taken_over_by_the_next_add(tmp_path, monkeypatch):
    _add(tmp_path, "drawer handle")
    monkeypatch.setattr(database_module, "_write_index", lambda *_: (_ for _ in ()).throw(OSError("power cut")))
    with pytest.raises(OSError):
        _add(tmp_path, "door handle")
    monkeypatch.undo()
    assert load_database(tmp_path).descriptions == ("drawer handle",)  # not listed: not in the database
    _add(tmp_path, "door handle")
    entry = load_database(tmp_path).get("door handle")
    assert [p.image.name for p in entry.pairs] == ["0000.png", "0001.png"]


# -- load and validate ---------------------------------------------------------------------------------------------


def _corrupted_database(root: Path) -> None:
    """One part per problem kind, each broken after a valid add."""
    for description in ("drawer handle", "missing file", "small mask", "empty mask", "grey mask", "bad manifest",
                        "clashing synonym", "fine part"):
        _add(root, description)
    (root / "missing_file" / "0000_mask.png").unlink()
    _write_png(root / "small_mask" / "0000_mask.png", np.full((16, 16), 255, np.uint8))
    _write_png(root / "empty_mask" / "0000_mask.png", np.zeros((32, 32), np.uint8))
    grey = np.zeros((32, 32), np.uint8)
    grey[4:8, 4:8] = 128
    _write_png(root / "grey_mask" / "0000_mask.png", grey)
    (root / "bad_manifest" / "manifest.json").write_text('{"schema_version": 1, "description": ')
    manifest = root / "clashing_synonym" / "manifest.json"
    manifest.write_text(json.dumps({**json.loads(manifest.read_text()), "synonyms": ["Drawer Handles"]}))
    index = json.loads((root / "database.json").read_text())
    index["parts"].append({"description": "fine part", "folder": "elsewhere"})
    (root / "database.json").write_text(json.dumps(index))


EXPECTED = {
    "missing": "missing_file/manifest.json: pairs[0]: missing file 0000_mask.png",
    "size": "small_mask/0000_mask.png: mask is 16x16, its image is 32x32",
    "empty": "empty_mask/0000_mask.png: mask is empty",
    "binary": "grey_mask/0000_mask.png: mask is not binary: 16 pixels are neither 0 nor 255 (128)",
    "json": "bad_manifest/manifest.json: not valid JSON",
    "duplicate synonym": "clashing_synonym/manifest.json: 'Drawer Handles' (of 'clashing synonym') reads the same as "
                         "'drawer handle' (of 'drawer handle')",
    "duplicate description": "database.json: parts[8]: description 'fine part' is listed twice",
}


def test_validate_reports_every_problem_at_once(tmp_path):
    _corrupted_database(tmp_path)
    problems = validate_database(tmp_path)
    for kind, expected in EXPECTED.items():
        assert sum(p.startswith(expected) for p in problems) == 1, (kind, problems)
    assert len(problems) == len(EXPECTED), problems


def test_load_reads_manifests_only_unless_asked_and_raises_with_every_problem(tmp_path):
    _corrupted_database(tmp_path)
    with pytest.raises(DatabaseError) as e:
        load_database(tmp_path)
    pixel_kinds = {"size", "empty", "binary"}  # need the pixels decoded: left to validate and check_pixels
    for kind in EXPECTED.keys() - pixel_kinds:
        assert sum(p.startswith(EXPECTED[kind]) for p in e.value.problems) == 1, (kind, e.value.problems)
    assert len(e.value.problems) == len(EXPECTED) - len(pixel_kinds)
    assert "\n" not in str(e.value) and "(+1 more)" in str(e.value)
    with pytest.raises(DatabaseError) as e:
        load_database(tmp_path, check_pixels=True)
    assert len(e.value.problems) == len(EXPECTED)


def test_a_pair_whose_mask_went_bad_refuses_to_load(tmp_path):
    pair = _add(tmp_path, "drawer handle")
    db = load_database(tmp_path)  # manifests only: the mask is not read yet
    _write_png(pair.mask, np.full((32, 32), 128, np.uint8))
    with pytest.raises(DatabaseError, match="mask is not binary"):
        db.get("drawer handle").pairs[0].load()


def test_a_pair_whose_file_is_gone_says_so(tmp_path):
    pair = _add(tmp_path, "drawer handle")
    db = load_database(tmp_path)
    pair.image.unlink()
    with pytest.raises(DatabaseError, match="0000.png: missing"):
        db.get("drawer handle").pairs[0].load()


@pytest.mark.parametrize("breakage, expected", [
    (lambda root: (root / "database.json").unlink(), "database.json: missing"),
    (lambda root: (root / "database.json").write_text("[]"), "holds a JSON list, not an object"),
    (lambda root: (root / "database.json").write_text('{"schema_version": 9}'), "schema_version is 9"),
    (lambda root: (root / "drawer_handle" / "manifest.json").write_text(
        '{"schema_version": 1, "description": "drawer handle", "pairs": [{"image": "../../etc/passwd"}]}'),
     "'image' must be a file name in the part's folder"),
    (lambda root: (root / "drawer_handle" / "manifest.json").write_text(
        '{"schema_version": 1, "description": "drawer handle", "pairs": []}'), "the part has no support pairs"),
])
def test_structural_problems_are_named(tmp_path, breakage, expected):
    _add(tmp_path, "drawer handle")
    breakage(tmp_path)
    assert any(expected in p for p in validate_database(tmp_path)), validate_database(tmp_path)
    with pytest.raises(DatabaseError, match="support database"):
        load_database(tmp_path)


# -- retrieval ---------------------------------------------------------------------------------------------------


@pytest.fixture
def db(tmp_path):
    for description, synonyms in (("drawer handle", ["drawer pull"]), ("door handle", []),
                                  ("the door of a cabinet", []), ("mug", ["cup"])):
        _add(tmp_path, description, synonyms=synonyms)
    return load_database(tmp_path)


@pytest.mark.parametrize("query, expected", [
    ("drawer handle", "drawer handle"),  # exact
    ("Drawer-Handle!", "drawer handle"),  # case and punctuation
    ("drawer handles", "drawer handle"),  # plural
    ("handle of the drawer", "drawer handle"),  # word order and stop words
    ("drawer pull", "drawer handle"),  # synonym
    ("the red drawer handle", "drawer handle"),  # the key's words all in the query
    ("cups", "mug"),
    ("handle", "door handle"),  # two parts cover it equally: the alphabetically first, every time
])
def test_find_part_by_tokens(db, query, expected):
    assert find_part(db, query).description == expected


def test_ties_do_not_depend_on_the_order_parts_were_added(tmp_path):
    for order in (("drawer handle", "door handle"), ("door handle", "drawer handle")):
        root = tmp_path / "-".join(order)
        for description in order:
            _add(root, description)
        assert find_part(load_database(root), "handle").description == "door handle"


def test_the_naive_strategy_counts_stop_words_and_substrings(db):
    # "the", "of" and "door" hit "the door of a cabinet" 4 times, "door handle" only twice: the paper's strategy
    # answers the wrong part, the token strategy the right one.
    query = "the handle of the door"
    assert naive_match(db, query).description == "the door of a cabinet"
    assert find_part(db, query, strategy="naive").description == "the door of a cabinet"
    assert find_part(db, query).description == "door handle"
    # "a" is a substring of most descriptions: the naive strategy answers anything; the token one says no.
    assert naive_match(db, "a teapot").description in db.descriptions
    with pytest.raises(PartNotFound):
        find_part(db, "a teapot")
    # Synonyms are no keys to the paper's strategy.
    with pytest.raises(PartNotFound):
        naive_match(db, "pull")


def test_a_miss_names_the_nearest_descriptions(db):
    with pytest.raises(PartNotFound) as e:
        find_part(db, "drawr handel")  # typos share no token
    assert "'drawer handle'" in str(e.value) and "nearest" in str(e.value) and e.value.query == "drawr handel"
    assert e.value.suggestions[0] == "drawer handle"
    with pytest.raises(PartNotFound, match="nearest: 'drawer handle'"):
        find_part(db, "drawer knob")  # shares "drawer" only: too little
    with pytest.raises(PartNotFound, match="the database holds 4 parts"):
        find_part(db, "zebra")


def test_rank_parts_and_unknown_strategies(db):
    ranked = rank_parts(db, "handle of the drawer")
    assert [m.entry.description for m in ranked] == ["drawer handle", "door handle"]
    assert ranked[0].exact and not ranked[1].exact and ranked[1].overlap == pytest.approx(1 / 3)
    with pytest.raises(ConfigError, match="naive"):
        find_part(db, "mug", strategy="embedding")


def test_tokens_and_slugs():
    assert tokens("The handles of the top drawer!") == ("handle", "top", "drawer")
    assert tokens("Robot's boxes, glasses and cherries") == ("robot", "box", "glass", "cherry")
    assert slugify("Drawer-Handle (left)") == "drawer_handle_left"
    assert slugify("抽屉把手").startswith("part_") and slugify("抽屉把手") != slugify("门把手")
    assert len(slugify("very long " * 20)) <= 64
