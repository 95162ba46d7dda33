"""The noisy oracle errs in its reasoning: each mistake kind is a misreading it then reasons from faithfully, so the
turn's target line and its ACTION agree, the turn records the kind, and the scripted annotator names it."""

from __future__ import annotations

import random

import numpy as np
import pytest

from rmdata.collect.annotators.base import RoundContext
from rmdata.collect.annotators.scripted import ScriptedAnnotator
from rmdata.collect.teachers import noise
from rmdata.collect.teachers.oracle import ScriptedTeacher
from rmdata.dialogue.action import parse_action
from rmdata.dialogue.instruction import plan_from_instruction
from rmdata.dialogue.prompt import first_prompt, round_prompt
from rmdata.dialogue.reasoning import MISTAKE_HINT, hint_kind, stated_target
from rmdata.records import Conversation, GripperPose, Message, Outcome, Part, SceneInfo

STACK = "stack the green cube on top of the yellow cube"
CARROT = "put the carrot on the plate"


def part(name, center, size, yaw=0.0):
    c, s = np.cos(yaw), np.sin(yaw)
    return Part(name, center, size, [c, s, 0], [0, 0, 1], [s, -c, 0])


def scene(parts, gripper=(0.0, 0.0, 0.3), closed=False, binormal=(0.0, 1.0, 0.0)):
    return SceneInfo(tuple(parts), GripperPose(gripper, [0, 0, -1], binormal, closed))


CUBES = [part("green cube", [0.05, 0.1, 0.02], [0.04, 0.04, 0.04]),
         part("yellow cube", [0.0, -0.1, 0.02], [0.04, 0.04, 0.04])]
CARROT_PARTS = [part("carrot", [0.05, 0.1, 0.015], [0.11, 0.03, 0.03], yaw=0.4),
                part("plate", [0.0, -0.1, 0.01], [0.19, 0.19, 0.02])]
# Right above the carrot, the fingers already turned across it: the round before the descent.
HOVERING = scene(CARROT_PARTS, gripper=(0.05, 0.1, 0.12), binormal=tuple(CARROT_PARTS[0].binormal))


def one_turn(instruction, sc, kind=None, hint=None):
    """The oracle's answer to ``sc``, made with mistake ``kind`` forced (None: an honest one)."""
    teacher = ScriptedTeacher(noise=1.0 if kind else 0.0)
    if kind:
        forced = _Forced(kind)
        teacher._mistake_stream = lambda _first: forced
    msgs = [Message("user", first_prompt(sc, instruction))]
    if hint:
        msgs += [Message("assistant", "<think>x</think><answer>ACTION: np.array([0, 0, 0.3, 0, 0, -1, 0, 1, 0, 0])"
                                      "</answer>"), Message("user", round_prompt(sc, hint=hint), hint=hint)]
    text = teacher.respond(Conversation(tuple(msgs)))
    return text, teacher.last_call["mistake"]


class _Forced(random.Random):
    """An rng whose first draw says "make a mistake" and whose choice is the kind asked for."""

    def __init__(self, kind):
        super().__init__(0)
        self.kind = kind

    def random(self):
        return 0.0

    def choice(self, seq):
        return self.kind if self.kind in seq else seq[0]


def test_every_kind_is_applicable_somewhere_and_changes_the_answer():
    for kind, instruction, sc in [("off_xy", STACK, scene(CUBES)), ("too_low", STACK, scene(CUBES)),
                                  ("wrong_axis", CARROT, scene(CARROT_PARTS)), ("early_close", CARROT, HOVERING)]:
        honest, none = one_turn(instruction, sc)
        wrong, made = one_turn(instruction, sc, kind)
        assert none is None and made == kind, (kind, made)
        assert wrong.split("ACTION:")[1] != honest.split("ACTION:")[1], kind


@pytest.mark.parametrize("kind", noise.NOISE_KINDS)
def test_a_mistaken_turn_says_exactly_what_it_outputs(kind):
    sc = HOVERING if kind == "early_close" else scene(CARROT_PARTS)
    text, made = one_turn(CARROT, sc, kind)
    assert made == kind
    action, stated = parse_action(text), stated_target(text)
    assert stated is not None
    assert np.abs(stated.position - np.round(action.position, 3)).max() < 1e-9
    assert np.abs(stated.binormal - np.round(action.binormal, 3)).max() < 1e-9
    assert stated.gripper == action.gripper
    assert action.position[2] >= 0.0


