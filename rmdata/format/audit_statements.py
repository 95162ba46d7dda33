"""The audit's ``statement_vs_table`` row: the numbers a turn restates or derives from the scene table, and its
orientation line, against the table the turn answered and the turn's own target line.

A turn that restates the table teaches reading it; a restated number that is not the table's, or a derived height
that does not follow from it, teaches misreading. The row counts every statement below that a turn makes in the
forms the scripted teacher writes (other teachers' turns are simply not counted) and flags each one that disagrees.
Numbers agree within 1 mm plus 0.5 mm for the 3-decimal printing (``TOL_M``), read against the table as printed
(3 decimals). Threshold 0 flagged.

- ``part_row``: a part row restated (``rmdata.dialogue.reasoning.stated_parts``): centre, size, longitudinal and
  normal axis against the part's row of the table.
- ``gripper_line``: the gripper line ("The gripper is at ...", "Gripper: at ...") against the table's gripper: its
  position, its longitudinal axis and open/closed.
- ``top``: a part's top ("its top is at about", "reaches up to about z =", "tall (top at", "its top at about z =").
  A reader derives it as the centre's z plus half the vertical extent of the part's box, ``Σ size_i·|axis_i·z|``;
  a box that reaches below the table (z = 0) belongs to a part resting on it, whose top is then twice its centre
  height; a round part (``looks_round``) may be read by its diameter, the larger of l and w, as a resting ball's
  top ("top = its height") or around its centre.
- ``bottom``, ``below``: a held part's "bottom is at about" z, and how far its bottom hangs "below the gripper":
  the gripper's z minus the part's bottom, the bottom read as for ``top``.
- ``surface``: the destination's "surface at about": the top of the named part, or the table (0) for "a spot".
- ``orientation``: each "Axes:" / "Orientation:" line's gripper longitudinal axis (the first vector it gives)
  against the turn's target line (``stated_target``), within ``ORIENTATION_TOL_DEG``: the line says which way the
  gripper points in this move, so it must be the way the ACTION points it.
- ``shape``: "nearly cubic" said of a round part (named a ball, an apple, an orange or a sphere: its box may be
  cubic, its faces are not there to grasp), or "is round" said of an elongated one (l ≥ 1.3 w and no round name;
  the cap of a ball has l ≈ w however flat the box).
- ``drawer_shut``: a drawer front stated less than 5 mm out of the cabinet's face and, in the same turn, "not shut
  yet": one of the two is wrong, and the turn says both.
- ``retry``: the unreachable-retry sentence ("An earlier move asked for P and did not reach it ... where the arm has
  more room") blames the arm's reach. What the record can check: the earlier round whose ACTION asked for P (within
  ``TOL_M``) must have ended ``Outcome.status == "unreachable"`` with a message that names the reach, not a miss.
  Both adapters report a move that ends more than 1 cm short as "unreachable"; MetaWorld says "the target is out of
  reach: <axis> = ... is more than the gripper's reach" when it had to clip the goal into the hand's box, and
  "the gripper stopped N cm away from the target: the pose is out of reach or something blocks the way" when the
  hand stalled; ManiSkill says the latter (with the angle) for every stall, since its IK fails silently. So the
  earlier move counts as a reach failure when its status is "unreachable" and its message either starts with
  ``OUT_OF_BOX`` (the goal lay outside the hand's box) or says "out of reach" with the move stopped at least
  ``REACH_SHORT_M`` short. A move that "reached", or one that stopped within a few centimetres of its goal (the
  ball or another part in the way, a miss, not the arm's reach), is flagged. So is a retry whose asked pose
  matches no earlier ACTION: the sentence then quotes a move that was never made.

Rounds with a recorded ``teacher_mistake`` are exempt from the restated-number checks (``part_row`` through
``surface``): a recorded misreading is a mistake on purpose. They are not exempt from ``orientation``, ``shape``,
``drawer_shut`` and ``retry``, which a noisy reading does not excuse. Turns of the Euler representation state
neither the axis rows nor the axis target line and are not judged.

Use: ``tally = StatementTally(max_examples)``; ``tally.add(episode, name)`` for each episode; then
``statement_row(tally)`` is the row.
"""

from __future__ import annotations

import re

import numpy as np

from rmdata.dialogue.reasoning import stated_parts, stated_target
from rmdata.format.audit_rows import CheckRow, Flags, count_row
from rmdata.records import Episode, Part, Round, SceneInfo
from rmdata.scene.pose import direction_angle_deg

