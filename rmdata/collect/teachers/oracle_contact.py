"""Oracle plans that act by contact rather than by carrying: pulling a drawer open by its handle, pushing a drawer
shut, pushing a ball into a gate. Same rules as the pick-and-place plans: the scene table and the conversation only.

Every plan is reactive: it reads where the gripper and the parts are now and answers the next goal. Being asked
again means the task is not done yet, so a move that ended where it was meant to is followed by a further one.
"""

from __future__ import annotations

import numpy as np

from rmdata.collect.teachers.geometry import RETRY_OFFSETS, find_part, height_of, vec_text
from rmdata.records import Part
from rmdata.scene.pose import direction_angle_deg

PRE_CONTACT = 0.10  # m in front of a handle / behind a ball before moving in
PULL = 0.20  # m a drawer is pulled out in one move
NUDGE = 0.04  # m a further pull or push goes past where the last one ended
ALIGN = 0.025  # m: the gripper counts as at a via point within this
UP = np.array([0.0, 0.0, 1.0])
VERTICAL_BAR_DOWN_DEG = 60.0  # how far the hand points down when it grasps a vertical bar (the drawer tasks' start)
GATE_VIA = 0.12  # m in front of a gate's centre where a carried ball lines up with the mouth
SAME_AXIS_DEG = 5.0  # the orientation line's axis counts as the ACTION's within this (``rmdata audit`` reads it so)
KEPT_DEG = 30.0  # a longitudinal axis this far from the one the last move asked for, position reached: it kept its own
SHUT = 0.005  # m: a drawer front nearer the cabinet's face than this shows as flush in the table
# How an answer says the gripper cannot turn: the oracle (oracle.py's FIXED_CLAIM) reads it back from earlier answers.
FIXED_CLAIM = "so its orientation is fixed here"
GATE_STOP = 0.04  # m short of the gate's centre where it is let go (the goal point sits near the back net)


def _horizontal(v: np.ndarray, fallback=(-1.0, 0.0, 0.0)) -> np.ndarray:
    h = np.array([v[0], v[1], 0.0])
    n = np.linalg.norm(h)
    return h / n if n > 1e-6 else np.array(fallback, dtype=float)


def _half_depth(p: Part, u: np.ndarray) -> float:
    """Half the extent of a part's box along direction u."""
    return 0.5 * float(sum(s * abs(a @ u) for s, a in zip(p.size, (p.longitudinal, p.binormal, p.normal), strict=True)))


def contact_step(solver):
    kind = solver.plan.kind
    if kind == "push":
        return _push(solver)
    return _drawer(solver, opening=kind == "open")


def _drawer(solver, opening: bool):
    scene = solver.scene
    obj = solver.plan.source  # "drawer"
    handle = find_part(scene, obj, ("handle",))
    front = find_part(scene, obj, ("front", ""))
    cabinet = next((p for p in scene.parts if p.name in ("cabinet", f"{obj} cabinet", "cabinet body")), None)
    g = scene.gripper
    # The drawer slides along the cabinet's front normal: from the cabinet's centre out through the drawer front.
    ref = cabinet.center if cabinet is not None else front.center - 0.1 * _horizontal(front.normal)
    u = _horizontal(front.center - ref)
    # The bar as it stands. The fingers must close across it (the base prompt's grasp rule): a vertical bar
    # (ManiSkill's cabinet) with them opening sideways, the hand pointing into the cabinet and VERTICAL_BAR_DOWN_DEG
    # down, as the arm starts there; a horizontal bar (MetaWorld's) with the hand level and them opening vertically.
    # A handle's bar runs across the sliding direction, never along it: when the table's longitudinal axis points
    # along the slide (the posts that hold the bar off the front can look longer than the bar), the bar is the
    # handle's next axis.
    bar = min((handle.longitudinal, handle.binormal), key=lambda a: abs(float(a @ u)) / np.linalg.norm(a))
    bar = bar / np.linalg.norm(bar)
    vertical = abs(float(bar[2])) > 0.7
    down = np.radians(VERTICAL_BAR_DOWN_DEG) if vertical else 0.0
    l = -u * np.cos(down) - UP * np.sin(down)  # into the cabinet (and down, for a vertical bar)
    b = np.cross(l, bar)
    if np.linalg.norm(b) < 0.2:  # pointing nearly along the bar: any lateral axis across the pointing direction
        b = np.cross(l, UP) if np.linalg.norm(np.cross(l, UP)) > 0.2 else np.cross(l, [0.0, 1.0, 0.0])
    b = b / np.linalg.norm(b)
    # The fingers are alike: of b and -b take the one nearer the current binormal (the least turn).
    if b @ g.binormal < 0:
        b = -b
    solver.say(solver.voice.phrase("slide", u=vec_text(u), bar=vec_text(bar)))
    # The orientation line goes here, once the step (and so the orientation it outputs) is known: it says the
    # orientation of this move, whichever that is.
    at = len(solver.lines)
    fixed = _fixed_orientation(solver)
    if fixed is not None:
        # An arm that keeps its orientation (MetaWorld's hand points down whatever is asked): every move keeps it,
        # rather than ask for a turn that never comes and say an orientation the ACTION does not have.
        l, b = g.longitudinal, g.binormal
    p, tl, tb, grip, nxt = (_open_step if opening else _close_step)(solver, handle, front, cabinet, ref, u, l, b)
    if fixed is not None:
        line = fixed
    elif direction_angle_deg(tl, l) <= SAME_AXIS_DEG:
        aim = (f"into the cabinet and {VERTICAL_BAR_DOWN_DEG:.0f} degrees down, since the bar is vertical"
               if vertical else "into the cabinet, level, since the bar is horizontal")
        line = solver.voice.phrase("bar_axes", aim=aim, l=vec_text(l), bar=vec_text(bar), b=vec_text(b))
    else:
        # A step in place (closing, pulling, pushing) keeps the orientation the gripper has: the line says that one.
        line = (f"Orientation: this step keeps the gripper's current axes, longitudinal axis {vec_text(tl)} and "
                f"binormal {vec_text(tb)}; it turns only to approach the handle.")
    solver.lines.insert(at, line)
    return p, tl, tb, grip, nxt


