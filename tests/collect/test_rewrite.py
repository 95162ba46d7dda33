"""``--fold-rewrite``: typed hints rewritten into the model's self-talk by an OpenAI-compatible server (the stub, on a
real socket on 127.0.0.1): what is sent, which replies are refused, a failing server, the config's problems, and
whole collections on the fake simulator that store both forms."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import rmdata
from rmdata.collect.collector import run_collect
from rmdata.collect.config import CollectConfig, CollectPlan
from rmdata.collect.rewrite import MAX_CHARS, REWRITE_PROMPT, ServerRewriter, clean_reply, rewrite_problem
from rmdata.collect.teachers.oracle import ScriptedTeacher
from rmdata.errors import ConfigError
from rmdata.testing.fake_sim import FakeStackSim
from rmdata.testing.stub_server import StubServer

pytestmark = pytest.mark.timeout(60)

TYPED = "you are too low, go up 2 cm"
GOOD = "I am too low, so I will go up 2 cm."
KEY = "sk-test-rewrite-5ecret"


@pytest.fixture(autouse=True)
def _no_ambient_keys_or_proxies(monkeypatch):
    # A proxy from the environment would route 127.0.0.1 requests away from the stub (httpx trusts the environment).
    for name in ("RMDATA_API_KEY", "OPENAI_API_KEY", "HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy",
                 "https_proxy", "all_proxy"):
        monkeypatch.delenv(name, raising=False)


def rewriter(server: StubServer, **options) -> ServerRewriter:
    # Tiny backoff and timeout: the tests check that failures end in None, not how long the retries wait.
    return ServerRewriter(server.url, "rewrite-model", **{"timeout_s": 5.0, "backoff": 0.01, **options})


# ---------------------------------------------------------------------- the request and a good reply
def test_a_good_rewrite_is_returned_and_the_request_carries_the_prompt_and_the_typed_hint(monkeypatch):
    monkeypatch.setenv("RMDATA_API_KEY", KEY)
    with StubServer([{"text": GOOD}]) as s, rewriter(s) as rw:
        assert rw.rewrite(TYPED) == GOOD
        assert rw.last_problem is None
        (req,) = s.requests
    body = req["body"]
    assert body["model"] == "rewrite-model" and body["stream"] is False and body["temperature"] == 0.0
    assert body["messages"] == [{"role": "system", "content": REWRITE_PROMPT}, {"role": "user", "content": TYPED}]
    assert req["headers"]["Authorization"] == f"Bearer {KEY}"  # the key travels in the header...
    assert rw.identity() == {"url": s.url, "model": "rewrite-model"}  # ...and nowhere else
    assert KEY not in json.dumps(rw.identity()) + repr(rw)


def test_a_reasoning_models_think_block_and_wrapping_quotes_are_dropped():
    with StubServer([{"text": f'<think>\nThe person says go up.\n</think>\n"{GOOD}"'}]) as s, rewriter(s) as rw:
        assert rw.rewrite(TYPED) == GOOD
    assert clean_reply("  I will\n go up 2 cm. ") == "I will go up 2 cm."


@pytest.mark.parametrize(("reply", "why"), [
    ("You are too low, so you will go up 2 cm.", "addresses someone"),
    ("I'm too low; your gripper must go up 2 cm.", "addresses someone"),
    ("Go up 2 cm: I am too low.", "addresses someone"),  # an order, the annotator's voice
    ("The hint says I am too low, so I will go up 2 cm.", "speaks of a hint"),
    ("As the user said, I am too low and will go up 2 cm.", "speaks of a hint"),
    ("The annotator is right: I am 2 cm too low.", "speaks of a hint"),
    ("I am too low, so I will go up a bit.", "drops the number(s) 2"),
    ("I am too low, so I will go up 2.5 cm.", "drops the number(s) 2"),
    ("I am too low at 0.15, so I will go up 2 cm.", "adds the number(s) 0.15"),
    ("", "empty"),
    ("<think>I should go up 2 cm.</think>", "empty"),
    ("<think>I am too low, so I will go up 2 cm.", "markup"),
    ("I am too low. </think><answer>I will go up 2 cm.", "markup"),
    ("The gripper is too low and goes up 2 cm.", "not in the first person"),
    ("I am too low, so I will go up 2 cm. " + "I will be careful. " * 30, f"more than {MAX_CHARS}"),
])
def test_a_reply_that_breaks_a_rule_is_refused(reply, why):
    assert why in (rewrite_problem(TYPED, clean_reply(reply)) or "")
    with StubServer([{"text": reply}]) as s, rewriter(s) as rw:
        assert rw.rewrite(TYPED) is None
        assert why in rw.last_problem
        assert len(s.requests) == 1  # a bad reply is not asked again: the typed form is kept


def test_numbers_are_compared_as_the_digits_they_are_written_with():
    hint = "you read the cube's z as 0.010, the table gives 0.025"
    assert rewrite_problem(hint, "I read the cube's z as 0.010, but the table gives 0.025.") is None
    assert "drops the number(s) 0.010" in rewrite_problem(hint, "I read z as 0.01, but the table gives 0.025.")


@pytest.mark.parametrize("script", [
    [{"status": 500}, {"status": 503}],  # retried once (attempts=2), then given up
    [{"drop": True}, {"drop": True}],  # the connection closed without an answer
    [{"status": 400, "message": "bad model"}],  # not retried
])
def test_a_failing_server_gives_none_not_an_exception(script):
    with StubServer(script) as s, rewriter(s, attempts=2) as rw:
        assert rw.rewrite(TYPED) is None
        assert "no answer" in rw.last_problem
        assert len(s.requests) == len(script)


def test_a_server_that_does_not_answer_in_time_gives_none():
    with StubServer([{"text": GOOD, "delay": 3.0}]) as s, rewriter(s, timeout_s=0.3, attempts=1) as rw:
        assert rw.rewrite(TYPED) is None
        assert "timed out" in rw.last_problem


# ---------------------------------------------------------------------- the config
def test_fold_rewrite_needs_a_server_with_the_scripted_teacher():
    found = CollectConfig(fold_rewrite=True).problems()
    assert len(found) == 1 and "--rewrite-url URL --rewrite-model NAME" in found[0]
    found = CollectConfig(fold_rewrite=True, rewrite_url="http://127.0.0.1:9/v1").problems()
    assert len(found) == 1 and "--rewrite-model NAME" in found[0] and "--rewrite-url URL" not in found[0]
    assert CollectConfig(fold_rewrite=True, rewrite_url="http://h:1/v1", rewrite_model="m").problems() == []
    assert "http(s) URL" in CollectConfig(fold_rewrite=True, rewrite_url="h:1", rewrite_model="m").problems()[0]
    with pytest.raises(ConfigError, match="needs a server"):  # run_collect refuses before any episode runs
        run_collect(CollectConfig(fold_rewrite=True, progress=False), sim=FakeStackSim())


def test_rewrite_flags_without_fold_rewrite_are_a_problem():
    for cfg in (CollectConfig(rewrite_url="http://h:1/v1"), CollectConfig(rewrite_model="m")):
        (problem,) = cfg.problems()
        assert "add --fold-rewrite" in problem


def test_with_the_openai_teacher_the_rewriter_defaults_to_the_teachers_server(tmp_path: Path, monkeypatch):
    cfg = CollectConfig(fold_rewrite=True, teacher="openai", teacher_url="http://127.0.0.1:9/v1", teacher_model="q",
                        teacher_options={"api_key_env": "MY_REWRITE_KEY"}, out=tmp_path / "ds")
    assert cfg.problems() == []
    monkeypatch.setenv("MY_REWRITE_KEY", KEY)
    with CollectPlan.make(cfg).rewriter() as rw:
        assert rw.identity() == {"url": "http://127.0.0.1:9/v1", "model": "q"}
        assert rw._client._key.value == KEY  # the teacher's key variable, on the teacher's own server
    other = CollectPlan.make(CollectConfig(fold_rewrite=True, teacher="openai", teacher_url="http://127.0.0.1:9/v1",
                                           teacher_model="q", rewrite_model="small", out=tmp_path / "ds"))
    with other.rewriter() as rw:
        assert rw.identity() == {"url": "http://127.0.0.1:9/v1", "model": "small"}
    assert CollectPlan.make(CollectConfig(out=tmp_path / "ds")).rewriter() is None


# ---------------------------------------------------------------------- whole collections
def collect(tmp_path: Path, server: StubServer) -> rmdata.Episode:
    hints = tmp_path / "hints.json"
    hints.write_text(json.dumps([None, TYPED]))  # after round 1: the hint that opens round 2 (index 2)
    cfg = CollectConfig(episodes=1, seed=3, out=tmp_path / "ds", annotator="replay", hints=hints, progress=False,
                        fold_rewrite=True, rewrite_url=server.url, rewrite_model="rewrite-model")
    summary = run_collect(cfg, sim=FakeStackSim(), teacher=ScriptedTeacher())
    assert summary.kept == 1
    (ep,) = rmdata.iter_episodes(tmp_path / "ds")  # read back from the file: the store keeps both forms
    return ep


def test_a_collection_with_fold_rewrite_stores_both_forms_and_folds_the_rewrite(tmp_path: Path):
    with StubServer([{"text": GOOD}]) as s:  # one reply: a second request would get the stub's 410
        ep = collect(tmp_path, s)
        assert len(s.requests) == 1 and s.requests[0]["body"]["messages"][1]["content"] == TYPED
    hinted = [r for r in ep.rounds if r.hint]
    assert [(r.index, r.hint, r.hint_self_talk) for r in hinted] == [(2, TYPED, GOOD)]
    user = [m for m in ep.dialogue if m.role == "user"][2]
    assert user.hint == TYPED and user.fold == GOOD and user.text.endswith(TYPED)  # the teacher read the typed one
    answer = [m for m in ep.folded if m.role == "assistant"][2]
    assert answer.text.startswith(f"<think>\n{GOOD}\n")
    assert TYPED not in answer.text and all(TYPED not in m.text for m in ep.folded)
    assert ep.meta.annotator["rewrite"] == {"url": s.url, "model": "rewrite-model", "asked": 1, "failed": 0}


def test_a_failing_rewriter_keeps_the_typed_hint_and_counts_the_failure(tmp_path: Path):
    with StubServer([{"status": 500}], cycle=True) as s:
        ep = collect(tmp_path, s)
        assert len(s.requests) == 2  # the default two attempts, then the typed form
    (r,) = [r for r in ep.rounds if r.hint]
    assert r.hint == TYPED and r.hint_self_talk is None
    assert [m for m in ep.dialogue if m.role == "user"][2].fold is None
    answer = [m for m in ep.folded if m.role == "assistant"][2]
    assert answer.text.startswith(f"<think>\n{TYPED}\n")
    assert ep.meta.annotator["rewrite"] == {"url": s.url, "model": "rewrite-model", "asked": 1, "failed": 1}


@pytest.mark.sim
@pytest.mark.proc
def test_pool_workers_build_their_own_rewriter(tmp_path: Path):
    # A worker process builds its seams from the plan, the rewriter among them; it asks the stub in this process.
    from rmdata.collect.collector import run_parallel

    hints = tmp_path / "hints.json"
    hints.write_text(json.dumps([TYPED]))  # after round 0: the hint that opens round 1
    with StubServer([{"text": GOOD}], cycle=True) as s:
        summary = run_parallel(CollectConfig(task="mw_close_drawer", episodes=1, workers=1, out=tmp_path / "ds",
                                             image_size=64, progress=False, annotator="replay", hints=hints,
                                             fold_rewrite=True, rewrite_url=s.url, rewrite_model="rewrite-model"))
        assert summary.kept == 1 and len(s.requests) == 1
    (ep,) = rmdata.iter_episodes(tmp_path / "ds")
    assert [(r.hint, r.hint_self_talk) for r in ep.rounds if r.hint] == [(TYPED, GOOD)]
    assert ep.meta.annotator["rewrite"] == {"url": s.url, "model": "rewrite-model", "asked": 1, "failed": 0}