KEY = "statement_vs_table"
TITLE = "restated numbers and orientation lines against the table and the target"
TOL_M = 0.0015  # 1 mm, plus 0.5 mm for the 3-decimal printing of both sides
ORIENTATION_TOL_DEG = 5.0
SHUT_M = 0.005  # a drawer front less than this out of the cabinet's face is shut, as far as a table can tell
ELONGATED_RATIO = 1.3  # l >= this x w: elongated (l against w, not h: the cap a camera sees of a ball is flat)
# How MetaWorld's adapter says it clipped a goal into the box its hand can move in: the arm's reach, however close.
OUT_OF_BOX = "the target is out of reach"
REACH_SHORT_M = 0.03  # m: a move that stopped nearer its goal than this was blocked or missed, not out of reach
# Defined here, not imported: the audit must not import the teachers (rmdata.collect), and a reader goes by the name.
ROUND_WORDS = ("ball", "apple", "orange", "sphere")
KINDS = ("part_row", "gripper_line", "top", "bottom", "below", "surface", "orientation", "shape", "drawer_shut",
         "retry")
RESTATED = frozenset(KINDS[:6])  # the kinds a recorded teacher mistake is exempt from

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)"
_VEC = rf"\[\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*\]"
_VEC_RE = re.compile(_VEC)
_THINK_RE = re.compile(r"<think>(.*?)</think>", re.S)
# The gripper line's three forms (rmdata.collect.teachers.phrasing, "gripper").
_GRIPPER_RES = tuple(re.compile(rx) for rx in (
    rf"The gripper is at {_VEC}, pointing along {_VEC}, and it is (open|closed)\.",
    rf"The gripper stands at {_VEC} with its longitudinal axis along {_VEC}; it is (open|closed)\.",
    rf"Gripper: at {_VEC}, longitudinal axis {_VEC}, (open|closed)\.",
))
# A part's top ("rests" phrasings, the tall-part grasp height, the too-low hint's answer); the name group is checked
# against the table's names, so a sentence about something else is not read as one.
_TOP_RES = tuple(re.compile(rx) for rx in (
    rf"(?:Since the|The) (?P<name>[^.;]+?) (?:rests|sits) on the table \(z = 0\),(?: so)? its top is at about "
    rf"(?P<v>{_NUM}) m",
    rf"Resting on the table \(z = 0\), the (?P<name>[^.;]+?) reaches up to about z = (?P<v>{_NUM})",
    rf"the (?P<name>[^.;]+?) is tall \(top at (?P<v>{_NUM})\)",
    rf"the (?P<name>[^.;]+?)'s centre is at z = {_NUM} and its top at about z = (?P<v>{_NUM})",
))
_BOTTOM_RE = re.compile(rf"The (?P<name>[^.;]+?) is held in the gripper; its bottom is at about (?P<v>{_NUM}) m")
# The "held" phrasings: how far the held part hangs below the gripper, and the destination's surface.
_BELOW_RES = tuple(re.compile(rx) for rx in (
    rf"The (?P<name>[^.;]+?) is held in the gripper; its bottom is (?P<v>{_NUM}) m below the gripper\.",
    rf"The gripper holds the (?P<name>[^.;]+?), whose bottom hangs (?P<v>{_NUM}) m below it\.",
    rf"Held: the (?P<name>[^.;]+?), its bottom (?P<v>{_NUM}) m under the gripper\.",
))
_SURFACE_RES = tuple(re.compile(rx) for rx in (
    rf"It goes to (?P<where>.+?), whose surface is at about (?P<v>{_NUM}) m\.",
    rf"Its destination is (?P<where>.+?), with its surface at about (?P<v>{_NUM}) m\.",
    rf"Destination: (?P<where>.+?), surface at about (?P<v>{_NUM}) m\.",
))
_ORIENTATION_RE = re.compile(r"^\s*(?:Axes|Orientation):.*$", re.M)
_DRAWER_OUT_RE = re.compile(rf"drawer front (?:stands|is|sticks out) ({_NUM}) m (?:out of|beyond) it")
_NOT_SHUT_RE = re.compile(r"\bnot shut yet\b")
_RETRY_RE = re.compile(rf"An earlier move asked for {_VEC} and did not reach it[^\n]*where the arm has more room")


def round_name(name: str) -> bool:
    return any(w in name for w in ROUND_WORDS)


def looks_round(p: Part) -> bool:
    """A part a reader may take for a ball: named so, or seen as a cap (l ~ w, normal tilted toward the camera)."""
    l, w = float(p.size[0]), float(p.size[1])
    return round_name(p.name) or (abs(l - w) < 0.15 * max(l, w) and abs(float(p.normal[2])) < 0.94)


def elongated(p: Part) -> bool:
    return not round_name(p.name) and float(p.size[0]) >= ELONGATED_RATIO * float(p.size[1])


