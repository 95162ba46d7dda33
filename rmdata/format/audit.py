"""``rmdata audit DIR``: a data-quality report over a dataset of episode files.

Every check is one row: the value it measured, its threshold and a verdict, PASS or WARN; INFO for a row that
only informs; n/a when there is nothing to measure (no actions, no hints, no recorded mistakes...). ``run_audit``
returns typed records (``AuditReport``); ``rmdata audit`` prints them as a table, or as JSON with ``--json``, and
exits 0 when no row warns, 1 when one does, 2 when the path is not a dataset folder. Files that do not load are
listed and skipped. The thresholds are ``AuditConfig`` fields. The checks, by key:

- ``files``: share of episode files that load. Threshold 100 %.
- ``format``: share of folded assistant turns that are exactly the base prompt's ``<think>…</think>`` then
  ``<answer>…</answer>`` (whitespace around and between, nothing else). Threshold 100 %. ``rmdata validate
  --strict`` fails on the same turns and lists them.
- ``target``: rounds with a parsed ACTION whose reasoning's target line (``rmdata.dialogue.reasoning.stated_target``)
  disagrees with it: position off by more than 1 mm in a coordinate (plus 0.5 mm for the 3-decimal printing), an
  axis by more than 2°, or the gripper. Turns without a target line are counted, not judged. Threshold 0.
- ``below_table``: ACTIONs with z < 0 (the table top in every task's frame). Threshold 0.
- ``grasp_axis``: grasps (an ACTION that closes the gripper while the scene's gripper is open) of an elongated
  part (the scene part nearest in xy within 5 cm, longest side ≥ 1.3 × its shortest, not more than 5 cm below the
  closing gripper: a fist closed high in the air grasps nothing): the gripper's binormal must
  be within 10° of perpendicular to the part's longitudinal axis, as the base prompt asks. Threshold 0.
- ``standalone``: ACTIONs that open or close the gripper and move it more than 1 cm (a standalone step). Threshold 0.
- ``axis_jumps``: of the (elongated part, two consecutive rounds) pairs in which the part stayed put (centre moved
  < 5 mm), the share whose longitudinal axis turned more than 60° (sign-free): the scene table flip-flops. Threshold
  ≤ 0.5 %. A cube's or a ball's axes are not determined by its shape, so they may turn freely: the detail counts
  all parts.
- ``size_jumps``: the share of the same pairs whose size changed more than 5 mm. Threshold ≤ 5 %.
- ``generic_hints``: share of hints of a generic kind (``rmdata.dialogue.reasoning.GENERIC_KINDS``: praise); the detail
  gives the share of every kind. Threshold ≤ 20 %.
- ``mistake_named``: of the rounds with a recorded teacher mistake and a round after them, the share whose next
  hint names that mistake (``MISTAKE_HINT``). Threshold ≥ 90 %.
- ``praise_after_mistake``: mistakes answered by generic praise. Threshold 0. ``unhinted_mistakes``: by no hint. INFO.
- ``hint_taken_up``: share of hinted rounds whose answer (as collected, before folding) quotes the hint or speaks of
  it (``audit_text.takes_up_hint``): the teacher read it. Threshold ≥ 90 %.
- ``hint_echo``: folded turns that, past the hint opening their reasoning, quote it again or speak of a hint
  (``audit_text.echoes_hint``): self-talk about a hint the folded dialogue no longer holds. Threshold 0.
- ``statement_vs_table``: restated numbers, derived heights and orientation lines against the table and the target
  (see ``audit_statements``).
- ``hint_truth``, ``hint_voice``, ``mistake_variety``: whether hints' claims hold in the tables, whether folded hint
  lines speak in the model's own voice (judged for self-talk and scripted hints; a person's typed ones reported),
  and whether mistakes vary in size and schedule: see ``audit_truth``.
- ``repeat_after_failure``: unreached rounds followed by the same ACTION (1 mm, same gripper, axes within 2°).
  Threshold 0.
- ``templates``: the reasoning of every folded assistant turn cut into sentences, numbers as ``#`` and vectors as
  ``[#]``: distinct templates per sentence, and how many templates make up half of all sentences. WARN when the
  10 commonest cover more than 50 % (judged from 200 sentences on; below, INFO).
- ``image_mentions``: share of turns whose reasoning refers to the image ("image", "I can see", "occluded"). INFO.
Per task the report also counts episodes, rounds, the success share and the rounds with a recorded teacher mistake.
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np

from rmdata.dialogue.hints import top_of
from rmdata.dialogue.reasoning import GENERIC_KINDS, MISTAKE_HINT, hint_kind
from rmdata.dialogue.representation import AXIS, Representation, get_representation, stated_target_in
from rmdata.errors import ConfigError, EpisodeFormatError
from rmdata.format.audit_rows import INFO, NA, PASS, WARN, CheckRow, Flags, count_row, na, pct, share_row
from rmdata.format.audit_statements import StatementTally, statement_row
from rmdata.format.audit_text import (
    echoes_hint,
    format_problem,
    reasoning_of,
    refers_to_image,
    sentence_templates,
    takes_up_hint,
)
from rmdata.format.audit_truth import TruthTally, truth_rows
from rmdata.records import Episode, GoalPose, Part, Round
from rmdata.scene.pose import direction_angle_deg

PROGRESS_MIN_FILES = 5  # fewer files read too fast for a bar to help
# The target line prints 3 decimals, so a faithful line is up to half a millimetre off the ACTION.
ROUNDING_M = 0.0005 + 1e-9


@dataclass(frozen=True)
class AuditConfig:
    """What to audit and the thresholds of the checks (see the module docstring for what each check means)."""

    path: Path
    also: tuple[Path, ...] = ()  # more dataset folders audited together with ``path`` (one task each, say)
    include_failed: bool = False  # also audit the episodes under failed/
    tasks: tuple[str, ...] = ()  # audit only the episodes of these tasks (empty: all)
    json: bool = False  # the CLI prints JSON instead of tables (and shows no progress bar)
    progress: bool = False  # a progress bar on stderr, for more than PROGRESS_MIN_FILES files and a terminal
    max_examples: int = 10  # locations listed per check
    format_min_share: float = 1.0
    target_position_tol_m: float = 0.001  # per coordinate, on top of ROUNDING_M
    target_axis_tol_deg: float = 2.0
    target_max: int = 0
    table_z: float = 0.0
    below_table_max: int = 0
    grasp_radius_m: float = 0.05  # xy distance within which the nearest part is the grasped one
    grasp_above_m: float = 0.05  # ...unless the gripper closes higher than this above its top
    elongated_ratio: float = 1.3  # size.max() >= ratio * size.min()
    grasp_angle_tol_deg: float = 10.0  # allowed deviation from 90° between binormal and part longitudinal
    grasp_max: int = 0
    standalone_move_m: float = 0.01
    standalone_max: int = 0
    still_center_m: float = 0.005
    axis_jump_deg: float = 60.0
    axis_jump_max_share: float = 0.005
    size_jump_m: float = 0.005
    size_jump_max_share: float = 0.05
    generic_hint_max_share: float = 0.20
    hint_taken_up_min_share: float = 0.90
    hint_echo_max: int = 0
    mistake_named_min_share: float = 0.90
    praise_after_mistake_max: int = 0
    repeat_position_m: float = 0.001
    repeat_max: int = 0
    template_top_k: int = 10
    template_top_max_share: float = 0.50
    template_min_sentences: int = 200


@dataclass(frozen=True)
class TaskRow:
    task: str
    episodes: int
    rounds: int
    successes: int
    success_share: float
    teacher_mistakes: int


@dataclass(frozen=True)
class FileProblem:
    file: str  # relative to the audited folder
    problem: str


@dataclass(frozen=True)
class FormatViolation:
    """A folded assistant turn that breaks the base prompt's format: its file, its place and what is wrong."""

    file: str
    turn: int  # among the episode's assistant turns, from 0
    round_index: int | None
    problem: str


