"""The segmenter's recipes on a tiny synthetic database: episodes, training, checkpoints and resume, the Segmenter,
and the evaluation's scores."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from rmdata.errors import ConfigError, PartNotFound
from rmdata.segment.checkpoint import load_checkpoint, load_optimizer_state, read_meta
from rmdata.segment.database import add_pair_arrays, load_database
from rmdata.segment.evaluate import EvalReport, QueryFrame, _box, evaluate
from rmdata.segment.segmenter import Segmenter, spread
from rmdata.segment.train import TrainConfig, database_id, load_pairs, sample_episodes, train

SIZE = 64
COLOURS = {"red square": (220, 40, 40), "blue square": (40, 60, 220), "green square": (40, 200, 60)}


def scene(seed: int, part: str) -> tuple[np.ndarray, np.ndarray]:
    """Grey noise with the part's coloured square somewhere, and its mask."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(90, 140, (SIZE, SIZE, 3), dtype=np.uint8)
    s = int(rng.integers(12, 22))
    y, x = (int(v) for v in rng.integers(0, SIZE - s, 2))
    mask = np.zeros((SIZE, SIZE), bool)
    mask[y:y + s, x:x + s] = True
    rgb[mask] = COLOURS[part]
    return rgb, mask


@pytest.fixture(scope="module")
def tiny_db(tmp_path_factory):
    root = tmp_path_factory.mktemp("db")
    for k, part in enumerate(COLOURS):
        for seed in range(6):
            rgb, mask = scene(100 * k + seed, part)
            add_pair_arrays(root, part, rgb, mask, source="synthetic", camera="c", seed=seed)
    (root / "queries.json").write_text(json.dumps({"held_out_parts": ["green square"], "queries": [],
                                                   "support_seeds": {"first": 0, "count": 6}}))
    return root


def _cfg(db, out, **kw) -> TrainConfig:
    options = {"shots": 2, "steps": 40, "batch": 2, "lr": 3e-3, "save_every": 20, "progress": False, "threads": 1}
    return TrainConfig(database=db, out=out, **{**options, **kw})


def test_episodes_leave_out_held_out_parts_and_never_take_a_support_from_the_query_frame(tiny_db):
    pairs = load_pairs(load_database(tiny_db), ("green square",))
    assert set(pairs.parts) == {"red square", "blue square"} and len(pairs.part) == 12
    q, s = sample_episodes(np.random.default_rng(0), pairs, 64, 3)
    for qi, si in zip(q, s, strict=True):
        assert all(pairs.part[j] == pairs.part[qi] and pairs.frame[j] != pairs.frame[qi] for j in si)
    with pytest.raises(ConfigError, match="no part has pairs from two frames"):
        load_pairs(load_database(tiny_db), tuple(COLOURS))


@pytest.mark.model
def test_training_lowers_the_loss_and_writes_a_checkpoint_that_loads(tiny_db, tmp_path):
    summary = train(_cfg(tiny_db, tmp_path / "ck"))
    assert summary.steps == 40 and summary.held_out == ("green square",)
    assert [h["step"] for h in summary.history] == [10, 20, 30, 40]
    first, last = summary.history[0]["loss"], summary.history[-1]["loss"]
    assert last < first, summary.history
    meta = read_meta(tmp_path / "ck")
    assert meta["training"]["steps"] == 40 and meta["training"]["held_out_parts"] == ["green square"]
    # what a benchmark needs to rebuild training scenes removed after the run, and to check they are the same
    assert meta["training"]["support_seeds"] == {"first": 0, "count": 6}
    assert meta["training"]["database_id"] == database_id(load_database(tiny_db))
    model, _ = load_checkpoint(tmp_path / "ck")
    assert not model.training
    x = torch.rand(1, 3, SIZE, SIZE)
    sup, masks = torch.rand(1, 2, 3, SIZE, SIZE), (torch.rand(1, 2, SIZE, SIZE) > 0.5).float()
    again, _ = load_checkpoint(tmp_path / "ck")
    with torch.inference_mode():
        assert torch.equal(model(x, sup, masks), again(x, sup, masks))


@pytest.mark.model
def test_a_checkpoint_folder_is_refused_unless_resumed_and_resuming_continues_the_steps(tiny_db, tmp_path):
    out = tmp_path / "ck"
    train(_cfg(tiny_db, out, steps=20))
    with pytest.raises(ConfigError, match="holds a checkpoint already"):
        train(_cfg(tiny_db, out, steps=30))
    summary = train(_cfg(tiny_db, out, steps=30, resume=True))
    assert summary.steps == 30 and read_meta(out)["training"]["steps"] == 30
    with pytest.raises(ConfigError, match="trained 30 steps already"):
        train(_cfg(tiny_db, out, steps=30, resume=True))


@pytest.mark.model
def test_the_optimizer_state_round_trips_without_pickle(tiny_db, tmp_path):
    out = tmp_path / "ck"
    train(_cfg(tiny_db, out, steps=20))
    assert not list(out.glob("*.pt")) and (out / "optimizer.safetensors").is_file()
    model, _ = load_checkpoint(out)
    state = load_optimizer_state(out, 20)
    assert state is not None and load_optimizer_state(out, 19) is None  # another step's state is not taken
    optim = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-3)
    optim.load_state_dict(state)
    saved = optim.state_dict()["state"]
    assert saved and all(torch.is_tensor(v["exp_avg"]) and v["exp_avg"].abs().sum() > 0 for v in saved.values())
    assert optim.param_groups[0]["weight_decay"] == pytest.approx(1e-4)


