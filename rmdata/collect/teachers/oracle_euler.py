"""The scripted oracle in the Euler representation (the paper's Table-4 ablation): the same plans and goal poses,
its reasoning and its ACTION in roll, pitch and yaw.

The geometry is the axis oracle's (it finds grasp axes as vectors), so the sentences that derive or quote axes are
not said here; one orientation sentence in angles takes their place, derived from the goal it outputs: kept from
the gripper, or pointing straight down with the fingers across the part (for a part lying flat, the gripper's yaw
is the part's own, or 180 degrees from it: the grasp rule of the Euler prompt). The target line and the ACTION
print the same angles, to the printed precision (``rmdata.dialogue.representation``).
"""

from __future__ import annotations

import re

import numpy as np

from rmdata.collect.teachers.geometry import vec_text
from rmdata.dialogue.representation import EULER, angles_text, gripper_matrix, part_matrix, text_angles
from rmdata.records import GoalPose, GripperPose, Part

# A sentence that derives or quotes axes: the Euler reasoning says the orientation in angles instead.
AXIS_WORDS = re.compile(r"\b(?:axis|axes|binormal|longitudinal|lateral)\b", re.I)
ACROSS_TOL_DEG = 2.0  # the gripper's yaw counts as the part's (or opposite) within this


def angles(R: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (deg) as the Euler text prints them (one decimal, the gimbal lock's rule), so that a
    sentence and the ACTION agree."""
    return np.round(text_angles(R), 1) + 0.0


def part_line(p: Part) -> str:
    return (f"The {p.name} is centred at {vec_text(p.center)} with size (l, w, h) {vec_text(p.size)}; its "
            f"orientation (roll, pitch, yaw) is {angles_text(part_matrix(p.longitudinal, p.normal))} deg.")


def gripper_line(g: GripperPose) -> str:
    return (f"Gripper: at {vec_text(g.position)}, orientation (roll, pitch, yaw) "
            f"{angles_text(gripper_matrix(g.longitudinal, g.binormal))} deg, {'closed' if g.closed else 'open'}.")


def _wrapped(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def orientation_line(goal: GoalPose, gripper: GripperPose, part: Part | None) -> str:
    """Why the goal's orientation is what it is, in angles."""
    R = gripper_matrix(goal.longitudinal, goal.binormal)
    rpy, text = angles(R), angles_text(R)
    if text == angles_text(gripper_matrix(gripper.longitudinal, gripper.binormal)):
        return f"Orientation: the gripper keeps its orientation, (roll, pitch, yaw) {text} deg."
    down = abs(rpy[1]) < 0.5 and abs(abs(rpy[0]) - 180.0) < 0.5
    if down and part is not None:
        part_rpy = angles(part_matrix(part.longitudinal, part.normal))
        flat = abs(part_rpy[0]) < 0.5 and abs(part_rpy[1]) < 0.5
        off = abs(_wrapped(rpy[2] - part_rpy[2]))
        if flat and min(off, 180.0 - off) <= ACROSS_TOL_DEG:
            return (f"Orientation: the gripper points straight down (roll 180.0, pitch 0.0), and its yaw "
                    f"{rpy[2]:.1f} deg is the {part.name}'s own yaw {part_rpy[2]:.1f} deg"
                    + (" turned by 180 degrees" if off > 90.0 else "")
                    + f", so that the fingers close across it: (roll, pitch, yaw) {text} deg.")
    if down:
        return (f"Orientation: the gripper points straight down (roll 180.0, pitch 0.0) with yaw {rpy[2]:.1f} deg: "
                f"(roll, pitch, yaw) {text} deg.")
    return f"Orientation for this move: (roll, pitch, yaw) {text} deg."


def answer(scene_lines: list[str], step_lines: list[str], goal: GoalPose, gripper: GripperPose,
           part: Part | None, nxt: str) -> str:
    """The whole turn: the scene in angles, the step's reasoning less its axis sentences, the orientation sentence,
    the target line, what comes next, and the Euler ACTION."""
    kept = [s for s in step_lines if not AXIS_WORDS.search(s)]
    think = "\n".join([*scene_lines, *kept, orientation_line(goal, gripper, part), EULER.render_target(goal),
                       f"Next: {nxt}"])
    return f"<think>\n{think}\n</think>\n<answer>\n{EULER.format_action(goal)}\n</answer>"


__all__ = ["AXIS_WORDS", "answer", "gripper_line", "orientation_line", "part_line"]