def test_a_kind_that_cannot_apply_is_not_offered():
    # A cube has no wrong longitudinal axis to take; nothing below an open gripper far from the part to close on.
    plan = plan_from_instruction(STACK)
    cube = CUBES[0]
    assert not noise.applicable("wrong_axis", scene(CUBES), cube)
    can = Part("can body", [0.0, 0.0, 0.06], [0.12, 0.066, 0.066], [0, 0, 1], [1, 0, 0], [0, 1, 0])  # standing
    assert not noise.applicable("wrong_axis", scene([can]), can)  # any horizontal axis closes across it
    assert not noise.applicable("early_close", scene(CUBES, gripper=(0.3, 0.3, 0.3)), cube)
    kinds = {noise.choose(random.Random(i), plan, scene(CUBES)) for i in range(40)}
    assert kinds == {"off_xy", "too_low"}


def test_the_noise_rate_one_mistake_at_a_time_and_no_kind_twice_in_an_episode():
    teacher = ScriptedTeacher(noise=0.5, seed=3)
    sc = scene(CUBES)
    made = []
    for episode in range(100):
        teacher.begin_episode(episode)
        rounds = []
        for _ in range(4):
            teacher.respond(Conversation((Message("user", first_prompt(sc, STACK)),)))
            rounds.append(teacher.last_call["mistake"])
        kinds = [k for k in rounds if k]
        assert len(kinds) == len(set(kinds)), rounds  # corrected once, not made again
        assert not any(a and b for a, b in zip(rounds, rounds[1:], strict=False))  # never twice in a row
        made += rounds
    rate = sum(m is not None for m in made) / len(made)
    assert 0.15 < rate < 0.45, rate


def _ctx(sc, text, main, closed_after=False, after=None):
    a = parse_action(text)
    state = {main: {"position": list(sc.part(main).center), "quat_wxyz": [1, 0, 0, 0]}, "flags": {}}
    outcome = Outcome(status="reached", message="", position_error=0.0, angle_error_deg=0.0, steps=1,
                      gripper_closed=bool(a.gripper), success=False)
    return RoundContext(task="t", instruction=CARROT, round_index=0, scene=sc, assistant_text=text, action=a,
                        parse_error=None, outcome=outcome, state_before=state, state_after=state, main_part=main,
                        # by default the move reached its goal: the table after it has the gripper there
                        scene_after=after or _gripper_at(sc, a.position, a.binormal, bool(a.gripper)))


@pytest.mark.parametrize("kind", noise.NOISE_KINDS)
def test_the_annotator_names_each_mistake(kind):
    sc = HOVERING if kind == "early_close" else scene(CARROT_PARTS)
    text, made = one_turn(CARROT, sc, kind)
    hint = ScriptedAnnotator().hint(_ctx(sc, text, "carrot"))
    assert hint_kind(hint.text) == MISTAKE_HINT[made] == hint_kind(hint.self_talk), hint


def test_a_hint_prints_vectors_as_the_table_does_with_no_negative_zero():
    c, s = np.cos(0.4), np.sin(0.4)
    carrot = Part("carrot", [0.05, 0.1, 0.015], [0.11, 0.03, 0.03], [c, s, -0.0], [0, 0, 1], [s, -c, 0])
    sc = scene([carrot, CARROT_PARTS[1]])
    text, made = one_turn(CARROT, sc, "wrong_axis")
    hint = ScriptedAnnotator().hint(_ctx(sc, text, "carrot"))
    assert made == "wrong_axis" and hint_kind(hint.text) == MISTAKE_HINT[made]
    assert f"longitudinal axis as [{c:.3f}, {s:.3f}, 0.000]," in hint.text and "-0.000" not in hint.text


def test_an_honest_turn_gets_no_misreading_hint():
    sc = scene(CARROT_PARTS)
    text, _ = one_turn(CARROT, sc)
    hint = ScriptedAnnotator(encourage=0.0).hint(_ctx(sc, text, "carrot"))
    assert hint is None


@pytest.mark.parametrize("hint, words", [
    ("The gripper is off in y by 3.5 cm: you read the carrot's centre y as 0.135, the table gives 0.100.",
     "y = 0.100"),
    ("That is too low: you read the carrot's centre at z = -0.015, the table gives z = 0.015, 3.0 cm higher.",
     "z = 0.015"),
    ("Turn the fingers: the carrot's longitudinal axis is [0.921, 0.389, 0.000], not the one you used; the "
     "gripper's lateral axis must be perpendicular to it.", "perpendicular"),
    ("We are doing good, continue.", "go on with the plan"),
])
def test_the_oracle_answers_the_hint_it_was_given(hint, words):
    text, made = one_turn(CARROT, scene(CARROT_PARTS), hint=hint)
    think = text.split("</think>")[0]
    assert made is None  # no mistake right after a hint
    assert f'The hint says: "{hint}"' in think and words in think