def vertical_extent(p: Part) -> float:
    """The vertical extent of a part's box: Σ size_i·|axis_i·z|."""
    return float(sum(s * abs(float(a[2])) for s, a in zip(p.size, (p.longitudinal, p.binormal, p.normal), strict=True)))


def readings(p: Part) -> list[tuple[float, float]]:
    """The (top, bottom) heights a reader may derive from a part's row (see the module's ``top``)."""
    c, half = float(p.center[2]), 0.5 * vertical_extent(p)
    out = [(c + half, c - half)]
    if c - half < 0.0:  # a box reaching into the table: the part rests on it, its centre half way up
        out.append((2.0 * c, 0.0))
    if looks_round(p):
        d = float(max(p.size[0], p.size[1]))
        out += [(c + d / 2, c - d / 2), (d, 0.0)]
    return out


def as_printed(scene: SceneInfo) -> SceneInfo:
    """The scene as the prompt's table prints it (3 decimals), which is what a reader derives from."""
    def r(v: np.ndarray) -> np.ndarray:
        return np.round(np.asarray(v, float), 3)

    parts = tuple(Part(p.name, r(p.center), r(p.size), r(p.longitudinal), r(p.normal), r(p.binormal)) for p in
                  scene.parts)
    g = scene.gripper
    return SceneInfo(parts, type(g)(r(g.position), r(g.longitudinal), r(g.binormal), g.closed, g.opening))


def _vec(groups) -> np.ndarray:
    return np.array([float(x) for x in groups])


def _nearest(value: float, candidates: list[float]) -> float:
    return min(candidates, key=lambda c: abs(c - value))


