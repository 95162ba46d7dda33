"""Replay of recorded episodes (rmdata.collect.replay): the comparison on hand-made scenes and the options on the fake
simulator (fast), then the end-to-end path on the real simulators, one ManiSkill3 and one MetaWorld task, with
episodes collected here by the scripted teacher."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rmdata.collect.annotators.base import NoAnnotator
from rmdata.collect.collector import run_collect
from rmdata.collect.config import CollectConfig
from rmdata.collect.episode import run_episode
from rmdata.collect.replay import (
    DEFAULT_TOLERANCE_DEG,
    DEFAULT_TOLERANCE_MM,
    ReplayConfig,
    compare_scenes,
    replay_episode,
)
from rmdata.collect.teachers.oracle import ScriptedTeacher
from rmdata.errors import ConfigError, EpisodeFormatError
from rmdata.format import store
from rmdata.records import Part, SceneInfo
from rmdata.sim.tasks import get_task
from rmdata.testing.episodes import as_plain, make_scene, make_test_episode
from rmdata.testing.fake_sim import FakeStackSim
from rmdata.version import __version__

TAMPER = np.array([0.05, 0.0, 0.0])  # m: what the tampered round's goal is moved by


class GarbleFirstTeacher:
    """The scripted teacher, except that its first answer holds no ACTION (the round executes nothing)."""

    name = "garble-first"

    def __init__(self):
        self.inner, self.calls = ScriptedTeacher(), 0

    def respond(self, conversation):
        self.calls += 1
        return "Let me look at the scene first." if self.calls == 1 else self.inner.respond(conversation)

    def identity(self):
        return {"name": self.name}


def _digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _write(directory: Path, episode) -> Path:
    return store.write_episode(directory, episode)


def _tampered(episode, k: int, episode_id: str):
    """The episode with round k's recorded goal moved by TAMPER (its text left as it was)."""
    r = episode.rounds[k]
    moved = replace(r, action=replace(r.action, position=r.action.position + TAMPER))
    rounds = episode.rounds[:k] + (moved,) + episode.rounds[k + 1:]
    return replace(episode, rounds=rounds, meta=replace(episode.meta, episode_id=episode_id))


# ------------------------------------------------------------------------------------------------ the comparison
def test_compare_scenes_measures_millimetres_and_degrees():
    a = make_scene()
    assert compare_scenes(a, a) == compare_scenes(a, make_scene())  # equal tables: all zero, nothing mismatched
    zero = compare_scenes(a, a)
    assert (zero.scene_mm, zero.scene_deg, zero.gripper_mm, zero.gripper_deg, zero.mismatches) == (0, 0, 0, 0, ())
    d = compare_scenes(a, make_scene(0.01))  # every centre and the gripper 1 cm further along one axis
    assert d.scene_mm == pytest.approx(10.0) and d.gripper_mm == pytest.approx(10.0) and d.scene_deg == 0.0
    # the cube turned 3 degrees about z, the gripper closed: degrees, and a mismatch no tolerance absorbs
    c = np.radians(3.0)
    cube = a.parts[0]
    turned = replace(cube, longitudinal=[np.cos(c), np.sin(c), 0], binormal=[np.sin(c), -np.cos(c), 0])
    b = SceneInfo((turned, a.parts[1]), replace(a.gripper, closed=True))
    d = compare_scenes(a, b)
    assert d.scene_deg == pytest.approx(3.0) and d.scene_mm == 0.0
    assert d.mismatches == ("the gripper is closed, recorded open",)
    # a flipped axis is a different table row: 180 degrees
    flipped = SceneInfo((replace(cube, normal=-cube.normal), a.parts[1]), a.gripper)
    assert compare_scenes(a, flipped).scene_deg == pytest.approx(180.0)
    extra = Part("plate", [0, 0, 0], [0.1, 0.1, 0.01], [1, 0, 0], [0, 0, 1], [0, -1, 0])
    d = compare_scenes(a, SceneInfo((a.parts[1], extra), a.gripper))
    assert d.mismatches == ("part 'cube' is missing from the replayed table",
                            "part 'plate' is not in the recorded table")


# ------------------------------------------------------------------------------------------------ options, fast
@pytest.fixture
def fake_episode(tmp_path: Path) -> Path:
    ep = run_episode(FakeStackSim(), ScriptedTeacher(), NoAnnotator(), seed=3, max_rounds=15, episode_id="ep_000001",
                     main_part="red cube")
    assert ep.meta.success
    return _write(tmp_path / "src", ep)


def test_replay_on_the_fake_simulator_reproduces_and_reports(fake_episode: Path):
    rep = replay_episode(ReplayConfig(fake_episode, check=True), sim=FakeStackSim())
    assert rep.ok and rep.first_diverging_round is None and rep.warnings == ()
    assert len(rep.rounds) == store.read_meta(fake_episode).n_rounds
    assert all(r.executed and not r.diverged and r.image_matches for r in rep.rounds)
    assert (rep.max_mm, rep.max_deg) == (0.0, 0.0)
    d = json.loads(json.dumps(rep.to_dict()))
    assert d["ok"] and d["first_diverging_round"] is None and len(d["rounds"]) == len(rep.rounds)
    assert (d["tolerance_mm"], d["tolerance_deg"]) == (DEFAULT_TOLERANCE_MM, DEFAULT_TOLERANCE_DEG)
    text = rep.format()
    assert "first diverging round: none" in text and "reproduced" in text and "NOT" not in text
    # without --check: a plain replay, the success compared, no per-round table
    plain = replay_episode(ReplayConfig(fake_episode), sim=FakeStackSim())
    assert plain.rounds == () and plain.ok and plain.replayed_success


