"""The terminal annotator: command parsing, redo/undo in the loop, snapshots, the live view, and a person at a real
pseudo-terminal (pexpect) running ``rmdata collect --annotator terminal`` on MetaWorld's drawer (3 rounds, ~0.3 s).
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import os
import signal
import socket
import struct
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import rmdata
from rmdata.collect.annotators.base import Command, EpisodeDropped, RoundView
from rmdata.collect.annotators.terminal import TerminalAnnotator, fold_reasoning, parse_line
from rmdata.collect.collector import run_collect
from rmdata.collect.config import CollectConfig
from rmdata.collect.episode import run_episode
from rmdata.collect.teachers.oracle import ScriptedTeacher
from rmdata.errors import ConfigError
from rmdata.format import store
from rmdata.records import GoalPose
from rmdata.testing.fake_sim import FakeStackSim

DOWN, FINGERS_Y = [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]


# ------------------------------------------------------------------------------------------------ parsing
@pytest.mark.parametrize("line, expected", [
    ("", None), ("   ", None), ("Move over the cube first.", "Move over the cube first."),
    ("  go up  ", "go up"), ("/redo", Command("redo")), ("/UNDO ", Command("undo")), ("/q", Command("quit")),
    ("/?", Command("help")), ("/r", Command("r")), ("//x is a hint", "/x is a hint"),
    *[(f"/{c}", Command(c)) for c in ("success", "fail", "skip", "quit", "help")],
])
def test_a_typed_line_is_a_hint_a_command_or_nothing(line, expected):
    assert parse_line(line) == expected


@pytest.mark.parametrize("line, needle", [("/undp", "unknown command /undp"), ("/", "unknown command"),
                                          ("/redo go lower", "takes nothing after it")])
def test_a_mistyped_command_is_never_taken_for_a_hint(line, needle):
    with pytest.raises(ValueError, match=needle):
        parse_line(line)
    with pytest.raises(ValueError):
        Command("explode")


def test_the_reasoning_folds_to_lines_that_say_something():
    shown, more = fold_reasoning("<think>\n\nfirst\nsecond\nthird\n</think>\nACTION: np.array([1])", 2)
    assert shown == ["first", "second"] and more == 1


# ------------------------------------------------------------------------------------------------ the loop
class Scripted:
    """An interactive annotator answering from a list in call order, or a dict keyed by (seed, round index);
    records what it was shown."""

    name = "script"
    interactive = True

    def __init__(self, answers):
        self.answers, self.seen = answers, []

    def hint(self, ctx):
        self.seen.append(ctx)
        if isinstance(self.answers, dict):
            return self.answers.get((ctx.seed, ctx.round_index))
        return self.answers.pop(0) if self.answers else None

    def identity(self):
        return {"name": "script"}


def test_redo_and_undo_restore_the_simulator_and_drop_the_undone_rounds():
    ann = Scripted([None, "hint A", Command("undo"), "hint B", Command("redo")])
    ep = run_episode(FakeStackSim(), ScriptedTeacher(), ann, seed=1, max_rounds=15, episode_id="ep_x",
                     main_part="red cube")
    seen = [(c.round_index, c.attempt) for c in ann.seen[:6]]
    assert seen == [(0, 1), (1, 1), (2, 1), (1, 2), (2, 2), (2, 3)]
    assert all(isinstance(c, RoundView) and c.can_go_back and c.frame is not None for c in ann.seen)
    # the simulator went back: round 2 ran again from the very scene it first ran from
    assert ann.seen[3].scene.to_dict() == ann.seen[1].scene.to_dict()
    assert ann.seen[3].state_before == ann.seen[1].state_before
    assert ep.meta.success and [r.index for r in ep.rounds] == list(range(ep.meta.n_rounds))
    assert [r.hint for r in ep.rounds[:3]] == [None, None, "hint B"]
    assert not any("hint A" in m.text for m in ep.dialogue + ep.folded)
    assert len(ep.dialogue) == 2 * ep.meta.n_rounds and ep.folded[5].text.startswith("<think>\nhint B\n")
    assert ep.meta.annotator == {"name": "script", "verdict": "success", "verdict_by": "simulator",
                                 "sim_success": True, "rounds_undone": 3}


@pytest.mark.parametrize("verdict", ["success", "fail"])
def test_a_persons_verdict_ends_the_episode_beside_the_simulators_flag(verdict):
    ann = Scripted([None, Command(verdict)])
    ep = run_episode(FakeStackSim(), ScriptedTeacher(), ann, seed=1, max_rounds=15, episode_id="ep_x")
    assert ep.meta.n_rounds == 2 and ep.meta.success == (verdict == "success")
    assert ep.meta.annotator["verdict"] == verdict and ep.meta.annotator["verdict_by"] == "annotator"
    assert ep.meta.annotator["sim_success"] is False
    assert ep.meta.failure == ("" if verdict == "success" else "marked failed by the annotator in round 2")


def test_skip_and_quit_drop_the_episode_and_the_run_keeps_what_was_finished(tmp_path: Path):
    with pytest.raises(EpisodeDropped) as e:
        run_episode(FakeStackSim(), ScriptedTeacher(), Scripted([Command("skip")]), seed=0, max_rounds=5,
                    episode_id="ep_x")
    assert e.value.command == "skip"
    out = tmp_path / "ds"
    # seed 0 skipped, seed 1 accepted all the way, seed 2 quit in its second round
    ann = Scripted({(0, 0): Command("skip"), (2, 1): Command("quit")})
    s = run_collect(CollectConfig(out=out, episodes=3, progress=False), sim=FakeStackSim(), teacher=ScriptedTeacher(),
                    annotator=ann)
    eps = list(rmdata.iter_episodes(out))
    assert (s.attempted, s.kept) == (1, 1) and [ep.meta.seed for ep in eps] == [1]
    assert store.validate_path(out).ok and not list(out.rglob(".*.partial"))


def test_ctrl_c_while_a_finished_episode_is_written_still_writes_it(tmp_path: Path, monkeypatch):
    from rmdata.collect.annotators.base import NoAnnotator

    real_write = store.write_episode

    def interrupted_write(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C lands in the middle of the write
        return real_write(*args, **kwargs)

    monkeypatch.setattr(store, "write_episode", interrupted_write)
    out = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):  # acted on once the file is whole: the run stops before the next episode
        run_collect(CollectConfig(out=out, episodes=3, progress=False), sim=FakeStackSim(), teacher=ScriptedTeacher(),
                    annotator=NoAnnotator())
    assert [ep.meta.seed for ep in rmdata.iter_episodes(out)] == [0]
    assert store.validate_path(out).ok and not list(out.glob(".*.partial"))
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_the_terminal_annotator_never_runs_in_parallel_and_live_view_needs_it(tmp_path: Path):
    with pytest.raises(ConfigError, match="--workers 2"):
        run_collect(CollectConfig(out=tmp_path / "ds", annotator="terminal", workers=2, progress=False))
    with pytest.raises(ConfigError, match="needs --annotator terminal"):
        run_collect(CollectConfig(out=tmp_path / "ds", live_view=8765, progress=False), sim=FakeStackSim())
    with pytest.raises(ConfigError, match="needs a person at a terminal"):
        TerminalAnnotator(tmp_path / "annotate")  # pytest's stdin is no TTY


# ------------------------------------------------------------------------------------------------ in-process terminal
@contextlib.contextmanager
def _terminal(tmp_path: Path, lines: list[str]):
    """The terminal annotator on a pipe (typed lines, Enter = \\r) and a console writing into a buffer."""
    from prompt_toolkit.input import create_pipe_input
    from prompt_toolkit.output import DummyOutput
    from rich.console import Console

    buf = io.StringIO()
    with create_pipe_input() as pipe:
        for line in lines:
            pipe.send_text(line + "\r")
        yield TerminalAnnotator(tmp_path / "ds" / "annotate", console=Console(file=buf, width=130),
                                io=(pipe, DummyOutput()), require_tty=False), pipe, buf


def test_the_screen_help_whole_answer_refusals_and_frames(tmp_path: Path):
    # round 1: help, whole answer, a typo, then Enter; then Enter to the end, a hint at the successful round refused
    with _terminal(tmp_path, ["/help", "/r", "/bogus", ""] + [""] * 5 + ["too late", ""]) as (ann, pipe, buf):
        s = run_collect(CollectConfig(out=tmp_path / "ds", episodes=1, progress=False), sim=FakeStackSim(),
                        teacher=ScriptedTeacher(), annotator=ann)
    screen = buf.getvalue()
    assert s.kept == 1
    ep = next(rmdata.iter_episodes(tmp_path / "ds"))
    assert "round 1/15" in screen and "task   stack the red cube on top of the green cube" in screen
    assert "/r shows the whole answer" in screen and "gripper" in screen and "red cube" in screen
    assert "drop this episode" in screen  # /help
    assert ep.rounds[0].assistant_text.splitlines()[-1] in screen  # /r: the whole answer, ACTION line included
    assert "unknown command /bogus" in screen
    assert "the task is done: no round follows for a hint" in screen and "SUCCESS" in screen
    assert f"kept: {s.paths[0]}" in screen
    assert all(r.hint is None for r in ep.rounds)
    frames = tmp_path / "ds" / "annotate" / "frames"
    assert sorted(p.name for p in (frames / "seed_0").iterdir()) == [f"r{i + 1:02d}.jpg" for i in range(len(ep.rounds))]
    assert (frames / "latest.jpg").read_bytes()[:2] == b"\xff\xd8"
    assert store.validate_path(tmp_path / "ds").ok  # the annotate/ folder is not taken for episodes


def test_end_of_input_at_the_prompt_is_quit(tmp_path: Path):
    with _terminal(tmp_path, [""]) as (ann, pipe, buf):
        pipe.close()  # Ctrl-D / a closed terminal: the prompt ends with EOF after the first line
        s = run_collect(CollectConfig(out=tmp_path / "ds", episodes=2, progress=False), sim=FakeStackSim(),
                        teacher=ScriptedTeacher(), annotator=ann)
    assert (s.attempted, s.kept) == (0, 0) and "quit: this episode is dropped" in buf.getvalue()
    assert not list((tmp_path / "ds").glob("*.mcap")) and not list((tmp_path / "ds").glob(".*.partial"))


# ------------------------------------------------------------------------------------------------ snapshots
def _snapshot_round_trip(sim, seed: int, part: str, atol: float, flags: bool = True):
    obs = sim.reset(seed)
    p, gripper = sim.scene(obs).part(part), sim.scene(obs).gripper
    snap, before, rgb = sim.snapshot(), sim.state(), obs.rgb
    sim.execute(GoalPose([p.center[0], p.center[1], 0.12], DOWN, FINGERS_Y, 0))
    sim.execute(GoalPose([p.center[0], p.center[1], max(0.015, p.center[2] - 0.005)], DOWN, FINGERS_Y, 1))
    sim.execute(GoalPose([p.center[0], p.center[1], 0.2], DOWN, FINGERS_Y, 1))
    assert not np.allclose(sim.state()[part]["position"], before[part]["position"], atol=0.01)  # it moved
    for _ in range(2):  # a snapshot can be restored again and again
        sim.restore(snap)
        after = sim.state()
        for name in before:
            if isinstance(before[name], dict) and "position" in before[name]:
                np.testing.assert_allclose(after[name]["position"], before[name]["position"], atol=atol)
        assert after["flags"] == before["flags"] or not flags
        obs = sim.observe()
        assert np.array_equal(obs.rgb, rgb)
        g = sim.scene(obs).gripper
        assert g.closed == gripper.closed
        np.testing.assert_allclose(g.position, gripper.position, atol=atol)
        sim.execute(GoalPose([p.center[0], p.center[1], 0.12], DOWN, FINGERS_Y, 1))  # leave state behind again


def test_fake_snapshot_restore():
    _snapshot_round_trip(FakeStackSim(), 3, "red cube", 0.0)


@pytest.mark.sim
def test_metaworld_snapshot_restore_gives_back_the_same_scene():
    from rmdata.sim.metaworld.tasks import MW_TASKS

    sim = MW_TASKS["mw_stack"].make()
    try:
        _snapshot_round_trip(sim, 3, "green cube", 0.0)  # MuJoCo's state round-trips bit for bit
        with pytest.raises(rmdata.RmdataError, match="not a MetaWorld snapshot"):
            sim.restore({"adapter": "maniskill"})
    finally:
        sim.close()


@pytest.mark.sim
def test_maniskill_snapshot_restore_gives_back_the_same_scene():
    from rmdata.sim.tasks import get_task

    sim = get_task("ms3_stack_cube").make()
    try:
        # Its grasp flags come from PhysX's contacts of the last step, which no state dict holds: they read right
        # again after the next move (the collector keeps each checkpoint's state() itself, so it never reads them).
        _snapshot_round_trip(sim, 3, "red cube", 1e-6, flags=False)
    finally:
        sim.close()


# ------------------------------------------------------------------------------------------------ live view
def _ws_connect(port: int) -> socket.socket:
    """The client half of a WebSocket handshake (RFC 6455), speaking Foxglove's subprotocol."""
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
               "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert head.startswith(b"HTTP/1.1 101")
    return s


