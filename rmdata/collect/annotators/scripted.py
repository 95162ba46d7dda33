"""The scripted annotator plays the person at the terminal: it reads the teacher's reasoning against the scene table
(as a person does: "you misread the cube's centre y as 0.010, but the table gives -0.025"), watches the outcome (it
may use simulator state, as a person watching the scene would, to judge *whether* something went wrong) and writes
short hints like the paper's ("Move over the cube first"), naming the actual problem with its numbers.

Every hint comes in two forms (``rmdata.records.Hint``): what the annotator says, which the teacher reads, and the
model's own self-talk, which folding puts at the top of the answer ("I misread the cube's centre y as 0.010, but the
table gives -0.025 ..."): first person, what it got wrong and what the table says, never addressing anyone.

Only true hints: every number a hint states is read off the table of the round it opens (``RoundContext.
scene_after``, which the teacher sees beside the hint) or compares it with the table before the move, in the clauses
of ``rmdata.dialogue.hints`` that ``rmdata audit`` re-derives (hint_truth). A problem the table does not show is not
claimed: the hint names what is actually wrong, or nothing. A confirmation ("That fixed it: the gripper is right over
the carrot now.") answers a correction only, when the problem it named was measurably there and is measurably gone.

Every hint is of one of ``rmdata.dialogue.reasoning.HINT_KINDS``, so that the oracle and the audit read it as meant.
"""

from __future__ import annotations

import random

import numpy as np

from rmdata.collect.annotators.base import RoundContext
from rmdata.dialogue.hints import claim, top_of, vertical_extent
from rmdata.dialogue.instruction import plan_from_instruction
from rmdata.dialogue.reasoning import hint_kind, stated_parts, vec_text
from rmdata.records import Hint, Part, SceneInfo
from rmdata.scene.pose import cross3, direction_angle_deg

GENERIC_SHARE = 0.2  # of the confirmations, the share said as the paper's generic "We are doing good, continue."
MISREAD = 0.015  # m: a stated centre or height this far from the table's is a misreading worth a hint
MISREAD_HEIGHT = 0.01  # m: a part read this much shorter than the table's (the noisy oracle's least is 1.5 cm)
MISREAD_AXIS_DEG = 30.0
OFF_XY = 0.01  # m: the gripper is "off" a part in x or y beyond this (a hint says so only then)
OVER_XY = 0.015  # m: the gripper is "right over" a part within this, in the table
ACROSS_COS = 0.17  # |binormal . longitudinal| below this: the fingers close across an elongated part (~80-100 deg)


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


def _part(scene: SceneInfo | None, name: str | None) -> Part | None:
    if scene is None or not name:
        return None
    return next((p for p in scene.parts if p.name == name), None)


def _cm(d: float) -> float:
    return abs(float(d)) * 100.0


