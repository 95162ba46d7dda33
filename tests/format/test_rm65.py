"""The bundled datasets/rm65 set: 65 successful dialogues over the seven SIMPLER-style tasks that validate, pass
`rmdata audit` with no warning, and whose card's numbers are `rmdata info`'s."""

from __future__ import annotations

import json
from pathlib import Path

from rmdata.format.audit import AuditConfig, run_audit
from rmdata.format.card import card_stats
from rmdata.format.store import iter_episodes, summarize, validate_path

RM65 = Path(__file__).resolve().parents[2] / "datasets" / "rm65"
COUNTS = {"lift_can": 10, "move_near": 10, "stack_cube": 10, "put_carrot_on_plate": 10, "put_spoon_on_towel": 10,
          "open_drawer": 8, "close_drawer": 7}


def test_rm65_holds_the_papers_65_dialogues_and_validates():
    info = summarize(RM65)
    assert info["episodes"] == info["successes"] == 65 and info["failed"] == 0 and not info["unreadable"]
    assert {t: c["episodes"] for t, c in info["tasks"].items()} == COUNTS
    report = validate_path(RM65)
    assert report.ok, report.problems


def test_rm65_passes_the_audit_and_its_card_matches_info():
    report = run_audit(AuditConfig(path=RM65))
    assert report.verdict == "PASS", [(c.key, c.value) for c in report.checks if c.verdict == "WARN"]
    assert report.check("mistake_named").measured >= 0.9
    stats = card_stats(iter_episodes(RM65))
    info = summarize(RM65)
    assert (stats.episodes, stats.successes, stats.rounds) == (info["episodes"], info["successes"],
                                                              info["total_rounds"])
    card = (RM65 / "README.md").read_text(encoding="utf-8")
    # The card holds the audit's table, as it stands now, and every dialogue is user-guided (the paper's set).
    assert f"over the {report.episodes} episodes: **PASS**" in card
    assert all(f"| {c.key}: " in card for c in report.checks)
    assert all(any(r.hint for r in ep.rounds) for ep in iter_episodes(RM65))
    assert f"{stats.episodes} episodes ({stats.successes} successful, 100 %) with {stats.rounds} rounds" in card
    for task, t in stats.tasks.items():
        assert f"| {task} | {t['episodes']} | {t['successes']} |" in card
    assert json.loads(json.dumps(stats.tasks)) == stats.tasks