@dataclass(frozen=True)
class AuditReport:
    path: str
    include_failed: bool
    files: int
    episodes: int
    rounds: int
    unreadable: tuple[FileProblem, ...]
    checks: tuple[CheckRow, ...]
    tasks: tuple[TaskRow, ...]

    @property
    def verdict(self) -> str:
        return WARN if any(c.verdict == WARN for c in self.checks) else PASS

    @property
    def exit_code(self) -> int:
        return 1 if self.verdict == WARN else 0

    def check(self, key: str) -> CheckRow:
        return {c.key: c for c in self.checks}[key]

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path, "include_failed": self.include_failed, "verdict": self.verdict,
            "exit_code": self.exit_code, "files": self.files, "episodes": self.episodes, "rounds": self.rounds,
            "unreadable": [asdict(u) for u in self.unreadable],
            "checks": [asdict(c) for c in self.checks],
            "tasks": [asdict(t) for t in self.tasks],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, ensure_ascii=False)


# ------------------------------------------------------------------------------------------------ reading
def _load_each(files: list[Path]) -> Iterator[tuple[Path, Episode | None, str | None]]:
    # Not iter_episodes: a generator that raised is finished, so its first malformed file would end the audit.
    # This is iter_episodes' own loop (episode_files, then load_episode), with the error kept per file.
    from rmdata.format.store import load_episode

    for f in files:
        try:
            yield f, load_episode(f), None
        except EpisodeFormatError as e:
            yield f, None, "; ".join(e.problems)