class ScriptedAnnotator:
    """Hints from what happened: knocked parts, a too-low gripper, a grasp off the part, a missed grasp."""

    name = "scripted"

    def __init__(self, seed: int = 0, encourage: float = 0.35):
        self.seed = seed
        self._rng = random.Random(seed)
        self.encourage = encourage  # probability of a confirmation when a named problem was fixed
        self._named: str | None = None  # the measurable problem last named ("off", "axis", "closed"), if any

    def begin_episode(self, episode_seed: int) -> None:
        self._rng = random.Random(f"annotator-{self.seed}-{episode_seed}")
        self._named = None

    def identity(self) -> dict:
        return {"name": "scripted", "encourage": self.encourage}

    def hint(self, ctx: RoundContext) -> Hint | None:
        after = ctx.scene_after or ctx.scene
        h = self._hint(ctx, after)
        # A confirmation answers a correction only: the move after a hint that named a problem the table showed,
        # once the table shows it gone, says what is right now. Praise for its own sake, round after round, would
        # teach nothing; the paper's "We are doing good, continue." is kept for a few of those confirmations.
        if h is None and self._named and ctx.outcome is not None and ctx.outcome.status == "reached":
            fixed = self._fixed(ctx, after)
            if fixed is not None:
                self._named = None
                if self._rng.random() < self.encourage:
                    if self._rng.random() < GENERIC_SHARE:
                        return Hint("That fixed it. We are doing good, continue.",
                                    "That worked; I go on with the plan.")
                    return Hint(f"That fixed it: {fixed}.", f"That fixed it: {fixed}.")
        elif h is not None:
            self._named = self._problem(ctx, after, h)
        return h

    def _problem(self, ctx: RoundContext, after: SceneInfo, h: Hint) -> str | None:
        """The problem a hint named, when the table after the move measurably shows it (a confirmation can then
        say it is gone); None for a problem no later table can show fixed."""
        kind, part, g = hint_kind(h.text), _part(after, ctx.main_part), after.gripper
        if part is None:
            return None
        if kind == "off_xy" and float(np.linalg.norm(g.position[:2] - part.center[:2])) >= OVER_XY:
            return "off"
        if kind == "wrong_axis" and _elongated(part) and abs(float(g.binormal @ part.longitudinal)) >= ACROSS_COS:
            return "axis"
        if kind == "early_close" and g.closed:
            return "closed"
        return None

    def _fixed(self, ctx: RoundContext, after: SceneInfo) -> str | None:
        """What is right now about the problem last named, when the table shows it gone (None: not yet)."""
        name = ctx.main_part
        part, g = _part(after, name), after.gripper
        if part is None:
            return None
        if self._named == "off":
            return claim("over", name=name) if np.linalg.norm(g.position[:2] - part.center[:2]) < OVER_XY else None
        if self._named == "axis":
            return claim("across", name=name) if abs(float(g.binormal @ part.longitudinal)) < ACROSS_COS else None
        if self._named == "closed":
            return claim("open_again") if not g.closed else None
        return None

    def _hint(self, ctx: RoundContext, after: SceneInfo) -> Hint | None:
        if ctx.parse_error or ctx.action is None or ctx.outcome is None or ctx.outcome.success:
            return None  # parse failures get automatic feedback; a finished task needs no hint
        misread = self._reading_hint(ctx, after)
        if misread:
            return misread
        kind = _plan_kind(ctx.instruction)
        if kind in ("open", "close"):
            h = self._drawer_hint(ctx, after, opening=kind == "open")
        elif kind == "push":
            h = self._push_hint(ctx, after)
        else:
            h = self._pick_place_hint(ctx, after)
        if h:
            return h
        if ctx.outcome.status == "unreachable":
            return Hint(f"The gripper {claim('unreached')} that pose. Choose a pose it can reach.",
                        f"The arm {claim('unreached')} the pose I asked for, so I need a pose it can reach.")
        return None

    @staticmethod
    def _reading_hint(ctx: RoundContext, after: SceneInfo) -> Hint | None:
        """What the reasoning misread, against the table it was given: a part's centre, its height, its axis, the
        gripper's height. Only for reasoning that states what it read (the scripted oracle's lines); else nothing.
        The table's values quoted are those of the table the hint is read with."""
        table = {p.name: p for p in ctx.scene.parts}
        main = ctx.main_part
        for sp in stated_parts(ctx.assistant_text):
            name = sp.name
            if name not in table or (main and name != main):
                continue
            part = table[name]
            now = _part(after, name) or part
            off = sp.center - part.center
            if abs(off[1]) > MISREAD or abs(off[0]) > MISREAD:
                k = 1 if abs(off[1]) >= abs(off[0]) else 0
                xy, value = "xy"[k], float(now.center[k])
                read = claim("centre", name=name, axis=xy, stated=sp.center[k], value=value)
                apart = f"{_cm(sp.center[k] - value):.1f} cm apart"
                g_off = float(after.gripper.position[k] - value)
                if abs(g_off) > OFF_XY:
                    where = claim("off", cm=_cm(g_off), axis=xy, name=name)
                    return Hint(f"You {read}: {apart}, and {where}. Move over the {name}.",
                                f"I {read}: {apart}, and {where}.")
                return Hint(f"You {read}: {apart}. Aim at the {name}'s centre.", f"I {read}: {apart}.")
            stated = Part(name, sp.center, sp.size, sp.longitudinal, sp.normal, cross3(sp.normal, sp.longitudinal))
            short = vertical_extent(now) - vertical_extent(stated)
            if short > MISREAD_HEIGHT:
                h = claim("height", name=name, value=vertical_extent(now))
                return Hint(f"That is too low: you took the {name} to be {vertical_extent(stated):.3f} m tall, but "
                            f"{h}, so its top is {_cm(short):.1f} cm higher than you used.",
                            f"I took the {name} to be {vertical_extent(stated):.3f} m tall, but {h}: its top is "
                            f"{_cm(short):.1f} cm higher, so the heights I derived were too low.")
            if off[2] < -MISREAD:
                read = claim("centre", name=name, axis="z", stated=sp.center[2], value=now.center[2])
                return Hint(f"That is too low: you {read}, {_cm(sp.center[2] - now.center[2]):.1f} cm higher.",
                            f"I {read}, {_cm(sp.center[2] - now.center[2]):.1f} cm higher, so my heights were too "
                            "low.")
            if direction_angle_deg(sp.longitudinal, part.longitudinal, signed=False) > MISREAD_AXIS_DEG:
                ax = claim("axis", name=name, vec=vec_text(now.longitudinal))
                return Hint(f"Turn the fingers: {ax}, not {vec_text(sp.longitudinal)}; the gripper's lateral axis "
                            "must be perpendicular to it.",
                            f"I took the {name}'s longitudinal axis to be {vec_text(sp.longitudinal)}, but {ax}: the "
                            f"lateral axis must be perpendicular to it, so that the fingers close across the {name}.")
        a = ctx.action
        part = _part(after, main)
        # Closing a drawer starts with a fist, closed on purpose far from the handle.
        fist = _plan_kind(ctx.instruction) == "close"
        if a is not None and part is not None and a.gripper == 1 and not ctx.scene.gripper.closed and not fist:
            # Closing with the fingertips above the part's top grasps air: any teacher, whatever it wrote.
            top, z = top_of(part), float(after.gripper.position[2])
            if z > top + MISREAD and after.gripper.closed:
                where = claim("above_top", z=z, cm=_cm(z - top), name=main, top=top)
                return Hint(f"You closed the gripper too early: {where}. Close the gripper only when the fingers "
                            f"are around the {main}.",
                            f"I closed the gripper too early: {where}, so the fingers closed on nothing.")
        return None

    @staticmethod
    def _moved(ctx: RoundContext, name: str | None) -> tuple[np.ndarray, np.ndarray] | None:
        if not name or name not in ctx.state_before or name not in ctx.state_after:
            return None
        return np.asarray(ctx.state_before[name]["position"]), np.asarray(ctx.state_after[name]["position"])

    def _drawer_hint(self, ctx: RoundContext, after: SceneInfo, opening: bool) -> Hint | None:
        a, name = ctx.action, ctx.main_part
        pos = self._moved(ctx, name)
        grip_after = np.asarray(ctx.state_after.get("gripper", {}).get("position", a.position))
        grip_before = ctx.scene.gripper.position
        handle = _part(after, name)
        if pos is None or handle is None:
            return None
        handle_before, handle_after = pos
        handle_moved = float(np.linalg.norm(handle_after - handle_before))
        gripper_moved = float(np.linalg.norm(grip_after - grip_before))
        away = claim("from_gripper", cm=_cm(np.linalg.norm(after.gripper.position - handle.center)), name=name)
        if (opening and a.gripper == 1 and not ctx.scene.gripper.closed
                and np.linalg.norm(grip_after - handle_after) > 0.03):
            return Hint(f"Close the gripper only when the fingers are around the {name}: {away}. Move onto the "
                        "handle first.",
                        f"I closed the gripper too early: {away}, so I move onto the handle first.")
        if opening and a.gripper == 1 and ctx.scene.gripper.closed and gripper_moved > 0.05 and handle_moved < 0.02:
            return Hint(f"The gripper slipped off the handle: {away}. Open it and grasp the handle again before "
                        "pulling.",
                        f"The gripper slipped off the handle: {away}, so I open it and grasp the handle again "
                        "before pulling.")
        cabinet = ctx.state_after.get("cabinet", {}).get("position")
        before = _part(ctx.scene, name)
        still = before is not None and float(np.linalg.norm(handle.center - before.center)) < 0.005
        if (not opening and a.gripper == 1 and ctx.scene.gripper.closed and cabinet is not None
                and gripper_moved > 0.05 and handle_moved < 0.005 and still):
            # A push that missed went past the drawer's face (nearer the cabinet's centre than the handle is)
            # without moving it; a move to the point in front of the drawer is no push at all.
            cab = np.asarray(cabinet)[:2]
            if np.linalg.norm(grip_after[:2] - cab) < np.linalg.norm(handle_after[:2] - cab):
                return Hint(f"The push missed the drawer: {claim('still', name=name)}. Line the gripper up with "
                            "the handle before pushing.",
                            f"The push missed the drawer: {claim('still', name=name)}, so I line the gripper up "
                            "with the handle before pushing.")
        if ctx.outcome.status == "unreachable":
            return Hint(f"The gripper {claim('unreached')} that pose. Approach the handle from the front of the "
                        "cabinet.",
                        f"The arm {claim('unreached')} that pose, so I approach the handle from the front of the "
                        "cabinet.")
        return None

    def _push_hint(self, ctx: RoundContext, after: SceneInfo) -> Hint | None:
        name = ctx.main_part
        pos = self._moved(ctx, name)
        goal_name = next((k for k, v in ctx.state_after.items()
                          if isinstance(v, dict) and "position" in v and k not in (name, "gripper")), None)
        if pos is None or goal_name is None:
            return None
        before, after_pos = pos
        goal = np.asarray(ctx.state_after[goal_name]["position"])
        if np.linalg.norm(after_pos - before) > 0.01 and (np.linalg.norm((after_pos - goal)[:2])
                                                          > np.linalg.norm((before - goal)[:2]) + 0.01):
            p0, p1, g1 = _part(ctx.scene, name), _part(after, name), _part(after, goal_name)
            g0 = _part(ctx.scene, goal_name)
            farther = ""
            if None not in (p0, p1, g0, g1):
                d = (float(np.linalg.norm((p1.center - g1.center)[:2]))
                     - float(np.linalg.norm((p0.center - g0.center)[:2])))
                if d > 0.005:  # what the tables show; a smaller change is not said
                    farther = ": " + claim("farther", name=name, cm=_cm(d), target=goal_name)
            return Hint(f"The {name} went the wrong way{farther}. Go behind it, on the far side from the goal, and "
                        "push it again.",
                        f"The {name} went the wrong way{farther}, so I go behind it, on the far side from the goal, "
                        "and push it again.")
        return None

    def _pick_place_hint(self, ctx: RoundContext, after: SceneInfo) -> Hint | None:
        name = ctx.main_part
        a = ctx.action
        before = ctx.state_before.get(name, {}) if name else {}
        sim_after = ctx.state_after.get(name, {}) if name else {}
        flags = ctx.state_after.get("flags", {})
        grasped = any(v for k, v in flags.items() if "grasp" in k)
        p0, p1, g = _part(ctx.scene, name), _part(after, name), after.gripper
        moved = "" if p0 is None or p1 is None else claim(
            "moved", name=name, cm=_cm(np.linalg.norm(p1.center - p0.center)))
        gap = "" if p1 is None else claim("from_gripper", cm=_cm(np.linalg.norm(g.position - p1.center)), name=name)
        # Only a closed gripper can have held it (a contact flag can linger from before a reset).
        was_grasped = ctx.scene.gripper.closed and any(
            v for k, v in ctx.state_before.get("flags", {}).items() if "grasp" in k)
        if was_grasped and not grasped and a.gripper == 0 and name:
            # Released, and the task is not done (success returned above): it missed the target.
            where = self._from_target(ctx, after, p1)
            return Hint(f"The {name} was released in the wrong place{where}. Pick it up again and hold it right "
                        "above the target before opening the gripper.",
                        f"I released the {name} in the wrong place{where}, so I pick it up again and hold it right "
                        "above the target before opening the gripper.")
        if was_grasped and not grasped and name:
            tail = f": {gap}" if gap else ""
            return Hint(f"The {name} slipped out of the gripper{tail}. Open it, move over the {name} and grasp it "
                        "again.",
                        f"The {name} slipped out of the gripper{tail}, so I open it, move over the {name} and grasp "
                        "it again.")
        if before and sim_after:
            shift = float(np.linalg.norm(np.subtract(sim_after["position"], before["position"])))
            seen_shift = 0.0 if p0 is None or p1 is None else float(np.linalg.norm(p1.center - p0.center))
            tail = f": {moved}" if moved and seen_shift >= 0.005 else ""
            # A ball rolls: only box-like parts can be knocked over. A lying carrot or can rolls about its long axis
            # without being knocked over: for an elongated part only its long axis' rise or fall counts.
            tilted = not sim_after.get("round", False) and _knocked_deg(before, sim_after) > 20.0
            if not grasped and tilted:
                return Hint(f"The {name} was knocked over{tail}. Move above it first, then go straight down.",
                            f"The {name} was knocked over{tail}, so I have to come at it from straight above.")
            if not grasped and shift > 0.015 and seen_shift > 0.01 and a.gripper == 0:
                return Hint(f"The gripper pushed the {name}: {moved}. Move over the {name} first, then go straight "
                            "down.",
                            f"The gripper pushed the {name}: {moved}, so I move right over it first and then go "
                            "straight down.")
        if ctx.outcome.status == "unreachable" and a.position[2] < 0.01:
            return Hint(f"The gripper is too low: it {claim('unreached')} a target at the table. Keep the target "
                        "above the table.",
                        f"That target was too low: the gripper {claim('unreached')} it, at the table, so I keep the "
                        "target above the table.")
        g0 = ctx.scene.gripper.position
        only_up = float(np.linalg.norm(a.position[:2] - g0[:2])) < 0.005 and a.position[2] > g0[2]
        if p1 is not None and a.gripper == 0 and not ctx.scene.gripper.closed and not only_up:
            off = g.position[:2] - p1.center[:2]
            if np.linalg.norm(off) > 0.02:
                k = 1 if abs(off[1]) >= abs(off[0]) else 0
                where = claim("off", cm=_cm(off[k]), axis="xy"[k], name=name)
                return Hint(f"{where[0].upper()}{where[1:]}. Move over the {name} first.",
                            f"{where[0].upper()}{where[1:]}, so I move right over it first.")
        if a.gripper == 1 and not grasped and name and any("grasp" in k for k in flags):
            tail = f": {gap}" if gap else ""
            return Hint(f"The grasp missed the {name}{tail}. Open the gripper and move over it again.",
                        f"The grasp missed the {name}{tail}, so I open the gripper and move over it again.")
        if p1 is not None and a.gripper == 0 and not ctx.scene.gripper.closed and _elongated(p1):
            low = g.position[2] < float(p1.center[2]) + 0.05
            deg = direction_angle_deg(g.binormal, p1.longitudinal, signed=False)
            if low and deg < 45.0:
                lat = claim("lateral", deg=deg, name=name)
                return Hint(f"{lat[0].upper()}{lat[1:]}: it should be perpendicular to it, not parallel.",
                            f"{lat[0].upper()}{lat[1:]}; it must be perpendicular to it, so I turn the fingers.")
        return None

    @staticmethod
    def _from_target(ctx: RoundContext, after: SceneInfo, part: Part | None) -> str:
        """": the cube lies 4.2 cm from the centre of the plate" from the table, or "" when it cannot be said."""
        try:
            target = plan_from_instruction(ctx.instruction).target
        except ValueError:
            return ""
        dst = next((p for p in after.parts if p.name == target or p.name.startswith(f"{target} ")), None)
        if part is None or dst is None or not target:
            return ""
        d = float(np.linalg.norm(part.center[:2] - dst.center[:2]))
        return ": " + claim("from_target", name=part.name, cm=_cm(d), target=dst.name)


def _elongated(p: Part) -> bool:
    return float(p.size.max()) >= 1.3 * float(p.size.min())


def _plan_kind(instruction: str) -> str | None:
    # The person knows what the task asks; the task suite's instruction grammar says it in one word.
    try:
        return plan_from_instruction(instruction).kind
    except ValueError:
        return None
