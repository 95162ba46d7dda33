"""The OpenAI-compatible teacher against the stub server running as a real process on 127.0.0.1: replies, faults,
retries, what goes over the wire (images, options, the key) and a whole episode on the fake simulator."""

from __future__ import annotations

import base64
import json
import signal
import subprocess
import sys
import time
import urllib.request

import cv2
import numpy as np
import pytest

from rmdata.collect.annotators.base import NoAnnotator
from rmdata.collect.episode import run_episode
from rmdata.collect.teachers.openai import OpenAITeacher, make_openai_teacher
from rmdata.collect.teachers.oracle import ScriptedTeacher
from rmdata.dialogue.action import parse_action
from rmdata.errors import ActionParseError, ConfigError, TeacherError
from rmdata.records import Conversation, Message
from rmdata.sim.simulator import encode_image
from rmdata.testing.fake_sim import FakeStackSim
from rmdata.testing.stub_server import conversation_from_request, launch, load_script

pytestmark = pytest.mark.timeout(60)

KEY = "sk-test-5ecret-not-for-logs"
GOOD = ("<think>\nmove above the cube\n</think>\n<answer>\n"
        "ACTION: np.array([0.1, 0.2, 0.3, 0, 0, -1, 1, 0, 0, 0])\n</answer>")
CONV = Conversation((Message("user", "Scene information: <image> The task: stack it."),),
                    (encode_image(np.zeros((8, 8, 3), np.uint8)),))


@pytest.fixture(autouse=True)
def _no_ambient_keys_or_proxies(monkeypatch):
    # A proxy from the environment would route 127.0.0.1 requests away from the stub (httpx trusts the environment).
    for name in ("RMDATA_API_KEY", "OPENAI_API_KEY", "MY_KEY", "HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY",
                 "http_proxy", "https_proxy", "all_proxy"):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture
def stub(tmp_path):
    """``stub(script, **options)`` starts a stub process; all are stopped (and must exit cleanly) at teardown."""
    started = []

    def start(script=None, **options):
        started.append(launch(script, tmp_path / f"stub{len(started)}", lifetime=120, **options))
        return started[-1]

    yield start
    for s in started:
        assert s.stop() == 0, s.log_path.read_text()


def teacher(stub_proc, **options) -> OpenAITeacher:
    # Tiny backoff: the tests check that retries happen and are recorded, not how long they wait.
    options = {"backoff": 0.01, "backoff_max": 0.05, "timeout": 5.0, **options}
    return OpenAITeacher(stub_proc.url, "test-model", **options)


def sent_bodies(stub_proc) -> list[dict]:
    return [r["body"] for r in stub_proc.requests()]


# ---------------------------------------------------------------------- replies
@pytest.mark.proc
def test_well_formed_reply_is_returned_and_parses(stub):
    s = stub([{"text": GOOD}])
    t = teacher(s)
    text = t.respond(CONV)
    assert text == GOOD
    assert parse_action(text).gripper == 0
    call = t.last_call
    assert call["attempts"] == 1 and call["faults"] == [] and call["finish_reason"] == "stop"
    assert call["usage"]["completion_tokens"] > 0 and call["latency"] > 0
    assert call["metrics"]["attempts"] == 1.0 and call["metrics"]["completion_tokens"] > 0
    assert t.calls == 1


@pytest.mark.proc
def test_malformed_reply_passes_through_as_text_for_the_collectors_parser(stub):
    s = stub([{"text": "I would move the arm somewhere. ACTION: np.array([1, 2])", "finish_reason": "length"}])
    t = teacher(s)
    text = t.respond(CONV)
    assert text.startswith("I would move the arm somewhere.")
    assert t.last_call["finish_reason"] == "length"
    with pytest.raises(ActionParseError):
        parse_action(text)


@pytest.mark.proc
def test_separate_reasoning_is_kept_as_a_think_block(stub):
    s = stub([{"text": "ACTION: np.array([0, 0, 0.2, 0, 0, -1, 1, 0, 0, 0])", "reasoning": "the cube is left"}])
    text = teacher(s).respond(CONV)
    assert text.startswith("<think>\nthe cube is left\n</think>\nACTION:")


# ---------------------------------------------------------------------- faults and retries
@pytest.mark.proc
def test_slow_replies_time_out_are_retried_then_raise(stub):
    s = stub([{"delay": 3.0, "text": GOOD}] * 3)
    t = teacher(s, timeout=0.3, max_retries=2)
    t0 = time.monotonic()
    with pytest.raises(TeacherError) as e:
        t.respond(CONV)
    assert time.monotonic() - t0 < 2.5  # three 0.3 s timeouts and two short waits, not the server's 3 s
    assert "after 3 attempt(s)" in str(e.value) and "timed out" in str(e.value)
    assert [f["status"] for f in t.last_call["faults"]] == [None] * 3
    assert all("timed out" in f["error"] for f in t.last_call["faults"])
    assert len(s.requests()) == 3


