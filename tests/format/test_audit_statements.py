"""The audit's statement_vs_table row: each check catches a planted defect and passes the faithful statement; and
the scripted oracle's own answers (a ball, a drawer behind a hand that cannot turn, a flush drawer) pass it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rmdata.collect.teachers import oracle_contact
from rmdata.collect.teachers.oracle import FIXED_CLAIM, ScriptedTeacher
from rmdata.collect.teachers.phrasing import PHRASES
from rmdata.dialogue.action import parse_action
from rmdata.dialogue.prompt import first_prompt, round_prompt
from rmdata.dialogue.reasoning import target_line, vec_text
from rmdata.format.audit_rows import NA, PASS, WARN
from rmdata.format.audit_statements import KEY, StatementTally, statement_row
from rmdata.records import Conversation, Episode, GoalPose, GripperPose, Message, Outcome, Part, Round, SceneInfo
from rmdata.testing.episodes import make_test_episode

DOWN = [0.0, 0.0, -1.0]
CUBE = Part("cube", [0.1, 0.0, 0.02], [0.04, 0.04, 0.04], [1, 0, 0], [0, 0, 1], [0, -1, 0])
CARROT = Part("carrot", [-0.05, 0.1, 0.015], [0.11, 0.03, 0.03], [1, 0, 0], [0, 0, 1], [0, -1, 0])
# A ball's box as the fit completes it: cubic, which is what made the oracle call it "nearly cubic".
APPLE = Part("apple", [0.0, -0.1, 0.035], [0.07, 0.07, 0.07], [1, 0, 0], [0, 0, 1], [0, -1, 0])
GRIPPER = GripperPose([0.1, 0.0, 0.3], DOWN, [0, 1, 0], closed=False)
SCENE = SceneInfo((CUBE, CARROT, APPLE), GRIPPER)


def turn(*lines: str, target=([0.1, 0.0, 0.14], DOWN, [0, 1, 0], 0)) -> tuple[str, GoalPose]:
    p, l, b, g = target
    think = "\n".join([*lines, target_line(p, l, b, g)])
    action = GoalPose(p, l, b, g)
    return f"<think>\n{think}\n</think>\n<answer>\nACTION: ...\n</answer>", action


def episode(*rounds: tuple, representation: str = "axis") -> Episode:
    """Rounds of (text, action[, scene[, outcome[, teacher_mistake]]])."""
    base = make_test_episode(1)
    made = []
    for i, r in enumerate(rounds):
        text, action, scene, outcome, mistake = (*r, *(SCENE, Outcome("reached", 0.001, 0, 10, False, False),
                                                       None)[len(r) - 2:])
        made.append(Round(i, "", None, scene, None, text, action, None, outcome, teacher_mistake=mistake))
    return Episode(replace(base.meta, representation=representation, n_rounds=len(made)), tuple(made), (), ())


def tally(*episodes: Episode) -> StatementTally:
    t = StatementTally(max_examples=20)
    for k, ep in enumerate(episodes):
        t.add(ep, f"ep{k}.mcap")
    return t


def flagged(*rounds: tuple) -> list[str]:
    return list(statement_row(tally(episode(*rounds))).examples)


def part_line(p: Part, form: int = 0, center=None) -> str:
    return PHRASES["part"][form].format(name=p.name, center=vec_text(p.center if center is None else center),
                                        size=vec_text(p.size), longitudinal=vec_text(p.longitudinal),
                                        normal=vec_text(p.normal))


def gripper_line(form: int = 0, position=None, closed: bool = False) -> str:
    return PHRASES["gripper"][form].format(position=vec_text(GRIPPER.position if position is None else position),
                                           longitudinal=vec_text(GRIPPER.longitudinal),
                                           state="closed" if closed else "open")


FORMS = range(3)


@pytest.mark.parametrize("form", FORMS)
def test_faithful_restatements_and_heights_pass_in_every_phrasing(form):
    held = replace(GRIPPER, position=np.array([0.1, 0.0, 0.03]), closed=True)
    lifted = replace(CUBE, center=np.array([0.1, 0.0, 0.03]))  # bottom 0.010, gripper 0.030: hangs 0.020 below
    text, action = turn(
        *(part_line(p, form) for p in (CUBE, CARROT, APPLE)),
        gripper_line(form),
        PHRASES["rests"][form].format(part="cube", top=0.04, why="the grasp height is its centre"),
        PHRASES["rests"][form].format(part="apple", top=0.07, why="a resting ball's top is its height"),
        PHRASES["down_axes"][form].format(part="cube", why="any face axis"))
    held_text, held_action = turn(
        PHRASES["held"][form].format(part="cube", below=0.02, where="the carrot", top=0.03),
        target=([0.1, 0.0, 0.2], DOWN, [0, 1, 0], 1))
    row = statement_row(tally(episode((text, action), (held_text, held_action, SceneInfo((lifted, CARROT), held)))))
    assert row.key == KEY and row.verdict == PASS, row.examples
    kinds = row.counts["kinds"]
    assert {k: kinds[k]["checked"] for k in ("part_row", "gripper_line", "top", "below", "surface", "orientation")} \
        == {"part_row": 3, "gripper_line": 1, "top": 2, "below": 1, "surface": 1, "orientation": 1}


@pytest.mark.parametrize("form", FORMS)
def test_a_misread_part_row_and_gripper_line_are_flagged(form):
    off = CUBE.center + [0.003, 0, 0]
    text, action = turn(part_line(CUBE, form, center=off), gripper_line(form, position=[0.1, 0.0, 0.31]))
    found = flagged((text, action))
    assert found == ["ep0.mcap round 0: the cube's row: centre not the table's",
                     "ep0.mcap round 0: gripper line: position not the table's"]
    closed_said = turn(gripper_line(form, closed=True))
    assert flagged(closed_said) == ["ep0.mcap round 0: gripper line: open/closed not the table's"]


def test_printing_to_three_decimals_is_not_a_misreading():
    p = replace(CUBE, center=np.array([0.10049, 0.0, 0.02]))
    assert flagged(turn(part_line(p)), ) == []  # [0.100, ...] against 0.10049


@pytest.mark.parametrize("form", FORMS)
def test_a_top_off_the_table_is_flagged_and_a_round_part_may_be_read_by_its_height(form):
    # The cube's top is 0.040; 0.045 is off. The apple rests: its top is its height 0.070, or 0.035 + 0.035.
    bad = turn(PHRASES["rests"][form].format(part="cube", top=0.045, why="so"))
    assert flagged(bad) == ["ep0.mcap round 0: the cube's top 0.045; the table gives 0.040"]
    tilted = replace(CARROT, center=np.array([-0.05, 0.1, 0.02]), longitudinal=np.array([0.8, 0, 0.6]),
                     normal=np.array([-0.6, 0, 0.8]))  # box extent 0.11*0.6 + 0.03*0.8 = 0.09 > 2 * 0.02
    resting = turn(PHRASES["rests"][form].format(part="carrot", top=0.04, why="it rests, its centre half way up"))
    assert flagged((*resting, SceneInfo((tilted,), GRIPPER))) == []


@pytest.mark.parametrize("form", FORMS)
def test_the_held_part_hanging_below_the_gripper_is_read_unclipped(form):
    # The spoon handle case: the box is 0.012 tall, its bottom 0.129, the gripper at 0.143, so it hangs 0.014 below;
    # the oracle clipped that to the part's height and said 0.012.
    handle = Part("spoon handle", [0.065, 0.076, 0.135], [0.1, 0.016, 0.012], [1, 0, 0], [0, 0, 1], [0, -1, 0])
    towel = Part("towel", [-0.03, -0.08, 0.004], [0.15, 0.15, 0.006], [1, 0, 0], [0, 0, 1], [0, -1, 0])
    held = SceneInfo((handle, towel), replace(GRIPPER, position=np.array([0.065, 0.076, 0.143]), closed=True))
    target = ([0.065, 0.076, 0.2], DOWN, [0, 1, 0], 1)
    said = PHRASES["held"][form]
    clipped = turn(said.format(part="spoon handle", below=0.012, where="the towel", top=0.007), target=target)
    assert flagged((*clipped, held)) == [
        "ep0.mcap round 0: the spoon handle's bottom 0.012 m below the gripper; the table gives 0.014"]
    floored = turn(said.format(part="spoon handle", below=0.014, where="the towel", top=0.009), target=target)
    assert flagged((*floored, held)) == ["ep0.mcap round 0: the surface of the towel at 0.009; the table gives 0.007"]
    spot = turn(said.format(part="spoon handle", below=0.014, where="a spot 0.080 m from the towel's centre",
                            top=0.0), target=target)
    assert flagged((*spot, held)) == []


def test_a_recorded_mistake_is_exempt_from_restated_numbers_but_not_from_the_orientation_line():
    text, action = turn(part_line(CUBE, center=CUBE.center + [0, 0.04, 0]),
                        "Axes: the gripper longitudinal axis points into the cabinet: [0.000, 1.000, 0.000].")
    t = tally(episode((text, action, SCENE, None, "off_y")))
    row = statement_row(t)
    assert row.counts["exempt"] == 1 and row.counts["kinds"]["orientation"] == {"checked": 1, "flagged": 1}
    assert row.verdict == WARN and len(row.examples) == 1 and "orientation line" in row.examples[0]


@pytest.mark.parametrize("form", FORMS)
def test_an_orientation_line_that_is_not_the_target_is_flagged(form):
    line = PHRASES["bar_axes"][form].format(aim="into the cabinet, level, since the bar is horizontal",
                                            l="[0.000, 1.000, 0.000]", bar="[1.000, 0.000, 0.000]",
                                            b="[0.000, 0.000, -1.000]")
    kept = turn(line)  # the target keeps [0, 0, -1]: MetaWorld's hand, closing in place
    assert flagged(kept) == ["ep0.mcap round 0: the orientation line's longitudinal axis [0.0, 1.0, 0.0] is 90° "
                             "from the target's [0.0, 0.0, -1.0]"]
    assert flagged(turn(line, target=([0.1, 0.0, 0.14], [0, 1, 0], [0, 0, -1], 0))) == []
    down = turn(PHRASES["down_axes"][form].format(part="cube", why="so"))
    assert flagged(down) == []


def test_a_ball_called_nearly_cubic_or_a_carrot_called_round_is_flagged():
    cubic_ball = turn(PHRASES["down_axes"][0].format(part="apple", why=(
        "its longitudinal axis projected on the table is [1.000, 0.000, 0.000] (the part is nearly cubic, so I use "
        "its most horizontal axis)")))
    assert flagged(cubic_ball) == ["ep0.mcap round 0: calls the round apple nearly cubic"]
    round_carrot = turn("The carrot is lying; the carrot is round: its diameter is about 0.110 m.")
    assert flagged(round_carrot) == ["ep0.mcap round 0: calls the elongated carrot round"]
    faithful = turn("the cube is nearly cubic, so its horizontal face axes are equivalent.",
                    "the apple is round, so any horizontal lateral axis closes across it.")
    assert flagged(faithful) == []


@pytest.mark.parametrize("form", FORMS)
def test_a_flush_drawer_said_not_shut_is_flagged(form):
    def said(out: float):
        return turn(PHRASES["face"][form].format(face=-0.8, u="[0.000, -1.000, 0.000]", out=out),
                    "Current step 3: the gripper is at the drawer and the drawer is not shut yet; I push 0.04 m "
                    "further.")
    assert flagged(said(0.0)) == ["ep0.mcap round 0: the drawer front is 0.000 m out, yet the drawer is 'not shut "
                                  "yet'"]
    assert flagged(said(0.03)) == []


def _retry_after(outcome: Outcome | None, quoted=(0.1, 0.0, 0.14)) -> list[str]:
    first = turn(target=([0.1, 0.0, 0.14], DOWN, [0, 1, 0], 0))
    again = turn(f"An earlier move asked for {vec_text(quoted)} and did not reach it, so I do not ask for it again: "
                 "I aim 0.03 m higher, at [0.100, 0.000, 0.170], where the arm has more room.",
                 target=([0.1, 0.0, 0.17], DOWN, [0, 1, 0], 0))
    return flagged((*first, SCENE, outcome), again)


def test_the_retry_sentence_needs_a_reach_failure_of_the_arm():
    blocked = Outcome("unreachable", 0.015, 0, 80, False, False, "the gripper stopped 1.5 cm away from the target: "
                      "the pose is out of reach or something blocks the way")
    assert _retry_after(blocked) == ["ep0.mcap round 1: blames the arm's reach for round 0, which ended "
                                     "'unreachable' 1.5 cm from its goal (the gripper stopped 1.5 cm away from "
                                     "the target: the pose is out of reach or something blocks the way)"]
    assert len(_retry_after(Outcome("reached", 0.002, 0, 40, False, False))) == 1
    clipped = Outcome("unreachable", 0.012, 0, 80, False, False, "the target is out of reach: y = 0.334 is less "
                      "than the gripper's reach (0.401 to 1.001); the gripper stopped 1.2 cm from it")
    assert _retry_after(clipped) == []
    short = Outcome("unreachable", 0.063, 8, 80, False, False, "the gripper stopped 6.3 cm and 8 degrees away from "
                    "the target: the pose is out of reach or something blocks the way")
    assert _retry_after(short) == []
    assert _retry_after(short, quoted=(0.2, 0.0, 0.14))[0].endswith("which no earlier round asked for")


def test_the_row_is_na_without_statements_and_skips_euler_turns():
    assert statement_row(tally(make_test_episode(3))).verdict == NA
    text, action = turn(part_line(CUBE, center=[0.5, 0.5, 0.5]))
    assert statement_row(tally(episode((text, action), representation="euler"))).verdict == NA


# ---------------------------------------------------------------- the scripted oracle's own answers pass the row
def _answers(instruction: str, scenes: list[SceneInfo], first_answer: str | None = None) -> list[tuple]:
    """The oracle's answer to each scene in turn, as one conversation (its earlier answers in it)."""
    msgs, out = [Message("user", first_prompt(scenes[0], instruction))], []
    for k, sc in enumerate(scenes):
        if k:
            msgs.append(Message("user", round_prompt(sc)))
        text = first_answer if (k == 0 and first_answer) else ScriptedTeacher().respond(Conversation(tuple(msgs)))
        out.append((text, parse_action(text), sc))
        msgs.append(Message("assistant", text))
    return out


