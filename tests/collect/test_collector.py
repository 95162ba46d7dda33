"""The collection loop on the deterministic fake simulator (behind the Simulator seam): fast, every branch."""

from __future__ import annotations

from pathlib import Path

import pytest

import rmdata
from rmdata.collect.annotators.base import NoAnnotator
from rmdata.collect.collector import run_collect
from rmdata.collect.config import CollectConfig
from rmdata.collect.episode import run_episode
from rmdata.collect.summary import CollectSummary, format_summary
from rmdata.collect.teachers.oracle import ScriptedTeacher
from rmdata.errors import ConfigError
from rmdata.records import Conversation
from rmdata.testing.fake_sim import FakeStackSim


class ScriptAnnotator:
    """Hints from a list, one per round (None = no hint)."""

    name = "list"

    def __init__(self, hints):
        self.hints = list(hints)

    def hint(self, ctx):
        return self.hints[ctx.round_index] if ctx.round_index < len(self.hints) else None

    def identity(self):
        return {"name": "list"}


class FlakyTeacher:
    """Answers garbage first (twice: the second a command that would create ``marker`` if it were ever run), then
    hands over to the oracle."""

    name = "flaky"

    def __init__(self, marker: Path):
        self.marker = marker
        self.inner = ScriptedTeacher()
        self.calls = 0
        self.seen: list[Conversation] = []

    def respond(self, conversation):
        self.calls += 1
        self.seen.append(conversation)
        if self.calls == 1:
            return "I think we should move.\nACTION: np.array([0.1, 0.2])"
        if self.calls == 2:
            return f"ACTION: __import__('os').system('touch {self.marker}')"
        return self.inner.respond(conversation)

    def identity(self):
        return {"name": "flaky"}


def test_oracle_solves_fake_stack_and_episode_is_consistent():
    sim = FakeStackSim()
    ep = run_episode(sim, ScriptedTeacher(), NoAnnotator(), seed=3, max_rounds=15, episode_id="ep_x",
                     main_part="red cube")
    assert ep.meta.success
    assert 5 <= ep.meta.n_rounds <= 9
    assert [r.index for r in ep.rounds] == list(range(ep.meta.n_rounds))
    assert all(r.action is not None and r.parse_error is None for r in ep.rounds)
    # user / assistant alternate, one image per user turn
    assert [m.role for m in ep.dialogue] == ["user", "assistant"] * ep.meta.n_rounds
    assert all(m.n_images == 1 for m in ep.dialogue if m.role == "user")
    assert ep.rounds[0].user_text.startswith("Scene information:")
    assert "The task: stack the red cube on top of the green cube." in ep.rounds[0].user_text
    assert ep.rounds[-1].outcome.success


def test_hints_are_folded_into_the_next_assistant_turn():
    hints = [None, "Move over the cube first.", "We are doing good, continue."]
    ep = run_episode(FakeStackSim(), ScriptedTeacher(), ScriptAnnotator(hints), seed=1, max_rounds=15,
                     episode_id="ep_x", main_part="red cube")
    assert ep.meta.success
    # the hint given after round 1 opens round 2's user turn (unfolded) ...
    assert ep.rounds[2].hint == "Move over the cube first."
    assert ep.dialogue[4].text.endswith("Move over the cube first.")
    # ... and the folded dialogue moves it into round 2's assistant turn
    assert "Move over the cube first." not in ep.folded[4].text
    assert ep.folded[5].text.startswith("<think>\nMove over the cube first.\n")
    assert ep.folded[7].text.startswith("<think>\nWe are doing good, continue.\n")
    assert not any(m.hint for m in ep.folded)