def test_an_axis_hint_about_a_part_that_turned_since_goes_by_this_rounds_table():
    # The hint quotes the carrot's axis from the table of the round that erred (yaw 0.4 + 0.55 rad); the carrot has
    # turned since, and this round's table (yaw 0.4) gives another: the turn says so, and uses the table's.
    old = np.array([np.cos(0.95), np.sin(0.95), 0.0])
    hint = (f"Turn the fingers: the carrot's longitudinal axis is [{old[0]:.3f}, {old[1]:.3f}, 0.000], not the one "
            "you used; the gripper's lateral axis must be perpendicular to it.")
    text, _ = one_turn(CARROT, HOVERING, hint=hint)
    think = text.split("</think>")[0]
    assert f"axis [{old[0]:.3f}, {old[1]:.3f}, 0.000] is from before the last move" in think
    assert "this round's table gives [0.921, 0.389, 0.000], so the carrot has turned since" in think
    goal = parse_action(text)
    assert abs(float(goal.binormal @ CARROT_PARTS[0].longitudinal)) < 1e-3  # across the table's axis
    assert abs(float(goal.binormal @ old)) > 0.3  # not across the quoted one
    # The table's own axis, quoted: nothing turned, nothing to say about it.
    text, _ = one_turn(CARROT, HOVERING, hint=hint.replace(f"[{old[0]:.3f}, {old[1]:.3f}, 0.000]",
                                                           "[0.921, 0.389, 0.000]"))
    assert "before the last move" not in text and "longitudinal axis is [0.921, 0.389, 0.000]: the lateral" in text


def _gripper_at(sc, xyz, binormal=(0.0, 1.0, 0.0), closed=False):
    """``sc`` with the gripper moved: the table after a move."""
    return SceneInfo(sc.parts, GripperPose(xyz, [0, 0, -1], binormal, closed))


def test_a_confirmation_only_answers_a_fixed_problem_and_says_what_is_right():
    ann = ScriptedAnnotator(encourage=1.0)
    ann.begin_episode(0)
    ann._rng.random = lambda: 0.5  # always confirm, never the generic form
    sc = scene(CARROT_PARTS)
    carrot = CARROT_PARTS[0].center
    honest, _ = one_turn(CARROT, sc)
    over = _ctx(sc, honest, "carrot", after=_gripper_at(sc, [carrot[0], carrot[1], 0.11]))
    assert ann.hint(over) is None  # a good move with nothing before it: nothing to confirm
    wrong, made = one_turn(CARROT, sc, "off_xy")
    off = parse_action(wrong).position
    h = ann.hint(_ctx(sc, wrong, "carrot", after=_gripper_at(sc, [off[0], off[1], 0.11])))
    assert hint_kind(h.text) == "off_xy" and "cm off in x from the carrot" in h.text
    still_off = _ctx(sc, honest, "carrot", after=_gripper_at(sc, [carrot[0] + 0.03, carrot[1], 0.11]))
    h = ann.hint(still_off)  # the table shows it still off: no confirmation, but the offset again
    assert hint_kind(h.text) == "off_xy" and "3.0 cm off in x from the carrot" in h.text
    h = ann.hint(over)
    assert h.text == "That fixed it: the gripper is right over the carrot now." and hint_kind(h.text) == "confirm"
    assert ann.hint(over) is None  # and once only


def test_no_confirmation_of_a_problem_the_table_never_showed():
    # The misreading sent the gripper nowhere wrong (it kept its place over the carrot): the hint names the
    # misreading and claims no offset, and the next good move is not "fixed", as nothing was off.
    ann = ScriptedAnnotator(encourage=1.0)
    ann.begin_episode(0)
    ann._rng.random = lambda: 0.5
    sc = scene(CARROT_PARTS)
    carrot = CARROT_PARTS[0].center
    wrong, _ = one_turn(CARROT, sc, "off_xy")
    h = ann.hint(_ctx(sc, wrong, "carrot", after=_gripper_at(sc, [carrot[0], carrot[1], 0.11])))
    assert hint_kind(h.text) == "off_xy" and "misread the carrot's centre x" in h.text and "cm off in" not in h.text
    honest, _ = one_turn(CARROT, sc)
    assert ann.hint(_ctx(sc, honest, "carrot", after=_gripper_at(sc, [carrot[0], carrot[1], 0.11]))) is None


