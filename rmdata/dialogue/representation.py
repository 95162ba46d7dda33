"""How orientations appear in the prompt and the ACTION: the paper's axis representation, and its Table-4 ablation,
Euler angles.

``axis`` (the paper's) is rmdata.dialogue.prompt's scene table and rmdata.dialogue.action's 10-number ACTION,
unchanged. ``euler`` writes the same poses as roll, pitch and yaw in degrees, the ablation's "reformat all the
orientations in the training data to the Euler representation":

    gripper: position [x, y, z]; orientation (roll, pitch, yaw) [r, p, y] deg; state open|closed
    <part name>: center [x, y, z]; size (l, w, h) [l, w, h]; orientation (roll, pitch, yaw) [r, p, y] deg
    ACTION: np.array([x, y, z, roll, pitch, yaw, g])

metres to 3 decimals as in the axis table, degrees to 1 decimal.

Euler convention: roll, pitch, yaw about the *fixed* (world) x, y and z axes in that order — extrinsic x-y-z, the
usual robotics RPY — so R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (scipy's ``Rotation.from_euler("xyz", ..., degrees=True)``).
Ranges: roll and yaw in (-180, 180], pitch in [-90, 90]. Gimbal lock (pitch = ±90°, cos(pitch) below ``LOCK_COS``):
only yaw - roll (pitch +90°) or yaw + roll (pitch -90°) is determined; the rule is roll = 0 and yaw takes the rest.
Off the lock, roll is read from what is left of R once yaw and pitch are undone, so that a matrix near the lock (where
yaw's own reading loses digits) still composes back to itself to rounding.

Which rotation a pose has (the matrix both representations share):
- gripper: ``rmdata.scene.pose.frame_from_axes``, columns (local x, y, z) = (binormal x longitudinal, binormal,
  longitudinal): local z points, local y is the finger-opening direction (the Panda TCP frame). A Panda pointing down
  with its fingers opening along world y reads (180, 0, 180).
- part: columns (longitudinal, normal x longitudinal, normal) = (l, -b, n), right-handed since det = l . ((n x l) x n)
  = l . l = 1. Not (l, n, b), also right-handed: with this choice a part resting on its face (normal up) reads
  (0, 0, yaw), yaw the heading of its longitudinal axis, where (l, n, b) would read (90, 0, yaw). A part standing on end
  (longitudinal up, a standing can) is at the lock: (0, -90, yaw).

The Euler base prompt (``base_prompt_euler.txt``) is rmdata's reconstruction (``EULER_PROMPT_SOURCE``): the paper does
not print the prompt of its ablation. It is the paper's base prompt with only the sentences about axes replaced: what to
solve for, the ACTION's shape, and the grasp rule — "the gripper's lateral axis perpendicular to the object's
longitudinal axis" becomes "the gripper's yaw matches the object's yaw (mod 180°)", and "longitudinal [0, 0, -1]"
becomes "roll 180, pitch 0". Both are exact for a top-down grasp of a part resting on its face (roll = pitch = 0), the
table-top case the rule speaks of.

``to_euler_text`` rewrites axis-representation dialogue text; it rewrites the scene tables, the ACTION lists, the base
prompt and the format hint, never the prose of the reasoning, which a converted dataset still has to be written for.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import resources

import numpy as np

from rmdata.dialogue.action import (
    FORMAT_HINT,
    ORTHO_TOLERANCE_DEG,
    ActionList,
    action_lists,
    goal_from_axis_values,
    gripper_state,
    last_action_list,
    parse_action,
)
from rmdata.dialogue.prompt import (
    BASE_PROMPT,
    DECIMALS,
    fill_first_prompt,
    fill_round_prompt,
    parse_scene_text,
    render_gripper,
    render_part,
    scene_line_spans,
)
from rmdata.dialogue.reasoning import StatedTarget, stated_target, target_line
from rmdata.errors import ActionParseError, ConfigError, RepresentationError
from rmdata.records import GoalPose, GripperPose, Part, SceneInfo
from rmdata.scene.pose import axes_from_matrix, frame_from_axes

LOCK_COS = 1e-12  # |cos(pitch)| below this is the gimbal lock: a matrix built at exactly ±90° has cos ~ 6e-17
DEG_DECIMALS = 1
MAX_ANGLE_DEG = 360.0  # an ACTION angle beyond a full turn is no angle meant in degrees (a typo, a misplaced number)

AXIS_PROMPT_SOURCE = "the ReasonManip paper's base prompt (appendix), verbatim"
EULER_PROMPT_SOURCE = ("rmdata's reconstruction of the Euler ablation's prompt (the paper does not print it): the "
                       "paper's base prompt with its sentences about axes replaced by their Euler-angle equivalents")
BASE_PROMPT_EULER: str = (resources.files("rmdata.dialogue").joinpath("base_prompt_euler.txt")
                          .read_text(encoding="utf-8"))
if BASE_PROMPT_EULER.count("{}") != 3:  # the same three slots as the axis prompt: scene information, observation, task
    raise RuntimeError("rmdata/dialogue/base_prompt_euler.txt is damaged: it must hold exactly three {} slots")

EULER_FORMAT_HINT = ("End your answer with one standalone line: ACTION: np.array([x, y, z, roll, pitch, yaw, g]) "
                     "with plain decimal numbers, the angles in degrees.")


# --------------------------------------------------------------------------------------------------------------------
# Rotation matrix <-> roll, pitch, yaw (degrees)

def _cos_sin(deg: float) -> tuple[float, float]:
    # Exact at whole quarter turns (sin(pi) is 1.2e-16 in floating point): a gripper at (180, 0, 90) has the axes
    # [0, 0, -1] and [1, 0, 0], not ones with 1e-16 components.
    q, rest = divmod(deg, 90.0)
    if rest == 0.0:
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[int(q) % 4]
    a = math.radians(deg)
    return math.cos(a), math.sin(a)


def _rx(deg: float) -> np.ndarray:
    c, s = _cos_sin(deg)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(deg: float) -> np.ndarray:
    c, s = _cos_sin(deg)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(deg: float) -> np.ndarray:
    c, s = _cos_sin(deg)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(rpy_deg: Sequence[float]) -> np.ndarray:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll) for (roll, pitch, yaw) in degrees (extrinsic x-y-z, robotics RPY).

    >>> rpy_to_matrix([180, 0, 180]) @ [0, 0, 1]  # a gripper's local z: pointing down
    array([ 0.,  0., -1.])
    """
    r, p, y = (float(a) for a in rpy_deg)
    return _rz(y) @ _ry(p) @ _rx(r)


