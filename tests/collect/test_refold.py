"""``refold_dataset`` and ``rmdata refold``: a dataset folded again into new files, the source left byte for byte
as it was; refusals (the output is the source, inside it, or holds its episodes); typed hints rewritten on the way
by a rewriting server (the stub, on a real socket on 127.0.0.1)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import pytest

import rmdata
from rmdata.cli.main import main
from rmdata.collect.collector import run_collect
from rmdata.collect.config import CollectConfig
from rmdata.collect.refold import refold_dataset
from rmdata.collect.rewrite import ServerRewriter
from rmdata.collect.teachers.oracle import ScriptedTeacher
from rmdata.errors import EXIT_OK, EXIT_USAGE, ConfigError
from rmdata.format import store
from rmdata.testing.episodes import as_plain
from rmdata.testing.fake_sim import FakeStackSim
from rmdata.testing.stub_server import StubServer

pytestmark = pytest.mark.timeout(60)

TYPED = "you are too low, go up 2 cm"
SELF_TALK = "I am too low, so I will go up 2 cm."


@pytest.fixture(autouse=True)
def _no_ambient_keys_or_proxies(monkeypatch):
    for name in ("RMDATA_API_KEY", "OPENAI_API_KEY", "HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy",
                 "https_proxy", "all_proxy"):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """Two episodes with a typed hint each (folded as typed), and one kept apart under failed/."""
    root = tmp_path_factory.mktemp("refold")
    hints = root / "hints.json"
    hints.write_text(json.dumps([None, TYPED]))
    src = root / "src"
    run_collect(CollectConfig(episodes=2, seed=3, out=src, annotator="replay", hints=hints, progress=False),
                sim=FakeStackSim(), teacher=ScriptedTeacher())
    run_collect(CollectConfig(episodes=1, seed=9, out=src, annotator="replay", hints=hints, progress=False,
                              keep_failed=True, max_rounds=2), sim=FakeStackSim(), teacher=ScriptedTeacher())
    assert len(store.episode_files(src)) == 2 and len(store.episode_files(src / "failed")) == 1
    return src


def fingerprint(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` (hidden ones too) and the hash of its bytes."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_refolding_writes_new_files_and_leaves_the_source_unchanged(source: Path, tmp_path: Path):
    before = fingerprint(source)
    dst = tmp_path / "dst"
    report = refold_dataset(source, dst)
    assert fingerprint(source) == before
    assert report.episodes == 3 and report.rewritten == report.failed == 0
    assert sorted(fingerprint(dst)) == sorted(before)  # the same ids, failed/ kept apart, no partial left
    for old, new in zip(rmdata.iter_episodes(source, include_failed=True),
                        rmdata.iter_episodes(dst, include_failed=True), strict=True):
        assert new.meta == old.meta and new.dialogue == old.dialogue and as_plain(new.rounds) == as_plain(old.rounds)
        assert new.folded == old.folded  # today's rule on a dialogue folded by today's rule: the same


def test_refolding_recomputes_the_folded_dialogue_from_the_collected_one(source: Path, tmp_path: Path):
    # A source written with a stale folded dialogue (as an older folding rule would have left it) is folded anew.
    stale_dir = tmp_path / "stale"
    ep = next(rmdata.iter_episodes(source))
    store.write_episode(stale_dir, replace(ep, folded=ep.dialogue))
    refold_dataset(stale_dir, tmp_path / "dst")
    (new,) = rmdata.iter_episodes(tmp_path / "dst")
    assert new.folded == ep.folded != ep.dialogue


def test_the_output_may_not_be_the_source_or_inside_it(source: Path):
    before = fingerprint(source)
    with pytest.raises(ConfigError, match="is the source folder"):
        refold_dataset(source, source)
    with pytest.raises(ConfigError, match="is the source folder"):
        refold_dataset(source, source / "." / "")
    with pytest.raises(ConfigError, match="inside the source folder"):
        refold_dataset(source, source / "refolded")
    with pytest.raises(ConfigError, match="not a dataset folder"):
        refold_dataset(source / "nowhere", source.parent / "out")
    assert fingerprint(source) == before


def test_an_episode_already_in_the_output_is_never_replaced(source: Path, tmp_path: Path):
    dst = tmp_path / "dst"
    refold_dataset(source, dst)
    after_first = fingerprint(dst)
    with pytest.raises(store.EpisodeExistsError, match="already exist.*never replaces an episode"):
        refold_dataset(source, dst)
    assert fingerprint(dst) == after_first


def test_with_a_rewriter_the_new_episodes_carry_the_self_talk(source: Path, tmp_path: Path):
    before = fingerprint(source)
    with StubServer([{"text": SELF_TALK}], cycle=True) as s, \
            ServerRewriter(s.url, "rewrite-model", timeout_s=5.0) as rw:
        report = refold_dataset(source, tmp_path / "dst", rewriter=rw)
        asked = [r["body"]["messages"][1]["content"] for r in s.requests]
    assert fingerprint(source) == before
    olds = list(rmdata.iter_episodes(source, include_failed=True))
    news = list(rmdata.iter_episodes(tmp_path / "dst", include_failed=True))
    typed = sum(1 for ep in olds for r in ep.rounds if r.hint)
    assert typed >= 2 and asked == [TYPED] * typed
    assert (report.episodes, report.rewritten, report.failed) == (3, typed, 0)
    for old, new in zip(olds, news, strict=True):
        for r_old, r_new in zip(old.rounds, new.rounds, strict=True):
            assert r_new.hint == r_old.hint and r_new.hint_self_talk == (SELF_TALK if r_old.hint else None)
        hinted = [m for m in new.dialogue if m.hint]
        assert all(m.hint == TYPED and m.fold == SELF_TALK for m in hinted)
        opening = [m.text.startswith(f"<think>\n{SELF_TALK}\n") for m in new.folded if m.role == "assistant"]
        assert sum(opening) == len(hinted) and all(TYPED not in m.text for m in new.folded)
        if hinted:
            assert new.meta.annotator["refold"] == {"url": s.url, "model": "rewrite-model", "asked": len(hinted),
                                                    "failed": 0}


def test_a_failing_rewriter_keeps_the_typed_form_and_counts(source: Path, tmp_path: Path):
    with StubServer([{"text": "You should go up 2 cm."}], cycle=True) as s, \
            ServerRewriter(s.url, "m", timeout_s=5.0) as rw:
        report = refold_dataset(source, tmp_path / "dst", rewriter=rw)
    assert report.rewritten == 0 and report.failed >= 2 and report.episodes == 3
    for old, new in zip(rmdata.iter_episodes(source, include_failed=True),
                        rmdata.iter_episodes(tmp_path / "dst", include_failed=True), strict=True):
        assert new.folded == old.folded and new.dialogue == old.dialogue
        assert as_plain(new.rounds) == as_plain(old.rounds)


# ---------------------------------------------------------------------- the command
def test_the_command_refolds_and_reports_in_one_line(source: Path, tmp_path: Path, capsys):
    dst = tmp_path / "dst"
    assert main(["refold", str(source), "--out", str(dst), "--no-progress"]) == EXIT_OK
    assert "refolded 3 episode(s)" in capsys.readouterr().out
    assert len(store.episode_files(dst, include_failed=True)) == 3
    with StubServer([{"text": SELF_TALK}], cycle=True) as s:
        assert main(["refold", str(source), "--out", str(tmp_path / "talk"), "--rewrite-url", s.url,
                     "--rewrite-model", "m"]) == EXIT_OK
    assert "hint(s) rewritten, 0 rewrite(s) failed" in capsys.readouterr().out


@pytest.mark.parametrize(("argv", "needle", "code"), [
    (["--out", "{src}"], "is the source folder", EXIT_USAGE),
    (["--out", "{tmp}/x", "--rewrite-url", "http://127.0.0.1:9/v1"], "needs both --rewrite-url", EXIT_USAGE),
    (["--out", "{tmp}/x", "--rewrite-url", "ftp://h", "--rewrite-model", "m"], "http(s) URL", EXIT_USAGE),
])
def test_the_command_errs_in_one_line(source: Path, tmp_path: Path, capsys, argv, needle, code):
    argv = [a.format(src=source, tmp=tmp_path) for a in argv]
    assert main(["refold", str(source), *argv]) == code
    err = capsys.readouterr().err.strip()
    assert err.startswith("rmdata refold: error: ") and needle in err and "\n" not in err


def test_the_command_says_when_the_output_holds_the_episodes(source: Path, tmp_path: Path, capsys):
    refold_dataset(source, tmp_path / "dst")
    assert main(["refold", str(source), "--out", str(tmp_path / "dst"), "--no-progress"]) != EXIT_OK
    err = capsys.readouterr().err.strip()
    assert "already exist" in err and "\n" not in err