def _fixed_orientation(solver) -> str | None:
    """The orientation line of a gripper found not to turn (the last move asked for another longitudinal axis,
    reached its position and kept its own), or of one an earlier answer found so; None when it turns."""
    g, last = solver.scene.gripper, solver.turn.last_action
    keep = f"longitudinal axis {vec_text(g.longitudinal)}, binormal {vec_text(g.binormal)}"
    if solver.turn.orientation_fixed:
        return f"Orientation: an earlier move showed that the gripper keeps its orientation, {FIXED_CLAIM}: {keep}."
    if (last is not None and np.linalg.norm(g.position - last.position) < ALIGN
            and direction_angle_deg(last.longitudinal, g.longitudinal) > KEPT_DEG):
        return (f"Orientation: {keep}. The last move asked for the longitudinal axis {vec_text(last.longitudinal)} "
                f"and the gripper kept {vec_text(g.longitudinal)}, {FIXED_CLAIM}; every move keeps it.")
    return None


def _open_step(solver, handle, front, cabinet, ref, u, l, b):
    g = solver.scene.gripper
    gp = g.position
    solver.plan_once("1) move in front of the handle; 2) move onto it; 3) close the gripper on it; 4) pull the "
                     "drawer out along the sliding direction; 5) open the gripper.")
    target = handle.center
    at_handle = np.linalg.norm(gp - target) < ALIGN
    holding = g.closed and np.linalg.norm(gp - handle.center) < 0.04
    if holding:
        pull_to = gp + (PULL if np.linalg.norm(gp - target) < ALIGN else NUDGE) * u
        solver.say(f"Current step 4: the handle is held; I pull it straight out along {vec_text(u)} "
                   f"to {vec_text(pull_to)}, keeping the gripper closed.")
        return pull_to, g.longitudinal, g.binormal, 1, (
            "if the drawer is open far enough the task is done; otherwise pull a little further.")
    if g.closed:
        solver.say("The gripper is closed but does not hold the handle; opening it is a standalone step.")
        return gp, g.longitudinal, g.binormal, 0, "approach the handle again."
    if at_handle:
        solver.say("Current step 3: the fingers are around the handle, so I close the gripper without moving.")
        return gp, g.longitudinal, g.binormal, 1, "then pull the drawer out."
    return _via(solver, target, u, l, b, grip=0, what="the handle")


def _close_step(solver, handle, front, cabinet, ref, u, l, b):
    g = solver.scene.gripper
    gp = g.position
    solver.plan_once("1) close the gripper (a fist pushes better); "
                     "2) move in front of the drawer front at the handle's "
                     "height; 3) push the drawer in along the sliding direction until it is flush with the cabinet.")
    face = (float(ref @ u) + _half_depth(cabinet, u)) if cabinet is not None else float(front.center @ u) - 0.15
    # Push point: the handle's height and lateral place, driven until the handle stands where a shut drawer has it.
    sticking_out = float(handle.center @ u) - float(front.center @ u)
    depth_now = max(float(handle.center @ u) - face - sticking_out, 0.0)
    push_to = handle.center - (depth_now + 0.02) * u
    solver.say(solver.voice.phrase("face", face=face, u=vec_text(u), out=depth_now))
    if not g.closed:
        solver.say("Current step 1: closing the gripper is a standalone step; I close it where it is.")
        return gp, g.longitudinal, g.binormal, 1, "then move in front of the drawer."
    rel = gp - handle.center
    s_out = float(rel @ u)  # how far in front of the handle the gripper is
    off = float(np.linalg.norm(rel - s_out * u))  # how far to the side of or above/below the sliding line
    if off < ALIGN and -0.05 < s_out < PRE_CONTACT - ALIGN:
        # In contact already and still asked: the task is not done, so the drawer has further to go. When the
        # table shows its front flush, saying "not shut" would contradict the number just given: the turn says
        # what it sees (flush by the table) and why it pushes anyway (the task is still asked for).
        push_to = gp - NUDGE * u
        why = ("the table shows the drawer front flush with the cabinet, but the task is not done, so it has "
               "further to go" if depth_now < SHUT else "the drawer is not shut yet")
        solver.say(f"Current step 3: the gripper is at the drawer and {why}; I push {NUDGE:.2f} m "
                   f"further along {vec_text(-u)} to {vec_text(push_to)}.")
        return push_to, g.longitudinal, g.binormal, 1, "if the drawer is shut the task is done; otherwise push again."
    if off < ALIGN and abs(s_out - PRE_CONTACT) < ALIGN:
        solver.say(f"Current step 3: push the drawer in to {vec_text(push_to)} (its handle where a shut drawer has it, "
                   "plus 2 cm), keeping the gripper closed.")
        return push_to, g.longitudinal, g.binormal, 1, "if the drawer is shut the task is done; otherwise push again."
    return _via(solver, handle.center, u, l, b, grip=1, what="the drawer front", move_in=False)


