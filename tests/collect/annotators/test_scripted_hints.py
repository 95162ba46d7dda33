"""The scripted annotator's outcome hints fire on their situation and not otherwise."""

from __future__ import annotations

import numpy as np

from rmdata.collect.annotators.base import RoundContext
from rmdata.collect.annotators.scripted import ScriptedAnnotator
from rmdata.records import GoalPose, GripperPose, Outcome, Part, SceneInfo

CARROT = "put the carrot on the plate"


def _quat_about_x(deg):
    a = np.radians(deg) / 2
    return [float(np.cos(a)), float(np.sin(a)), 0.0, 0.0]


def _ctx(before: dict, after: dict) -> RoundContext:
    carrot = Part("carrot", before["position"], [0.11, 0.028, 0.028], [1, 0, 0], [0, 0, 1], [0, 1, 0])
    scene = SceneInfo((carrot,), GripperPose([0.0, 0.0, 0.2], [0, 0, -1], [0, 1, 0], closed=False))
    action = GoalPose(np.array([0.3, 0.3, 0.2]), np.array([0, 0, -1.0]), np.array([0, 1.0, 0]), 0)
    outcome = Outcome(status="reached", message="", position_error=0.0, angle_error_deg=0.0, steps=1,
                      gripper_closed=False, success=False)
    size = [0.11, 0.028, 0.028]
    return RoundContext(task="t", instruction=CARROT, round_index=1, scene=scene, assistant_text="", action=action,
                        parse_error=None, outcome=outcome,
                        state_before={"carrot": {**before, "size": size}, "flags": {"is_grasped": False}},
                        state_after={"carrot": {**after, "size": size}, "flags": {"is_grasped": False}},
                        main_part="carrot")


def test_a_lying_carrot_that_rolled_about_its_long_axis_was_not_knocked_over():
    before = {"position": [0.1, 0.0, 0.014], "quat_wxyz": _quat_about_x(0), "longitudinal": [1.0, 0.0, 0.0]}
    after = {"position": [0.1, 0.0, 0.014], "quat_wxyz": _quat_about_x(70), "longitudinal": [1.0, 0.0, 0.0]}
    hint = ScriptedAnnotator(encourage=0.0).hint(_ctx(before, after))
    assert hint is None or "knocked" not in hint.text


def test_a_part_whose_long_axis_rose_was_knocked_over():
    before = {"position": [0.1, 0.0, 0.014], "quat_wxyz": _quat_about_x(0), "longitudinal": [1.0, 0.0, 0.0]}
    up = [float(np.cos(np.radians(40))), 0.0, float(np.sin(np.radians(40)))]
    after = {"position": [0.1, 0.0, 0.03], "quat_wxyz": _quat_about_x(0), "longitudinal": up}
    hint = ScriptedAnnotator(encourage=0.0).hint(_ctx(before, after))
    assert hint is not None and "knocked over" in hint.text and "knocked over" in hint.self_talk


def test_an_open_gripper_released_nothing_whatever_a_lingering_grasp_flag_says():
    still = {"position": [0.1, 0.0, 0.014], "quat_wxyz": _quat_about_x(0), "longitudinal": [1.0, 0.0, 0.0]}
    ctx = _ctx(still, still)
    ctx = RoundContext(**{**vars(ctx), "state_before": {**ctx.state_before, "flags": {"is_grasped": True}}})
    hint = ScriptedAnnotator(encourage=0.0).hint(ctx)
    assert hint is None or ("released" not in hint.text and "slipped" not in hint.text), hint


def _drawer_ctx(grip_before, grip_after):
    handle = Part("drawer handle", [0.0, 0.6, 0.09], [0.1, 0.02, 0.02], [1, 0, 0], [0, 0, 1], [0, 1, 0])
    scene = SceneInfo((handle,), GripperPose(grip_before, [0, 0, -1], [0, 1, 0], closed=True))
    action = GoalPose(np.array(grip_after, float), np.array([0, 0, -1.0]), np.array([0, 1.0, 0]), 1)
    outcome = Outcome(status="reached", message="", position_error=0.0, angle_error_deg=0.0, steps=1,
                      gripper_closed=True, success=False)
    state = {"drawer handle": {"position": [0.0, 0.6, 0.09]}, "cabinet": {"position": [0.0, 0.8, 0.09]},
             "flags": {}}
    after = {**state, "gripper": {"position": list(grip_after)}}
    return RoundContext(task="t", instruction="close the drawer", round_index=1, scene=scene, assistant_text="",
                        action=action, parse_error=None, outcome=outcome, state_before=state, state_after=after,
                        main_part="drawer handle")


def test_a_move_to_the_point_in_front_of_the_drawer_is_no_missed_push_and_one_past_its_face_is():
    ann = ScriptedAnnotator(encourage=0.0)
    front = ann.hint(_drawer_ctx([0.0, 0.3, 0.15], [0.0, 0.5, 0.09]))  # 10 cm in front of the handle
    assert front is None or "missed" not in front.text, front
    past = ann.hint(_drawer_ctx([0.0, 0.5, 0.09], [0.1, 0.65, 0.09]))  # beside the handle, into the cabinet's depth
    assert past is not None and "push missed" in past.text