def _ws_recv(s: socket.socket) -> tuple[int, bytes]:
    b0, b1 = s.recv(2, socket.MSG_WAITALL)
    n = b1 & 0x7F
    if n == 126:
        n = struct.unpack(">H", s.recv(2, socket.MSG_WAITALL))[0]
    elif n == 127:
        n = struct.unpack(">Q", s.recv(8, socket.MSG_WAITALL))[0]
    return b0 & 0x0F, s.recv(n, socket.MSG_WAITALL) if n else b""


def _ws_send_text(s: socket.socket, text: str) -> None:
    data, mask = text.encode(), os.urandom(4)
    head = bytes([0x81]) + (bytes([0x80 | len(data)]) if len(data) < 126 else
                            bytes([0x80 | 126]) + struct.pack(">H", len(data)))
    s.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))


@pytest.mark.proc
def test_live_view_serves_the_round_on_its_own_context(tmp_path: Path):
    import foxglove
    from mcap.reader import make_reader

    from rmdata.collect.annotators.live_view import LiveView, round_info

    sim = FakeStackSim()
    obs = sim.reset(0)
    from rmdata.sim.simulator import encode_image

    image = encode_image(obs.rgb, "jpeg")
    goal = GoalPose([0.0, 0.0, 0.1], DOWN, FINGERS_Y, 1)
    # A file on the SDK's global context, open all along: the live view must never log into it.
    global_file = foxglove.open_mcap(tmp_path / "global.mcap")
    view = LiveView(port=0)
    try:
        assert view.port > 0 and view.url == f"ws://127.0.0.1:{view.port}" and "ws%3A%2F%2F" in view.app_url()
        view.show(image, sim.scene(obs), goal=goal, round_info=round_info("ep_x", 0, 0, goal, None, None))
        s = _ws_connect(view.port)
        channels = {}
        while not channels:
            op, data = _ws_recv(s)
            msg = json.loads(data) if op == 1 else {}
            if msg.get("op") == "advertise":
                channels = {c["topic"]: c for c in msg["channels"]}
        assert {t: c["schemaName"] for t, c in channels.items() if t != "/rmdata/round"} == {
            "/camera/image": "foxglove.CompressedImage", "/scene/parts": "foxglove.SceneUpdate",
            "/tf": "foxglove.FrameTransforms"}
        # Subscribing after the round was shown still gets it: the latest message is sent again.
        _ws_send_text(s, json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 7, "channelId": channels["/camera/image"]["id"]}]}))
        op, data = _ws_recv(s)
        assert op == 2 and data[0] == 0x01 and struct.unpack("<I", data[1:5])[0] == 7
        assert image.data in data[13:]
        s.close()
    finally:
        view.close()
        global_file.close()
    with open(tmp_path / "global.mcap", "rb") as f:
        assert not list(make_reader(f).iter_messages())


