"""``rmdata audit`` and ``validate --strict``: real episode files written by the store, one crafted violation per
check. The test episodes come from make_test_episode, made consistent (a four-round pick with target lines) with
dataclasses.replace; each violation changes one round of that clean episode and must warn on its own check only."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rmdata.dialogue.folding import fold_hints
from rmdata.dialogue.reasoning import target_line
from rmdata.format.audit import (
    INFO,
    NA,
    PASS,
    WARN,
    AuditConfig,
    format_problem,
    run_audit,
    sentence_templates,
    strict_format_problems,
)
from rmdata.format.audit_text import takes_up_hint
from rmdata.format.store import FAILED_DIR, write_episode
from rmdata.records import IMAGE_MARKER, Episode, GoalPose, GripperPose, Message, Outcome
from rmdata.testing.episodes import make_scene, make_test_episode

RMDATA = [sys.executable, "-m", "rmdata"]
S = float(np.sqrt(0.5))
DOWN = [0.0, 0.0, -1.0]
ACROSS_HANDLE = [S, -S, 0.0]  # perpendicular to make_scene's handle, whose longitudinal axis is (x + y) / sqrt2
ALONG_HANDLE = [S, S, 0.0]
CHECKS = ["files", "format", "target", "below_table", "grasp_axis", "standalone", "axis_jumps", "size_jumps",
          "generic_hints", "mistake_named", "praise_after_mistake", "unhinted_mistakes", "hint_taken_up",
          "hint_echo", "hint_truth", "hint_voice", "mistake_variety", "statement_vs_table", "repeat_after_failure",
          "templates",
          "image_mentions"]


def answer(action: GoalPose, stated_position=None, hint: str | None = None) -> str:
    """A faithful answer; one that opens a hinted round quotes its hint."""
    p = action.position if stated_position is None else stated_position
    think = "\n".join([*([f'The hint says: "{hint}"'] if hint else []),
                       "Scene analysis: the task is to pick up the part.",
                       "The gripper points down, so the part can be taken from above.",
                       target_line(p, action.longitudinal, action.binormal, action.gripper)])
    return f"<think>\n{think}\n</think>\n<answer>\nACTION: np.array([...])\n</answer>"


def rebuild(ep: Episode, rounds: list) -> Episode:
    """The dialogue and its folded form again, from the rounds' hints and answers."""
    dialogue: list[Message] = []
    for r in rounds:
        user = f"{IMAGE_MARKER} Round {r.index}: where next?" + (f" {r.hint}" if r.hint else "")
        dialogue += [Message("user", user, r.hint), Message("assistant", r.assistant_text)]
    rounds = [replace(r, user_text=m.text) for r, m in zip(rounds, dialogue[::2], strict=True)]
    return replace(ep, rounds=tuple(rounds), dialogue=tuple(dialogue), folded=fold_hints(dialogue))


def clean_episode(episode_id: str = "ep_000001", part: str = "mug/handle", task: str = "pick_handle") -> Episode:
    """Above the part, down to it, close in place, lift: every rule kept, a target line in every turn."""
    base = make_test_episode(4, episode_id=episode_id, task=task)
    scene = make_scene(0.0)
    x, y, z = scene.part(part).center
    binormal = ACROSS_HANDLE if part == "mug/handle" else [0.0, 1.0, 0.0]
    plan = [([x, y, z + 0.1], 0), ([x, y, z], 0), ([x, y, z], 1), ([x, y, z + 0.15], 1)]
    hints = {1: f"Lower onto the {part} now."}
    gripper, rounds = scene.gripper, []
    for r, (position, grip) in zip(base.rounds, plan, strict=True):
        action = GoalPose(position, DOWN, binormal, grip)
        rounds.append(replace(
            r, scene=replace(scene, gripper=gripper), hint=hints.get(r.index), action=action, parse_error=None,
            feedback=None, assistant_text=answer(action, hint=hints.get(r.index)),
            outcome=Outcome("reached", 0.001, 0.5, 40, bool(grip), r.index == 3)))
        gripper = GripperPose(position, DOWN, binormal, closed=bool(grip), opening=0.0 if grip else 0.08)
    return rebuild(base, rounds)


def with_round(ep: Episode, i: int, **changes) -> Episode:
    """``ep`` with round ``i`` changed; a new action gets a faithful answer unless the change gives one."""
    rounds = list(ep.rounds)
    r = replace(rounds[i], **changes)
    if ("action" in changes or "hint" in changes) and "assistant_text" not in changes:
        r = replace(r, assistant_text=answer(r.action, hint=r.hint))
    rounds[i] = r
    return rebuild(ep, rounds)


