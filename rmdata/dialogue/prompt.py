"""The base prompt of the ReasonManip paper (appendix, verbatim in ``base_prompt.txt``) and the scene-information text.

Scene-information format (stable; ``parse_scene_text`` reads it back, and the scripted teacher relies on it). One line
per entry, numbers in metres rounded to 3 decimals (millimetres), axes to 3 decimals:

    gripper: position [x, y, z]; longitudinal axis [..]; binormal axis [..]; state open|closed
    <part name>: center [x, y, z]; size (l, w, h) [l, w, h]; longitudinal axis [..]; normal axis [..];
        binormal axis [..]

Part names are lower-case words ("red cube"); the coordinates are the task's world frame (+x forward, +y left, +z up).
"""

from __future__ import annotations

import re
from importlib import resources

import numpy as np

from rmdata.records import IMAGE_MARKER, GripperPose, Part, SceneInfo

BASE_PROMPT: str = resources.files("rmdata.dialogue").joinpath("base_prompt.txt").read_text(encoding="utf-8")
if BASE_PROMPT.count("{}") != 3:  # the template's three slots: scene information, scene observation, task
    raise RuntimeError("rmdata/dialogue/base_prompt.txt is damaged: it must hold exactly three {} slots")

DECIMALS = 3


_NUMBER = f"{{:.{DECIMALS}f}}".format


def _fmt(v: np.ndarray) -> str:
    # "+ 0.0" turns -0.0 into 0.0 so that the text never shows "-0.000". Formatted as Python floats (``tolist``):
    # the same digits as numpy's scalars give, in half the time (a table formats ~20 vectors a round).
    return "[" + ", ".join(map(_NUMBER, (np.asarray(v, float).round(DECIMALS) + 0.0).tolist())) + "]"


def render_part(p: Part) -> str:
    return (f"{p.name}: center {_fmt(p.center)}; size (l, w, h) {_fmt(p.size)}; longitudinal axis "
            f"{_fmt(p.longitudinal)}; normal axis {_fmt(p.normal)}; binormal axis {_fmt(p.binormal)}")


def render_gripper(g: GripperPose) -> str:
    return (f"gripper: position {_fmt(g.position)}; longitudinal axis {_fmt(g.longitudinal)}; binormal axis "
            f"{_fmt(g.binormal)}; state {'closed' if g.closed else 'open'}")


def render_scene(scene: SceneInfo) -> str:
    """The scene-information block: the gripper line, then one line per part."""
    return "\n".join([render_gripper(scene.gripper)] + [render_part(p) for p in scene.parts])


def _fill(template: str, *values: str) -> str:
    # Slot filling on the template's own "{}"s, not str.format and not repeated str.replace: scene text and
    # instructions may contain braces, even "{}", which must not be taken for the next slot.
    pieces = template.split("{}")
    if len(values) > len(pieces) - 1:
        raise ValueError(f"{len(values)} values for a template with {len(pieces) - 1} slots")
    out = [pieces[0]]
    for k, piece in enumerate(pieces[1:]):
        out.append(values[k] if k < len(values) else "{}")
        out.append(piece)
    return "".join(out)


def fill_first_prompt(template: str, scene_text: str, instruction: str) -> str:
    """Round 1's user turn from any base prompt with the paper's three slots and an already rendered scene table
    (``rmdata.dialogue.representation`` fills its Euler variant the same way)."""
    return _fill(template, "\n" + scene_text, " " + IMAGE_MARKER, instruction)


def fill_round_prompt(template: str, scene_text: str, feedback: str | None = None, hint: str | None = None) -> str:
    """A later round's user turn from any base prompt: its part before the directions, with the scene and image."""
    head = _fill(template.split("\n\nmoving forward")[0], "\n" + scene_text, " " + IMAGE_MARKER)
    parts = [p for p in (feedback, head, hint) if p]
    return "\n\n".join(parts)


def first_prompt(scene: SceneInfo, instruction: str) -> str:
    """Round 1's user turn: the base prompt with the scene table, the image marker and the task."""
    return fill_first_prompt(BASE_PROMPT, render_scene(scene), instruction)


def round_prompt(scene: SceneInfo, feedback: str | None = None, hint: str | None = None) -> str:
    """A later round's user turn: feedback on the last move (if any), the new scene and image, then the hint."""
    return fill_round_prompt(BASE_PROMPT, render_scene(scene), feedback, hint)


_VEC = r"\[\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*\]"
_GRIPPER_RE = re.compile(
    rf"^gripper: position {_VEC}; longitudinal axis {_VEC}; binormal axis {_VEC}; state (open|closed)\s*$", re.M)
_PART_RE = re.compile(
    rf"^([^:\n]+): center {_VEC}; size \(l, w, h\) {_VEC}; longitudinal axis {_VEC}; normal axis {_VEC}; "
    rf"binormal axis {_VEC}\s*$", re.M)


def _gripper_of(m: re.Match) -> GripperPose:
    gv = [float(x) for x in m.groups()[:9]]
    return GripperPose(gv[0:3], gv[3:6], gv[6:9], closed=m.group(10) == "closed")


def _part_of(m: re.Match) -> Part:
    v = [float(x) for x in m.groups()[1:]]
    return Part(m.group(1).strip(), v[0:3], v[3:6], v[6:9], v[9:12], v[12:15])


def parse_scene_text(text: str) -> SceneInfo | None:
    """Read the *last* scene-information block in ``text`` back into a SceneInfo (None if there is none)."""
    grippers = list(_GRIPPER_RE.finditer(text))
    if not grippers:
        return None
    g = grippers[-1]
    parts = [_part_of(m) for m in _PART_RE.finditer(text, g.end())]
    return SceneInfo(tuple(parts), _gripper_of(g))


def scene_line_spans(text: str) -> list[tuple[int, int, GripperPose | Part]]:
    """Every scene-table line in ``text`` (of every block, in order) as (start, end, what it says): the span covers
    the line's text without its line break, so that a converter can put another rendering in its place."""
    found = [(m, _gripper_of(m)) for m in _GRIPPER_RE.finditer(text)] + [(m, _part_of(m))
                                                                         for m in _PART_RE.finditer(text)]
    # "\s*$" may reach over a line break to an empty line's end: the span stops at the line's last character.
    return sorted(((m.start(), m.start() + len(m.group(0).rstrip()), rec) for m, rec in found), key=lambda t: t[0])