# ------------------------------------------------------------------------------------------------ a person at a pty
# pexpect forks a pty child that runs exec at once; earlier tests left threads (torch, foxglove) in this process,
# which makes Python warn that a fork could deadlock: that needs the child to run Python code before exec.
FORK_OK = pytest.mark.filterwarnings("ignore:This process .* is multi-threaded:DeprecationWarning")


def _spawn(out: Path, episodes: int = 2):
    import pexpect  # a dev dependency: never skipped, a missing one fails the run

    env = dict(os.environ, NO_COLOR="1", PROMPT_TOOLKIT_NO_CPR="1", TERM="xterm", COLUMNS="130", LINES="50")
    child = pexpect.spawn(sys.executable, ["-m", "rmdata", "collect", "--task", "mw_close_drawer", "--episodes",
                                           str(episodes), "--out", str(out), "--annotator", "terminal"],
                          env=env, encoding="utf-8", dimensions=(50, 130), timeout=120)
    child.logfile_read = io.StringIO()  # the whole screen, for the assertion messages
    return pexpect, child


def _answer(child, header: str, line: str | None) -> None:
    """Wait for the round ``header`` and its prompt (prompt_toolkit may draw a prompt twice: the header anchors each
    answer to its round), then type ``line`` and Enter (None: type nothing)."""
    child.expect_exact(header)
    child.expect(r"(hint|keep\?) ›")
    if line is not None:
        child.sendline(line)