def dataset(tmp_path: Path, *episodes: Episode, name: str = "ds") -> Path:
    ds = tmp_path / name
    for k, ep in enumerate(episodes):
        write_episode(ds, replace(ep, meta=replace(ep.meta, episode_id=f"ep_{k + 1:06d}")))
    return ds


def audit(ds: Path, **kw):
    return run_audit(AuditConfig(path=ds, **kw))


def warned(report) -> set[str]:
    return {c.key for c in report.checks if c.verdict == WARN}


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(RMDATA + list(args), capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)


# ------------------------------------------------------------------------------------------------ clean data
def test_a_clean_dataset_passes_every_check_that_applies(tmp_path):
    ds = dataset(tmp_path, clean_episode(), clean_episode(part="cube", task="pick_cube"))
    report = audit(ds)
    assert [c.key for c in report.checks] == CHECKS
    assert warned(report) == set(), report.to_json()
    for key in ("files", "format", "target", "below_table", "grasp_axis", "standalone", "axis_jumps", "size_jumps",
                "generic_hints", "hint_taken_up"):
        assert report.check(key).verdict == PASS, report.check(key)
    for key in ("mistake_named", "praise_after_mistake", "unhinted_mistakes", "repeat_after_failure"):
        assert report.check(key).verdict == NA, report.check(key)
    assert report.check("templates").verdict == INFO  # too few sentences to judge
    assert report.check("format").measured == 1.0 and report.check("format").counts["of"] == 8
    assert report.check("target").counts == {"flagged": 0, "of": 8, "actions": 8, "no_target": 0}
    grasp = report.check("grasp_axis")  # the handle is elongated and checked; the cube is not
    assert grasp.counts["of"] == 1 and grasp.counts["grasps"] == 2 and grasp.counts["worst_angle_deg"] == \
        pytest.approx(90.0)
    jumps = report.check("axis_jumps")  # 2 parts x 3 round pairs x 2 episodes, all still; one part elongated
    assert (jumps.counts["all_of"], jumps.counts["of"]) == (12, 6)
    assert report.exit_code == 0 and (report.episodes, report.rounds, report.files) == (2, 8, 2)
    assert [(t.task, t.episodes, t.rounds, t.success_share, t.teacher_mistakes) for t in report.tasks] == \
        [("pick_cube", 1, 4, 1.0, 0), ("pick_handle", 1, 4, 1.0, 0)]


def test_the_raw_test_episode_breaks_the_format_and_states_no_target(tmp_path):
    report = audit(dataset(tmp_path, make_test_episode(3)))
    assert report.check("format").verdict == WARN and report.check("format").measured == 0.0
    assert report.check("target").verdict == NA and report.check("target").detail.startswith("no turn states")


# ------------------------------------------------------------------------------------------------ one violation each
def _missing_think(ep):
    return with_round(ep, 2, assistant_text="I close the gripper. ACTION: np.array([...])")


def _target_off(ep):
    a = ep.rounds[1].action
    return with_round(ep, 1, assistant_text=answer(a, stated_position=a.position + [0.003, 0.0, 0.0],
                                                    hint=ep.rounds[1].hint))


def _below_table(ep):
    a = ep.rounds[1].action
    return with_round(ep, 1, action=replace(a, position=a.position - [0.0, 0.0, 0.07]))


def _grasp_along(ep):
    return with_round(ep, 2, action=replace(ep.rounds[2].action, binormal=ALONG_HANDLE))


def _close_moves(ep):
    a = ep.rounds[2].action
    return with_round(ep, 2, action=replace(a, position=a.position + [0.0, 0.0, 0.03]))


def _axis_jump(ep):
    r = ep.rounds[2]
    cube = r.scene.part("cube")
    turned = replace(cube, longitudinal=[0.0, 1.0, 0.0], binormal=[1.0, 0.0, 0.0])
    parts = tuple(turned if p.name == "cube" else p for p in r.scene.parts)
    return with_round(ep, 2, scene=replace(r.scene, parts=parts))


def _handle_axis_jump(ep):
    # In the last round, so that no grasp is judged against the turned axis.
    r = ep.rounds[3]
    handle = r.scene.part("mug/handle")
    turned = replace(handle, longitudinal=ACROSS_HANDLE, binormal=[-S, -S, 0.0])
    parts = tuple(turned if p.name == "mug/handle" else p for p in r.scene.parts)
    return with_round(ep, 3, scene=replace(r.scene, parts=parts))


def _size_jump(ep):
    r = ep.rounds[2]
    cube = r.scene.part("cube")
    parts = tuple(replace(cube, size=cube.size + 0.01) if p.name == "cube" else p for p in r.scene.parts)
    return with_round(ep, 2, scene=replace(r.scene, parts=parts))