def _files(path: Path, include_failed: bool) -> list[Path]:
    from rmdata.format.store import episode_files

    return [path] if path.is_file() else episode_files(path, include_failed)


def _folder_files(path: Path, include_failed: bool) -> list[Path]:
    if not path.is_dir():
        raise ConfigError(f"{path} {'does not exist' if not path.exists() else 'is a file, not a dataset folder'}")
    found = _files(path, include_failed)
    if not found:
        raise ConfigError(f"{path} holds no episodes: a dataset folder holds its episodes' .mcap files (of its "
                          "subfolders only failed/ is read, with --include-failed)")
    return found


def strict_format_problems(path: Path | str) -> list[FormatViolation]:
    """Every folded assistant turn that breaks the format, in a dataset folder (and its failed/) or one file.
    Files that do not load are skipped: ``validate_path`` reports them."""
    path = Path(path)
    found: list[FormatViolation] = []
    for f, ep, _ in _load_each(_files(path, include_failed=True)):
        if ep is not None:
            found += [FormatViolation(str(f), k, idx, why) for k, idx, why in _format_violations(ep)]
    return found


def _format_violations(ep: Episode) -> Iterator[tuple[int, int | None, str]]:
    turns = [m for m in ep.folded if m.role == "assistant"]
    for k, m in enumerate(turns):
        why = format_problem(m.text)
        if why:
            # The k-th assistant turn answers the k-th round whenever the dialogue is whole.
            yield k, ep.rounds[k].index if len(turns) == len(ep.rounds) else None, why


# ------------------------------------------------------------------------------------------------ geometry
def _nearest_part(parts: tuple[Part, ...], xy: np.ndarray, radius: float) -> Part | None:
    d, k = min(((float(np.linalg.norm(p.center[:2] - xy[:2])), k) for k, p in enumerate(parts)),
               default=(np.inf, -1))
    return parts[k] if d <= radius else None