@pytest.mark.sim
@FORK_OK
@pytest.mark.proc
def test_a_person_hints_accepts_undoes_redoes_and_quits(tmp_path: Path):
    out = tmp_path / "ds"
    pexpect, child = _spawn(out)
    try:
        _answer(child, "seed 0 · ep_000001 · round 1/15", "")  # accept, no hint
        _answer(child, "round 2/15", "Push the handle straight in.")  # this hint opens round 3 ...
        _answer(child, "round 3/15", "/undo")  # ... which succeeds; undone, with round 2: the hint goes too
        _answer(child, "round 2/15 · try 2", "Line the gripper up with the handle, then push.")
        _answer(child, "round 3/15 · try 2", "")  # success: keep it
        child.expect_exact("kept: ")
        _answer(child, "seed 1 · ep_000002 · round 1/15", "/redo")
        _answer(child, "round 1/15 · try 2", "/quit")
        child.expect(pexpect.EOF)
    finally:
        child.close()
    screen = child.logfile_read.getvalue()
    assert child.exitstatus == 0, screen
    assert "kept 1 of 1 episodes" in screen and "Traceback" not in screen
    assert store.validate_path(out).ok and not list(out.rglob("*.partial"))
    [ep] = list(rmdata.iter_episodes(out, include_failed=True))
    assert ep.meta.seed == 0 and ep.meta.success and ep.meta.n_rounds == 3
    hint = "Line the gripper up with the handle, then push."
    assert [r.hint for r in ep.rounds] == [None, None, hint]
    assert ep.folded[5].role == "assistant" and ep.folded[5].text.startswith("<think>\n" + hint + "\n")
    assert not ep.folded[4].text.endswith(hint)
    assert not any("Push the handle straight in." in m.text for m in ep.dialogue + ep.folded)
    assert ep.meta.annotator == {"name": "terminal", "verdict": "success", "verdict_by": "simulator",
                                 "sim_success": True, "rounds_undone": 2}
    history = (out / "annotate" / "hint_history").read_text()
    assert hint in history and "/undo" in history
    assert (out / "annotate" / "frames" / "seed_0" / "r03.jpg").exists()