def _praise_after_mistake(ep):
    ep = with_round(ep, 1, teacher_mistake="too_low")
    return with_round(ep, 2, hint="We are doing good, continue.")


def _hint_ignored(ep):
    return with_round(ep, 1, assistant_text=answer(ep.rounds[1].action))  # the same answer, as if unhinted


def _hint_echoed(ep):
    # The quote inside a longer sentence survives folding, so the folded turn speaks of a hint it no longer has.
    r = ep.rounds[1]
    text = answer(r.action).replace("Scene analysis:", f'I take "{r.hint}" as my cue. Scene analysis:')
    return with_round(ep, 1, assistant_text=text)


def _repeat_after_unreachable(ep):
    ep = with_round(ep, 1, outcome=replace(ep.rounds[1].outcome, status="unreachable", success=False))
    return with_round(ep, 2, action=ep.rounds[1].action)


@pytest.mark.parametrize("make, expected", [
    (_missing_think, {"format"}),
    (_target_off, {"target"}),
    (_below_table, {"below_table"}),
    (_grasp_along, {"grasp_axis"}),
    (_close_moves, {"standalone"}),
    (_handle_axis_jump, {"axis_jumps"}),
    (_size_jump, {"size_jumps"}),
    # The praise is also one of only three hints in the two episodes: a third of all hints are generic.
    (_praise_after_mistake, {"mistake_named", "praise_after_mistake", "generic_hints"}),
    (_repeat_after_unreachable, {"repeat_after_failure"}),
    (_hint_ignored, {"hint_taken_up"}),
    (_hint_echoed, {"hint_echo"}),
], ids=lambda x: getattr(x, "__name__", "")[1:] if callable(x) else "")
def test_each_check_flags_its_violation(tmp_path, make, expected):
    report = audit(dataset(tmp_path, clean_episode(), make(clean_episode())))
    assert warned(report) == expected, report.to_json()
    assert report.exit_code == 1
    for key in expected:
        c = report.check(key)
        assert c.examples and all(e.startswith("ep_000002.mcap") for e in c.examples), c


def test_the_flagged_values_are_measured(tmp_path):
    r = audit(dataset(tmp_path, _target_off(clean_episode()), _grasp_along(clean_episode()),
                      _close_moves(clean_episode())))
    assert r.check("target").counts["flagged"] == 1 and "3.0 mm off" in r.check("target").examples[0]
    grasp = r.check("grasp_axis")
    assert grasp.counts["flagged"] == 1 and grasp.counts["worst_angle_deg"] == pytest.approx(0.0, abs=1e-6)
    assert "3.0 cm" in r.check("standalone").examples[0]
    cube, handle = (audit(dataset(tmp_path, make(clean_episode()), name=make.__name__)).check("axis_jumps")
                    for make in (_axis_jump, _handle_axis_jump))
    # A cube's axes may turn (they are not determined by its shape): counted, not judged.
    assert (cube.counts["all"], cube.counts["count"], cube.verdict) == (2, 0, PASS)
    assert (handle.counts["all"], handle.counts["count"]) == (1, 1) and "mug/handle turned 90" in \
        handle.examples[0]


def test_a_target_within_rounding_agrees_and_a_wrong_gripper_does_not(tmp_path):
    a = clean_episode().rounds[1].action
    hint = clean_episode().rounds[1].hint
    close_enough = with_round(clean_episode(), 1, assistant_text=answer(a, stated_position=a.position + 0.0014,
                                                                        hint=hint))
    assert warned(audit(dataset(tmp_path, close_enough))) == set()
    wrong_grip = with_round(clean_episode(), 1, assistant_text=answer(replace(a, gripper=1), hint=hint))
    report = audit(dataset(tmp_path, wrong_grip, name="grip"))
    assert warned(report) == {"target"} and "gripper differs" in report.check("target").examples[0]


def test_a_named_mistake_passes_and_an_unhinted_one_is_counted(tmp_path):
    named = with_round(with_round(clean_episode(), 1, teacher_mistake="too_low"), 2,
                       hint="You are too low: the fingers would hit the table.")
    silent = with_round(clean_episode(), 2, teacher_mistake="off_y")
    report = audit(dataset(tmp_path, named, silent))
    assert report.check("mistake_named").verdict == WARN  # 1 of 2 named: below 90 %
    assert report.check("mistake_named").measured == 0.5
    assert report.check("praise_after_mistake").verdict == PASS
    unhinted = report.check("unhinted_mistakes")
    assert unhinted.verdict == INFO and unhinted.counts["flagged"] == 1
    assert [t.teacher_mistakes for t in report.tasks] == [2]
    only_named = audit(dataset(tmp_path, named, name="named"))
    assert only_named.check("mistake_named").verdict == PASS