@pytest.mark.proc
def test_a_slow_reply_then_a_fast_one_succeeds(stub):
    s = stub([{"delay": 3.0, "text": "late"}, {"text": GOOD}])
    t = teacher(s, timeout=0.3)
    assert t.respond(CONV) == GOOD
    assert t.last_call["attempts"] == 2 and len(t.last_call["faults"]) == 1


@pytest.mark.proc
def test_server_errors_and_dropped_connections_are_retried_and_recorded(stub):
    s = stub([{"status": 500}, {"drop": True}, {"status": 503, "message": "warming up"}, {"text": GOOD}])
    t = teacher(s, max_retries=3)
    assert t.respond(CONV) == GOOD
    faults = t.last_call["faults"]
    assert [f["status"] for f in faults] == [500, None, 503]
    assert "disconnected" in faults[1]["error"].lower() or "Error" in faults[1]["error"]
    assert faults[2]["error"] == "warming up"
    assert all(0 < f["wait"] <= 0.05 for f in faults)  # capped backoff
    assert t.last_call["attempts"] == 4 and t.last_call["metrics"]["faults"] == 3.0


@pytest.mark.proc
def test_retries_run_out_with_a_one_line_error_naming_server_model_status_attempts(stub):
    s = stub([{"status": 502}], cycle=True)
    t = teacher(s, max_retries=2)
    with pytest.raises(TeacherError) as e:
        t.respond(CONV)
    msg = str(e.value)
    assert "\n" not in msg
    assert s.url in msg and "'test-model'" in msg and "HTTP 502" in msg and "3 attempt(s)" in msg
    assert len(s.requests()) == 3 and t.last_call["attempts"] == 3


@pytest.mark.proc
def test_429_retry_after_is_honoured(stub):
    s = stub([{"status": 429, "retry_after": 0.4}, {"text": GOOD}])
    t = teacher(s)
    assert t.respond(CONV) == GOOD
    assert t.last_call["faults"][0]["wait"] == pytest.approx(0.4)
    first, second = s.requests()
    assert second["t"] - first["t"] >= 0.38  # waited what the server asked, not the 0.01 s backoff


@pytest.mark.parametrize("status,retried", [(400, False), (401, False), (404, False), (422, False),
                                            (408, True), (500, True), (504, True)])
@pytest.mark.proc
def test_which_statuses_are_retried(stub, status, retried):
    s = stub([{"status": status}, {"text": GOOD}])
    t = teacher(s)
    if retried:
        assert t.respond(CONV) == GOOD
    else:
        with pytest.raises(TeacherError, match=f"after 1 attempt\\(s\\), not retryable; last: HTTP {status}"):
            t.respond(CONV)
        assert t.last_call["attempts"] == 1
    assert len(s.requests()) == (2 if retried else 1)


def test_a_dead_server_fails_after_the_retries_without_hanging():
    # Nothing listens on a port just freed: connection refused on every attempt.
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    t = OpenAITeacher(f"http://127.0.0.1:{port}/v1", "m", max_retries=2, backoff=0.01, backoff_max=0.02, timeout=1)
    with pytest.raises(TeacherError, match="ConnectError"):
        t.respond(CONV)
    assert t.last_call["attempts"] == 3


# ---------------------------------------------------------------------- what goes over the wire
def _decode(url: str) -> tuple[str, np.ndarray, bytes]:
    head, data = url.split(",", 1)
    raw = base64.b64decode(data)
    return head, cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR), raw


@pytest.mark.proc
def test_images_arrive_as_data_urls_in_marker_order(stub):
    rng = np.random.default_rng(0)
    a, b = (encode_image(rng.integers(0, 255, (12, 20, 3), dtype=np.uint8), "png") for _ in range(2))
    conv = Conversation((Message("user", "first <image> then"), Message("assistant", "ok"),
                         Message("user", "<image>")), (a, b))
    s = stub([{"text": GOOD}])
    teacher(s, image_format="png").respond(conv)
    messages = sent_bodies(s)[0]["messages"]
    assert messages[1] == {"role": "assistant", "content": "ok"}
    p0 = messages[0]["content"]
    assert [p["type"] for p in p0] == ["text", "image_url", "text"]
    assert p0[0]["text"] == "first " and p0[2]["text"] == " then"
    urls = [p0[1]["image_url"]["url"], messages[2]["content"][0]["image_url"]["url"]]
    for url, img in zip(urls, (a, b), strict=True):
        head, _, raw = _decode(url)
        assert head == "data:image/png;base64" and raw == img.data  # already png and small: sent untouched


