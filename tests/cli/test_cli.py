"""The command line as a user meets it: real subprocesses, the real simulator, real files."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import rmdata
from rmdata.dialogue.reasoning import GENERIC_KINDS, hint_kind
from rmdata.format import store
from rmdata.testing.episodes import make_test_episode

RMDATA = [sys.executable, "-m", "rmdata"]

pytestmark = pytest.mark.proc  # every test runs the rmdata command in a subprocess


def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(RMDATA + list(args), capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


def assert_clean_error(p: subprocess.CompletedProcess, code: int, needle: str) -> None:
    assert p.returncode == code, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr + p.stdout
    assert needle in p.stderr + p.stdout


def test_help_lists_the_commands():
    p = run("--help")
    assert p.returncode == 0
    for cmd in ("collect", "validate", "info", "tasks", "doctor", "eval", "audit", "export"):
        assert cmd in p.stdout
    p = run("collect", "--help")
    assert "--keep-failed" in p.stdout and "--teacher-noise" in p.stdout


def test_tasks_lists_every_task():
    p = run("tasks")
    assert p.returncode == 0
    from rmdata.sim.tasks import TASKS

    assert len(TASKS) == 13 and all(name in p.stdout for name in TASKS)


def test_bad_input_gives_a_clear_error_not_a_traceback(tmp_path: Path):
    assert_clean_error(run("collect", "--task", "fly_to_moon", "--out", str(tmp_path / "x")), 2, "unknown task")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_clean_error(run("collect", "--out", str(blocker / "ds")), 2, "cannot write to")
    assert_clean_error(run("validate", str(tmp_path / "missing")), 2, "does not exist")
    foreign = tmp_path / "foreign.mcap"
    foreign.write_text("this is not an mcap file\n")
    assert_clean_error(run("validate", str(foreign)), 2, "foreign.mcap")
    assert_clean_error(run("info", str(foreign)), 2, "not a dataset folder")
    assert_clean_error(run("info", str(tmp_path / "missing")), 2, "does not exist")
    p = run("collect", "--episodes", "zero")
    assert p.returncode == 2 and "Traceback" not in p.stderr


def test_validate_lists_every_problem_and_info_counts(tmp_path: Path):
    ds = tmp_path / "ds"
    ds.mkdir()
    for i in range(3):
        store.write_episode(ds, make_test_episode(3, episode_id=f"ep_{i + 1:06d}"))
    assert run("validate", str(ds)).returncode == 0
    good = (ds / "ep_000002.mcap").read_bytes()
    (ds / "ep_000002.mcap").write_bytes(good[: len(good) // 2])  # truncated
    (ds / "ep_000004.mcap").write_text("not mcap")
    p = run("validate", str(ds))
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert "ep_000002.mcap" in p.stdout and "ep_000004.mcap" in p.stdout and "ep_000001.mcap" not in p.stdout
    truncated = tmp_path / "t.mcap"
    truncated.write_bytes(good[: len(good) // 2])
    assert_clean_error(run("validate", str(truncated)), 2, "t.mcap")
    info = run("info", str(ds))  # counts what it can read, names what it cannot, and says so in its exit code
    assert info.returncode == 1 and "Traceback" not in info.stderr
    assert "episodes   2 kept" in info.stdout and "unreadable" in info.stdout and "ep_000004.mcap" in info.stdout


@pytest.mark.sim
def test_collect_in_the_real_simulator_then_validate_and_info(tmp_path: Path):
    ds = tmp_path / "ds"
    p = run("collect", "--task", "stack_cube", "--episodes", "3", "--out", str(ds), "--teacher-noise", "0.3",
            "--no-progress")
    assert p.returncode == 0, p.stderr
    assert "kept" in p.stdout and "seconds per round" in p.stdout
    eps = list(rmdata.iter_episodes(ds))
    assert 2 <= len(eps) <= 3 and all(ep.meta.success for ep in eps)
    # with a noisy teacher the annotator hints, and the kept dialogues carry the hints as self-talk
    hints = [r.hint for ep in eps for r in ep.rounds if r.hint]
    assert any(hint_kind(h) not in GENERIC_KINDS for h in hints), hints  # a hint that names a problem, not praise
    assistant = [m.text for ep in eps for m in ep.folded if m.role == "assistant"]
    assert all(t.startswith("<think>\n") for t in assistant)  # the base prompt's format survives the fold
    # Each hint's self-talk form (the scripted annotator writes one for every hint) is the first line of the
    # reasoning, the hint as typed is kept in the round and the unfolded dialogue.
    folded = [r.hint_self_talk for ep in eps for r in ep.rounds if r.hint]
    assert all(folded) and len(folded) == len(hints)
    opened = [t for t in assistant if t.split("\n")[1] in folded]
    assert len(opened) == len(folded) and all(any(t.startswith(f"<think>\n{h}\n") for t in opened) for h in folded)
    for ep in eps:
        assert ep.meta.task == "stack_cube" and ep.meta.env_id == "RmStackCube-v1"
        assert ep.rounds[0].image is not None and ep.rounds[0].image.data[:2] == b"\xff\xd8"  # JPEG
        assert len(ep.folded) == len(ep.dialogue)
    assert run("validate", str(ds)).returncode == 0
    info = run("info", str(ds))
    assert "stack_cube" in info.stdout


@pytest.mark.sim
def test_a_kill_during_collection_loses_nothing_and_a_rerun_resumes(tmp_path: Path):
    ds = tmp_path / "ds"
    proc = subprocess.Popen(RMDATA + ["collect", "--episodes", "40", "--out", str(ds), "--no-progress"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while len(list(ds.glob("ep_*.mcap"))) < 2:
            assert proc.poll() is None, "collector ended early"
            assert time.monotonic() < deadline, "no episodes written in time"
            time.sleep(0.2)
        time.sleep(0.7)  # land the kill somewhere inside the next episode
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finished = sorted(ds.glob("ep_*.mcap"))
    assert len(finished) >= 2
    for f in finished:  # every finished episode is intact
        ep = rmdata.load_episode(f)
        assert ep.meta.success
    report = store.validate_path(ds)
    assert report.ok, report.problems
    # whatever the kill interrupted is a hidden partial file, never an episode-looking name
    assert all(p.name.startswith(".") and p.name.endswith(".partial") for p in ds.iterdir() if p.is_file()
               and not p.name.startswith("ep_"))
    seeds_before = {ep.meta.seed for ep in rmdata.iter_episodes(ds)}
    p = run("collect", "--episodes", "1", "--out", str(ds), "--no-progress")
    assert p.returncode == 0, p.stderr
    assert "of 1 episodes" in p.stdout and "resumed: seeds" in p.stdout, p.stdout  # one new seed attempted
    after = list(rmdata.iter_episodes(ds))
    assert len(after) == len(finished) + (1 if "kept 1 of 1" in p.stdout else 0)
    new = [ep for ep in after if ep.meta.seed not in seeds_before]
    assert len(new) <= 1 and all(int(ep.meta.episode_id.split("_")[1]) > len(finished) for ep in new)
    for f in finished:
        assert f.exists()


@pytest.fixture(scope="module")
def doctor() -> dict[str, subprocess.CompletedProcess]:
    """``rmdata doctor`` run once per setting for the module, all three at once (each takes seconds, much of it
    waiting on the renderers' start-up): as is, without a Vulkan driver, and with a MuJoCo that needs a display."""
    no_display = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    # GLFW needs a display, which a CI machine has not: MetaWorld cannot render, and doctor says why.
    settings = {"as is": None, "no vulkan": dict(os.environ, VK_ICD_FILENAMES="/nonexistent/icd.json"),
                "mujoco glfw": dict(no_display, MUJOCO_GL="glfw")}
    procs = {name: subprocess.Popen(RMDATA + ["doctor"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    env=env, stdin=subprocess.DEVNULL) for name, env in settings.items()}
    done = {}
    try:
        for name, proc in procs.items():
            out, err = proc.communicate(timeout=300)
            done[name] = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return done


@pytest.mark.sim
def test_a_missing_renderer_says_what_to_install(doctor):
    p = doctor["no vulkan"]
    assert p.returncode == 3, (p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    assert "mesa-vulkan-drivers" in p.stderr and "scripts/setup.sh" in p.stderr


@pytest.mark.sim
def test_doctor_checks_both_renderers(doctor):
    p = doctor["as is"]
    assert p.returncode == 0, (p.stdout, p.stderr)
    assert "MuJoCo" in p.stdout and "mw_close_drawer" in p.stdout
    assert "SAPIEN" in p.stdout and "stack_cube" in p.stdout


@pytest.mark.sim
def test_a_mujoco_without_offscreen_gl_says_what_to_set(doctor):
    p = doctor["mujoco glfw"]
    assert p.returncode == 3, (p.stdout, p.stderr)
    assert "MUJOCO_GL=egl" in p.stderr and "SAPIEN" not in p.stdout