# ------------------------------------------------------------------------------------------------ tallies
class _Tally(Flags):
    """Everything the checks count, one episode at a time, so a large dataset never sits in memory."""

    def __init__(self, cfg: AuditConfig):
        super().__init__(cfg.max_examples)
        self.cfg = cfg
        self.truth = TruthTally(cfg.max_examples)
        self.statements = StatementTally(cfg.max_examples)
        self.hint_kinds: Counter[str] = Counter()
        self.templates: Counter[str] = Counter()
        self.worst_grasp_deg: float | None = None
        self.tasks: dict[str, Counter[str]] = defaultdict(Counter)

    def add(self, ep: Episode, name: str) -> None:
        t = self.tasks[ep.meta.task]
        t["episodes"] += 1
        t["rounds"] += len(ep.rounds)
        t["successes"] += int(ep.meta.success)
        t["mistakes"] += sum(r.teacher_mistake is not None for r in ep.rounds)
        self.n["episodes"] += 1
        self.n["rounds"] += len(ep.rounds)
        self._turns(ep, name)
        self.truth.add(ep, name)
        self.statements.add(ep, name)
        try:
            rep = get_representation(ep.meta.representation)
        except ConfigError:
            rep = AXIS  # a representation this version does not know: its target lines read as none
        for r in ep.rounds:
            self._round(r, f"{name} round {r.index}", rep)
        for prev, cur in pairwise(ep.rounds):
            self._pair(prev, cur, f"{name} rounds {prev.index}-{cur.index}")

    def _turns(self, ep: Episode, name: str) -> None:
        for k, idx, why in _format_violations(ep):
            self.flag("format_bad", f"{name} turn {k}" + (f" (round {idx})" if idx is not None else "") + f": {why}")
        turns = [m for m in ep.folded if m.role == "assistant"]
        for m in turns:
            self.n["turns"] += 1
            reasoning = reasoning_of(m.text)
            self.templates.update(sentence_templates(reasoning))
            self.n["image_turns"] += refers_to_image(reasoning)
        # One assistant turn per round, in order; a round's hint (if any) opens the turn that answers it.
        for r, m in zip(ep.rounds, turns if len(turns) == len(ep.rounds) else (), strict=False):
            if r.hint and r.hint.strip():
                self.n["folded_hints"] += 1
                if echoes_hint(m.text, r.hint):
                    self.flag("hint_echo", f"{name} round {r.index}: {r.hint!r}")

    def _round(self, r: Round, where: str, rep: Representation = AXIS) -> None:
        cfg, a = self.cfg, r.action
        kind = hint_kind(r.hint)
        if kind is not None:
            self.hint_kinds[kind] += 1
            if kind in GENERIC_KINDS:
                self.flag("generic_hint", f"{where}: {r.hint!r}")
            self.n["hinted"] += 1
            if not takes_up_hint(r.assistant_text, r.hint):
                self.flag("hint_ignored", f"{where}: {r.hint!r}")
        if a is None:
            return
        self.n["actions"] += 1
        st = stated_target_in(r.assistant_text, rep)
        if st is None:
            self.n["no_target"] += 1
        else:
            self.n["stated"] += 1
            why = []
            dp = float(np.abs(st.position - a.position).max())
            if dp > cfg.target_position_tol_m + ROUNDING_M:
                why.append(f"position {dp * 1000:.1f} mm off")
            for axis in ("longitudinal", "binormal"):
                deg = direction_angle_deg(getattr(st, axis), getattr(a, axis))
                if deg > cfg.target_axis_tol_deg:
                    why.append(f"{axis} {deg:.1f}° off")
            if st.gripper != int(a.gripper):
                why.append("gripper differs")
            if why:
                self.flag("target_bad", f"{where}: {', '.join(why)}")
        if a.position[2] < cfg.table_z:
            self.flag("below_table", f"{where}: z = {a.position[2]:.3f}")
        g = r.scene.gripper
        changes = int(a.gripper) != int(g.closed)
        if changes:
            self.n["gripper_changes"] += 1
            move = float(np.linalg.norm(a.position - g.position))
            if move > cfg.standalone_move_m:
                self.flag("standalone_bad", f"{where}: {'closes' if a.gripper else 'opens'} and moves "
                                            f"{move * 100:.1f} cm")
        if int(a.gripper) == 1 and not g.closed:
            self._grasp(r, a, where)

    def _grasp(self, r: Round, a: GoalPose, where: str) -> None:
        cfg = self.cfg
        self.n["grasps"] += 1
        part = _nearest_part(r.scene.parts, a.position, cfg.grasp_radius_m)
        if part is not None and a.position[2] > top_of(part) + cfg.grasp_above_m:
            part = None  # a fist closed in the air, high over the part (closing a drawer starts so): no grasp of it
        if part is None:
            self.n["grasps_no_part"] += 1
            return
        if part.size.max() < cfg.elongated_ratio * part.size.min():
            return  # a cube-like part may be taken from any side
        self.n["grasps_checked"] += 1
        deg = direction_angle_deg(a.binormal, part.longitudinal, signed=False)
        if self.worst_grasp_deg is None or deg < self.worst_grasp_deg:
            self.worst_grasp_deg = deg
        if deg < 90.0 - cfg.grasp_angle_tol_deg:
            self.flag("grasp_bad", f"{where}: binormal {deg:.1f}° from the {part.name}'s longitudinal axis")

    def _pair(self, prev: Round, cur: Round, where: str) -> None:
        cfg = self.cfg
        before, after = _unique_parts(prev.scene.parts), _unique_parts(cur.scene.parts)
        for name in sorted(before.keys() & after.keys()):
            p, q = before[name], after[name]
            if float(np.linalg.norm(q.center - p.center)) >= cfg.still_center_m:
                continue  # a part that moved (carried, pushed) may turn
            self.n["still_pairs"] += 1
            elongated = bool(p.size.max() >= cfg.elongated_ratio * p.size.min())
            self.n["still_pairs_elongated"] += elongated
            deg = direction_angle_deg(p.longitudinal, q.longitudinal, signed=False)
            if deg > cfg.axis_jump_deg:
                self.n["axis_jump"] += 1
                if elongated:
                    self.flag("axis_jump_elongated", f"{where}: {name} turned {deg:.0f}°")
            ds = float(np.abs(q.size - p.size).max())
            if ds > cfg.size_jump_m:
                self.flag("size_jump", f"{where}: {name} size changed {ds * 1000:.0f} mm")
        if prev.action is not None and prev.outcome is not None and prev.outcome.status != "reached":
            self.n["failures"] += 1
            a, b = prev.action, cur.action
            # The same pose: position, gripper and both axes (the same place with the fingers turned is another
            # move, e.g. a turn asked again after the hint that named the wrong axis).
            if b is not None and int(a.gripper) == int(b.gripper) and \
                    float(np.abs(a.position - b.position).max()) <= cfg.repeat_position_m + 1e-9 and \
                    all(direction_angle_deg(getattr(a, k), getattr(b, k)) <= cfg.target_axis_tol_deg
                        for k in ("longitudinal", "binormal")):
                self.flag("repeat", f"{where}: {prev.outcome.status}, then the same ACTION")
        if prev.teacher_mistake is not None:
            self._mistake(prev.teacher_mistake, cur.hint, where)

    def _mistake(self, mistake: str, next_hint: str | None, where: str) -> None:
        self.n["mistakes_followed"] += 1
        kind = hint_kind(next_hint)
        if kind is None:
            self.flag("mistake_unhinted", f"{where}: {mistake}, then no hint")
        elif kind in GENERIC_KINDS:
            self.flag("mistake_praised", f"{where}: {mistake}, then {next_hint!r}")
        expected = MISTAKE_HINT.get(mistake)
        if expected is None:
            self.n["mistakes_unmapped"] += 1  # a mistake kind no hint kind names: cannot be judged
            return
        self.n["mistakes_judged"] += 1
        if kind == expected:
            self.n["mistakes_named"] += 1
        elif len(self.examples["mistake_unnamed"]) < self.cfg.max_examples:
            self.examples["mistake_unnamed"].append(f"{where}: {mistake}, then {next_hint!r}")


