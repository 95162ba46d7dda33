"""The audit's truth rows catch a planted defect of their kind and pass the faithful version; and the scripted
annotator's hints, over many mistakes, make no claim that the audit finds false."""

from __future__ import annotations

import random
from dataclasses import replace

import numpy as np
import pytest

from rmdata.collect.annotators.base import RoundContext
from rmdata.collect.annotators.scripted import ScriptedAnnotator
from rmdata.collect.teachers.oracle import ScriptedTeacher
from rmdata.dialogue.action import parse_action
from rmdata.dialogue.hints import claims
from rmdata.dialogue.prompt import first_prompt
from rmdata.format.audit import AuditConfig, run_audit
from rmdata.format.audit_rows import INFO, NA, PASS, WARN
from rmdata.format.audit_truth import TruthTally, claim_holds, truth_rows
from rmdata.format.store import write_episode
from rmdata.records import Conversation, GripperPose, Message, Outcome, Part, Round, SceneInfo
from rmdata.testing.episodes import make_test_episode

CUBE = Part("green cube", [0.05, 0.1, 0.02], [0.04, 0.04, 0.04], [1, 0, 0], [0, 0, 1], [0, -1, 0])
PLATE = Part("plate", [0.0, -0.1, 0.01], [0.19, 0.19, 0.02], [1, 0, 0], [0, 0, 1], [0, -1, 0])
REACHED = Outcome("reached", 0.001, 0.5, 40, False, False)


def _scene(gripper=(0.05, 0.1, 0.15), closed=False, cube=CUBE):
    return SceneInfo((cube, PLATE), GripperPose(gripper, [0, 0, -1], [0, 1, 0], closed))


def _round(index, scene, hint=None, self_talk=None, outcome=REACHED, mistake=None, text="ACTION: x"):
    return Round(index=index, user_text="u", image=None, scene=scene, hint=hint, assistant_text=text, action=None,
                 parse_error=None, outcome=outcome, hint_self_talk=self_talk, teacher_mistake=mistake)


def _judge(hint, after, before=None, outcome=REACHED):
    prev = _round(0, before or _scene(), outcome=outcome)
    r = _round(1, after, hint=hint)
    return [claim_holds(c, r, prev, hint)[0] for c in claims(hint)]


def test_an_offset_the_table_does_not_show_is_caught_and_a_true_one_passes():
    at_cube = _scene(gripper=(0.05, 0.1, 0.15))
    assert _judge("The gripper is 3.5 cm off in y from the green cube. Move over it.", at_cube) == [False]
    off = _scene(gripper=(0.05, 0.135, 0.15))
    assert _judge("The gripper is 3.5 cm off in y from the green cube. Move over it.", off) == [True]
    assert _judge("you are off in y by 3.5 cm, move over the green cube", off) == [True]  # a person's wording
    assert _judge("you are off in y by 1 cm, move over the green cube", off) == [False]


@pytest.mark.parametrize("hint, after, before, outcome, verdicts", [
    ("I misread the green cube's centre x as 0.100, but the table gives 0.050: 5.0 cm apart.", _scene(), None,
     REACHED, [True]),
    ("I misread the green cube's centre x as 0.100, but the table gives 0.020: 8.0 cm apart.", _scene(), None,
     REACHED, [False]),
    ("The gripper pushed the green cube: the green cube moved 2.0 cm.", _scene(cube=replace(CUBE, center=[0.07, 0.1,
     0.02])), None, REACHED, [True]),
    ("The gripper pushed the green cube: the green cube moved 2.0 cm.", _scene(), None, REACHED, [False]),
    ("The gripper could not reach that pose.", _scene(), None, REACHED, [False]),
    ("The gripper could not reach that pose.", _scene(), None, Outcome("unreachable", 0.1, 5, 40, False, False,
                                                                       "joint limit"), [True]),
    ("That fixed it: the gripper is right over the green cube now.", _scene(gripper=(0.1, 0.1, 0.15)), None,
     REACHED, [False]),
    ("I closed the gripper too early: the fingertips are at z = 0.150, 11.0 cm above the green cube's top at "
     "z = 0.040, so the fingers closed on nothing.", _scene(closed=True), None, REACHED, [True]),
    ("the table gives the green cube's height as 0.020 m", _scene(), None, REACHED, [False]),
])
def test_each_claim_is_re_derived_from_the_tables(hint, after, before, outcome, verdicts):
    assert _judge(hint, after, before, outcome) == verdicts


def _episode(hints, annotator="scripted", self_talk=None):
    ep = make_test_episode(3, with_hints=False)
    rounds = [replace(r, hint=hints.get(r.index), hint_self_talk=(self_talk or {}).get(r.index)) for r in ep.rounds]
    dialogue = []
    for r in rounds:
        dialogue += [Message("user", r.user_text + (f" {r.hint}" if r.hint else ""), r.hint, r.hint_self_talk),
                     Message("assistant", r.assistant_text)]
    return replace(ep, rounds=tuple(rounds), dialogue=tuple(dialogue), meta=replace(ep.meta, annotator={
        "name": annotator}))


def _rows(*episodes):
    t = TruthTally()
    for k, ep in enumerate(episodes):
        t.add(ep, f"ep{k}")
    return {row.key: row for row in truth_rows(t)}


