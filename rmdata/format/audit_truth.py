"""The audit's rows on whether hints tell the truth, in whose voice, and whether the teacher's mistakes vary as a
real teacher's do:

- ``hint_truth``: every claim a hint makes (in either of its forms, the clauses of ``rmdata.dialogue.hints``: an
  offset, a height, an axis, how far a part moved, "right over", "could not reach"...) re-derived from the stored
  tables: the table of the round the hint opens (the scene it is read with) and, for what a move did, the round
  before. Lengths within 1 mm (plus 0.5 mm for printing), offsets and distances in cm within 3 mm, angles within 2°
  (axes) or 3° (stated degrees); "right over" within 2 cm, "across" within 15°. A clause naming a part the table does
  not hold is counted unjudged. Threshold 0.
- ``hint_voice``: folded hint lines (each the first line of the model's own reasoning: the hint's self-talk form, or
  the hint as typed) that say "you" or open with an order. Judged (threshold 0) where the line is a self-talk form or
  the annotator is scripted; a person's hints folded as typed are reported as a share, without failing.
- ``mistake_variety``: how a recorded mistake's size varies, and whether the seed sets the schedule. The size is read
  off the mistake turn: how far its restated centre (x or y; for too_low its height or centre z) is from the table, to
  the millimetre. Per kind with at least 5 sized mistakes, the distinct sizes must be at least half of them. Per
  episode seed with at least 4 tasks that made a mistake, at most half of those tasks may share the same first
  mistake (round and kind) more often than chance allows: at the rate that schedule has over the whole dataset, the
  chance of that many of the seed's tasks sharing it (binomial tail) must not be below 0.1 %.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict

import numpy as np

from rmdata.dialogue.hints import Claim, claims, top_of, vertical_extent
from rmdata.dialogue.reasoning import stated_parts
from rmdata.format.audit_rows import INFO, NA, PASS, WARN, CheckRow, Flags, count_row, na, share_row
from rmdata.format.audit_text import addresses_someone
from rmdata.records import Episode, Part, Round
from rmdata.scene.pose import cross3, direction_angle_deg

PRINT_M = 0.0005  # a value printed with 3 decimals is this far from the one it stands for, at most
LENGTH_TOL_M = 0.001 + PRINT_M
CM_TOL_M = 0.003 + 0.0005  # a length in cm is printed with one decimal
AXIS_TOL_DEG = 2.0
DEG_TOL = 3.0
OVER_M = 0.02
ACROSS_DEG = 15.0
STILL_M = 0.005
SIZED_MIN = 5  # mistakes of a kind before the spread of their sizes is judged
DISTINCT_MIN_SHARE = 0.5
SCHEDULE_MIN_TASKS = 4
# A seed's shared first mistake is flagged when, at the rate that schedule has over the whole dataset, so many of its
# tasks sharing it would happen by chance less often than this: a schedule the seed sets, not a coincidence (at round
# 0 only two kinds apply to a resting part, so five tasks of eight can share one by chance at a seed in a hundred).
SCHEDULE_CHANCE = 0.001


def _named(parts: tuple[Part, ...], name: str | None) -> Part | None:
    return next((p for p in parts if name and p.name.lower() == name.lower()), None)


def _mentioned(parts: tuple[Part, ...], text: str) -> Part | None:
    """The one part of the table a text names ("the sponge"), None for none or several."""
    found = [p for p in parts if f"the {p.name.lower()}" in text.lower()]
    longest = [p for p in found if not any(p is not q and p.name in q.name for q in found)]
    return longest[0] if len(longest) == 1 else None


def claim_holds(c: Claim, r: Round, prev: Round | None, text: str = "") -> tuple[bool | None, str]:
    """Whether claim ``c`` of the hint that opens round ``r`` is true of the tables (None: cannot be judged), and
    what was measured."""
    parts, g = r.scene.parts, r.scene.gripper
    part = _named(parts, c.fields.get("name")) if "name" in c.fields else _mentioned(parts, text)
    if c.kind == "unreached":
        if prev is None or prev.outcome is None:
            return None, "no move before"
        return prev.outcome.status != "reached", f"the move before: {prev.outcome.status}"
    if c.kind == "open_again":
        return not g.closed, f"gripper {'closed' if g.closed else 'open'}"
    if part is None:
        return None, f"no part {c.fields.get('name', '')!r} in the table"
    k = "xyz".index(c.fields["axis"].lower()) if "axis" in c.fields else 0
    if c.kind == "centre":
        v = float(part.center[k])
        return abs(c.num("value") - v) <= LENGTH_TOL_M, f"table {v:.4f}"
    if c.kind == "height":
        v = vertical_extent(part)
        return abs(c.num("value") - v) <= LENGTH_TOL_M, f"table {v:.4f}"
    if c.kind == "axis":
        deg = direction_angle_deg(c.vec(), part.longitudinal, signed=False)
        return deg <= AXIS_TOL_DEG, f"{deg:.1f}° from the table's"
    if c.kind == "off":
        v = abs(float(g.position[k] - part.center[k]))
        return abs(c.num("cm") / 100 - v) <= CM_TOL_M, f"table {v * 100:.2f} cm"
    if c.kind == "above_top":
        z, top = float(g.position[2]), top_of(part)
        ok = (abs(c.num("z") - z) <= LENGTH_TOL_M and abs(c.num("top") - top) <= LENGTH_TOL_M
              and abs(c.num("cm") / 100 - (z - top)) <= CM_TOL_M)
        return ok, f"gripper z {z:.4f}, top {top:.4f}"
    if c.kind == "from_gripper":
        v = float(np.linalg.norm(g.position - part.center))
        return abs(c.num("cm") / 100 - v) <= CM_TOL_M, f"table {v * 100:.2f} cm"
    if c.kind == "lateral":
        deg = direction_angle_deg(g.binormal, part.longitudinal, signed=False)
        return abs(c.num("deg") - deg) <= DEG_TOL, f"table {deg:.1f}°"
    if c.kind == "over":
        v = float(np.linalg.norm((g.position - part.center)[:2]))
        return v < OVER_M, f"{v * 100:.2f} cm off in xy"
    if c.kind == "across":
        deg = direction_angle_deg(g.binormal, part.longitudinal, signed=False)
        return abs(90.0 - deg) <= ACROSS_DEG, f"binormal {deg:.1f}° from the axis"
    if c.kind == "from_target":
        dst = _named(parts, c.fields.get("target"))
        if dst is None:
            return None, f"no part {c.fields.get('target')!r} in the table"
        v = float(np.linalg.norm((part.center - dst.center)[:2]))
        return abs(c.num("cm") / 100 - v) <= CM_TOL_M, f"table {v * 100:.2f} cm"
    before = _named(prev.scene.parts, part.name) if prev is not None else None
    if before is None:
        return None, "no table before the move"
    if c.kind == "moved":
        v = float(np.linalg.norm(part.center - before.center))
        return abs(c.num("cm") / 100 - v) <= CM_TOL_M, f"tables {v * 100:.2f} cm"
    if c.kind == "still":
        v = float(np.linalg.norm(part.center - before.center))
        return v < STILL_M, f"moved {v * 1000:.1f} mm"
    if c.kind == "farther":
        dst, dst0 = _named(parts, c.fields.get("target")), _named(prev.scene.parts, c.fields.get("target"))
        if dst is None or dst0 is None:
            return None, f"no part {c.fields.get('target')!r} in the tables"
        v = (float(np.linalg.norm((part.center - dst.center)[:2]))
             - float(np.linalg.norm((before.center - dst0.center)[:2])))
        return abs(c.num("cm") / 100 - v) <= CM_TOL_M, f"tables {v * 100:.2f} cm"
    return None, f"no check for {c.kind}"


def mistake_size_mm(r: Round) -> int | None:
    """How far a mistake turn's restated numbers are from its table, to the millimetre: the centre's x or y for an
    offset, the height (or centre z) for a too-low reading; None for a kind without a size, or no restatement."""
    kind = r.teacher_mistake
    table = {p.name: p for p in r.scene.parts}
    for sp in stated_parts(r.assistant_text):
        part = table.get(sp.name)
        if part is None:
            continue
        d = sp.center - part.center
        if kind in ("off_xy", "off_y") and max(abs(d[0]), abs(d[1])) > 0.005:
            return round(1000 * float(max(abs(d[0]), abs(d[1]))))
        if kind == "too_low":
            read = Part(sp.name, sp.center, sp.size, sp.longitudinal, sp.normal, cross3(sp.normal, sp.longitudinal))
            short = vertical_extent(part) - vertical_extent(read)
            if max(short, -float(d[2])) > 0.005:
                return round(1000 * max(short, -float(d[2])))
    return None


class TruthTally(Flags):
    """What the three rows count, one episode at a time."""

    def __init__(self, max_examples: int = 10):
        super().__init__(max_examples)
        self.sizes: dict[str, list[int]] = defaultdict(list)
        self.first_mistake: dict[int, dict[str, tuple[int, str]]] = defaultdict(dict)  # seed -> task -> schedule

    def add(self, ep: Episode, name: str) -> None:
        scripted = ep.meta.annotator.get("name") == "scripted"
        for k, r in enumerate(ep.rounds):
            where = f"{name} round {r.index}"
            if r.teacher_mistake is not None:
                size = mistake_size_mm(r)
                if size is not None:
                    self.sizes[r.teacher_mistake].append(size)
                self.first_mistake[ep.meta.seed].setdefault(ep.meta.task, (r.index, r.teacher_mistake))
            if not r.hint or not r.hint.strip():
                continue
            line = r.hint_self_talk or r.hint
            if r.hint_self_talk is not None or scripted:
                self.n["voice_judged"] += 1
                if addresses_someone(line):
                    self.flag("hint_voice", f"{where}: {line!r}")
            else:
                self.n["voice_person"] += 1
                if addresses_someone(line):
                    self.flag("voice_person_addressing", f"{where}: {line!r}")
            prev = ep.rounds[k - 1] if k else None
            for text in dict.fromkeys(t for t in (r.hint, r.hint_self_talk) if t):
                for c in claims(text):
                    ok, measured = claim_holds(c, r, prev, text)
                    if ok is None:
                        self.n["claims_unjudged"] += 1
                        continue
                    self.n["claims"] += 1
                    if not ok:
                        self.flag("hint_false", f"{where}: {c.kind} {c.fields} ({measured}): {text!r}")


def truth_rows(t: TruthTally) -> list[CheckRow]:
    n = t.n
    truth = count_row(t, "hint_truth", "hint claims the tables contradict", "hint_false", n["claims"], "claims", 0,
                      "no hint makes a claim the tables can check",
                      f"{n['claims']} claims judged, {n['claims_unjudged']} unjudged (a part the table lacks)",
                      {"unjudged": n["claims_unjudged"]})
    person = (f"; a person's hints folded as typed: {n['voice_person_addressing']} of {n['voice_person']} speak to "
              "someone (reported, not judged)") if n["voice_person"] else ""
    if n["voice_judged"]:
        voice = share_row(t, "hint_voice", "folded hint lines that speak to someone or give an order",
                          n["hint_voice"], n["voice_judged"], at_most=0.0, why_na="no folded hints", flag="hint_voice",
                          detail="self-talk forms and scripted hints" + person,
                          counts={"person": n["voice_person"], "person_addressing": n["voice_person_addressing"]})
    elif n["voice_person"]:
        voice = share_row(t, "hint_voice", "folded hint lines that speak to someone or give an order",
                          n["voice_person_addressing"], n["voice_person"], info=True, why_na="no folded hints",
                          detail="a person's hints folded as typed: reported, not judged",
                          flag="voice_person_addressing")
    else:
        voice = na("hint_voice", "folded hint lines that speak to someone or give an order", "= 0 %",
                   "no folded hints")
    return [truth, voice, _variety_row(t)]


def _tail(n: int, k: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p).

    >>> round(_tail(13, 11, 0.3), 5), round(_tail(8, 5, 0.2), 3)
    (7e-05, 0.01)
    """
    return float(sum(math.comb(n, i) * p ** i * (1.0 - p) ** (n - i) for i in range(k, n + 1)))