def test_the_oracle_calls_a_cubic_ball_round():
    ball = Part("basketball", [0.0, 0.6, 0.012], [0.024, 0.024, 0.024], [1, 0, 0], [0, 0, 1], [0, -1, 0])
    hoop = Part("hoop", [0.3, 0.8, 0.2], [0.2, 0.05, 0.3], [1, 0, 0], [0, 0, 1], [0, -1, 0])
    [(text, action, sc)] = _answers("grasp the basketball and lift it",
                                    [SceneInfo((ball, hoop), replace(GRIPPER, position=np.array([0.0, 0.6, 0.2])))])
    assert "nearly cubic" not in text and "the basketball is round" in text
    assert statement_row(tally(episode((text, action, sc)))).verdict == PASS


def _mw_drawer(gripper: GripperPose, out: float) -> SceneInfo:
    """MetaWorld's drawer as its table gives it: the bar along x, the drawer sliding along -y, ``out`` m out."""
    x = ([1, 0, 0], [0, 0, 1], [0, -1, 0])
    return SceneInfo((Part("drawer handle", [0.05, 0.608 + 0.075 - out, 0.091], [0.109, 0.068, 0.016], *x),
                      Part("drawer", [0.053, 0.725 + 0.075 - out, 0.09], [0.198, 0.165, 0.12], *x),
                      Part("cabinet", [0.053, 0.899, 0.084], [0.233, 0.198, 0.168], *x)), gripper)


