"""What a task instruction asks, in one word and its objects: "stack the green cube on top of the yellow cube" is a
*place* of the green cube onto the yellow cube. The grammar covers the task suite's instruction forms; the scripted
oracle plans by it, and the scripted annotator knows from it what kind of hint a task needs.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

# Instruction forms of the task suite, tried in order: (regex, plan kind).
_PLAN_RES = [
    (re.compile(r"^stack\s+(?:the\s+)?(.+?)\s+(?:on top of|onto|on)\s+(?:the\s+)?(.+?)$", re.I), "place"),
    (re.compile(r"^(?:put|place)\s+(?:the\s+)?(.+?)\s+(?:on top of|onto|on|in|into)"
                r"\s+(?:the\s+)?(.+?)$", re.I), "place"),
    (re.compile(r"^move\s+(?:the\s+)?(.+?)\s+(?:near|next to|close to)\s+(?:the\s+)?(.+?)$", re.I), "near"),
    (re.compile(r"^(?:move|push)\s+(?:the\s+)?(.+?)\s+(?:into|to|in)\s+(?:the\s+)?(.+?)$", re.I), "push"),
    (re.compile(r"^(?:pick up|lift|grasp)\s+(?:the\s+)?(.+?)(?:\s+and\s+lift\s+it)?$", re.I), "lift"),
    (re.compile(r"^open\s+(?:the\s+)?(.+?)$", re.I), "open"),
    (re.compile(r"^close\s+(?:the\s+)?(.+?)$", re.I), "close"),
]


@dataclass(frozen=True)
class Plan:
    kind: str  # "place" | "near" | "push" | "lift" | "open" | "close"
    source: str  # the object acted on, as the instruction names it
    target: str | None = None


def plan_from_instruction(instruction: str) -> Plan:
    text = instruction.strip().rstrip(".")
    for rx, kind in _PLAN_RES:
        m = rx.match(text)
        if m:
            groups = [g.strip().lower() for g in m.groups()]
            return Plan(kind, groups[0], groups[1] if len(groups) > 1 else None)
    raise ValueError(f"no plan for the task {instruction!r}: it matches none of the task suite's instruction forms")
