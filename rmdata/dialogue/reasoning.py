"""What a turn says, in forms that the scripted teacher and annotator write and that ``rmdata audit`` reads back.

- The **target line**: the last line of a turn's reasoning states the goal it outputs, in the scene table's own
  notation, ``Target: position [x, y, z]; longitudinal axis [..]; binormal axis [..]; gripper open|closed.`` The
  numbers are printed as the ACTION prints them, so a reader (or the audit) can check that the reasoning and the
  ACTION agree. Other teachers need not write it; the audit then says it found no statement.
- The **table restatement**: a turn may restate a part's row in one of ``PART_LINES`` (``stated_parts`` reads them
  back), so that a reader can compare what the teacher read with what the table says.
- The **hint kinds**: what a hint is about, from its words ("off in y", "too low", ...). The scripted annotator
  writes hints of these kinds, the scripted oracle answers each kind, and the audit counts them, so all three read
  hints one way.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_VEC = rf"\[\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*\]"
_TARGET_RE = re.compile(
    rf"^\s*Target:\s*position\s*{_VEC};\s*longitudinal axis\s*{_VEC};\s*binormal axis\s*{_VEC};"
    r"\s*gripper\s+(open|closed)", re.M)


def vec_text(v: Sequence[float]) -> str:
    """A vector as the reasoning and the scene table print it: three decimals, no negative zero."""
    return "[" + ", ".join(f"{x:.3f}" for x in np.round(np.asarray(v, float), 3) + 0.0) + "]"


def target_line(position, longitudinal, binormal, gripper: int) -> str:
    return (f"Target: position {vec_text(position)}; longitudinal axis {vec_text(longitudinal)}; "
            f"binormal axis {vec_text(binormal)}; gripper {'closed' if gripper else 'open'}.")


def quoted_axis(text: str, name: str) -> np.ndarray | None:
    """The longitudinal axis a text gives for the part ``name`` ("the carrot's longitudinal axis is [x, y, z]", as
    the annotator's axis hints say it), or None.

    >>> quoted_axis("Turn the fingers: the carrot's longitudinal axis is [0.931, -0.366, 0.000], not ...", "carrot")
    array([ 0.931, -0.366,  0.   ])
    """
    m = re.search(rf"\b{re.escape(name)}'s longitudinal axis (?:is|as) {_VEC}", text)
    return None if m is None else np.array([float(x) for x in m.groups()])


@dataclass(frozen=True)
class StatedTarget:
    position: np.ndarray
    longitudinal: np.ndarray
    binormal: np.ndarray
    gripper: int


def stated_target(text: str) -> StatedTarget | None:
    """The last target line of a turn's reasoning (inside ``<think>`` when there is one), or None.

    >>> t = stated_target("<think>...\\nTarget: position [0.1, 0, 0.2]; longitudinal axis [0, 0, -1]; "
    ...                   "binormal axis [0, 1, 0]; gripper closed.</think>")
    >>> t.position.tolist(), t.gripper
    ([0.1, 0.0, 0.2], 1)
    """
    think = re.search(r"<think>(.*?)</think>", text, re.S)
    found = list(_TARGET_RE.finditer(think.group(1) if think else text))
    if not found:
        return None
    g = found[-1].groups()
    vals = [float(x) for x in g[:9]]
    return StatedTarget(np.array(vals[0:3]), np.array(vals[3:6]), np.array(vals[6:9]), int(g[9] == "closed"))


# The ways a turn restates a part's row of the scene table (the scripted oracle picks one per episode).
PART_LINES = (
    "The {name} is centred at {center} with size (l, w, h) {size}; its longitudinal axis is {longitudinal} and its "
    "normal axis is {normal}.",
    "The table puts the {name} at {center}, size (l, w, h) {size}, with longitudinal axis {longitudinal} and "
    "normal axis {normal}.",
    "From the table, the {name}: centre {center}, size (l, w, h) {size}, longitudinal axis {longitudinal}, normal "
    "axis {normal}.",
)
_PART_FIELDS = ("center", "size", "longitudinal", "normal")


def _part_line_re(template: str) -> re.Pattern[str]:
    rx = re.escape(template).replace(re.escape("{name}"), r"(.+?)")
    for f in _PART_FIELDS:
        rx = rx.replace(re.escape("{" + f + "}"), _VEC)
    return re.compile(r"^\s*" + rx.removesuffix(re.escape(".")), re.M)


_PART_LINE_RES = tuple(_part_line_re(t) for t in PART_LINES)


@dataclass(frozen=True)
class StatedPart:
    name: str
    center: np.ndarray
    size: np.ndarray
    longitudinal: np.ndarray
    normal: np.ndarray


def stated_parts(text: str) -> list[StatedPart]:
    """Every part row a turn restates, in any of ``PART_LINES``' forms, in the order written.

    >>> [p.name for p in stated_parts("The table puts the carrot at [0.1, 0, 0.01], size (l, w, h) [0.1, 0.03, "
    ...                                "0.03], with longitudinal axis [1, 0, 0] and normal axis [0, 0, 1].")]
    ['carrot']
    """
    found = []
    for rx in _PART_LINE_RES:
        for m in rx.finditer(text):
            v = [float(x) for x in m.groups()[1:]]
            found.append((m.start(), StatedPart(m.group(1), *(np.array(v[i:i + 3]) for i in range(0, 12, 3)))))
    return [p for _, p in sorted(found, key=lambda x: x[0])]


# What a hint is about, tried in order; each kind is named by the words a hint of that kind must contain.
HINT_KINDS: tuple[tuple[str, re.Pattern[str]], ...] = (
    # a misread centre x or y; a misread centre z is a height, and says "too low"
    ("off_xy", re.compile(r"\boff in [xy]\b|\bmis-?read\b.*\bcent(?:re|er)(?: [xy]\b|(?! z\b))", re.I)),
    ("too_low", re.compile(r"\btoo low\b|\bhit the table\b|\bbelow the table\b", re.I)),
    ("wrong_axis", re.compile(r"\blateral axis\b|\baxis\b.*\bperpendicular\b|\bturn the fingers\b", re.I)),
    ("early_close", re.compile(r"\btoo early\b|\bclose the gripper only when\b", re.I)),
    ("unreachable", re.compile(r"\bcould not reach\b|\bunreachable\b", re.I)),
    ("knocked", re.compile(r"\bknocked\b|\bpushed the\b", re.I)),
    ("slipped", re.compile(r"\bslipped\b|\bmissed\b", re.I)),
    ("misplaced", re.compile(r"\bwrong place\b|\bwrong way\b", re.I)),
    ("praise", re.compile(r"\bdoing good\b|\bcontinue\b|\bgood move\b|\bwell done\b", re.I)),
    ("confirm", re.compile(r"\bthat fixed it\b", re.I)),  # says what is right now: not generic
)
GENERIC_KINDS = frozenset({"praise"})
# Which hint kind names each of the scripted oracle's mistake kinds.
# "off_y" is the name it had in datasets written before misreadings went either way in x or y.
MISTAKE_HINT = {"off_xy": "off_xy", "off_y": "off_xy", "too_low": "too_low", "wrong_axis": "wrong_axis",
                "early_close": "early_close"}


def hint_kind(hint: str | None) -> str | None:
    """The kind of a hint (one of HINT_KINDS' names), "other" for a hint of none of them, None for no hint.

    >>> hint_kind("The gripper is off in y by 4 cm."), hint_kind("We are doing good, continue."), hint_kind(None)
    ('off_xy', 'praise', None)
    """
    if not hint or not hint.strip():
        return None
    for kind, rx in HINT_KINDS:
        if rx.search(hint):
            return kind
    return "other"