def test_hint_voice_fails_scripted_hints_that_speak_to_someone_and_reports_a_persons():
    rows = _rows(_episode({2: "You read the cube wrong."}, self_talk={2: "I read the cube wrong."}))
    assert rows["hint_voice"].verdict == PASS
    rows = _rows(_episode({2: "You read the cube wrong."}))  # scripted, no self-talk: its line is the typed one
    assert rows["hint_voice"].verdict == WARN and "You read the cube wrong." in rows["hint_voice"].examples[0]
    rows = _rows(_episode({2: "you read the cube wrong"}, annotator="terminal"))
    assert rows["hint_voice"].verdict == INFO and rows["hint_voice"].counts["count"] == 1


def _mistakes(sizes, seed_tasks=None, round_index=0, seed=7300):
    """Episodes whose round ``round_index`` is an off_xy mistake of the given sizes (mm), each restating the cube that
    far off; with ``seed_tasks``, one task each, all at ``seed``; else each at a seed of its own."""
    out = []
    for k, mm in enumerate(sizes):
        text = (f"The green cube is centred at [{0.05 + mm / 1000:.3f}, 0.100, 0.020] with size (l, w, h) [0.040, "
                "0.040, 0.040]; its longitudinal axis is [1.000, 0.000, 0.000] and its normal axis is [0.000, 0.000, "
                "1.000].")
        ep = make_test_episode(2, with_hints=False, task=(seed_tasks or [f"task{k}"] * len(sizes))[k])
        rounds = list(ep.rounds)
        rounds[round_index] = replace(rounds[round_index], scene=_scene(), assistant_text=text,
                                      teacher_mistake="off_xy")
        out.append(replace(ep, rounds=tuple(rounds), meta=replace(ep.meta, seed=seed if seed_tasks else 100 + k)))
    return out


def test_mistake_variety_catches_one_stereotyped_size_and_a_schedule_set_by_the_seed():
    same = _rows(*_mistakes([35] * 6))["mistake_variety"]
    assert same.verdict == WARN and "1 distinct sizes of 6" in same.detail
    varied = _rows(*_mistakes([21, 35, 48, 27, 59, 33]))["mistake_variety"]
    assert varied.verdict == PASS, varied
    # Elsewhere in the dataset mistakes come at round 1; at seed 7300 eight tasks all first err at round 0 with
    # off_xy: far more than that schedule's rate (8 of 28) makes likely by chance. The seed sets the schedule.
    elsewhere = _mistakes(list(range(20, 40)), round_index=1)
    tasks = [f"t{k}" for k in range(8)]
    shared = _rows(*elsewhere, *_mistakes(list(range(40, 48)), seed_tasks=tasks))["mistake_variety"]
    assert shared.verdict == WARN and any("seed 7300: 8 of 8 tasks" in p for p in shared.examples), shared
    # Four of eight sharing it (the others at round 1, as everywhere else) is what chance gives: not flagged.
    half = _mistakes(list(range(40, 44)), seed_tasks=tasks[:4]) + _mistakes(
        list(range(44, 48)), seed_tasks=tasks[4:], round_index=1)
    assert _rows(*elsewhere, *half)["mistake_variety"].verdict == PASS
    assert _rows(_episode({}))["mistake_variety"].verdict == NA


def test_the_scripted_annotators_hints_make_no_false_claim_over_many_mistakes():
    # Mistakes made by the noisy oracle on random cube scenes; the move lands where the ACTION asked (the table
    # after it has the gripper there). Every claim of every hint, in both forms, holds in the audit's re-derivation.
    judged, kinds = 0, set()
    for i in range(120):
        rng = random.Random(i)
        cube = replace(CUBE, center=[rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.02])
        gp = cube.center + [rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), rng.choice([0.12, 0.14])]
        sc = _scene(gripper=tuple(gp), cube=cube)
        teacher = ScriptedTeacher(noise=1.0, seed=i)
        teacher.begin_episode(i)
        text = teacher.respond(Conversation((Message("user", first_prompt(sc, "stack the green cube on top of the "
                                                                           "plate")),)))
        if teacher.last_call["mistake"] is None:
            continue
        a = parse_action(text)
        after = SceneInfo(sc.parts, GripperPose(a.position, a.longitudinal, a.binormal, bool(a.gripper)))
        state = {"green cube": {"position": list(cube.center), "quat_wxyz": [1, 0, 0, 0]}, "flags": {}}
        ctx = RoundContext(task="t", instruction="stack the green cube on top of the plate", round_index=0, scene=sc,
                           assistant_text=text, action=a, parse_error=None, outcome=REACHED, state_before=state,
                           state_after=state, main_part="green cube", scene_after=after)
        h = ScriptedAnnotator(encourage=0.0).hint(ctx)
        assert h is not None and h.self_talk, (teacher.last_call, text)
        kinds.add(teacher.last_call["mistake"])
        prev, r = _round(0, sc), _round(1, after, hint=h.text, self_talk=h.self_talk)
        for form in (h.text, h.self_talk):
            for c in claims(form):
                ok, measured = claim_holds(c, r, prev, form)
                assert ok, (c, measured, form)
                judged += 1
    assert judged > 100 and {"off_xy", "too_low"} <= kinds


def test_the_rows_run_in_the_audit(tmp_path):
    ep = _episode({2: "The gripper is 3.5 cm off in y from the cube. Move over it."})
    write_episode(tmp_path, ep)
    report = run_audit(AuditConfig(path=tmp_path))
    assert {c.key for c in report.checks} >= {"hint_truth", "hint_voice", "mistake_variety"}
    assert np.isfinite(report.check("hint_truth").measured or 0.0)
