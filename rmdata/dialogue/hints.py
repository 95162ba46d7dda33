"""What a hint claims, in clauses that the scripted annotator writes (the same clause in both of a hint's forms, what
it says and the model's self-talk) and that ``rmdata audit`` re-derives from the stored tables (``hint_truth``).

A hint is read with the table of the round it opens (the scene after the move it judges), so its numbers are that
table's: "the gripper is 3.4 cm off in y from the orange" is the gripper's y less the orange's centre y there. A claim
about what a move did ("the cube moved 2.1 cm") compares the round before with that one, and "could not reach" the
outcome of the move judged. ``claims`` finds every clause of ``CLAIMS`` in a text, in any hint, a person's included
(a person who writes "off in y by 3 cm" is read too); ``vertical_extent`` and ``top_of`` are how a height is read off
a part's row, for the writer and the reader alike.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from rmdata.records import Part

_NUM = r"[-+]?\d+(?:\.\d+)?"
_VEC = rf"\[\s*{_NUM}\s*,\s*{_NUM}\s*,\s*{_NUM}\s*\]"
_NAME = r"[A-Za-z][\w -]*?"

# kind -> the clause as the annotator writes it; ``claims`` reads each back with the fields' values.
CLAIMS: dict[str, str] = {
    "centre": "misread the {name}'s centre {axis} as {stated:.3f}, but the table gives {value:.3f}",
    "height": "the table gives the {name}'s height as {value:.3f} m",
    "axis": "the table gives the {name}'s longitudinal axis as {vec}",
    "off": "the gripper is {cm:.1f} cm off in {axis} from the {name}",
    "above_top": "the fingertips are at z = {z:.3f}, {cm:.1f} cm above the {name}'s top at z = {top:.3f}",
    "moved": "the {name} moved {cm:.1f} cm",
    "from_target": "the {name} lies {cm:.1f} cm from the centre of the {target}",
    "from_gripper": "the gripper is {cm:.1f} cm from the {name}",
    "lateral": "the gripper's lateral axis is {deg:.0f} degrees from the {name}'s longitudinal axis",
    "farther": "the {name} is {cm:.1f} cm farther from the {target} than before",
    "still": "the {name} did not move",
    "over": "the gripper is right over the {name} now",
    "across": "the fingers now close across the {name}",
    "open_again": "the gripper is open again",
    "unreached": "could not reach",
}
_FIELD_RX = {"name": _NAME, "target": _NAME, "axis": "[xyz]", "vec": _VEC}


# A name that ends its clause runs to the sentence's punctuation or to a word that goes on with it.
_NAME_END = r"(?=\s*(?:[.,;:!?)]|$)|\s+(?:now|and|so|but|than|then|before|first|again)\b)"


def _claim_re(template: str) -> re.Pattern[str]:
    rx = re.escape(template)
    if template.endswith("}") and template.rsplit("{", 1)[1][:-1] in ("name", "target"):
        rx += _NAME_END
    for f in ("name", "target", "axis", "vec"):
        rx = rx.replace(re.escape("{" + f + "}"), f"(?P<{f}>{_FIELD_RX[f]})")
    rx = re.sub(r"\\\{(\w+)(?::[^}]*)?\\\}", lambda m: f"(?P<{m.group(1)}>{_NUM})", rx)
    return re.compile(rx.replace(r"\ ", r"\s+"), re.I)


_CLAIM_RES = {k: _claim_re(t) for k, t in CLAIMS.items()}
# A person's way of saying "off": "off in y by 3 cm", "3 cm off in x" (the part, when named, anywhere in the hint).
_LOOSE_OFF = re.compile(
    rf"\boff in (?P<axis>[xy]) by (?P<cm>{_NUM}) ?cm\b|\b(?P<cm2>{_NUM}) ?cm off in (?P<axis2>[xy])\b", re.I)


def claim(kind: str, **fields) -> str:
    """The clause of ``kind`` with its values, as the annotator writes it."""
    return CLAIMS[kind].format(**fields)


@dataclass(frozen=True)
class Claim:
    kind: str
    fields: dict[str, str]  # the clause's fields as written (numbers as text)

    def num(self, key: str) -> float:
        return float(self.fields[key])

    def vec(self) -> np.ndarray:
        return np.array([float(x) for x in re.findall(_NUM, self.fields["vec"])])


def claims(text: str | None) -> list[Claim]:
    """Every claim clause in ``text``, in ``CLAIMS`` order (a person's loose "off in y by 3 cm" too, as "off"
    without a part name unless the strict clause matched)."""
    if not text:
        return []
    out = [Claim(k, {f: v for f, v in m.groupdict().items() if v is not None})
           for k, rx in _CLAIM_RES.items() for m in rx.finditer(text)]
    if not any(c.kind == "off" for c in out):
        for m in _LOOSE_OFF.finditer(text):
            axis, cm = m.group("axis") or m.group("axis2"), m.group("cm") or m.group("cm2")
            out.append(Claim("off", {"axis": axis, "cm": cm}))
    return out


def vertical_extent(p: Part) -> float:
    """How tall a part's box stands: its sides projected on the vertical (Σ size_i·|axis_i·z|)."""
    axes = (p.longitudinal, p.binormal, p.normal)
    return float(sum(float(s) * abs(float(a[2])) for s, a in zip(p.size, axes, strict=True)))


def top_of(p: Part) -> float:
    """The height of a part's top: its centre plus half its vertical extent."""
    return float(p.center[2]) + 0.5 * vertical_extent(p)


__all__ = ["CLAIMS", "Claim", "claim", "claims", "top_of", "vertical_extent"]
