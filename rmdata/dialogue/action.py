"""Parsing the model's ACTION line into a GoalPose — as data, never as code.

The base prompt asks for a standalone line ``ACTION: np.array([x, y, z, lx, ly, lz, bx, by, bz, g])``. Real models
write variants: ``numpy.array``, ``array``, a bare list, numbers spread over lines, scientific notation, the line inside
``<answer>`` or a code fence, markdown emphasis around the keyword. The text between the brackets is tokenised with a
strict number grammar; nothing is ever evaluated. The *last* ACTION line of the answer wins (models restate).
After the list, the ACTION line may hold only the wrapper's closing parenthesis, words, punctuation, markup and a
``#`` comment; code there (``+ f()``, ``.tolist()``, ``* 2``) is refused, since it would change what the line means.

Finding the ACTION line and reading its list (``last_action_list``, ``action_lists``) knows nothing of what the numbers
mean, so that another orientation format (``rmdata.dialogue.representation``'s Euler angles) reads its lists the same
way; ``goal_from_axis_values`` gives the 10 numbers of this, the paper's, format their meaning.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rmdata.errors import ActionParseError
from rmdata.records import GoalPose

# Tolerances for repairing what a model writes by hand with 2-3 decimals.
UNIT_TOLERANCE = 0.1  # |‖axis‖ - 1| up to this is re-normalised; beyond it the answer is rejected
ORTHO_TOLERANCE_DEG = 10.0  # |angle(l, b) - 90°| up to this is orthogonalised; beyond it rejected

FORMAT_HINT = ("End your answer with one standalone line: "
               "ACTION: np.array([x, y, z, lx, ly, lz, bx, by, bz, g]) with plain decimal numbers.")

# A line that starts (after blanks, markdown marks or an <answer> tag) with the ACTION keyword.
_ACTION_RE = re.compile(
    r"^[ \t>*_`#\-]*(?:<answer>\s*)?[*_`]*ACTION[*_`]*\s*[:=][*_` \t]*",  # "**ACTION:** `np.array(..)`" too
    re.MULTILINE | re.IGNORECASE,
)
_WRAPPER_RE = re.compile(r"(?:(?:np|numpy)\s*\.\s*)?(?:array|asarray)\s*\(\s*", re.IGNORECASE)
_LEAD_RE = re.compile(r"[ \t]*\n?[ \t]*(?:```[A-Za-z]*[ \t]*\n)?[ \t`]*")
_WRAPPER_OR_LIST_RE = re.compile(r"(?:(?:np|numpy)\s*\.\s*)?(?:array|asarray)\s*\(|\[", re.IGNORECASE)
_NUMBER_RE = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_NONFINITE_RE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_MAX_SCAN = 2000  # characters after the keyword in which the closing bracket must appear
# After the list, the rest of the ACTION line may close the wrapper (optionally with a dtype argument) ...
_WRAPPER_CLOSE_RE = re.compile(r"\s*(?:,\s*dtype\s*=\s*[\w.]+\s*)?\)")
# ... and then hold only words, punctuation, markup and a '#' comment: anything code-like (brackets, calls,
# quotes, operators, attribute access, dunders) would change what the line means as code, so it is refused.
_TRAILER_CODE_RE = re.compile(r"[()\[\]{}=+\-*/%@^&|~!<>'\"\\$]|__|\.[A-Za-z_]")


def _skip_lead(text: str, pos: int) -> int:
    lead = _LEAD_RE.match(text, pos)
    return lead.end() if lead else pos


@dataclass(frozen=True)
class ActionList:
    """One ACTION line's list as written: where its body (the text between the brackets) stands in the whole text,
    its elements as written and their values. What the numbers mean is the representation's business."""

    start: int
    end: int
    tokens: tuple[str, ...]
    values: tuple[float, ...]