def test_the_oracle_says_once_that_a_hand_that_cannot_turn_keeps_its_orientation():
    hand = GripperPose([0.004, 0.601, 0.15], DOWN, [0, 1, 0], closed=False)
    closed = replace(hand, closed=True)
    # Closes in place; asks for the via point pointing into the cabinet; the hand gets there still pointing down.
    rounds = _answers("close the drawer", [_mw_drawer(hand, 0.075), _mw_drawer(closed, 0.075),
                                           _mw_drawer(replace(closed, position=np.array([0.05, 0.508, 0.091])),
                                                      0.075),
                                           _mw_drawer(replace(closed, position=np.array([0.05, 0.6, 0.091])),
                                                      0.075)])
    texts = [r[0] for r in rounds]
    assert np.allclose(rounds[1][1].longitudinal, [0, 1, 0], atol=1e-3)  # it does not know yet
    assert FIXED_CLAIM in texts[2] and FIXED_CLAIM == oracle_contact.FIXED_CLAIM
    assert all(np.allclose(r[1].longitudinal, DOWN) for r in rounds[2:])  # it keeps the hand's orientation since
    assert all(sum(line.startswith(("Axes:", "Orientation:")) for line in t.splitlines()) == 1 for t in texts)
    row = statement_row(tally(episode(*rounds)))
    assert row.verdict == PASS and row.counts["kinds"]["orientation"]["checked"] == 4, row.examples


def test_the_oracle_does_not_call_a_flush_drawer_not_shut():
    at = GripperPose([0.05, 0.61, 0.091], DOWN, [0, 1, 0], closed=True)
    earlier = ("<think>Orientation: an earlier move showed that the gripper keeps its orientation, "
               f"{FIXED_CLAIM}.</think>\n<answer>\nACTION: np.array([0.05, 0.61, 0.091, 0, 0, -1, 0, 1, 0, 1])"
               "\n</answer>")
    rounds = _answers("close the drawer", [_mw_drawer(at, 0.075), _mw_drawer(at, 0.0)], first_answer=earlier)
    text = rounds[1][0]
    assert "0.000 m" in text and "not shut yet" not in text and "flush with the cabinet" in text
    assert statement_row(tally(episode(rounds[1]))).verdict == PASS