def _wrap(deg: float) -> float:
    return 180.0 if deg == -180.0 else deg  # atan2(-0.0, -1) is -pi: (-180, 180] keeps one name for the half turn


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) in degrees of a rotation matrix, inverse of ``rpy_to_matrix``: roll, yaw in (-180, 180],
    pitch in [-90, 90]; at the gimbal lock (pitch ±90°) roll = 0 and yaw takes the rest (module docstring)."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.isfinite(R).all() or np.abs(R.T @ R - np.eye(3)).max() > 1e-6 \
            or np.linalg.det(R) < 0:
        raise RepresentationError(f"not a rotation matrix: {np.round(R, 4).tolist()}")
    cos_p = math.hypot(R[0, 0], R[1, 0])
    if cos_p < LOCK_COS:
        # R = [[0, sin(r - y), cos(r - y)], [0, cos(r - y), -sin(r - y)], [-1, 0, 0]] at +90° (r + y and signs at
        # -90°): the second column gives yaw with roll = 0 at both.
        pitch = math.copysign(90.0, -R[2, 0])
        return np.array([0.0, pitch, _wrap(math.degrees(math.atan2(-R[0, 1], R[1, 1])))]) + 0.0
    pitch = math.degrees(math.atan2(-R[2, 0], cos_p))
    yaw = math.degrees(math.atan2(R[1, 0], R[0, 0]))
    M = _ry(pitch).T @ _rz(yaw).T @ R  # = Rx(roll), to rounding, whatever error yaw carries near the lock
    roll = math.degrees(math.atan2(M[2, 1], M[1, 1]))
    return np.array([_wrap(roll), pitch, _wrap(yaw)]) + 0.0  # + 0.0: no -0.0


def _unit(v: Sequence[float], what: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(a))
    if not math.isfinite(n) or n < 1e-9:
        raise RepresentationError(f"the {what} axis {a.tolist()} has zero length")
    return a / n


def _perpendicular(keep: np.ndarray, other: np.ndarray, what: str) -> np.ndarray:
    """``other`` made exactly perpendicular to ``keep`` (what text with 3 decimals needs), unless it is far off."""
    cos = float(keep @ other)
    off = abs(math.degrees(math.acos(max(-1.0, min(1.0, cos)))) - 90.0)
    if off > ORTHO_TOLERANCE_DEG:
        raise RepresentationError(f"the {what} axes are {90.0 - math.copysign(off, cos):.1f}° apart, not perpendicular")
    v = other - cos * keep
    return v / np.linalg.norm(v)