def test_a_round_without_action_executes_nothing(tmp_path: Path):
    ep = run_episode(FakeStackSim(), GarbleFirstTeacher(), NoAnnotator(), seed=2, max_rounds=15,
                     episode_id="ep_000001", main_part="red cube")
    assert ep.rounds[0].action is None and ep.meta.success
    rep = replay_episode(ReplayConfig(_write(tmp_path, ep), check=True), sim=FakeStackSim())
    assert rep.ok and [r.executed for r in rep.rounds] == [False] + [True] * (len(rep.rounds) - 1)


def test_a_tampered_round_diverges_on_the_fake_simulator(fake_episode: Path, tmp_path: Path):
    bad = _write(tmp_path / "bad", _tampered(store.load_episode(fake_episode), 1, "ep_000002"))
    rep = replay_episode(ReplayConfig(bad, check=True), sim=FakeStackSim())
    # round 1's scene was observed before its goal ran: round 2 is the first whose table differs, by the 5 cm
    assert rep.first_diverging_round == 2 and not rep.ok
    assert rep.rounds[2].gripper_mm == pytest.approx(50.0)
    assert any("round 1: the recorded action is not the one" in w for w in rep.warnings)
    assert "DIVERGED" in rep.format()


def test_render_never_overwrites(fake_episode: Path, tmp_path: Path):
    out = tmp_path / "rendered"
    cfg = ReplayConfig(fake_episode, render=True, out=out)
    first = replay_episode(cfg, sim=FakeStackSim())
    assert first.rendered == str(out / "ep_000001.mcap")
    before = _digest(out / "ep_000001.mcap")
    with pytest.raises(store.EpisodeExistsError):
        replay_episode(cfg, sim=FakeStackSim())
    assert _digest(out / "ep_000001.mcap") == before and not list(out.glob(".*.partial"))


@pytest.mark.parametrize("changes, needle", [
    ({"render": True}, "give its folder with --out"),
    ({"image_size": 128}, "they need --render"),
    ({"out": Path("elsewhere")}, "they need --render"),
    ({"render": True, "out": "SOURCE_DIR"}, "the source episode's folder"),
    ({"render": True, "out": Path("x"), "image_size": 8}, "--image-size must be between"),
    ({"tolerance_mm": -1.0}, "must be at least 0"),
])
def test_bad_options_are_config_errors(fake_episode: Path, changes, needle):
    if changes.get("out") == "SOURCE_DIR":
        changes = {**changes, "out": fake_episode.parent}
    with pytest.raises(ConfigError, match=needle):
        replay_episode(ReplayConfig(fake_episode, **changes))