@pytest.mark.proc
def test_images_over_the_cap_are_downscaled_and_reencoded(stub):
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, :32] = (255, 0, 0)
    conv = Conversation((Message("user", "<image>"),), (encode_image(rgb, "png"),))
    s = stub([{"text": GOOD}])
    teacher(s, image_format="jpeg", image_max_side=32).respond(conv)
    head, arr, _ = _decode(sent_bodies(s)[0]["messages"][0]["content"][0]["image_url"]["url"])
    assert head == "data:image/jpeg;base64"
    assert arr.shape == (24, 32, 3)  # longest side at the cap, aspect kept
    assert arr[12, 4, 2] > 200 and arr[12, 28, 2] < 60  # red stays on the left (BGR), so not garbled


def test_marker_and_image_counts_must_agree():
    t = OpenAITeacher("http://127.0.0.1:9/v1", "m")
    with pytest.raises(TeacherError, match="1 <image> marker"):
        t.respond(Conversation((Message("user", "<image>"),), ()))


@pytest.mark.proc
def test_sampling_extra_options_and_episode_seed_arrive_in_the_body(stub):
    s = stub([{"text": GOOD}] * 2)
    t = make_openai_teacher(s.url, "test-model", temperature=0.2, top_p=0.9, max_tokens=512, top_k=20,
                            repetition_penalty=1.05, send_seed=True, backoff=0.01)
    t.respond(CONV)
    t.begin_episode(7)
    t.respond(CONV)
    first, second = sent_bodies(s)
    assert first["model"] == "test-model" and first["stream"] is False
    for k, v in dict(temperature=0.2, top_p=0.9, max_tokens=512, top_k=20, repetition_penalty=1.05).items():
        assert first[k] == v
    assert "seed" not in first and second["seed"] == 7
    assert t.identity()["sampling"] == {"temperature": 0.2, "top_p": 0.9, "max_tokens": 512, "top_k": 20,
                                        "repetition_penalty": 1.05, "seed": "episode"}


@pytest.mark.proc
def test_the_key_is_sent_as_bearer_and_shown_nowhere(stub, monkeypatch):
    monkeypatch.setenv("RMDATA_API_KEY", KEY)
    s = stub([{"status": 500, "echo_auth": True}, {"text": GOOD}, {"status": 401, "echo_auth": True}])
    t = teacher(s)
    assert t.respond(CONV) == GOOD
    with pytest.raises(TeacherError) as e:
        t.respond(CONV)
    headers = [{k.lower(): v for k, v in r["headers"].items()} for r in s.requests()]
    assert all(h["authorization"] == f"Bearer {KEY}" for h in headers)
    shown = [json.dumps(t.identity()), repr(t), str(e.value), json.dumps(t.last_call), str(t.__dict__)]
    assert not any(KEY in x for x in shown)
    assert "Bearer <redacted>" in str(e.value)  # the server's echo, scrubbed