def gripper_matrix(longitudinal: Sequence[float], binormal: Sequence[float]) -> np.ndarray:
    """The gripper's rotation: ``frame_from_axes`` of its axes, the binormal first made perpendicular to the
    longitudinal axis (as ``parse_action`` does)."""
    l = _unit(longitudinal, "gripper longitudinal")
    b = _perpendicular(l, _unit(binormal, "gripper binormal"), "gripper longitudinal and binormal")
    return frame_from_axes(l, b)


def gripper_axes(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(longitudinal, binormal) of a gripper rotation: its local z and y."""
    return axes_from_matrix(R)


def part_matrix(longitudinal: Sequence[float], normal: Sequence[float],
                binormal: Sequence[float] | None = None) -> np.ndarray:
    """A part's rotation: columns (l, n x l, n), the normal first made perpendicular to the longitudinal axis. A
    ``binormal`` given must be l x n (within ORTHO_TOLERANCE_DEG): a frame of another handedness has no rotation."""
    l = _unit(longitudinal, "part longitudinal")
    n = _perpendicular(l, _unit(normal, "part normal"), "part longitudinal and normal")
    if binormal is not None:
        b = _unit(binormal, "part binormal")
        if float(b @ np.cross(l, n)) < math.cos(math.radians(ORTHO_TOLERANCE_DEG)):
            raise RepresentationError(f"the part binormal {np.round(b, 3).tolist()} is not longitudinal x normal "
                                      f"{np.round(np.cross(l, n), 3).tolist()}")
    return np.stack([l, np.cross(n, l), n], axis=1)


def part_axes(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(longitudinal, normal, binormal) of a part rotation: columns 0 and 2, and l x n = -column 1."""
    R = np.asarray(R, dtype=np.float64)
    return R[:, 0].copy(), R[:, 2].copy(), -R[:, 1]


# --------------------------------------------------------------------------------------------------------------------
# The Euler text: scene lines, their parser, the ACTION

def _vec(values: Sequence[float], decimals: int) -> str:
    # "+ 0.0" turns -0.0 into 0.0 so that the text never shows "-0.000"; a half turn is 180, never -180.
    out = [f"{x:.{decimals}f}" for x in (np.round(np.asarray(values, float), decimals) + 0.0)]
    return "[" + ", ".join("180.0" if s == "-180.0" else s for s in out) + "]"


def text_angles(R: np.ndarray) -> np.ndarray:
    """The angles as the text writes them: when pitch prints as ±90.0, the lock's rule (roll 0), so that text read
    back and written again is the same text (off by at most 0.05° of pitch more than the angles' own rounding)."""
    rpy = matrix_to_rpy(R)
    if abs(float(f"{rpy[1]:.{DEG_DECIMALS}f}")) == 90.0:
        sign = math.copysign(1.0, rpy[1])
        yaw = _wrap(math.degrees(math.atan2(-R[0, 1], R[1, 1])))  # valid at both locks with roll = 0
        rpy = np.array([0.0, 90.0 * sign, yaw])
    return rpy


def angles_text(R: np.ndarray) -> str:
    """The rotation's "[roll, pitch, yaw]" exactly as the scene table and the ACTION print it."""
    return _vec(text_angles(R), DEG_DECIMALS)


def _orientation(R: np.ndarray) -> str:
    return f"orientation (roll, pitch, yaw) {angles_text(R)} deg"


def render_part_euler(p: Part) -> str:
    return (f"{p.name}: center {_vec(p.center, DECIMALS)}; size (l, w, h) {_vec(p.size, DECIMALS)}; "
            f"{_orientation(part_matrix(p.longitudinal, p.normal, p.binormal))}")


def render_gripper_euler(g: GripperPose) -> str:
    return (f"gripper: position {_vec(g.position, DECIMALS)}; "
            f"{_orientation(gripper_matrix(g.longitudinal, g.binormal))}; state {'closed' if g.closed else 'open'}")


_NUM = r"([-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?)"
_VEC = rf"\[\s*{_NUM}\s*,\s*{_NUM}\s*,\s*{_NUM}\s*\]"
_ORIENT = rf"orientation \(roll, pitch, yaw\) {_VEC} deg"
_GRIPPER_RE = re.compile(rf"^gripper: position {_VEC}; {_ORIENT}; state (open|closed)[ \t]*$", re.M)
_PART_RE = re.compile(rf"^([^:\n]+): center {_VEC}; size \(l, w, h\) {_VEC}; {_ORIENT}[ \t]*$", re.M)


def _gripper_of(m: re.Match) -> GripperPose:
    v = [float(x) for x in m.groups()[:6]]
    l, b = gripper_axes(rpy_to_matrix(v[3:6]))
    return GripperPose(v[0:3], l, b, closed=m.group(7) == "closed")


def _part_of(m: re.Match) -> Part:
    v = [float(x) for x in m.groups()[1:]]
    l, n, b = part_axes(rpy_to_matrix(v[6:9]))
    return Part(m.group(1).strip(), v[0:3], v[3:6], l, n, b)


def scene_line_spans_euler(text: str) -> list[tuple[int, int, GripperPose | Part]]:
    """Every Euler scene-table line in ``text``, as ``rmdata.dialogue.prompt.scene_line_spans`` finds the axis ones."""
    found = [(m, _gripper_of(m)) for m in _GRIPPER_RE.finditer(text)] + [(m, _part_of(m))
                                                                         for m in _PART_RE.finditer(text)]
    return sorted(((m.start(), m.start() + len(m.group(0).rstrip()), rec) for m, rec in found), key=lambda t: t[0])


def parse_scene_text_euler(text: str) -> SceneInfo | None:
    """The *last* Euler scene-information block in ``text`` as a SceneInfo (None if there is none): the gripper line
    and the part lines after it, as ``rmdata.dialogue.prompt.parse_scene_text`` reads the axis table."""
    grippers = list(_GRIPPER_RE.finditer(text))
    if not grippers:
        return None
    g = grippers[-1]
    return SceneInfo(tuple(_part_of(m) for m in _PART_RE.finditer(text, g.end())), _gripper_of(g))


def goal_from_euler_values(values: Sequence[float]) -> GoalPose:
    """The 7 numbers of an Euler ACTION (x, y, z, roll, pitch, yaw, g) as a GoalPose, through ``rpy_to_matrix``.
    Angles outside the convention's ranges are still one rotation and are taken as such; only beyond ±360 are they
    refused (no angle in degrees). Raises ActionParseError with a message meant for the model."""
    if len(values) != 7:
        raise ActionParseError(
            f"ACTION has {len(values)} numbers; it needs exactly 7: 3 for the gripper position, 3 for its "
            f"orientation as roll, pitch and yaw in degrees and 1 for the gripper (0 open, 1 close).")
    a = np.array(values, dtype=np.float64)
    if not np.isfinite(a).all():
        raise ActionParseError("ACTION holds a number too large to be finite; every value must be a finite number.")
    for name, v in zip(("roll", "pitch", "yaw"), a[3:6], strict=True):
        if abs(v) > MAX_ANGLE_DEG:
            raise ActionParseError(
                f"the gripper {name} is {v:g}; angles are degrees, roll and yaw from -180 to 180 and pitch from -90 "
                f"to 90.")
    l, b = gripper_axes(rpy_to_matrix(a[3:6]))
    return GoalPose(position=a[:3], longitudinal=l, binormal=b, gripper=gripper_state(float(a[6])))


def parse_action_euler(text: str) -> GoalPose:
    """``parse_action`` for the Euler ACTION: the last ACTION line, read by the same machinery (wrappers, fences,
    numpy print style, code refused), its 7 numbers turned into the GoalPose of the same pose.

    >>> parse_action_euler("ACTION: np.array([0.1, 0, 0.2, 180, 0, 90, 1])").binormal
    array([1., 0., 0.])
    """
    return goal_from_euler_values(last_action_list(text, count=7, hint=EULER_FORMAT_HINT).values)


def _axis_numbers(R: np.ndarray) -> list[str]:
    l, b = gripper_axes(R)
    return [f"{x:.{DECIMALS}f}" for x in list(np.round(l, 3) + 0.0) + list(np.round(b, 3) + 0.0)]


def _euler_numbers(R: np.ndarray) -> list[str]:
    return _vec(text_angles(R), DEG_DECIMALS)[1:-1].split(", ")


# --------------------------------------------------------------------------------------------------------------------
# Target lines: the goal a turn's reasoning states, as its ACTION prints it (``rmdata.dialogue.reasoning`` for the
# axis form)

_EULER_TARGET_RE = re.compile(rf"^[ \t]*Target:[ \t]*position[ \t]*{_VEC};[ \t]*{_ORIENT};[ \t]*gripper[ \t]+"
                              r"(open|closed)\.?", re.M)
_AXIS_TARGET_RE = re.compile(rf"^[ \t]*Target:[ \t]*position[ \t]*{_VEC};[ \t]*longitudinal axis[ \t]*{_VEC};"
                             rf"[ \t]*binormal axis[ \t]*{_VEC};[ \t]*gripper[ \t]+(open|closed)\.?", re.M)


def _axis_target(goal: GoalPose) -> str:
    return target_line(goal.position, goal.longitudinal, goal.binormal, int(goal.gripper))


def _euler_target(goal: GoalPose) -> str:
    return (f"Target: position {_vec(goal.position, DECIMALS)}; "
            f"{_orientation(gripper_matrix(goal.longitudinal, goal.binormal))}; "
            f"gripper {'closed' if goal.gripper else 'open'}.")


def _axis_target_spans(text: str) -> list[tuple[int, int, GoalPose]]:
    out = []
    for m in _AXIS_TARGET_RE.finditer(text):
        v = [float(x) for x in m.groups()[:9]]
        try:
            out.append((m.start(), m.end(), goal_from_axis_values([*v, float(m.group(10) == "closed")])))
        except ActionParseError:
            continue  # axes that make no gripper pose: left as written
    return out


def _euler_target_spans(text: str) -> list[tuple[int, int, GoalPose]]:
    out = []
    for m in _EULER_TARGET_RE.finditer(text):
        v = [float(x) for x in m.groups()[:6]]
        try:
            out.append((m.start(), m.end(), goal_from_euler_values([*v, float(m.group(7) == "closed")])))
        except ActionParseError:
            continue
    return out


def stated_target_in(text: str, rep: Representation) -> StatedTarget | None:
    """The last target line of a turn's reasoning in ``rep``'s form, as axes (what the audit compares with the
    ACTION); None when the turn states none."""
    if rep.name == "axis":
        return stated_target(text)
    think = re.search(r"<think>(.*?)</think>", text, re.S)
    spans = _euler_target_spans(think.group(1) if think else text)
    if not spans:
        return None
    g = spans[-1][2]
    return StatedTarget(g.position, g.longitudinal, g.binormal, int(g.gripper))


# --------------------------------------------------------------------------------------------------------------------
# The seam and its registry

@dataclass(frozen=True)
class Representation:
    """How orientations appear in the prompt and the ACTION. Every ACTION holds the position first and the gripper
    command last; what stands between (``action_count`` numbers in all) is the representation's."""

    name: str
    base_prompt: str
    prompt_source: str  # where the base prompt's text comes from
    format_hint: str  # the ACTION format sentence that parse errors end with
    action_count: int
    render_part: Callable[[Part], str]
    render_gripper: Callable[[GripperPose], str]
    parse_scene_text: Callable[[str], SceneInfo | None]
    scene_line_spans: Callable[[str], list[tuple[int, int, GripperPose | Part]]]
    parse_action: Callable[[str], GoalPose]
    goal_from_values: Callable[[Sequence[float]], GoalPose]  # an ACTION list's numbers, already read
    orientation_numbers: Callable[[np.ndarray], list[str]]  # a gripper rotation as the ACTION writes it
    render_target: Callable[[GoalPose], str]  # the reasoning's target line for a goal
    target_spans: Callable[[str], list[tuple[int, int, GoalPose]]]  # the target lines of a text, read

    def render_scene(self, scene: SceneInfo) -> str:
        """The scene-information block: the gripper line, then one line per part."""
        return "\n".join([self.render_gripper(scene.gripper)] + [self.render_part(p) for p in scene.parts])

    def first_prompt(self, scene: SceneInfo, instruction: str) -> str:
        return fill_first_prompt(self.base_prompt, self.render_scene(scene), instruction)

    def round_prompt(self, scene: SceneInfo, feedback: str | None = None, hint: str | None = None) -> str:
        return fill_round_prompt(self.base_prompt, self.render_scene(scene), feedback, hint)

    def action_numbers(self, goal: GoalPose) -> list[str]:
        """The ACTION list's numbers for ``goal``: position to 3 decimals, the orientation, the gripper command."""
        position = [f"{x:.{DECIMALS}f}" for x in np.round(goal.position, DECIMALS) + 0.0]
        return position + self.orientation_numbers(gripper_matrix(goal.longitudinal, goal.binormal)) + [
            str(int(goal.gripper))]

    def format_action(self, goal: GoalPose) -> str:
        """The standalone ACTION line for ``goal`` (for the axis representation, the scripted oracle's own)."""
        return "ACTION: np.array([" + ", ".join(self.action_numbers(goal)) + "])"


AXIS = Representation(
    name="axis", base_prompt=BASE_PROMPT, prompt_source=AXIS_PROMPT_SOURCE, format_hint=FORMAT_HINT, action_count=10,
    render_part=render_part, render_gripper=render_gripper, parse_scene_text=parse_scene_text,
    scene_line_spans=scene_line_spans, parse_action=parse_action, goal_from_values=goal_from_axis_values,
    orientation_numbers=_axis_numbers, render_target=_axis_target, target_spans=_axis_target_spans)
EULER = Representation(
    name="euler", base_prompt=BASE_PROMPT_EULER, prompt_source=EULER_PROMPT_SOURCE, format_hint=EULER_FORMAT_HINT,
    action_count=7, render_part=render_part_euler, render_gripper=render_gripper_euler,
    parse_scene_text=parse_scene_text_euler, scene_line_spans=scene_line_spans_euler, parse_action=parse_action_euler,
    goal_from_values=goal_from_euler_values, orientation_numbers=_euler_numbers, render_target=_euler_target,
    target_spans=_euler_target_spans)
REPRESENTATIONS: dict[str, Representation] = {"axis": AXIS, "euler": EULER}


def get_representation(name: str) -> Representation:
    try:
        return REPRESENTATIONS[name]
    except KeyError:
        raise ConfigError(f"unknown representation {name!r}; known representations: "
                          f"{', '.join(sorted(REPRESENTATIONS))}") from None


# --------------------------------------------------------------------------------------------------------------------
# Dataset conversion

def _action_edit(found: ActionList, source: Representation, target: Representation) -> tuple[int, int, str]:
    goal = source.goal_from_values(found.values)
    body = target.action_numbers(goal)
    # Position and gripper command stay as they were written (the ablation reformats orientations only): the
    # numbers the reasoning quotes are still the ACTION's.
    body[:3], body[-1] = found.tokens[:3], found.tokens[-1]
    return found.start, found.end, ", ".join(body)


def convert_text(text: str, source: Representation, target: Representation, *, strict: bool = False) -> str:
    """``text`` (a user or assistant turn, a whole dialogue) with its orientations rewritten from ``source`` to
    ``target``: every scene-table line re-rendered, every ACTION list that ``source`` reads rewritten as the same
    goal pose, the base prompt's text and the ACTION format hint replaced where they appear verbatim. Everything else
    is kept byte for byte. An ACTION line ``source`` cannot read (a malformed answer in the data) or a scene line whose
    axes make no rotation is left as written, or with ``strict`` raises its ActionParseError / RepresentationError."""
    if source is target:
        return text
    edits: list[tuple[int, int, str]] = []
    for start, end, rec in source.scene_line_spans(text):
        try:
            line = target.render_gripper(rec) if isinstance(rec, GripperPose) else target.render_part(rec)
        except RepresentationError as e:
            if strict:
                raise RepresentationError(f"{e}, in the scene line {text[start:end]!r}") from None
            continue
        edits.append((start, end, line))
    for start, end, goal in source.target_spans(text):
        try:
            edits.append((start, end, target.render_target(goal)))
        except RepresentationError:
            if strict:
                raise
    for found in action_lists(text, count=source.action_count, hint=source.format_hint):
        try:
            if isinstance(found, ActionParseError):  # the line's list could not even be read
                raise found
            edits.append(_action_edit(found, source, target))  # read, but not as ``source`` writes a pose
        except ActionParseError:
            if strict:
                raise
    out, pos = [], 0
    for start, end, new in sorted(edits):
        if start < pos:  # a scene line inside an ACTION list (no real text has one): keep the first, not garble both
            continue
        out += [text[pos:start], new]
        pos = end
    out.append(text[pos:])
    text = "".join(out)
    for a, b in zip(source.base_prompt.split("{}"), target.base_prompt.split("{}"), strict=True):
        if a != b:
            text = text.replace(a, b)
    return text.replace(source.format_hint, target.format_hint)


def to_euler_text(text: str, *, strict: bool = False) -> str:
    """An axis-representation text in the Euler representation (``convert_text`` from AXIS to EULER)."""
    return convert_text(text, AXIS, EULER, strict=strict)