def test_parse_failures_go_back_to_the_teacher_as_feedback(tmp_path: Path):
    marker = tmp_path / "pwned"
    teacher = FlakyTeacher(marker)
    ep = run_episode(FakeStackSim(), teacher, NoAnnotator(), seed=0, max_rounds=15, episode_id="ep_x",
                     main_part="red cube")
    assert ep.meta.success
    assert ep.rounds[0].parse_error and "has 2 numbers" in ep.rounds[0].parse_error
    assert ep.rounds[0].outcome is None
    assert ep.rounds[1].parse_error and "no [...] list" in ep.rounds[1].parse_error
    # the second user turn tells the teacher what was wrong with the first answer
    second_user = teacher.seen[1].messages[-1].text
    assert second_user.startswith("Your last answer could not be executed:")
    assert "10" in second_user
    assert not marker.exists()  # the command in the second answer was read as text, never run


def test_collect_keeps_successes_resumes_and_never_clobbers(tmp_path: Path):
    out = tmp_path / "ds"
    cfg = CollectConfig(task="stack_cube", episodes=3, out=out, progress=False)
    s1 = run_collect(cfg, sim=FakeStackSim(), teacher=ScriptedTeacher(), annotator=NoAnnotator())
    assert (s1.attempted, s1.kept) == (3, 3)
    files = sorted(p.name for p in out.glob("*.mcap"))
    assert files == ["ep_000001.mcap", "ep_000002.mcap", "ep_000003.mcap"]
    before = {p.name: p.read_bytes() for p in out.glob("*.mcap")}
    s2 = run_collect(cfg, sim=FakeStackSim(), teacher=ScriptedTeacher(), annotator=NoAnnotator())
    assert s2.skipped_seeds == [0, 1, 2]
    assert sorted(p.name for p in out.glob("*.mcap"))[3:] == ["ep_000004.mcap", "ep_000005.mcap", "ep_000006.mcap"]
    assert all(out.joinpath(n).read_bytes() == b for n, b in before.items())
    seeds = [ep.meta.seed for ep in rmdata.iter_episodes(out)]
    assert seeds == [0, 1, 2, 3, 4, 5]
    assert not list(out.glob(".*.partial"))


def test_failed_episodes_are_dropped_or_kept_apart(tmp_path: Path):
    out = tmp_path / "ds"
    # a reach too short for the oracle: every episode fails
    cfg = CollectConfig(episodes=2, out=out, max_rounds=3, progress=False)
    s = run_collect(cfg, sim=FakeStackSim(reach=0.05), teacher=ScriptedTeacher(), annotator=NoAnnotator())
    assert (s.kept, s.failed_kept) == (0, 0)
    assert not list(out.rglob("*.mcap")) and not list(out.glob(".*.partial"))
    cfg.keep_failed = True
    s = run_collect(cfg, sim=FakeStackSim(reach=0.05), teacher=ScriptedTeacher(), annotator=NoAnnotator())
    assert s.failed_kept == 2
    failed = list(rmdata.iter_episodes(out, include_failed=True))
    assert len(failed) == 2 and not any(ep.meta.success for ep in failed)
    assert all(ep.rounds[0].outcome.status == "unreachable" for ep in failed)
    assert not list(rmdata.iter_episodes(out))


def test_min_hints_keeps_only_user_guided_episodes(tmp_path: Path):
    # Successful episodes with no hint: kept by default, not kept with --min-hints 1 (and not kept apart either).
    cfg = CollectConfig(episodes=2, out=tmp_path / "a", progress=False)
    assert run_collect(cfg, sim=FakeStackSim(), teacher=ScriptedTeacher(), annotator=NoAnnotator()).kept == 2
    cfg = CollectConfig(episodes=2, out=tmp_path / "b", progress=False, min_hints=1, keep_failed=True)
    s = run_collect(cfg, sim=FakeStackSim(), teacher=ScriptedTeacher(), annotator=NoAnnotator())
    assert (s.kept, s.failed_kept) == (0, 0) and not list((tmp_path / "b").rglob("*.mcap"))
    # With a hint in every episode, they are kept.
    hints = tmp_path / "hints.txt"
    hints.write_text("\nMove above the cube first.\n", encoding="utf-8")
    cfg = CollectConfig(episodes=2, out=tmp_path / "c", progress=False, min_hints=1, annotator="replay", hints=hints)
    assert run_collect(cfg, sim=FakeStackSim(), teacher=ScriptedTeacher()).kept == 2