def _variety_row(t: TruthTally) -> CheckRow:
    title = "mistakes vary in size and schedule"
    threshold = (f"distinct sizes ≥ {100 * DISTINCT_MIN_SHARE:g} %, shared schedule by chance ≥ "
                 f"{100 * SCHEDULE_CHANCE:g} %")
    if not t.first_mistake:
        return na("mistake_variety", title, threshold, "no teacher mistakes recorded")
    problems, parts = [], []
    for kind, sizes in sorted(t.sizes.items()):
        distinct = len(set(sizes))
        parts.append(f"{kind}: {distinct} distinct sizes of {len(sizes)} ({min(sizes)}-{max(sizes)} mm)")
        if len(sizes) >= SIZED_MIN and distinct < DISTINCT_MIN_SHARE * len(sizes):
            problems.append(f"{kind}: {distinct} distinct sizes of {len(sizes)}")
    overall = Counter(s for by_task in t.first_mistake.values() for s in by_task.values())
    total = sum(overall.values())
    worst, worst_seed, worst_p = 0.0, None, 1.0
    for seed, by_task in sorted(t.first_mistake.items()):
        if len(by_task) < SCHEDULE_MIN_TASKS:
            continue
        (sched, count), = Counter(by_task.values()).most_common(1)
        share, p = count / len(by_task), _tail(len(by_task), count, overall[sched] / total)
        if share > worst:
            worst, worst_seed, worst_p = share, seed, p
        if p < SCHEDULE_CHANCE:
            problems.append(f"seed {seed}: {count} of {len(by_task)} tasks first err at round {sched[0]} with "
                            f"{sched[1]} (chance {100 * p:.3f} %)")
    judged = any(len(s) >= SIZED_MIN for s in t.sizes.values()) or worst_seed is not None
    sched = (f"; most tasks sharing a first mistake at one seed: {100 * worst:.0f} % (seed {worst_seed}, by chance "
             f"{100 * worst_p:.2f} %)" if worst_seed is not None
             else f"; no seed with {SCHEDULE_MIN_TASKS} tasks that erred")
    verdict = (WARN if problems else PASS) if judged else INFO
    return CheckRow("mistake_variety", title, verdict, f"{len(problems)} problems", threshold, float(len(problems)),
                    0.0, "; ".join(parts) + sched, {"sizes": {k: len(set(v)) for k, v in t.sizes.items()},
                                                   "worst_shared_schedule": worst}, tuple(problems[:10]))


__all__ = ["NA", "PASS", "TruthTally", "claim_holds", "mistake_size_mm", "truth_rows"]