class StatementTally(Flags):
    """The ``statement_vs_table`` counts, one episode at a time: ``n["statements"]`` checked, ``n["flagged"]``
    disagreeing, and per kind ``n["<kind>"]`` / ``n["<kind>_bad"]``; ``n["exempt"]`` restated statements not judged
    because their round records a teacher mistake."""

    def add(self, ep: Episode, name: str) -> None:
        if ep.meta.representation != "axis":
            return
        for k, r in enumerate(ep.rounds):
            self._round(r, ep.rounds[:k], f"{name} round {r.index}")

    def _check(self, kind: str, ok: bool, where: str, what: str, mistaken: bool) -> None:
        if mistaken and kind in RESTATED:
            self.n["exempt"] += 1
            return
        self.n["statements"] += 1
        self.n[kind] += 1
        if not ok:
            self.n[f"{kind}_bad"] += 1
            self.flag("flagged", f"{where}: {what}")

    def _round(self, r: Round, earlier: tuple[Round, ...], where: str) -> None:
        m = _THINK_RE.search(r.assistant_text)
        text = m.group(1) if m else r.assistant_text
        scene = as_printed(r.scene)
        parts = {p.name: p for p in scene.parts}
        mistaken = r.teacher_mistake is not None

        def check(kind: str, ok: bool, what: str) -> None:
            self._check(kind, ok, where, what, mistaken)

        for sp in stated_parts(text):
            p = parts.get(sp.name)
            if p is None:
                check("part_row", False, f"restates a part {sp.name!r} the table does not list")
                continue
            off = [f for f, a, b in (("centre", sp.center, p.center), ("size", sp.size, p.size),
                                     ("longitudinal axis", sp.longitudinal, p.longitudinal),
                                     ("normal axis", sp.normal, p.normal)) if float(np.abs(a - b).max()) > TOL_M]
            check("part_row", not off, f"the {sp.name}'s row: {', '.join(off)} not the table's")
        g = scene.gripper
        for rx in _GRIPPER_RES:
            for gm in rx.finditer(text):
                pos, lon = _vec(gm.groups()[0:3]), _vec(gm.groups()[3:6])
                off = [f for f, a, b in (("position", pos, g.position), ("longitudinal axis", lon, g.longitudinal))
                       if float(np.abs(a - b).max()) > TOL_M]
                if (gm.group(7) == "closed") != bool(g.closed):
                    off.append("open/closed")
                check("gripper_line", not off, f"gripper line: {', '.join(off)} not the table's")
        self._heights(text, parts, g.position, check)
        self._orientation(text, check)
        self._shape(text, parts, check)
        out = _DRAWER_OUT_RE.search(text)
        if out is not None and _NOT_SHUT_RE.search(text):
            v = float(out.group(1))
            check("drawer_shut", v >= SHUT_M, f"the drawer front is {v:.3f} m out, yet the drawer is 'not shut yet'")
        for rm in _RETRY_RE.finditer(text):
            check("retry", *self._retry(_vec(rm.groups()), earlier))

    def _heights(self, text: str, parts: dict[str, Part], gripper_pos: np.ndarray, check) -> None:
        for rx in _TOP_RES:
            for m in rx.finditer(text):
                p, v = parts.get(m.group("name")), float(m.group("v"))
                if p is not None:
                    best = _nearest(v, [t for t, _ in readings(p)])
                    check("top", abs(v - best) <= TOL_M, f"the {p.name}'s top {v:.3f}; the table gives {best:.3f}")
        for m in _BOTTOM_RE.finditer(text):
            p, v = parts.get(m.group("name")), float(m.group("v"))
            if p is not None:
                best = _nearest(v, [b for _, b in readings(p)])
                check("bottom", abs(v - best) <= TOL_M, f"the {p.name}'s bottom {v:.3f}; the table gives {best:.3f}")
        for rx in _BELOW_RES:
            for m in rx.finditer(text):
                p, v = parts.get(m.group("name")), float(m.group("v"))
                if p is not None:
                    best = _nearest(v, [float(gripper_pos[2]) - b for _, b in readings(p)])
                    check("below", abs(v - best) <= TOL_M,
                          f"the {p.name}'s bottom {v:.3f} m below the gripper; the table gives {best:.3f}")
        for rx in _SURFACE_RES:
            for m in rx.finditer(text):
                where, v = m.group("where"), float(m.group("v"))
                if where.startswith("a spot"):
                    expected = [0.0]  # a free spot on the table
                else:
                    p = parts.get(where.removeprefix("the "))
                    if p is None:
                        continue
                    expected = [t for t, _ in readings(p)]
                best = _nearest(v, expected)
                check("surface", abs(v - best) <= TOL_M,
                      f"the surface of {where} at {v:.3f}; the table gives {best:.3f}")

    def _orientation(self, text: str, check) -> None:
        st = stated_target(text)
        if st is None:
            return
        for m in _ORIENTATION_RE.finditer(text):
            v = _VEC_RE.search(m.group(0))
            if v is None:
                continue
            said = _vec(v.groups())
            deg = direction_angle_deg(said, st.longitudinal)
            check("orientation", deg <= ORIENTATION_TOL_DEG,
                  f"the orientation line's longitudinal axis {said.tolist()} is {deg:.0f}° from the target's "
                  f"{st.longitudinal.tolist()}")

    def _shape(self, text: str, parts: dict[str, Part], check) -> None:
        # Longest names first, so that "drawer handle" is not read as "drawer".
        names = sorted(parts, key=len, reverse=True)
        for line in text.splitlines():
            if "nearly cubic" in line:
                named = _named(line, names)
                bad = [n for n in named if round_name(n)]
                check("shape", not bad, f"calls the round {', '.join(bad)} nearly cubic")
            for name in names:
                if re.search(rf"\bthe {re.escape(name)} is round\b", line):
                    check("shape", not elongated(parts[name]), f"calls the elongated {name} round")

    @staticmethod
    def _retry(asked: np.ndarray, earlier: tuple[Round, ...]) -> tuple[bool, str]:
        for q in reversed(earlier):
            if q.action is not None and float(np.abs(q.action.position - asked).max()) <= TOL_M:
                o = q.outcome
                if o is None:
                    return False, f"retries {asked.tolist()}, which round {q.index} asked for and never ran"
                short = float(o.position_error)
                if o.status == "unreachable" and (o.message.startswith(OUT_OF_BOX) or (
                        "out of reach" in o.message and short >= REACH_SHORT_M)):
                    return True, ""
                return False, (f"blames the arm's reach for round {q.index}, which ended {o.status!r} "
                               f"{short * 100:.1f} cm from its goal ({o.message or 'no message'})")
        return False, f"retries {asked.tolist()}, which no earlier round asked for"


def _named(line: str, names: list[str]) -> list[str]:
    found, rest = [], line
    for n in names:
        if re.search(rf"\b{re.escape(n)}\b", rest):
            found.append(n)
            rest = re.sub(rf"\b{re.escape(n)}\b", " ", rest)
    return found


def statement_row(t: StatementTally, limit: int = 0) -> CheckRow:
    n = t.n
    per_kind = {k: {"checked": n[k], "flagged": n[f"{k}_bad"]} for k in KINDS if n[k]}
    detail = "; ".join(f"{k} {v['flagged']}/{v['checked']}" for k, v in per_kind.items())
    if n["exempt"]:
        detail += f"; {n['exempt']} restated statements in rounds with a recorded teacher mistake not judged"
    return count_row(t, KEY, TITLE, "flagged", n["statements"], "checkable statements", limit,
                     "no turn restates the table or states an orientation line in the forms checked", detail,
                     {"kinds": per_kind, "exempt": n["exempt"]})
