"""The dataset card says what the data holds: its numbers are counted from the episodes (and agree with `rmdata
info`), and its loading snippet runs as written."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import pytest

from rmdata.format.card import card_stats, render_card
from rmdata.format.store import iter_episodes, summarize, write_episode
from rmdata.testing.episodes import make_test_episode


def _dataset(tmp_path):
    ds = tmp_path / "ds"
    for k, (task, rounds, ok) in enumerate([("pick_cube", 3, True), ("pick_cube", 4, True), ("open_drawer", 2, False)]):
        ep = make_test_episode(rounds, episode_id=f"ep_{k + 1:06d}", tag=f"t{k}", task=task)
        rs = list(ep.rounds)
        rs[0] = replace(rs[0], teacher_mistake="off_y") if k == 0 else rs[0]
        write_episode(ds if ok else ds / "failed", replace(ep, rounds=tuple(rs), meta=replace(ep.meta, success=ok)))
    return ds


def test_the_card_counts_what_info_counts(tmp_path):
    ds = _dataset(tmp_path)
    stats = card_stats(iter_episodes(ds))
    info = summarize(ds)
    assert stats.episodes == info["episodes"] == 2 and stats.successes == info["successes"] == 2
    assert stats.rounds == info["total_rounds"] == 7
    assert stats.tasks == {"pick_cube": {"episodes": 2, "successes": 2, "rounds": 7}}
    assert stats.mistakes == {"off_y": 1} and sum(stats.hints.values()) == 4  # rounds 0 and 2 of each, 0 of the other
    text = render_card(stats, "mcap", path=str(ds))
    head, body = text.split("---\n", 2)[1:]
    assert "license: apache-2.0" in head and "- robotics" in head and "size_categories" in head
    assert "| pick_cube | 2 | 2 | 3.5 |" in body and "2 episodes (2 successful, 100 %) with 7 rounds" in body
    assert "Teacher: scripted (temperature 0.0): 2" in body and "off_y: 1" in body
    assert "ACTION: np.array([x, y, z, lx, ly, lz, bx, by, bz, g])" in body


@pytest.mark.proc
def test_the_loading_snippet_runs_as_written(tmp_path):
    ds = _dataset(tmp_path)
    text = render_card(card_stats(iter_episodes(ds)), "mcap", path=str(ds))
    snippet = text.split("```python\n", 1)[1].split("```", 1)[0]
    p = subprocess.run([sys.executable, "-c", snippet], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["pick_cube", "True", "3", "pick_cube", "True", "4"]


@pytest.mark.proc
def test_rmdata_card_prints_the_card_and_its_numbers(tmp_path):
    ds = _dataset(tmp_path)
    p = subprocess.run([sys.executable, "-m", "rmdata", "card", str(ds), "--json"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    numbers = json.loads(p.stdout)
    assert numbers["episodes"] == 2 and numbers["rounds"] == 7 and numbers["mistakes"] == {"off_y": 1}
    p = subprocess.run([sys.executable, "-m", "rmdata", "card", str(tmp_path / "nope")], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr


def test_every_card_holds_the_audit_table(tmp_path):
    ds = _dataset(tmp_path)
    p = subprocess.run([sys.executable, "-m", "rmdata", "card", str(ds)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    section = p.stdout.split("## Audit", 1)[1].split("\n## ", 1)[0]
    from rmdata.format.audit import AuditConfig, run_audit

    report = run_audit(AuditConfig(path=ds))
    assert f"over the {report.episodes} episodes: **{report.verdict}**" in section
    for c in report.checks:  # every row, with what it measured and its verdict
        assert f"| {c.key}: " in section and f"| {c.verdict} |" in section
    rows = [line for line in section.splitlines() if line.startswith("| ") and not line.startswith("| check")]
    assert len(rows) == len(report.checks)
    # An export's card has it too.
    from rmdata.format.export import ExportSelection
    from rmdata.format.exporters import ExportRequest, write_card

    card = write_card(ExportRequest(selection=ExportSelection(source=ds), target="trl", out=tmp_path / "x"),
                      tmp_path / "x").read_text(encoding="utf-8")
    assert "## Audit" in card and "| hint_truth: " in card
