"""The part geometry the scripted oracle reasons with, read from the prompt's scene table only: how tall a resting
part is, where the fingertips go to grasp it, which way the fingers close, which part of an object to act on, and
how numbers are written in its reasoning and its ACTION line. Shared by the pick-and-place plans (``oracle.py``)
and the contact plans (``oracle_contact.py``).
"""

from __future__ import annotations

import numpy as np

from rmdata.dialogue.reasoning import vec_text
from rmdata.records import Part, SceneInfo
from rmdata.scene.pose import direction_angle_deg

DOWN = np.array([0.0, 0.0, -1.0])
PREGRASP_CLEARANCE = 0.08  # m above a part's top before descending onto it
TRANSPORT_CLEARANCE = 0.08  # m above the target's top while carrying
PLACE_CLEARANCE = 0.01  # m gap left under the carried part when releasing it
LIFT_CLEAR = 0.15  # m a lifted part's bottom is raised above the table
LIFT_MAX = 0.40  # m, highest TCP goal of a lift
NEAR_GAP = 0.005  # m left between two footprints when moving one object next to another
NEAR_MAX = 0.055  # m: "near" never puts the centres farther apart than this
GRASP_DEPTH = 0.03  # m the fingertips go below a tall part's top (the palm is ~3.4 cm above them)
GRASP_FLOOR = 0.015  # m: the fingertips never go lower than this to grasp (they would scrape the table)
# m: the gripper counts as over a part within this. Generous on purpose: once the gripper hangs over a part it hides
# part of it from the camera, and the part's centre estimate shifts by a centimetre or more.
ALIGN_XY = 0.02
RETRY_RAISE = 0.03  # m: a pose reported unreachable is asked for again this much higher (then nearer the base)
# (dx, dz) tried in turn instead of an unreachable pose: higher first (the arm has more room above), then nearer the
# robot's base (-x).
RETRY_OFFSETS = tuple([(0.0, RETRY_RAISE * k) for k in (1, 2)] + [(-RETRY_RAISE * k, RETRY_RAISE) for k in range(1, 9)])
MIN_HEIGHT = 0.001  # m: only a degenerate (flat) box is read taller than it is, so that no height is zero
TABLE_MARGIN = 0.005  # m: no goal ever puts the fingertips lower than this above the table top (z = 0)
GRASP_TOLERANCE_DEG = 10.0  # the base prompt's grasp rule (lateral axis perpendicular to the part) within this




def action_line(p, l, b, g: int) -> str:
    vals = list(np.round(np.asarray(p, float), 3) + 0.0) + list(np.round(l, 3) + 0.0) + list(np.round(b, 3) + 0.0)
    return "ACTION: np.array([" + ", ".join(f"{x:.3f}" for x in vals) + f", {g}])"


ROUND_WORDS = ("ball", "apple", "orange", "sphere")


def is_round(p: Part) -> bool:
    """A ball-like part: named so, or seen as a cap (l ~ w, normal tilted toward the camera)."""
    if any(w in p.name for w in ROUND_WORDS):
        return True
    l, w = float(p.size[0]), float(p.size[1])
    return abs(l - w) < 0.15 * max(l, w) and abs(float(p.normal[2])) < 0.94


def grasp_height(p: Part) -> tuple[float, str]:
    """Where the fingertips (the TCP) go to grasp a resting part, and why."""
    if is_round(p):
        # The camera sees only a cap of a ball: its width is the diameter, its centre sits at the radius height;
        # the finger pads must close below the equator or the ball squeezes out upward.
        r = 0.5 * float(max(p.size[0], p.size[1]))
        return max(0.008, r / 2), (f"the {p.name} is round: its diameter is about {2 * r:.3f} m, so its equator "
                                   f"is at z = {r:.3f}; the fingertips go below it, to z = {max(0.008, r / 2):.3f}")
    top = float(p.center[2] + height_of(p) / 2)
    z = max(GRASP_FLOOR, float(p.center[2]), top - GRASP_DEPTH)
    if z > p.center[2] + 1e-9 and z == top - GRASP_DEPTH:
        # The palm sits a few centimetres above the fingertips: on a tall part it would hit the top.
        return z, (f"the {p.name} is tall (top at {top:.3f}), and the palm is about {GRASP_DEPTH:.2f} m above the "
                   f"fingertips, so the fingertips go {GRASP_DEPTH:.2f} m below its top: {top:.3f} - "
                   f"{GRASP_DEPTH:.2f} = {z:.3f}")
    if z > p.center[2] + 1e-9:
        # A low part: its centre is nearer the table than the fingertips may go (the explanation says which bound
        # set the height, so that its arithmetic is the ACTION's).
        return z, (f"the {p.name}'s centre is low (z = {p.center[2]:.3f}), and the fingertips stay {GRASP_FLOOR:.3f} "
                   f"m above the table so that they do not scrape it: z = {z:.3f}")
    return z, f"the grasp height is the {p.name}'s centre, z = {z:.3f}"


def height_of(p: Part) -> float:
    """Vertical extent of a part resting on the table: its box's vertical extent, but never more than twice its centre
    height (the table is z = 0, and a partial camera cloud inflates a tilted PCA box).

    No floor beyond a degenerate box's: a thin part (a towel, 6 mm) is as thin as its row says, so that the heights
    the reasoning derives from it are the ones a reader derives from the table (``rmdata audit``'s
    statement_vs_table row)."""
    if is_round(p):
        return float(max(p.size[0], p.size[1]))
    ext = p.size[0] * abs(p.longitudinal[2]) + p.size[1] * abs(p.binormal[2]) + p.size[2] * abs(p.normal[2])
    return float(max(MIN_HEIGHT, min(ext, 2.0 * p.center[2])))