def _via(solver, target: np.ndarray, u: np.ndarray, l: np.ndarray, b: np.ndarray, grip: int, what: str,
         move_in: bool = True):
    """Approach ``target`` from ``PRE_CONTACT`` out along u: first the point in front of it, then (``move_in``) the
    target itself."""
    g = solver.scene.gripper
    pre = target + PRE_CONTACT * u
    # Where the gripper went instead when that point was out of reach counts as in front of it too.
    at_pre = np.linalg.norm(g.position - pre) < ALIGN or (solver.refuses(pre, l, b, grip) and any(
        np.linalg.norm(g.position - (pre + [dx, 0.0, dz])) < ALIGN for dx, dz in RETRY_OFFSETS))
    if at_pre and move_in:
        solver.say(f"Current step 2: the gripper is in front of {what}; I move straight in along {vec_text(-u)} to "
                   f"{vec_text(target)}, keeping the orientation.")
        return target, l, b, grip, f"then close the gripper on {what}."
    solver.say(f"Current step: to avoid hitting {what} I first go to a point {PRE_CONTACT:.2f} m in front of it, "
               f"{vec_text(pre)}.")
    return pre, l, b, grip, f"then move in to {what}."


def _push(solver):
    """Move a ball into a gate: grasp it below its equator, carry it low (so the arm passes under the crossbar) to a
    point in front of the gate's mouth, then into the mouth, and let go."""
    scene = solver.scene
    ball = find_part(scene, solver.plan.source, ("body", ""))
    gate = find_part(scene, solver.plan.target, ("", "body"))
    g = scene.gripper
    gp = g.position
    solver.plan_once(f"1) move above the {ball.name}; 2) lower the fingertips below its equator; 3) close the gripper; "
               f"4) carry it low, at the grasp height, so the arm passes under the {gate.name}'s crossbar, first to "
               f"a point {GATE_VIA:.2f} m in front of the {gate.name}, then into its mouth; 5) open the gripper.")
    holding = (g.closed and np.linalg.norm((ball.center - gp)[:2]) < 0.04 and abs(ball.center[2] - gp[2]) < 0.05)
    if not holding:
        if g.closed:
            solver.say("The gripper is closed but holds nothing; opening it is a standalone step.")
            return gp, g.longitudinal, g.binormal, 0, f"move above the {ball.name} again."
        return solver.approach(ball, height_of(ball))
    v = _horizontal(gate.center - gp)
    via = gate.center - GATE_VIA * v
    inside = gate.center - GATE_STOP * v
    via[2] = inside[2] = gp[2]
    solver.say(f"The {ball.name} is held at z = {gp[2]:.3f}. "
               f"The {gate.name} is at {vec_text(gate.center)}, in direction "
               f"{vec_text(v)} from the gripper.")
    if np.linalg.norm((gp - inside)[:2]) < ALIGN:
        solver.say(f"Current step 5: the {ball.name} is inside the {gate.name}'s mouth; opening the gripper is a "
                   "standalone step, so I open it without moving.")
        return gp, g.longitudinal, g.binormal, 0, "the task is done if the ball stays in the gate."
    if np.linalg.norm((gp - via)[:2]) < ALIGN or float((gp - gate.center) @ v) > -GATE_VIA + ALIGN:
        solver.say(f"Current step 4b: carry it straight into the mouth, {GATE_STOP:.2f} m short of the "
                   f"{gate.name}'s centre: {vec_text(inside)}.")
        return inside, g.longitudinal, g.binormal, 1, "then open the gripper."
    solver.say(f"Current step 4a: carry it low to {vec_text(via)}, "
               f"{GATE_VIA:.2f} m in front of the {gate.name}, keeping the "
               "gripper closed.")
    return via, g.longitudinal, g.binormal, 1, f"then move into the {gate.name}'s mouth."
