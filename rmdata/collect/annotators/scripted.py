"""The scripted annotator plays the person at the terminal: it reads the teacher's reasoning against the scene table
(as a person does: "you read the cube's y as 0.010, the table says -0.025"), watches the outcome (it may use
simulator state, as a person watching the scene would) and writes short hints like the paper's ("Move over the
cube first", "The cube was knocked over because the gripper is too low"), naming the actual problem with its
numbers. A confirmation ("That fixed it: the gripper is right over the carrot now.") only answers a correction:
the move after a hint that named a problem, once the problem is gone.

Every hint is of one of ``rmdata.dialogue.reasoning.HINT_KINDS``, so that the oracle and the audit read it as meant.
"""

from __future__ import annotations

import random

import numpy as np

from rmdata.collect.annotators.base import RoundContext
from rmdata.dialogue.instruction import plan_from_instruction
from rmdata.dialogue.reasoning import hint_kind, stated_parts, vec_text
from rmdata.scene.pose import direction_angle_deg

GENERIC_SHARE = 0.2  # of the confirmations, the share said as the paper's generic "We are doing good, continue."
MISREAD = 0.015  # m: a stated centre or height this far from the table's is a misreading worth a hint
MISREAD_AXIS_DEG = 30.0


def _knocked_deg(before: dict, after: dict) -> float:
    """How far a part was tipped: for an elongated part the change of its long axis' elevation, for a box-like one
    how far it is from resting on one of its faces."""
    size = np.asarray(after.get("size", [1.0, 1.0, 1.0]), float)
    if "longitudinal" in before and "longitudinal" in after and float(size.max()) >= 1.3 * float(size.min()):
        def rise(d):
            return float(np.degrees(np.arcsin(min(1.0, abs(float(np.asarray(d["longitudinal"], float)[2]))))))
        return abs(rise(after) - rise(before))
    return _tilt_deg(after["quat_wxyz"])


def _tilt_deg(q_wxyz) -> float:
    """How far a box-like part is from resting on one of its faces (0 = upright)."""
    from rmdata.scene.pose import quat_wxyz_to_matrix

    R = quat_wxyz_to_matrix(np.asarray(q_wxyz))
    return float(np.degrees(np.arccos(np.clip(np.abs(R[2, :]).max(), -1.0, 1.0))))


