"""The scripted oracle on hand-made scenes: which plan an instruction gives, and what each plan answers."""

from __future__ import annotations

import numpy as np
import pytest

from rmdata.collect.teachers.geometry import find_part
from rmdata.collect.teachers.oracle import ScriptedTeacher
from rmdata.dialogue.action import parse_action
from rmdata.dialogue.instruction import plan_from_instruction
from rmdata.dialogue.prompt import first_prompt, round_prompt
from rmdata.records import Conversation, GripperPose, Message, Part, SceneInfo


@pytest.mark.parametrize("instruction,kind,source,target", [
    ("stack the green cube on top of the yellow cube", "place", "green cube", "yellow cube"),
    ("stack the red cube on top of the green cube", "place", "red cube", "green cube"),
    ("put the carrot on the plate", "place", "carrot", "plate"),
    ("put the spoon on the towel", "place", "spoon", "towel"),
    ("move the apple near the sponge", "near", "apple", "sponge"),
    ("move the soccer ball into the gate", "push", "soccer ball", "gate"),
    ("pick up the can and lift it", "lift", "can", None),
    ("grasp the basketball and lift it", "lift", "basketball", None),
    ("open the drawer", "open", "drawer", None),
    ("close the drawer", "close", "drawer", None),
])
def test_instructions_map_to_plans(instruction, kind, source, target):
    plan = plan_from_instruction(instruction)
    assert (plan.kind, plan.source, plan.target) == (kind, source, target)


def test_unknown_instruction_is_refused():
    with pytest.raises(ValueError, match="no plan"):
        plan_from_instruction("juggle three oranges")


def box(name, center, size, yaw=0.0):
    c, s = np.cos(yaw), np.sin(yaw)
    return Part(name, center, size, [c, s, 0], [0, 0, 1], [s, -c, 0])


def scene(parts, gripper=(0.0, 0.0, 0.3), closed=False, binormal=(0.0, 1.0, 0.0)):
    return SceneInfo(tuple(parts), GripperPose(gripper, [0, 0, -1], binormal, closed))


def ask(instruction, sc, first=None):
    msgs = [Message("user", first_prompt(first or sc, instruction))]
    if first is not None:
        msgs += [Message("assistant", "ok"), Message("user", round_prompt(sc))]
    return parse_action(ScriptedTeacher().respond(Conversation(tuple(msgs))))


def test_parts_are_found_by_the_naming_convention():
    sc = scene([box("spoon bowl", [0, 0, 0.01], [0.05, 0.04, 0.02]),
                box("spoon handle", [0.05, 0, 0.01], [0.1, 0.02, 0.01]),
                box("towel", [0, 0.2, 0.005], [0.15, 0.15, 0.01])])
    assert find_part(sc, "spoon", ("handle", "body", "")).name == "spoon handle"
    assert find_part(sc, "towel", ("", "body")).name == "towel"
    with pytest.raises(ValueError, match="no part of the 'plate'"):
        find_part(sc, "plate", ("",))


def test_place_first_moves_above_the_object_with_lateral_axis_across_it():
    carrot = box("carrot", [0.1, -0.1, 0.015], [0.11, 0.03, 0.03], yaw=np.pi / 6)
    plate = box("plate", [0.05, 0.15, 0.008], [0.19, 0.19, 0.015])
    a = ask("put the carrot on the plate", scene([carrot, plate]))
    assert np.allclose(a.position[:2], carrot.center[:2], atol=1e-3)
    assert a.position[2] > 0.03 + 0.05  # above the carrot's top with clearance
    assert np.allclose(a.longitudinal, [0, 0, -1])
    assert abs(a.binormal @ carrot.longitudinal) < 1e-2  # fingers close across the carrot
    assert a.gripper == 0


def test_lift_closes_at_grasp_height_then_lifts():
    can = Part("can body", [0.05, 0.0, 0.06], [0.12, 0.066, 0.066], [0, 0, 1], [1, 0, 0], [0, -1, 0])
    above = scene([can], gripper=(0.05, 0.0, 0.2))
    a = ask("pick up the can and lift it", above)  # a tall part: the palm must stay above its top
    assert a.gripper == 0 and np.allclose(a.position, [0.05, 0.0, 0.12 - 0.03], atol=1e-3)
    at_grasp = scene([can], gripper=(0.05, 0.0, 0.09))
    a = ask("pick up the can and lift it", at_grasp)
    assert a.gripper == 1 and np.allclose(a.position, [0.05, 0.0, 0.09], atol=1e-3)
    held = scene([can], gripper=(0.05, 0.0, 0.09), closed=True)
    a = ask("pick up the can and lift it", held)
    assert a.gripper == 1 and a.position[2] >= 0.09 + 0.15 - 1e-6  # its bottom (0.0) goes 15 cm up