@pytest.mark.sim
@FORK_OK
@pytest.mark.parametrize("how", ["ctrl-c", "ctrl-d", "hangup"])
@pytest.mark.proc
def test_ctrl_c_eof_or_a_closed_terminal_keep_every_finished_episode(tmp_path: Path, how):
    out = tmp_path / "ds"
    pexpect, child = _spawn(out, episodes=3)
    try:
        for k in (1, 2):
            _answer(child, f"round {k}/15", "")
        _answer(child, "round 3/15", "")
        child.expect_exact("kept: ")
        _answer(child, "seed 1 · ep_000002 · round 1/15", "")
        _answer(child, "seed 1 · ep_000002 · round 2/15", None)  # the second episode is half done
        if how == "hangup":
            child.ptyproc.fileobj.close()  # the terminal goes away: SIGHUP, then every read and write fails
            deadline = time.monotonic() + 20
            while child.isalive() and time.monotonic() < deadline:
                time.sleep(0.05)
            # it ended by itself, as a /quit, rather than being killed by the hangup
            assert (child.exitstatus, child.signalstatus) == (0, None)
        else:
            child.sendcontrol("c" if how == "ctrl-c" else "d")
            child.expect(pexpect.EOF)
            child.close()
            assert child.exitstatus == 0, child.logfile_read.getvalue()
            assert "quit: this episode is dropped" in child.logfile_read.getvalue()
    finally:
        if child.isalive():
            child.close(force=True)
    assert store.validate_path(out).ok and not list(out.rglob("*.partial"))
    assert [ep.meta.seed for ep in rmdata.iter_episodes(out, include_failed=True)] == [0]