def test_a_malformed_file_is_reported_and_skipped(tmp_path):
    ds = dataset(tmp_path, clean_episode(), clean_episode())
    (ds / "ep_000003.mcap").write_text("not an mcap file")
    report = audit(ds)
    assert report.episodes == 2 and report.files == 3
    assert [u.file for u in report.unreadable] == ["ep_000003.mcap"]
    assert warned(report) == {"files"} and report.check("files").examples[0].startswith("ep_000003.mcap")


def test_failed_episodes_are_audited_only_when_asked(tmp_path):
    ds = dataset(tmp_path, clean_episode())
    write_episode(ds / FAILED_DIR, replace(_below_table(clean_episode("ep_000002")),
                                           meta=replace(clean_episode().meta, episode_id="ep_000002",
                                                        success=False)))
    assert warned(audit(ds)) == set()
    report = audit(ds, include_failed=True)
    assert warned(report) == {"below_table"} and report.episodes == 2
    assert report.check("below_table").examples[0].startswith(f"{FAILED_DIR}/ep_000002.mcap")
    assert report.tasks[0].success_share == 0.5


def test_the_templates_warn_when_few_cover_most_sentences(tmp_path):
    report = audit(dataset(tmp_path, clean_episode()), template_min_sentences=10)
    t = report.check("templates")
    assert t.verdict == WARN and t.measured == 1.0
    # Three sentences in each of four turns, plus the one hint folded in (folding drops the answer's quote of it);
    # the target lines differ only in the gripper word.
    assert t.counts["sentences"] == 13 and t.counts["templates"] == 5 and t.counts["half_cover"] == 2


@pytest.mark.parametrize("hint, counted", [
    ("Lower onto the mug/handle now.", 1),  # an order
    ("You are 3 cm too high above the mug/handle.", 1),  # spoken to someone
    ("I am 3 cm too high above the mug/handle, so I go lower.", 0),  # the model's own voice
])
def test_hint_voice_counts_folded_hint_lines_in_the_annotators_voice(tmp_path, hint, counted):
    ep = with_round(clean_episode(), 1, hint=hint)
    row = next(c for c in audit(dataset(tmp_path, ep)).checks if c.key == "hint_voice")
    assert row.verdict == INFO and row.counts["count"] == counted and row.counts["of"] == 1
    assert len(row.examples) == counted and (not counted or hint in row.examples[0])


def test_text_helpers():
    assert format_problem("  <think>a\nb</think>\n\n<answer>ACTION: x</answer>\n") is None
    assert format_problem("<think>a</think>") == "no <answer> block"
    assert format_problem("x <think>a</think><answer>b</answer>") is not None
    assert format_problem("<think>a</think><answer>b</answer> more") is not None
    assert format_problem("<think>a<answer>b</answer>") == "<think> is never closed"
    assert sentence_templates("The red cube is at [0.100, -0.2, 3e-3]. Move 0.05 m up!\nDone") == \
        ["the red cube is at [#].", "move # m up!", "done"]
    hint = "You are 3.5 cm off in y."
    assert takes_up_hint('<think>\nThe hint says: "You are 3.5 cm  off in y."\n</think><answer>x</answer>', hint)
    assert takes_up_hint("<think>As you said, I move 3.5 cm in y.</think><answer>x</answer>", hint)
    assert not takes_up_hint("<think>The cube is at [0, 0, 0].</think><answer>x</answer>", hint)
    assert not takes_up_hint("<think>I ignore it.</think><answer>You are 3.5 cm off in y.</answer>", hint)


# ------------------------------------------------------------------------------------------------ command line
@pytest.mark.proc
def test_json_output_parses_and_has_the_keys(tmp_path):
    ds = dataset(tmp_path, clean_episode(), _close_moves(clean_episode()))
    p = run("audit", str(ds), "--json")
    assert p.returncode == 1, p.stderr
    out = json.loads(p.stdout)
    assert set(out) == {"path", "include_failed", "verdict", "exit_code", "files", "episodes", "rounds",
                        "unreadable", "checks", "tasks"}
    assert out["verdict"] == "WARN" and out["exit_code"] == 1 and out["episodes"] == 2
    assert [c["key"] for c in out["checks"]] == CHECKS
    for c in out["checks"]:
        assert set(c) == {"key", "title", "verdict", "value", "threshold", "measured", "limit", "detail", "counts",
                          "examples"}
    standalone = next(c for c in out["checks"] if c["key"] == "standalone")
    assert standalone["verdict"] == "WARN" and standalone["measured"] == 1.0 and standalone["limit"] == 0.0
    assert set(out["tasks"][0]) == {"task", "episodes", "rounds", "successes", "success_share", "teacher_mistakes"}