def test_near_goes_to_a_spot_beside_the_target_not_onto_it():
    apple = box("apple", [0.05, 0.06, 0.05], [0.06, 0.06, 0.06])  # held, lifted
    sponge = box("sponge", [0.0, -0.15, 0.02], [0.06, 0.04, 0.04])
    a = ask("move the apple near the sponge", scene([apple, sponge], gripper=(0.05, 0.06, 0.05), closed=True))
    # the first carrying move lifts or goes over the release spot; either way never onto the sponge
    a2 = ask("move the apple near the sponge", scene([box("apple", [0.05, 0.06, 0.17], [0.06, 0.06, 0.06]), sponge],
                                                       gripper=(0.05, 0.06, 0.17), closed=True))
    d = np.linalg.norm(a2.position[:2] - sponge.center[:2])
    assert 0.05 < d < 0.1 and a2.gripper == 1
    assert a.gripper == 1


def test_ball_is_grasped_below_its_equator_and_carried_low_into_the_gate():
    # a camera sees a cap of the ball: l ~ w = the diameter, a thin h, a tilted normal
    ball = Part("soccer ball", [0.0, 0.6, 0.035], [0.052, 0.05, 0.02], [1, 0, 0], [0, -0.6, 0.8], [0, 0.8, 0.6])
    gate = box("gate", [0.0, 0.85, 0.07], [0.25, 0.06, 0.15])
    a = ask("move the soccer ball into the gate", scene([ball, gate], gripper=(0.0, 0.6, 0.12)))
    assert a.gripper == 0 and a.position[2] < 0.026 / 2 + 1e-3  # fingertips below the equator (r = 0.026)
    held = scene([ball, gate], gripper=(0.0, 0.6, 0.013), closed=True)
    a = ask("move the soccer ball into the gate", held)
    assert np.allclose(a.position, [0.0, 0.85 - 0.12, 0.013], atol=1e-3)  # low, in front of the mouth
    carried = Part("soccer ball", [0.0, 0.73, 0.02], ball.size, ball.longitudinal, ball.normal, ball.binormal)
    at_mouth = scene([carried, gate], gripper=(0.0, 0.73, 0.013), closed=True)
    a = ask("move the soccer ball into the gate", at_mouth)
    assert np.allclose(a.position, [0.0, 0.85 - 0.04, 0.013], atol=1e-3) and a.gripper == 1


def test_drawer_open_approaches_from_the_front_pointing_in():
    cabinet = Part("cabinet", [0.3, 0.0, 0.2], [0.4, 0.4, 0.4], [0, 1, 0], [1, 0, 0], [0, 0, -1])
    front = Part("drawer front", [0.1, 0.0, 0.15], [0.3, 0.1, 0.02], [0, 1, 0], [1, 0, 0], [0, 0, -1])
    handle = Part("drawer handle", [0.08, 0.0, 0.15], [0.1, 0.02, 0.02], [0, 1, 0], [1, 0, 0], [0, 0, -1])
    a = ask("open the drawer", scene([handle, front, cabinet], gripper=(-0.1, 0.0, 0.3)))
    u = np.array([-1.0, 0.0, 0.0])  # out of the cabinet, toward the robot
    assert np.allclose(a.position, handle.center + 0.10 * u, atol=1e-3)
    assert np.allclose(a.longitudinal, -u, atol=1e-3)
    assert abs(a.binormal @ handle.longitudinal) < 1e-3
    held = scene([handle, front, cabinet], gripper=tuple(handle.center), closed=True)
    a = ask("open the drawer", held)
    assert a.gripper == 1 and (a.position - handle.center) @ u > 0.15  # pulls out along the sliding direction


def test_what_the_image_shows_is_said_only_when_the_loop_says_it():
    from rmdata.records import Image

    carrot = box("carrot", [0.1, -0.1, 0.015], [0.11, 0.03, 0.03])
    plate = box("plate", [0.05, 0.15, 0.008], [0.19, 0.19, 0.015])
    msgs = (Message("user", first_prompt(scene([carrot, plate]), "put the carrot on the plate")),)
    img = (Image(b"", "jpeg", 8, 8),)
    seen = (("the gripper hides part of the carrot", "the plate runs off the edge of the image"),)
    text = ScriptedTeacher().respond(Conversation(msgs, img, seen))
    assert "the gripper hides part of the carrot." in text and "the plate runs off the edge of the image." in text
    assert "hides part" not in ScriptedTeacher().respond(Conversation(msgs, img))
    # notes that do not belong to the conversation's images (misaligned) are not trusted
    assert "hides part" not in ScriptedTeacher().respond(Conversation(msgs, img + img, seen))