@pytest.mark.parametrize("field,value,needle", [
    ("task", "fly_to_moon", "unknown task 'fly_to_moon'"),
    ("min_hints", -1, "--min-hints"),
    ("episodes", 0, "--episodes"),
    ("max_rounds", 0, "--max-rounds"),
    ("teacher_noise", 1.5, "--teacher-noise"),
    ("teacher", "gpt-9", "unknown teacher"),
    ("annotator", "robot", "unknown annotator"),
])
def test_bad_config_is_a_clear_error(tmp_path: Path, field, value, needle):
    cfg = CollectConfig(out=tmp_path / "ds", progress=False)
    setattr(cfg, field, value)
    with pytest.raises(ConfigError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        run_collect(cfg, sim=FakeStackSim() if field in ("task", "episodes", "max_rounds", "teacher_noise")
                    else FakeStackSim())


def test_unwritable_out_is_a_clear_error(tmp_path: Path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(ConfigError, match="cannot write to"):
        run_collect(CollectConfig(out=blocker / "ds", progress=False), sim=FakeStackSim())


class DeadTeacher:
    """A remote teacher whose server never answers: every call runs out of retries."""

    name = "dead"

    def respond(self, conversation):
        from rmdata.errors import TeacherError

        raise TeacherError("http://127.0.0.1:9/v1 (model m): connection refused after 3 attempts")

    def identity(self):
        return {"name": "dead"}


def test_a_teacher_that_gives_up_fails_the_episode_and_the_run_goes_on(tmp_path: Path):
    out = tmp_path / "ds"
    cfg = CollectConfig(episodes=2, out=out, keep_failed=True, progress=False)
    s = run_collect(cfg, sim=FakeStackSim(), teacher=DeadTeacher(), annotator=NoAnnotator())
    assert (s.attempted, s.kept, s.failed_kept) == (2, 0, 2)
    assert len(s.errors) == 2 and "connection refused" in s.errors[0]
    failed = list(rmdata.iter_episodes(out, include_failed=True))
    assert [ep.meta.seed for ep in failed] == [0, 1]
    assert all("connection refused" in ep.meta.failure and ep.meta.n_rounds == 0 for ep in failed)


def test_replay_annotator_feeds_hints_per_round_and_per_seed(tmp_path: Path):
    import json

    from rmdata.collect.annotators.registry import make_annotator

    f = tmp_path / "hints.json"
    f.write_text(json.dumps({"default": [None, "Move over the cube first."],
                             "by_seed": {"4": ["We are doing good, continue."]}}))
    ann = make_annotator("replay", hints=f)
    out = tmp_path / "ds"
    run_collect(CollectConfig(episodes=2, seed=3, out=out, progress=False), sim=FakeStackSim(),
                teacher=ScriptedTeacher(), annotator=ann)
    eps = {ep.meta.seed: ep for ep in rmdata.iter_episodes(out)}
    assert eps[3].rounds[2].hint == "Move over the cube first." and eps[3].rounds[1].hint is None
    assert eps[4].rounds[1].hint == "We are doing good, continue." and eps[4].rounds[2].hint is None
    assert eps[3].meta.annotator == {"name": "replay", "hints": "hints.json"}
    txt = tmp_path / "hints.txt"
    txt.write_text("\nGo up first.\n")
    assert make_annotator("replay", hints=txt).default == [None, "Go up first."]
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        make_annotator("replay", hints=bad)
    with pytest.raises(ConfigError, match="needs a hints file"):
        make_annotator("replay")


def test_the_summary_shows_the_cpu_slot_wait_only_when_there_was_one():
    s = CollectSummary(task="t", attempted=1, kept=1, rounds=2)
    s.timings.update(sim=0.2, teacher=4.0)
    assert "teacher 2.000" in format_summary(s) and "cpu_wait" not in format_summary(s)
    s.timings["cpu_wait"] = 0.1
    assert "cpu_wait 0.050" in format_summary(s)