def _unique_parts(parts: tuple[Part, ...]) -> dict[str, Part]:
    # Two parts of one name cannot be paired across rounds without guessing, so such names are left out.
    counts = Counter(p.name for p in parts)
    return {p.name: p for p in parts if counts[p.name] == 1}


# ------------------------------------------------------------------------------------------------ rows
def _rows(t: _Tally, files: int, unreadable: list[FileProblem]) -> list[CheckRow]:
    cfg, n = t.cfg, t.n
    rows = [
        share_row(t, "files", "episode files that load", files - len(unreadable), files,
                   at_least=1.0, why_na="no episode files"),
        share_row(t, "format", "folded turns in <think>/<answer> format", n["turns"] - n["format_bad"], n["turns"],
                   at_least=cfg.format_min_share, why_na="no assistant turns", flag="format_bad"),
        count_row(t, "target", "target line disagrees with ACTION", "target_bad", n["stated"],
                   "stated targets", cfg.target_max,
                   f"no turn states a target line ({n['actions']} ACTIONs)",
                   f"{n['no_target']} of {n['actions']} ACTIONs have no target line",
                   {"actions": n["actions"], "no_target": n["no_target"]}),
        count_row(t, "below_table", "ACTION below the table (z < 0)", "below_table", n["actions"], "ACTIONs",
                   cfg.below_table_max, "no ACTIONs"),
        _grasp_row(t),
        count_row(t, "standalone", "open/close that also moves > 1 cm", "standalone_bad", n["gripper_changes"],
                   "gripper changes", cfg.standalone_max, "no ACTION opens or closes the gripper"),
        share_row(t, "axis_jumps", "still elongated part's axis jumps > 60°", n["axis_jump_elongated"],
                   n["still_pairs_elongated"], at_most=cfg.axis_jump_max_share,
                   why_na="no elongated part stays put between two rounds", flag="axis_jump_elongated",
                   detail=f"of all parts: {n['axis_jump']} of {n['still_pairs']} pairs (a cube's or a ball's axes "
                          "are not determined by its shape, so they are not judged)",
                   counts={"all": n["axis_jump"], "all_of": n["still_pairs"]}),
        share_row(t, "size_jumps", "still part's size changes > 5 mm", n["size_jump"], n["still_pairs"],
                   at_most=cfg.size_jump_max_share, why_na="no part stays put between two rounds", flag="size_jump"),
        _hint_row(t),
        *_mistake_rows(t),
        share_row(t, "hint_taken_up", "hinted turns that take up the hint", n["hinted"] - n["hint_ignored"],
                   n["hinted"], at_least=cfg.hint_taken_up_min_share, why_na="no hints", flag="hint_ignored"),
        count_row(t, "hint_echo", "folded turns that quote or speak of their hint again", "hint_echo",
                   n["folded_hints"], "folded hints", cfg.hint_echo_max, "no folded hints"),
        *truth_rows(t.truth),
        statement_row(t.statements),
        count_row(t, "repeat_after_failure", "same ACTION after a failed one", "repeat", n["failures"],
                   "unreached rounds", cfg.repeat_max, "no unreached round is followed by another"),
        _template_row(t),
        share_row(t, "image_mentions", "turns that refer to the image", n["image_turns"], n["turns"], info=True,
                   why_na="no assistant turns"),
    ]
    if unreadable:
        rows[0] = CheckRow(**{**asdict(rows[0]), "examples": tuple(f"{u.file}: {u.problem}"
                                                                    for u in unreadable[:cfg.max_examples])})
    return rows