def test_unreadable_files_and_unknown_tasks(tmp_path: Path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an episode")
    with pytest.raises(EpisodeFormatError, match="junk.mcap: not a valid rmdata episode"):
        replay_episode(ReplayConfig(junk, check=True))
    with pytest.raises(EpisodeFormatError, match="cannot read the file"):
        replay_episode(ReplayConfig(tmp_path / "missing.mcap"))
    unknown = _write(tmp_path / "ds", make_test_episode(task="fly_to_moon"))
    with pytest.raises(ConfigError, match="unknown task 'fly_to_moon'"):
        replay_episode(ReplayConfig(unknown, check=True))


# ------------------------------------------------------------------------------------------------ real simulators
SIM_TASKS = ("lift_cube", "mw_stack")  # one ManiSkill3 task, one MetaWorld task: the quickest each has
IMAGE_SIZE = 128  # collected at 128 px (quick), re-rendered at 96


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> dict[str, Path]:
    """One successful episode per task, collected here by the scripted teacher and annotator."""
    out = {}
    for task in SIM_TASKS:
        folder = tmp_path_factory.mktemp(task)
        summary = run_collect(CollectConfig(task=task, episodes=1, out=folder, max_rounds=10, progress=False,
                                            image_size=IMAGE_SIZE))
        assert summary.kept == 1, summary.errors
        out[task] = store.episode_files(folder)[0]
    # MetaWorld again, its first answer unparsed: round 1's table is read again from the reset's frame
    sim = get_task("mw_stack").make(image_size=IMAGE_SIZE)
    try:
        ep = run_episode(sim, GarbleFirstTeacher(), NoAnnotator(), seed=4, max_rounds=10, episode_id="ep_000001",
                         main_part="green cube")
    finally:
        sim.close()
    assert ep.meta.success and ep.rounds[0].action is None
    out["mw_stack, first round unparsed"] = _write(tmp_path_factory.mktemp("unparsed"), ep)
    return out


@pytest.mark.sim
@pytest.mark.parametrize("task", [*SIM_TASKS, "mw_stack, first round unparsed"])
def test_check_reproduces_every_round_exactly(recorded, task):
    path = recorded[task]
    before = _digest(path)
    rep = replay_episode(ReplayConfig(path, check=True))
    print(f"\n{rep.format()}")  # the measured differences, for -s
    assert rep.ok, rep.format()
    assert rep.warnings == ()  # same machine, same versions
    assert len(rep.rounds) == store.read_meta(path).n_rounds >= 4
    # The same process, machine and versions: bit-exact, tables and frames alike.
    assert (rep.max_mm, rep.max_deg) == (0.0, 0.0), rep.format()
    assert all(r.image_matches for r in rep.rounds)
    assert rep.recorded_success and rep.replayed_success
    assert _digest(path) == before


@pytest.mark.sim
@pytest.mark.parametrize("task", SIM_TASKS)
def test_a_tampered_round_is_reported_as_diverging(recorded, task, tmp_path: Path):
    # Round 1 is the scripted teacher's descent to the part (round 0 goes above it, round 2 closes the fingers).
    bad = _write(tmp_path, _tampered(store.load_episode(recorded[task]), 1, "ep_000009"))
    rep = replay_episode(ReplayConfig(bad, check=True))
    print(f"\n{rep.format()}")
    # Rounds 0 and 1 were observed before round 1's goal ran: they still match exactly. Round 2's table is the
    # first read after the moved goal: the gripper stands where the tampered goal sent it, 5 cm off.
    assert [r.diverged for r in rep.rounds[:2]] == [False, False]
    assert max(rep.rounds[1].scene_mm, rep.rounds[1].gripper_mm) == 0.0
    assert rep.first_diverging_round == 2 and not rep.ok
    assert rep.rounds[2].gripper_mm > 40.0
    assert any(w.startswith("round 1: the recorded action") for w in rep.warnings)


@pytest.mark.sim
@pytest.mark.parametrize("task", SIM_TASKS)
def test_render_writes_a_new_episode_with_new_frames(recorded, task, tmp_path: Path):
    path = recorded[task]
    before = _digest(path)
    out = tmp_path / "rendered"
    rep = replay_episode(ReplayConfig(path, render=True, image_size=96, out=out))
    assert rep.rendered == str(out / path.name) and rep.warnings == () and rep.replayed_success
    new, src = store.load_episode(rep.rendered), store.load_episode(path)
    assert all((r.image.width, r.image.height, r.image.format) == (96, 96, s.image.format)
               for r, s in zip(new.rounds, src.rounds, strict=True))
    assert all(r.image.data != s.image.data for r, s in zip(new.rounds, src.rounds, strict=True))
    assert new.dialogue == src.dialogue and new.folded == src.folded
    # Everything but the frames is the source's: scene tables, actions, outcomes; the meta says how they were made.
    strip = [as_plain(replace(r, image=None)) for r in new.rounds]
    assert strip == [as_plain(replace(r, image=None)) for r in src.rounds]
    assert new.meta.reset_kwargs["rendered"]["image_size"] == 96
    assert {k: v for k, v in new.meta.reset_kwargs.items() if k != "rendered"} == src.meta.reset_kwargs
    assert _digest(path) == before and not list(out.glob(".*.partial"))
    if task == "mw_stack":  # the new file replays as the source did (its recorded camera is still the source's)
        assert replay_episode(ReplayConfig(Path(rep.rendered), check=True)).ok


@pytest.mark.sim
def test_a_version_mismatch_is_a_warning(recorded, tmp_path: Path):
    src = store.load_episode(recorded["mw_stack"])
    old = replace(src, meta=replace(src.meta, episode_id="ep_000007", rmdata_version="0.0.9",
                                    env_version="metaworld 0.0.1, mujoco 2.0.0"))
    rep = replay_episode(ReplayConfig(_write(tmp_path, old), check=True))
    assert rep.ok  # a warning, not an error: the replay still ran, and here it still reproduces
    assert any("recorded with metaworld 0.0.1, mujoco 2.0.0, replayed with metaworld" in w for w in rep.warnings)
    assert any(f"recorded with rmdata 0.0.9, replayed with rmdata {__version__}" in w for w in rep.warnings)
    assert "warning: recorded with rmdata 0.0.9" in rep.format()


@pytest.mark.sim
@pytest.mark.proc
def test_the_cli_exits_0_when_reproduced_1_when_diverging_2_on_usage(recorded, tmp_path: Path):
    run = [sys.executable, "-m", "rmdata", "replay"]

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([*run, *args], capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)

    good = recorded["mw_stack"]
    p = cli(str(good), "--check", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["first_diverging_round"] is None
    bad = _write(tmp_path / "bad", _tampered(store.load_episode(good), 1, "ep_000009"))
    p = cli(str(bad), "--check")
    assert p.returncode == 1 and "first diverging round: 2" in p.stdout, p.stdout + p.stderr
    for args in ((str(good),), (str(good), "--render")):
        p = cli(*args)
        assert p.returncode == 2 and "Traceback" not in p.stderr and p.stderr