def _body_span(text: str, start: int, hint: str) -> tuple[int, int]:
    """Where the text between the first '[' at ``start`` (after an optional np.array( wrapper) and its matching ']'
    stands in ``text``: (start, end) of the body, one redundant nesting level (np.array([[...]])) removed."""
    rest = text[start:start + _MAX_SCAN]
    # The list may stand on the next line, also inside a code fence ("ACTION:\n```python\nnp.array([..])").
    lead = _LEAD_RE.match(rest)
    if lead and (lead.group(0).count("\n") or "`" in lead.group(0)) and _WRAPPER_OR_LIST_RE.match(rest, lead.end()):
        start += lead.end()
        rest = rest[lead.end():]
    m = _WRAPPER_RE.match(rest)
    pos = m.end() if m else 0
    if pos >= len(rest) or rest[pos] not in "[(":
        shown = rest.split("\n", 1)[0].strip()[:60]
        if not shown:
            raise ActionParseError(
                f"the ACTION line ends right after 'ACTION:'; write the list on that same line. {hint}")
        raise ActionParseError(f"the ACTION line holds no [...] list of numbers (it reads {shown!r}). {hint}")
    opener = rest[pos]
    closer = "]" if opener == "[" else ")"
    depth, i = 0, pos
    while i < len(rest):
        c = rest[i]
        if c in "[(":
            depth += 1
        elif c in "])":
            depth -= 1
            if depth == 0:
                if c != closer:
                    raise ActionParseError(f"the ACTION list's brackets do not match. {hint}")
                body = rest[pos + 1:i]
                _check_trailer(rest[i + 1:].split("\n", 1)[0], wrapped=m is not None, hint=hint)
                # Tolerate one redundant nesting level, as in np.array([[...]]).
                inner = body.strip()
                if inner.startswith("[") and inner.endswith("]") and inner.count("[") == 1:
                    first = pos + 1 + (len(body) - len(body.lstrip())) + 1
                    return start + first, start + first + len(inner) - 2
                return start + pos + 1, start + i
        i += 1
    raise ActionParseError(f"the ACTION list is never closed with ']'. {hint}")


def _check_trailer(line_rest: str, wrapped: bool, hint: str) -> None:
    """Refuse code after the list on the ACTION line (``np.array([..]) + f()``, ``[..].__class__``, ``[..] * 2``)."""
    t = line_rest
    if wrapped:
        m = _WRAPPER_CLOSE_RE.match(t)
        if m:
            t = t[m.end():]
    t = t.split("#", 1)[0]  # a comment
    t = re.sub(r"</?[A-Za-z]+>", " ", t)  # </answer> and the like
    t = t.rstrip(" \t\r*_`.,;:")  # closing markdown and punctuation
    if _TRAILER_CODE_RE.search(t):
        shown = line_rest.strip()
        shown = shown if len(shown) <= 40 else shown[:37] + "..."
        raise ActionParseError(
            f"the ACTION line goes on after the list with {shown!r}; end the line right after the list, with no "
            f"code or arithmetic (put any explanation on another line). {hint}")


def _tokens(body: str, count: int, hint: str) -> list[str]:
    body = body.replace("\u2212", "-")  # a unicode minus sign is still a minus sign
    if "[" in body or "]" in body or "(" in body or ")" in body:
        raise ActionParseError(f"the ACTION list must be flat: {count} numbers, no nested lists or calls. {hint}")
    if "," in body:  # Python style: one number per comma-separated element, a trailing comma allowed
        tokens = [t.strip() for t in body.split(",")]
        if len(tokens) > 1 and not tokens[-1]:
            tokens.pop()
        for k, tok in enumerate(tokens):
            if not tok:
                raise ActionParseError(
                    f"ACTION element {k + 1} is empty (two commas with no number between them). {hint}")
        return tokens
    return body.split()  # numpy print style: numbers separated by blanks


def _values(tokens: list[str], hint: str) -> list[float]:
    values: list[float] = []
    for k, tok in enumerate(tokens):
        if _NUMBER_RE.fullmatch(tok):
            values.append(float(tok))
        elif _NONFINITE_RE.fullmatch(tok):
            raise ActionParseError(f"ACTION element {k + 1} is {tok}: every value must be a finite number.")
        else:
            shown = tok if len(tok) <= 40 else tok[:37] + "..."
            raise ActionParseError(
                f"ACTION element {k + 1} is not a plain number: {shown!r}. Compute the value in your reasoning and "
                f"write only decimal numbers in the list. {hint}")
    return values


def _keyword_matches(text: str) -> list[re.Match]:
    matches = list(_ACTION_RE.finditer(text))
    # The prompt asks for upper-case ACTION; a prose line such as "Action: close next" (not upper case, no list)
    # is not an answer and must not shadow the real one before it.
    listed = [m for m in matches
              if "ACTION" in m.group(0) or _WRAPPER_OR_LIST_RE.match(text, _skip_lead(text, m.end()))]
    return listed or matches


def _read_list(text: str, keyword_end: int, count: int, hint: str) -> ActionList:
    start, end = _body_span(text, keyword_end, hint)
    tokens = _tokens(text[start:end], count, hint)
    return ActionList(start, end, tuple(tokens), tuple(_values(tokens, hint)))