def footprint(p: Part) -> float:
    """Horizontal size of a part: its largest extent in the table plane."""
    ext = [p.size[0] * np.linalg.norm(p.longitudinal[:2]), p.size[1] * np.linalg.norm(p.binormal[:2]),
           p.size[2] * np.linalg.norm(p.normal[:2])]
    return float(max(ext))


def grasp_binormal(p: Part, current: np.ndarray | None = None) -> tuple[np.ndarray, str]:
    """Gripper lateral (binormal) axis for a top-down grasp: horizontal and perpendicular to the part's longitudinal
    axis. For a near-cubic part any face axis is 'longitudinal', so use the most horizontal of its three axes."""
    axes = {"longitudinal": p.longitudinal, "binormal": p.binormal, "normal": p.normal}
    cubic = float(p.size.max()) < 1.3 * float(p.size.min())
    name = min(axes, key=lambda k: abs(axes[k][2])) if cubic else "longitudinal"
    a = axes[name].copy()
    a[2] = 0.0
    if np.linalg.norm(a) < 0.2:  # standing upright: any horizontal closing direction works; keep the current one
        b = np.array([0.0, 1.0, 0.0]) if current is None else np.array([current[0], current[1], 0.0])
        b = b / np.linalg.norm(b) if np.linalg.norm(b) > 0.2 else np.array([0.0, 1.0, 0.0])
        return b, (f"the {name} axis is vertical, so any horizontal lateral axis works; I keep the current one, "
                   f"{vec_text(b)}, so the gripper does not turn")
    a /= np.linalg.norm(a)
    b = np.array([-a[1], a[0], 0.0])
    # The two fingers are alike, so b and -b grasp the same way: take the one nearer the gripper's current binormal
    # (least rotation, and the wrist stays clear of its joint limit).
    ref = np.array([0.0, 1.0, 0.0]) if current is None else np.asarray(current, float)
    flipped = float(b @ ref) < 0
    if flipped:
        b = -b
    if is_round(p):
        # A ball has no faces to close on: any horizontal closing direction crosses its centre. Its box (from the
        # cap the camera sees) may still be elongated, and across it is the direction the base prompt's rule and the
        # audit ask for, so that is the one taken; the words say why any would do.
        return b, (f"the {p.name} is round, so any horizontal lateral axis closes across it; I take the one "
                   f"perpendicular to its box's {name} axis ({vec_text(a)}): {vec_text(b)}")
    why = (f"its {name} axis projected on the table is {vec_text(a)}"
           f"{' (the part is nearly cubic, so I use its most horizontal axis)' if cubic else ''}; "
           f"a horizontal vector perpendicular to it is {vec_text(b)}"
           + (" (of the two opposite choices, the one nearer the gripper's current binormal, so it turns least)"
              if current is not None else ""))
    return b, why


def find_part(scene: SceneInfo, obj: str, prefer: tuple[str, ...]) -> Part:
    """The part of ``obj`` to act on, by the naming convention "<object>" / "<object> <part>": the first of
    ``prefer`` suffixes present ("handle", "body", ""), else any part of that object."""
    names = {p.name: p for p in scene.parts}
    for suffix in prefer:
        name = f"{obj} {suffix}".strip()
        if name in names:
            return names[name]
    for p in scene.parts:
        if p.name.startswith(obj + " "):
            return p
    listed = ", ".join(names)
    raise ValueError(f"the scene lists no part of the {obj!r} (it lists: {listed})")


GRASP_PARTS = ("handle", "body", "")
TARGET_PARTS = ("", "body", "top")


def binormal_fit(p: Part, current: np.ndarray, derived: np.ndarray) -> tuple[bool, float, str]:
    """Does the gripper's current binormal still grasp ``p`` as the base prompt asks (within
    GRASP_TOLERANCE_DEG of ``derived``, or of an axis equivalent to it), and why, in words for the reasoning."""
    if is_round(p):
        horizontal = abs(float(current[2])) < np.sin(np.radians(GRASP_TOLERANCE_DEG))
        return horizontal, 0.0, (f"the {p.name} is round, so any horizontal lateral axis closes across it; the "
                                 f"current one, {vec_text(current)}, is horizontal")
    if float(p.size.max()) < 1.3 * float(p.size.min()):
        turned = np.array([-derived[1], derived[0], 0.0])
        angle = min(direction_angle_deg(current, axis, signed=False) for axis in (derived, turned))
        return angle <= GRASP_TOLERANCE_DEG, angle, (
            f"the {p.name} is nearly cubic, so its horizontal face axes are equivalent; the current binormal "
            f"{vec_text(current)} is {angle:.0f} degrees from the nearest of them, so the fingers still close across "
            "two opposite faces")
    angle = direction_angle_deg(current, derived, signed=False)
    return angle <= GRASP_TOLERANCE_DEG, angle, (
        f"the current binormal {vec_text(current)} is {angle:.0f} degrees from {vec_text(derived)}, so it is still "
        f"perpendicular to the {p.name}'s longitudinal axis within {GRASP_TOLERANCE_DEG:.0f} degrees")