def _grasp_row(t: _Tally) -> CheckRow:
    n = t.n
    worst = t.worst_grasp_deg
    return count_row(t, "grasp_axis", "grasp binormal not ⟂ elongated part", "grasp_bad", n["grasps_checked"],
                     "grasps of elongated parts", t.cfg.grasp_max,
                     f"no grasp of an elongated part ({n['grasps']} grasps)",
                     f"{n['grasps']} grasps, {n['grasps_no_part']} with no part within "
                     f"{t.cfg.grasp_radius_m * 100:.0f} cm" + (f"; worst {worst:.1f}° (90° is ideal)"
                                                              if worst is not None else ""),
                     {"grasps": n["grasps"], "no_part": n["grasps_no_part"], "worst_angle_deg": worst})


def _hint_row(t: _Tally) -> CheckRow:
    total = sum(t.hint_kinds.values())
    generic = sum(c for k, c in t.hint_kinds.items() if k in GENERIC_KINDS)
    kinds = {k: c / total for k, c in sorted(t.hint_kinds.items(), key=lambda kc: (-kc[1], kc[0]))} if total else {}
    return share_row(t, "generic_hints", "generic hints (praise)", generic, total,
                      at_most=t.cfg.generic_hint_max_share, why_na="no hints",
                      detail=", ".join(f"{k} {pct(s)}" for k, s in kinds.items()), counts={"kinds": kinds},
                      flag="generic_hint")


def _mistake_rows(t: _Tally) -> list[CheckRow]:
    n, cfg = t.n, t.cfg
    mistakes = sum(c["mistakes"] for c in t.tasks.values())
    why = "no teacher mistakes recorded" if not mistakes else "no recorded mistake has a round after it"
    named = share_row(t, "mistake_named", "next hint names the mistake", n["mistakes_named"], n["mistakes_judged"],
                       at_least=cfg.mistake_named_min_share,
                       why_na="no recorded mistake is of a kind a hint names" if n["mistakes_followed"] else why,
                       detail=f"{mistakes} mistakes recorded, {n['mistakes_followed']} with a round after them"
                              + (f", {n['mistakes_unmapped']} of kinds no hint names" if n["mistakes_unmapped"]
                                 else ""),
                       counts={"mistakes": mistakes, "followed": n["mistakes_followed"],
                               "unmapped": n["mistakes_unmapped"]}, flag="mistake_unnamed")
    praised = count_row(t, "praise_after_mistake", "generic praise after a mistake", "mistake_praised",
                         n["mistakes_followed"], "mistakes", cfg.praise_after_mistake_max, why)
    unhinted = count_row(t, "unhinted_mistakes", "no hint after a mistake", "mistake_unhinted",
                          n["mistakes_followed"], "mistakes", 0, why)
    if unhinted.verdict != NA:
        unhinted = CheckRow(**{**asdict(unhinted), "verdict": INFO, "threshold": "—", "limit": None,
                               "examples": unhinted.examples})
    return [named, praised, unhinted]