DRAWER = [part("drawer handle", [0.2, 0.0, 0.25], [0.1, 0.02, 0.02]),
          part("drawer front", [0.18, 0.0, 0.25], [0.3, 0.02, 0.15]),
          part("cabinet", [0.0, 0.0, 0.25], [0.4, 0.4, 0.5])]


def test_closing_a_drawer_errs_on_the_closed_fist_approach_and_its_first_close_is_no_mistake():
    plan = plan_from_instruction("close the drawer")
    fist = scene(DRAWER, gripper=(0.4, 0.0, 0.3), closed=True)
    handle = DRAWER[0]
    assert noise.applicable("off_xy", fist, handle, plan.kind) and noise.applicable("too_low", fist, handle, plan.kind)
    assert not noise.applicable("off_xy", fist, handle, "place")  # carrying: never
    assert not noise.applicable("wrong_axis", fist, handle, plan.kind)
    text, made = one_turn("close the drawer", fist, "off_xy")
    assert made == "off_xy"
    # The first answer closes the fist on purpose, high above the handle: that is not closing too early.
    opened = scene(DRAWER, gripper=(0.4, 0.0, 0.4))
    text, _ = one_turn("close the drawer", opened)
    a = parse_action(text)
    assert a.gripper == 1
    ctx = _ctx(opened, text, "drawer handle")
    ctx = RoundContext(**{**vars(ctx), "instruction": "close the drawer"})
    hint = ScriptedAnnotator(encourage=0.0).hint(ctx)
    assert hint is None or hint_kind(hint.text) != "early_close", hint


def test_mistake_sizes_axes_and_signs_vary_and_a_short_reading_keeps_its_bottom_on_the_table():
    plan, sc = plan_from_instruction(STACK), scene(CUBES)
    cube = CUBES[0]
    shorter = []
    for i in range(60):
        low = noise.misread("too_low", plan, sc, random.Random(1000 + i)).part("green cube")
        shorter.append(cube.size[2] - low.size[2])
        bottom, true_bottom = low.center[2] - low.size[2] / 2, cube.center[2] - cube.size[2] / 2
        assert abs(bottom - true_bottom) < 1e-9 and low.center[2] - low.size[2] / 2 >= -1e-9  # never into the table
    one = [noise.misread("off_xy", plan, sc, random.Random(i)).part("green cube").center - cube.center
           for i in range(60)]
    sizes = [float(np.abs(d[:2]).max()) for d in one]
    assert 0.02 - 1e-9 <= min(sizes) and max(sizes) <= 0.06 + 1e-9
    assert len({round(s, 3) for s in sizes}) >= 30  # not one stereotyped size
    assert {(int(np.argmax(np.abs(d[:2]))), bool(d[np.argmax(np.abs(d[:2]))] > 0)) for d in one} == {
        (0, False), (0, True), (1, False), (1, True)}  # x and y, either way
    assert 0.015 - 1e-9 <= min(shorter) and max(shorter) <= 0.6 * 0.04 + 1e-9 and len(set(np.round(shorter, 3))) > 5


def test_tasks_at_one_seed_draw_their_own_mistake_schedules():
    # Eight tasks (eight first prompts) at the same teacher and episode seed: the round of the first mistake and its
    # kind differ from task to task, as they would with a real teacher, instead of following the seed.
    schedules = []
    for k in range(8):
        sc = scene([part("green cube", [0.05 + 0.01 * k, 0.1, 0.02], [0.04, 0.04, 0.04]), CUBES[1]])
        teacher = ScriptedTeacher(noise=0.3, seed=7300)
        teacher.begin_episode(7300)
        first = None
        for r in range(6):
            teacher.respond(Conversation((Message("user", first_prompt(sc, STACK)),)))
            if teacher.last_call["mistake"] and first is None:
                first = (r, teacher.last_call["mistake"])
        schedules.append(first)
    assert len(set(schedules)) >= 4, schedules
    # ...and the same task at the same seeds is the same again (an episode is reproducible).
    again = ScriptedTeacher(noise=0.3, seed=7300)
    again.begin_episode(7300)
    sc = scene([part("green cube", [0.05, 0.1, 0.02], [0.04, 0.04, 0.04]), CUBES[1]])
    made = [(again.respond(Conversation((Message("user", first_prompt(sc, STACK)),))), again.last_call["mistake"])[1]
            for _ in range(6)]
    assert next(((r, m) for r, m in enumerate(made) if m), None) == schedules[0]
