"""The audit's rows: a check's verdict, what it measured against its threshold, and the counting they are made
from (``Flags``), shared by the audit's modules so that every row reads and prints alike."""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import Any

PASS, WARN, INFO, NA = "PASS", "WARN", "INFO", "n/a"


class Flags:
    """Counts by key, and the first ``max_examples`` places flagged under each."""

    def __init__(self, max_examples: int = 10):
        self.max_examples = max_examples
        self.n: Counter[str] = Counter()
        self.examples: dict[str, list[str]] = defaultdict(list)

    def flag(self, key: str, where: str) -> None:
        self.n[key] += 1
        if len(self.examples[key]) < self.max_examples:
            self.examples[key].append(where)


@dataclass(frozen=True)
class CheckRow:
    """One check. ``measured`` is the number compared with ``limit`` (None when n/a); ``value`` says it in words."""

    key: str
    title: str
    verdict: str
    value: str
    threshold: str
    measured: float | None = None
    limit: float | None = None
    detail: str = ""
    counts: dict[str, Any] = field(default_factory=dict)
    examples: tuple[str, ...] = ()



def pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def na(key: str, title: str, threshold: str, why: str) -> CheckRow:
    return CheckRow(key, title, NA, "—", threshold, detail=why)


def count_row(t: Flags, key: str, title: str, flag: str, of: int, of_what: str, limit: int,
               why_na: str, detail: str = "", counts: dict | None = None) -> CheckRow:
    if of == 0:
        return na(key, title, f"≤ {limit}", why_na)
    n = t.n[flag]
    return CheckRow(key, title, PASS if n <= limit else WARN, f"{n} of {of} {of_what}", f"≤ {limit}", float(n),
                    float(limit), detail, {"flagged": n, "of": of, **(counts or {})}, tuple(t.examples[flag]))


def share_row(t: Flags, key: str, title: str, num: int, den: int, *, at_most: float | None = None,
               at_least: float | None = None, info: bool = False, why_na: str, detail: str = "",
               counts: dict | None = None, flag: str = "") -> CheckRow:
    limit = at_most if at_most is not None else at_least
    threshold = "—" if info else (f"≤ {100 * at_most:g} %" if at_most is not None else
                                  "= 100 %" if at_least == 1.0 else f"≥ {100 * (at_least or 0.0):g} %")
    if den == 0:
        return na(key, title, threshold, why_na)
    share = num / den
    if info:
        verdict = INFO
    elif at_most is not None:
        verdict = PASS if share <= at_most + 1e-12 else WARN
    else:
        verdict = PASS if share >= (at_least or 0.0) - 1e-12 else WARN
    return CheckRow(key, title, verdict, f"{pct(share)} ({num}/{den})", threshold, share, limit, detail,
                    {"count": num, "of": den, **(counts or {})}, tuple(t.examples[flag]) if flag else ())