class ScriptedAnnotator:
    """Hints from what happened: knocked parts, a too-low gripper, a grasp off the part, a missed grasp."""

    name = "scripted"

    def __init__(self, seed: int = 0, encourage: float = 0.35):
        self.seed = seed
        self._rng = random.Random(seed)
        self.encourage = encourage  # probability of a confirmation when a named problem was fixed
        self._problem_named = False
        self._named_kind: str | None = None

    def begin_episode(self, episode_seed: int) -> None:
        self._rng = random.Random(f"annotator-{self.seed}-{episode_seed}")
        self._problem_named, self._named_kind = False, None

    def identity(self) -> dict:
        return {"name": "scripted", "encourage": self.encourage}

    def hint(self, ctx: RoundContext) -> str | None:
        h = self._hint(ctx)
        # A confirmation answers a correction only: the move after a hint that named a problem, once the simulator
        # shows the problem gone, says what is right now ("the gripper is right over the carrot now"). Praise for
        # its own sake, round after round, would teach nothing; the paper's "We are doing good, continue." is kept
        # for a few of those confirmations.
        if h is None and self._problem_named and ctx.outcome is not None and ctx.outcome.status == "reached":
            fixed = self._fixed(ctx)
            if fixed is not None:
                self._problem_named = False
                if self._rng.random() < self.encourage:
                    return (f"That fixed it: {fixed}." if self._rng.random() >= GENERIC_SHARE
                            else "That fixed it. We are doing good, continue.")
        elif h is not None:
            self._problem_named, self._named_kind = True, hint_kind(h)
        return h

    def _fixed(self, ctx: RoundContext) -> str | None:
        """What is right now about the problem last named, when the simulator shows it gone (None: not yet)."""
        g = ctx.state_after.get("gripper", {})
        part = ctx.state_after.get(ctx.main_part or "", {})
        if not g or not part:
            return None
        gp, pp = np.asarray(g["position"], float), np.asarray(part["position"], float)
        kind, name = self._named_kind, ctx.main_part
        if kind == "off_xy":
            return f"the gripper is right over the {name} now" if np.linalg.norm((gp - pp)[:2]) < 0.015 else None
        if kind == "wrong_axis" and "longitudinal" in part:
            across = abs(float(np.asarray(g["binormal"], float) @ np.asarray(part["longitudinal"], float))) < 0.17
            return f"the fingers now close across the {name}" if across else None
        if kind == "too_low":
            return "the gripper stays clear of the table now" if gp[2] > 0.01 else None
        if kind == "early_close":
            return "the gripper is open again, ready to go down" if not g.get("closed", True) else None
        return "that move did what the hint asked"

    def _hint(self, ctx: RoundContext) -> str | None:
        if ctx.parse_error or ctx.action is None or ctx.outcome is None or ctx.outcome.success:
            return None  # parse failures get automatic feedback; a finished task needs no hint
        misread = self._reading_hint(ctx)
        if misread:
            return misread
        kind = _plan_kind(ctx.instruction)
        if kind in ("open", "close"):
            h = self._drawer_hint(ctx, opening=kind == "open")
        elif kind == "push":
            h = self._push_hint(ctx)
        else:
            h = self._pick_place_hint(ctx)
        if h:
            return h
        if ctx.outcome.status == "unreachable":
            return "The gripper could not reach that pose. Choose a pose it can reach."
        return None

    @staticmethod
    def _reading_hint(ctx: RoundContext) -> str | None:
        """What the reasoning misread, against the table it was given: a part's centre, its axis, the gripper's
        height. Only for reasoning that states what it read (the scripted oracle's lines); else nothing."""
        text = ctx.assistant_text
        table = {p.name: p for p in ctx.scene.parts}
        main = ctx.main_part
        for sp in stated_parts(text):
            name = sp.name
            if name not in table or (main and name != main):
                continue
            part = table[name]
            stated, axis = sp.center, sp.longitudinal
            off = stated - part.center
            if abs(off[1]) > MISREAD or abs(off[0]) > MISREAD:
                k = 1 if abs(off[1]) >= abs(off[0]) else 0
                xy = "xy"[k]
                return (f"The gripper is off in {xy} by {abs(off[k]) * 100:.1f} cm: you read the {name}'s centre "
                        f"{xy} as {stated[k]:.3f}, the table gives {part.center[k]:.3f}.")
            if off[2] < -MISREAD:
                return (f"That is too low: you read the {name}'s centre at z = {stated[2]:.3f}, the table gives "
                        f"z = {part.center[2]:.3f}, {abs(off[2]) * 100:.1f} cm higher.")
            if direction_angle_deg(axis, part.longitudinal, signed=False) > MISREAD_AXIS_DEG:
                return (f"Turn the fingers: the {name}'s longitudinal axis is {vec_text(part.longitudinal)}, not "
                        "the one you used; the gripper's lateral axis must be perpendicular to it.")
        a = ctx.action
        part = table.get(main) if main else None
        # Closing a drawer starts with a fist, closed on purpose far from the handle.
        fist = _plan_kind(ctx.instruction) == "close"
        if a is not None and part is not None and a.gripper == 1 and not ctx.scene.gripper.closed and not fist:
            # Closing with the fingertips above the part's top grasps air: any teacher, whatever it wrote.
            top = float(part.center[2] + 0.5 * float(np.abs(np.array([part.longitudinal[2], part.binormal[2],
                                                                          part.normal[2]])) @ part.size))
            z = float(ctx.scene.gripper.position[2])
            if z > top + MISREAD:
                return (f"You closed the gripper too early: the fingertips are at z = {z:.3f}, "
                        f"{(z - top) * 100:.1f} cm above the {main}'s top. Close the gripper only when the fingers "
                        f"are around the {main}.")
        return None

    @staticmethod
    def _moved(ctx: RoundContext, name: str | None) -> tuple[np.ndarray, np.ndarray] | None:
        if not name or name not in ctx.state_before or name not in ctx.state_after:
            return None
        return np.asarray(ctx.state_before[name]["position"]), np.asarray(ctx.state_after[name]["position"])

    def _drawer_hint(self, ctx: RoundContext, opening: bool) -> str | None:
        a = ctx.action
        pos = self._moved(ctx, ctx.main_part)
        grip_after = np.asarray(ctx.state_after.get("gripper", {}).get("position", a.position))
        grip_before = ctx.scene.gripper.position
        if pos is None:
            return None
        handle_before, handle_after = pos
        handle_moved = float(np.linalg.norm(handle_after - handle_before))
        gripper_moved = float(np.linalg.norm(grip_after - grip_before))
        if (opening and a.gripper == 1 and not ctx.scene.gripper.closed
                and np.linalg.norm(grip_after - handle_after) > 0.03):
            return "Close the gripper only when the fingers are around the drawer handle; move onto the handle first."
        if opening and a.gripper == 1 and ctx.scene.gripper.closed and gripper_moved > 0.05 and handle_moved < 0.02:
            return "The gripper slipped off the handle. Open it and grasp the handle again before pulling."
        cabinet = ctx.state_after.get("cabinet", {}).get("position")
        if (not opening and a.gripper == 1 and ctx.scene.gripper.closed and cabinet is not None
                and gripper_moved > 0.05 and handle_moved < 0.005):
            # A push that missed went past the drawer's face (nearer the cabinet's centre than the handle is)
            # without moving it; a move to the point in front of the drawer is no push at all.
            cab = np.asarray(cabinet)[:2]
            if np.linalg.norm(grip_after[:2] - cab) < np.linalg.norm(handle_after[:2] - cab):
                return "The push missed the drawer. Line the gripper up with the handle before pushing."
        if ctx.outcome.status == "unreachable":
            return "The gripper could not reach that pose. Approach the handle from the front of the cabinet."
        return None

    def _push_hint(self, ctx: RoundContext) -> str | None:
        pos = self._moved(ctx, ctx.main_part)
        goal = next((v["position"] for k, v in ctx.state_after.items()
                     if isinstance(v, dict) and "position" in v and k not in (ctx.main_part, "gripper")), None)
        if pos is None or goal is None:
            return None
        before, after = pos
        goal = np.asarray(goal)
        if np.linalg.norm(after - before) > 0.01 and (np.linalg.norm((after - goal)[:2])
                                                       > np.linalg.norm((before - goal)[:2]) + 0.01):
            return (f"The {ctx.main_part} went the wrong way. Go behind it, on the far side from the goal, "
                    "and push it again.")
        return None

    def _pick_place_hint(self, ctx: RoundContext) -> str | None:
        name = ctx.main_part
        a = ctx.action
        before = ctx.state_before.get(name, {}) if name else {}
        after = ctx.state_after.get(name, {}) if name else {}
        flags = ctx.state_after.get("flags", {})
        grasped = any(v for k, v in flags.items() if "grasp" in k)
        # Only a closed gripper can have held it (a contact flag can linger from before a reset).
        was_grasped = ctx.scene.gripper.closed and any(
            v for k, v in ctx.state_before.get("flags", {}).items() if "grasp" in k)
        if was_grasped and not grasped and a.gripper == 0 and name:
            # Released, and the task is not done (success returned above): it missed the target.
            return (f"The {name} was released in the wrong place. Pick it up again and hold it right above the "
                    "target before opening the gripper.")
        if was_grasped and not grasped and name:
            return f"The {name} slipped out of the gripper. Open it, move over the {name} and grasp it again."
        if before and after:
            moved = float(np.linalg.norm(np.subtract(after["position"], before["position"])))
            # A ball rolls: only box-like parts can be knocked over. A lying carrot or can rolls about its long axis
            # without being knocked over: for an elongated part only its long axis' rise or fall counts.
            tilted = not after.get("round", False) and _knocked_deg(before, after) > 20.0
            if not grasped and tilted:
                return f"The {name} was knocked over because the gripper is too low."
            if not grasped and moved > 0.015 and a.gripper == 0:
                return f"The gripper pushed the {name}. Move over the {name} first, then go straight down."
        if ctx.outcome.status == "unreachable" and a.position[2] < 0.01:
            return "The gripper is too low: it hit the table. Keep the target above the table."
        if before and name and a.gripper == 0 and not ctx.scene.gripper.closed:
            obj = np.asarray(ctx.state_after[name]["position"])
            off = a.position[:2] - obj[:2]
            if np.linalg.norm(off) > 0.02:
                axis = "y" if abs(off[1]) >= abs(off[0]) else "x"
                return (f"The gripper is off in {axis} by {abs(off[1 if axis == 'y' else 0]) * 100:.0f} cm. "
                        f"Move over the {name} first.")
        if a.gripper == 1 and not grasped and name and any("grasp" in k for k in flags):
            return f"The grasp missed the {name}. Open the gripper and move over it again."
        if name and a.gripper == 0 and not ctx.scene.gripper.closed:
            # A person looking at the scene knows the part's true shape; for a cube any face axis will do.
            size = np.asarray(after.get("size", [1.0, 1.0, 1.0]))
            long_axis = np.asarray(after.get("longitudinal", [1.0, 0.0, 0.0]))
            elongated = float(size.max()) >= 1.3 * float(size.min())
            low = a.position[2] < float(after.get("position", [0, 0, 0])[2]) + 0.05
            if elongated and low and abs(float(a.binormal @ long_axis)) > 0.7:
                return (f"The gripper's lateral axis should be perpendicular to the {name}'s longitudinal axis, "
                        "not parallel to it.")
        return None


def _plan_kind(instruction: str) -> str | None:
    # The person knows what the task asks; the task suite's instruction grammar says it in one word.
    try:
        return plan_from_instruction(instruction).kind
    except ValueError:
        return None