def last_action_list(text: str, *, count: int = 10, hint: str = FORMAT_HINT) -> ActionList:
    """The list of the *last* ACTION line in ``text``, as written (any number of elements: the caller checks that
    there are ``count``). ``count`` and ``hint`` (the format sentence appended to messages) name the expected
    format in the messages. Raises ActionParseError with a message meant to be sent back to the model."""
    if not isinstance(text, str):
        raise ActionParseError(f"the answer must be text, got {type(text).__name__}")
    matches = _keyword_matches(text)
    if not matches:
        raise ActionParseError(f"no line starting with 'ACTION:' was found. {hint}")
    return _read_list(text, matches[-1].end(), count, hint)


def action_lists(text: str, *, count: int = 10, hint: str = FORMAT_HINT) -> list[ActionList | ActionParseError]:
    """Every ACTION line's list in ``text``, in order: each one read as ``last_action_list`` reads the last, or the
    error that reading it raised (so that a converter can rewrite the readable ones and leave the others)."""
    out: list[ActionList | ActionParseError] = []
    for m in _keyword_matches(text):
        try:
            out.append(_read_list(text, m.end(), count, hint))
        except ActionParseError as e:
            out.append(e)
    return out


def _unit_axis(v: np.ndarray, what: str, corrections: list[str]) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n < 1e-6:
        raise ActionParseError(f"the gripper {what} axis {v.tolist()} has zero length; it must be a unit vector.")
    if abs(n - 1.0) > UNIT_TOLERANCE:
        raise ActionParseError(
            f"the gripper {what} axis {np.round(v, 4).tolist()} has length {n:.3f}; it must be a unit vector "
            f"(divide it by its length).")
    if abs(n - 1.0) > 1e-9:
        corrections.append(f"{what} axis re-normalised from length {n:.4f}")
    return v / n


def gripper_state(value: float) -> int:
    """The ACTION's last value as the gripper command: 0 (open) or 1 (close), else ActionParseError."""
    if abs(value) < 1e-6:
        return 0
    if abs(value - 1.0) < 1e-6:
        return 1
    raise ActionParseError(f"the last ACTION value (gripper) is {value:g}; it must be 0 (open) or 1 (close).")


def goal_from_axis_values(values: Sequence[float]) -> GoalPose:
    """The 10 numbers of an axis-representation ACTION (x, y, z, lx, ly, lz, bx, by, bz, g) as a GoalPose: axes
    re-normalised and the binormal orthogonalised within the tolerances (recorded in ``corrections``), anything
    further off refused with an ActionParseError meant for the model."""
    if len(values) != 10:
        raise ActionParseError(
            f"ACTION has {len(values)} numbers; it needs exactly 10: 3 for the gripper position, 3 for its "
            f"longitudinal axis, 3 for its binormal (lateral) axis and 1 for the gripper (0 open, 1 close).")
    a = np.array(values, dtype=np.float64)
    if not np.isfinite(a).all():  # e.g. 1e999 overflows to inf
        raise ActionParseError("ACTION holds a number too large to be finite; every value must be a finite number.")
    corrections: list[str] = []
    longitudinal = _unit_axis(a[3:6], "longitudinal", corrections)
    binormal = _unit_axis(a[6:9], "binormal", corrections)
    cos = float(longitudinal @ binormal)
    off = abs(math.degrees(math.acos(max(-1.0, min(1.0, cos)))) - 90.0)
    if off > ORTHO_TOLERANCE_DEG:
        raise ActionParseError(
            f"the gripper longitudinal and binormal axes must be perpendicular; they are "
            f"{90.0 + off if cos < 0 else 90.0 - off:.1f}° "
            f"apart (dot product {cos:.3f}).")
    # Always project (a no-op for exactly perpendicular axes), so that the result is orthogonal to rounding even
    # when the input was off by less than what is worth recording.
    binormal = binormal - cos * longitudinal
    binormal /= np.linalg.norm(binormal)
    if abs(cos) > 1e-9:
        corrections.append(f"binormal axis orthogonalised ({off:.2f}° off)")
    gripper = gripper_state(float(a[9]))
    return GoalPose(position=a[:3], longitudinal=longitudinal, binormal=binormal, gripper=gripper,
                    corrections=tuple(corrections))


def parse_action(text: str) -> GoalPose:
    """Find the last ACTION line in ``text`` and return it as a GoalPose.

    Raises ActionParseError with a message meant to be sent back to the model.

    >>> parse_action("...\\nACTION: np.array([0.1, 0, 0.2, 0, 0, -1, 0, 1, 0, 0])").gripper
    0
    """
    return goal_from_axis_values(last_action_list(text).values)