def _template_row(t: _Tally) -> CheckRow:
    cfg = t.cfg
    total = sum(t.templates.values())
    title = "reasoning template diversity"
    threshold = f"top {cfg.template_top_k} ≤ {100 * cfg.template_top_max_share:g} %"
    if total == 0:
        return na("templates", title, threshold, "no reasoning sentences")
    freq = [c for _, c in t.templates.most_common()]
    cumulative = np.cumsum(freq)
    half = int(np.searchsorted(cumulative, total / 2.0)) + 1
    top = float(cumulative[min(cfg.template_top_k, len(freq)) - 1]) / total
    judged = total >= cfg.template_min_sentences
    verdict = (PASS if top <= cfg.template_top_max_share else WARN) if judged else INFO
    detail = (f"{len(freq)} templates / {total} sentences; {half} templates cover half of them"
              + ("" if judged else f"; too few sentences to judge (< {cfg.template_min_sentences})"))
    common = tuple(f"{c}× {s[:100]}" for s, c in t.templates.most_common(min(cfg.template_top_k, cfg.max_examples)))
    return CheckRow("templates", title, verdict, f"top {cfg.template_top_k} cover {pct(top)}", threshold, top,
                    cfg.template_top_max_share, detail,
                    {"templates": len(freq), "sentences": total, "half_cover": half, "top_share": top}, common)


# ------------------------------------------------------------------------------------------------ entry points
def run_audit(cfg: AuditConfig) -> AuditReport:
    """Read every episode of ``cfg.path`` and ``cfg.also`` (and their ``failed/`` with ``include_failed``) and run
    the checks.

    Raises ConfigError (exit code 2) when a path is not a folder or holds no episodes. Files that do not load are
    listed in ``unreadable`` and fail the ``files`` row; they never stop the audit.
    """
    folders = [Path(cfg.path), *map(Path, cfg.also)]
    named = {f: str(f.relative_to(p)) if len(folders) == 1 else f"{p.name}/{f.relative_to(p)}"
             for p in folders for f in _folder_files(p, cfg.include_failed)}  # file -> its name in the report
    files = list(named)
    tally = _Tally(cfg)
    unreadable: list[FileProblem] = []
    with _progress(cfg, len(files)) as advance:
        for f, ep, problem in _load_each(files):
            name = named[f]
            if ep is None:
                unreadable.append(FileProblem(name, problem or "unreadable"))
            else:
                if not cfg.tasks or ep.meta.task in cfg.tasks:
                    tally.add(ep, name)
            advance()
    tasks = tuple(TaskRow(task, c["episodes"], c["rounds"], c["successes"], c["successes"] / c["episodes"],
                          c["mistakes"]) for task, c in sorted(tally.tasks.items()))
    return AuditReport(", ".join(map(str, folders)), cfg.include_failed, len(files), tally.n["episodes"],
                       tally.n["rounds"], tuple(unreadable), tuple(_rows(tally, len(files), unreadable)), tasks)


@contextmanager
def _progress(cfg: AuditConfig, total: int) -> Iterator[Callable[[], None]]:
    """A rich progress bar on stderr, or nothing: JSON output, few files, or no terminal to draw it on."""
    if cfg.progress and not cfg.json and total > PROGRESS_MIN_FILES:
        from rich.console import Console
        from rich.progress import Progress

        console = Console(stderr=True)
        if console.is_terminal:
            with Progress(console=console, transient=True) as bar:
                task = bar.add_task("auditing", total=total)
                yield lambda: bar.advance(task)
            return
    yield lambda: None