@pytest.mark.proc
def test_audit_exit_codes_and_table(tmp_path):
    clean = dataset(tmp_path, clean_episode(), name="clean")
    p = run("audit", str(clean))
    assert p.returncode == 0, p.stdout + p.stderr
    assert "grasp_axis" in p.stdout and "PASS" in p.stdout and "pick_handle" in p.stdout and "WARN" not in p.stdout
    bad = dataset(tmp_path, _repeat_after_unreachable(clean_episode()), name="bad")
    p = run("audit", str(bad))
    assert p.returncode == 1 and "WARN" in p.stdout and "ep_000001.mcap rounds 1-2" in p.stdout, p.stdout
    for missing in (tmp_path / "missing", clean / "ep_000001.mcap"):
        p = run("audit", str(missing))
        assert p.returncode == 2 and "Traceback" not in p.stderr and str(missing) in p.stderr
    p = run("audit", "--help")
    assert p.returncode == 0 and all(key in p.stdout for key in CHECKS)


@pytest.mark.proc
def test_validate_strict_fails_on_a_format_violation_and_plain_validate_does_not(tmp_path):
    ds = dataset(tmp_path, clean_episode(), _missing_think(clean_episode()))
    assert run("validate", str(ds)).returncode == 0
    p = run("validate", "--strict", str(ds))
    assert p.returncode == 1, p.stdout + p.stderr
    assert "ep_000002.mcap: assistant turn 2 (round 2)" in p.stdout and "ep_000001.mcap:" not in p.stdout
    assert run("validate", "--strict", str(ds / "ep_000001.mcap")).returncode == 0
    assert run("validate", "--strict", str(ds / "ep_000002.mcap")).returncode == 1
    assert [(Path(v.file).name, v.turn, v.round_index, v.problem) for v in strict_format_problems(ds)] == \
        [("ep_000002.mcap", 2, 2, "no <think> block")]
    clean = dataset(tmp_path, clean_episode(), name="clean")
    assert run("validate", "--strict", str(clean)).returncode == 0


@pytest.mark.proc
def test_several_folders_are_audited_together_and_an_empty_one_is_refused(tmp_path):
    a = dataset(tmp_path, clean_episode(), name="a")
    b = dataset(tmp_path, _below_table(clean_episode()), name="b")
    report = run_audit(AuditConfig(path=a, also=(b,)))
    assert report.episodes == 2 and warned(report) == {"below_table"}
    assert report.check("below_table").examples[0].startswith("b/ep_000001.mcap")
    empty = tmp_path / "empty"
    empty.mkdir()
    p = run("audit", str(a), str(empty))
    assert p.returncode == 2 and "holds no episodes" in p.stderr and "Traceback" not in p.stderr
    assert run("audit", str(a), str(b)).returncode == 1


def test_a_fist_closed_high_above_an_elongated_part_is_no_grasp_of_it(tmp_path):
    ep = clean_episode()
    r = ep.rounds[2]
    high = r.scene.part("mug/handle").center + [0.0, 0.0, 0.2]
    fist = GoalPose(high, DOWN, ALONG_HANDLE, 1)  # along the handle, but 20 cm over it: closing a drawer's fist
    ep = with_round(ep, 2, action=fist, scene=replace(r.scene, gripper=GripperPose(high, DOWN, ALONG_HANDLE, False)))
    grasp = audit(dataset(tmp_path, ep)).check("grasp_axis")
    assert grasp.verdict == NA and "no grasp of an elongated part (1 grasps)" in grasp.detail
    low = with_round(ep, 2, action=replace(fist, position=high - [0.0, 0.0, 0.2]))  # at the handle: judged
    assert audit(dataset(tmp_path, low, name="low")).check("grasp_axis").counts["flagged"] == 1


def test_the_same_place_with_the_fingers_turned_is_no_repeat(tmp_path):
    ep = _repeat_after_unreachable(clean_episode())
    a = ep.rounds[2].action
    turned = with_round(ep, 2, action=replace(a, binormal=np.array(ALONG_HANDLE)))  # 90 degrees from the last one
    report = audit(dataset(tmp_path, ep, name="same"))
    assert report.check("repeat_after_failure").counts["flagged"] == 1
    assert audit(dataset(tmp_path, turned, name="turned")).check("repeat_after_failure").counts["flagged"] == 0