def test_the_phrasing_is_one_per_episode_and_varies_across_episodes():
    from rmdata.dialogue.reasoning import stated_parts

    plate = box("plate", [0.05, 0.15, 0.008], [0.19, 0.19, 0.015])
    texts = {}
    for seed in range(12):
        # episodes differ by their scene: the carrot a little elsewhere in each
        moved = box("carrot", [0.1 + 0.001 * seed, -0.1, 0.015], [0.11, 0.03, 0.03])
        msgs = (Message("user", first_prompt(scene([moved, plate]), "put the carrot on the plate")),)
        texts[seed] = ScriptedTeacher().respond(Conversation(msgs))
        assert ScriptedTeacher().respond(Conversation(msgs)) == texts[seed]  # the same episode speaks alike
        # whatever the phrasing, the table restatement reads back as the table, and the target is the same one
        assert [p.name for p in stated_parts(texts[seed])] == ["carrot", "plate"]
        assert np.allclose(stated_parts(texts[seed])[0].center, moved.center)
    firsts = {texts[s].split("\n")[1] for s in texts}
    assert len(firsts) >= 2  # episodes differ in their phrasing
    assert all(np.allclose(parse_action(texts[s]).position[:2], [0.1 + 0.001 * s, -0.1]) for s in texts)


def test_asked_again_after_saying_done_it_places_the_part_again_with_the_part_over_the_centre():
    from rmdata.collect.teachers.oracle import DONE_CLAIM

    stack = "stack the green cube on top of the blue cube"
    blue = box("blue cube", [-0.086, 0.814, 0.02], [0.04, 0.04, 0.04])
    green = box("green cube", [-0.066, 0.824, 0.06], [0.04, 0.04, 0.04])  # on the blue one, 2.2 cm off its centre
    above = scene([green, blue], gripper=(-0.086, 0.826, 0.15))
    first = Message("user", first_prompt(above, stack))
    said = ScriptedTeacher().respond(Conversation((first,)))
    assert DONE_CLAIM in said and parse_action(said).position[2] > 0.2  # it believes the task done and backs off
    again = (first, Message("assistant", said), Message("user", round_prompt(above)))
    text = ScriptedTeacher().respond(Conversation(again))
    a = parse_action(text)
    assert DONE_CLAIM not in text and "pick the green cube up again" in text
    assert np.allclose(a.position[:2], green.center[:2], atol=2e-3) and a.gripper == 0  # back over the green cube
    # Later, carrying it held 2 cm off the fingers' centre: the gripper aims so that the cube's centre comes over
    # the blue cube's, not the fingers'.
    held = box("green cube", [-0.066, 0.824, 0.14], [0.04, 0.04, 0.04])
    carrying = scene([held, blue], gripper=(-0.086, 0.826, 0.16), closed=True)
    msgs = again + (Message("assistant", text), Message("user", round_prompt(carrying)))
    b = parse_action(ScriptedTeacher().respond(Conversation(msgs)))
    assert np.allclose(b.position[:2], blue.center[:2] + [-0.02, 0.002], atol=2e-3) and b.gripper == 1


def test_low_over_the_part_with_the_fingers_to_turn_it_rises_before_turning():
    carrot = box("carrot", [0.1, -0.1, 0.014], [0.11, 0.028, 0.028])  # along x: the fingers must open along y
    plate = box("plate", [0.05, 0.15, 0.008], [0.19, 0.19, 0.015])
    low = scene([carrot, plate], gripper=(0.1, -0.1, 0.04), binormal=(1.0, 0.0, 0.0))  # fingers along the carrot
    a = ask("put the carrot on the plate", low)
    assert a.position[2] > 0.1 and np.allclose(a.binormal, [1, 0, 0], atol=1e-3) and a.gripper == 0
    high = scene([carrot, plate], gripper=(0.1, -0.1, 0.108), binormal=(1.0, 0.0, 0.0))
    b = ask("put the carrot on the plate", high)  # from up there it turns while it lowers
    assert b.position[2] < 0.03 and abs(b.binormal @ carrot.longitudinal) < 1e-2


def test_once_it_found_the_orientation_fixed_it_does_not_ask_for_the_turn_again():
    from rmdata.collect.teachers.oracle import FIXED_CLAIM

    cube = box("green cube", [0.03, 0.57, 0.02], [0.04, 0.04, 0.04], yaw=0.45)
    blue = box("blue cube", [-0.1, 0.74, 0.02], [0.04, 0.04, 0.04])
    at = scene([cube, blue], gripper=(0.03, 0.57, 0.02), binormal=(0.0, 1.0, 0.0))  # 26 degrees off the grasp axis
    first = Message("user", first_prompt(at, "stack the green cube on top of the blue cube"))
    turned = parse_action(ScriptedTeacher().respond(Conversation((first,))))
    assert turned.gripper == 0 and not np.allclose(turned.binormal, [0, 1, 0], atol=1e-2)  # it turns first
    earlier = f"<think>... {FIXED_CLAIM}; I grasp with it.</think><answer>ACTION: np.array([0.03, 0.57, 0.05, 0, " \
              "0, -1, 0, 1, 0, 0])</answer>"
    msgs = (first, Message("assistant", earlier), Message("user", round_prompt(at)))
    text = ScriptedTeacher().respond(Conversation(msgs))
    closed = parse_action(text)
    assert closed.gripper == 1 and np.allclose(closed.binormal, [0, 1, 0], atol=1e-3) and FIXED_CLAIM in text