def test_a_folder_that_is_no_checkpoint_says_so(tmp_path):
    with pytest.raises(ConfigError, match="not a segmenter checkpoint"):
        read_meta(tmp_path)
    (tmp_path / "segm.json").write_text(json.dumps({"kind": "something else"}))
    with pytest.raises(ConfigError, match="not an rmdata segmenter checkpoint"):
        read_meta(tmp_path)


@pytest.mark.parametrize("change, message", [(dict(shots=0), "shots must be at least 1"),
                                             (dict(n_keep=5), "n_keep must lie between 1 and shots"),
                                             (dict(lr=0.0), "lr must be positive")])
def test_bad_training_settings_are_refused(tiny_db, tmp_path, change, message):
    with pytest.raises(ConfigError, match=message):
        train(_cfg(tiny_db, tmp_path / "ck", **change))


@pytest.mark.model
def test_the_segmenter_masks_at_the_query_size_and_caches_each_parts_supports(tiny_db, tmp_path):
    train(_cfg(tiny_db, tmp_path / "ck", steps=20))
    seg = Segmenter.load(tmp_path / "ck", tiny_db, pool=4, n_keep=2)
    rgb = np.ascontiguousarray(np.concatenate([scene(7, "red square")[0]] * 2, axis=1)[:48])  # 128 x 48, not square
    mask = seg.predict(rgb, "the red square")
    assert mask.shape == (48, 128) and mask.dtype == bool
    assert seg.supports("red square") is seg.supports("red squares")  # one entry, encoded once
    assert len(seg.supports("red square").masks[0]) == 4
    with pytest.raises(PartNotFound):
        seg.predict(rgb, "purple triangle")
    assert spread(tuple(range(10)), 4) == [0, 3, 6, 9] and spread(tuple(range(3)), 4) == [0, 1, 2]


class _Oracle:
    """A stand-in segmenter: the true mask, or nothing. Scoring must tell them apart."""

    def __init__(self, db, truth: dict, empty: bool = False):
        self.db, self.truth, self.empty = db, truth, empty

    def supports(self, part):
        return None

    def predict(self, rgb, part):
        mask = self.truth[(id(rgb), part)]
        return np.zeros_like(mask) if self.empty else mask.copy()


def _frames(db_root):
    K = np.array([[60.0, 0, 32], [0, 60.0, 32], [0, 0, 1]])
    E = np.hstack([np.eye(3), np.zeros((3, 1))])
    frames, truth = [], {}
    for seed in range(3):
        masks = {}
        for part in COLOURS:
            rgb, mask = scene(50 + seed, part)
            masks[part] = mask
        depth = np.full((SIZE, SIZE), 0.8)
        depth[masks["red square"]] = 0.6  # the red square stands out of a wall
        frame = QueryFrame("synthetic", "c", seed, rgb, depth, K, E, masks)
        frames.append(frame)
        truth.update({(id(frame.rgb), part): m for part, m in masks.items()})
    return frames, truth


def test_scores_are_one_for_the_true_masks_and_zero_for_none(tiny_db):
    db = load_database(tiny_db)
    frames, truth = _frames(tiny_db)
    best = evaluate(_Oracle(db, truth), frames, ("green square",), min_pixels=1)
    assert isinstance(best, EvalReport)
    assert best.miou(False) == pytest.approx(1.0) and best.miou(True) == pytest.approx(1.0)
    assert best.fb_iou(False) == pytest.approx(1.0)
    assert best.parts["green square"].held_out and not best.parts["red square"].held_out
    assert best.parts["red square"].queries == 3
    _, centre, _ = best.axis(False)
    assert centre == pytest.approx(0.0, abs=1e-9)
    worst = evaluate(_Oracle(db, truth, empty=True), frames, ("green square",), min_pixels=1)
    assert worst.miou(False) == 0.0 and 0.0 < worst.fb_iou(False) < 0.6
    assert "held-out parts" in worst.table()


def test_true_masks_are_scored_against_the_exact_boxes_where_a_frame_has_them(tiny_db):
    db = load_database(tiny_db)
    frames, truth = _frames(tiny_db)
    shift = np.array([0.0, 0.02, 0.0])
    for frame in frames:  # "exact" boxes 2 cm off the true masks' own: the reference's error is those 2 cm
        box = _box("red square", frame, frame.masks["red square"])
        frame.exact["red square"] = replace(box, center=box.center + shift)
    report = evaluate(_Oracle(db, truth), frames, ("green square",), min_pixels=1)
    _, centre, n = report.axis(False, truth=True)
    assert n == 3 and centre == pytest.approx(0.02, abs=1e-9)
    assert report.axis(False)[1] == pytest.approx(0.0, abs=1e-9)  # predicted against true masks: unchanged
    assert "exact boxes, seen parts (3 queries)" in report.table() and "2.00 cm" in report.table()