@pytest.mark.proc
def test_key_lookup_falls_back_only_from_the_default_variable(stub, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", KEY)
    s = stub([{"text": GOOD}] * 2)
    teacher(s).respond(CONV)
    teacher(s, api_key_env="MY_KEY").respond(CONV)  # unset custom variable: no key at all, not OpenAI's
    auth = [{k.lower(): v for k, v in r["headers"].items()}.get("authorization") for r in s.requests()]
    assert auth == [f"Bearer {KEY}", None]


# ---------------------------------------------------------------------- configuration
@pytest.mark.parametrize("options,needle", [
    (dict(base_url=None, model="m"), "--teacher-url"),
    (dict(base_url="127.0.0.1:8000", model="m"), "http(s) URL"),
    (dict(base_url="http://u:pw@host/v1", model="m"), "credentials"),
    (dict(base_url="http://h/v1", model="m", noise=0.2), "scripted teacher only"),
    (dict(base_url="http://h/v1", model="m", messages=[]), "may not set messages"),
    (dict(base_url="http://h/v1", model="m", temperature=0.1, extra_body={"temperature": 1}), "temperature"),
    (dict(base_url="http://h/v1", model="m", image_format="gif"), "image_format"),
    (dict(base_url="http://h/v1", model="m", max_retries=-1), "max_retries"),
])
def test_bad_configuration_is_a_config_error(options, needle):
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        make_openai_teacher(**options)



def test_identity_names_the_server_not_the_secret(monkeypatch):
    monkeypatch.setenv("RMDATA_API_KEY", KEY)
    ident = OpenAITeacher("http://h:8000/v1/", "qwen", max_tokens=256, timeout=30, max_retries=2).identity()
    assert ident == {"name": "openai", "model": "qwen", "base_url": "http://h:8000/v1",
                     "sampling": {"max_tokens": 256}, "timeout": 30.0, "max_retries": 2,
                     "image": {"format": "jpeg", "max_side": None}}


# ---------------------------------------------------------------------- the stub itself
@pytest.mark.proc
def test_stub_lists_models_refuses_past_its_script_and_stops_on_sigterm(stub):
    s = stub([{"text": "one"}])
    with urllib.request.urlopen(s.url + "/models", timeout=5) as r:
        assert json.load(r)["data"][0]["id"] == "stub-model"
    t = teacher(s)
    assert t.respond(CONV) == "one"
    with pytest.raises(TeacherError, match="HTTP 410.*exhausted"):
        t.respond(CONV)
    s.proc.send_signal(signal.SIGINT)
    assert s.proc.wait(5) == 0


@pytest.mark.proc
def test_stub_rejects_a_bad_script_clearly(tmp_path):
    with pytest.raises(ValueError, match="entry 0.*entry 1"):
        load_script([{"text": "a", "drop": True}, {"txt": "b"}])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"nope": 1}]))
    p = subprocess.run([sys.executable, "-m", "rmdata.testing.stub_server", "--script", str(bad)],
                       capture_output=True, text=True, timeout=20)
    assert p.returncode == 2 and "entry 0" in p.stderr and "Traceback" not in p.stderr


def test_stub_rebuilds_the_rmdata_conversation_from_a_request():
    body = OpenAITeacher("http://h/v1", "m").request_body(CONV)
    conv = conversation_from_request(body)
    assert conv.messages[0].text == CONV.messages[0].text
    assert conv.images[0].data == CONV.images[0].data and conv.images[0].format == "jpeg"


# ---------------------------------------------------------------------- a whole episode over HTTP
@pytest.mark.proc
def test_episode_on_the_fake_simulator_through_the_oracle_stub_matches_the_oracle(stub):
    s = stub(oracle=True)
    t = teacher(s)
    ep = run_episode(FakeStackSim(), t, NoAnnotator(), seed=3, max_rounds=15, episode_id="ep_http",
                     main_part="red cube")
    direct = run_episode(FakeStackSim(), ScriptedTeacher(), NoAnnotator(), seed=3, max_rounds=15,
                         episode_id="ep_direct", main_part="red cube")
    assert ep.meta.success and ep.meta.n_rounds == direct.meta.n_rounds
    assert [r.assistant_text for r in ep.rounds] == [r.assistant_text for r in direct.rounds]
    assert ep.meta.teacher == t.identity() and t.calls == ep.meta.n_rounds
    bodies = sent_bodies(s)
    assert len(bodies) == ep.meta.n_rounds
    # round r sends the whole dialogue so far, with one image per user turn
    for r, body in enumerate(bodies):
        assert len(body["messages"]) == 2 * r + 1
        urls = [p["image_url"]["url"] for m in body["messages"] if isinstance(m["content"], list)
                for p in m["content"] if p["type"] == "image_url"]
        assert len(urls) == r + 1 and all(u.startswith("data:image/jpeg;base64,") for u in urls)


@pytest.mark.proc
def test_run_collect_builds_the_openai_teacher_from_its_config_and_stores_call_metrics(stub, tmp_path):
    import rmdata
    from rmdata.collect.collector import run_collect
    from rmdata.collect.config import CollectConfig

    s = stub([{"status": 500}], oracle=True)  # one fault, then the oracle: the fault shows in round 1's timings
    cfg = CollectConfig(task="stack_cube", episodes=1, out=tmp_path / "ds", progress=False, annotator="none",
                        teacher="openai", teacher_url=s.url, teacher_model="oracle",
                        teacher_options={"backoff": 0.01, "top_k": 5})
    summary = run_collect(cfg, sim=FakeStackSim())
    assert summary.kept == 1
    (ep,) = rmdata.iter_episodes(tmp_path / "ds")
    assert ep.meta.teacher["name"] == "openai" and ep.meta.teacher["sampling"] == {"top_k": 5}
    assert ep.rounds[0].timings["teacher_attempts"] == 2.0 and ep.rounds[0].timings["teacher_faults"] == 1.0
    assert all(r.timings["teacher_attempts"] == 1.0 for r in ep.rounds[1:])
    assert sent_bodies(s)[0]["top_k"] == 5
