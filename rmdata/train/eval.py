"""``rmdata eval``: a policy on its own (no annotator, as in the paper's evaluation) over the paper's tasks, every
episode kept, and the success table with 95 % intervals.

A run folder holds ``episodes/<cell>/`` (one dataset folder per task and view, successes and failures alike, so that
failures can be inspected and exported), ``results.json`` and ``results.csv``. A cell is a task, or a task seen
from one of its views (``mw_stack_view2``). Seeds are ``seed`` .. ``seed + episodes - 1`` in every cell, so two
policies meet the same initial states; a rerun into the same folder runs only the seeds a cell does not hold yet
(the episodes on disk are the record; the results are computed from them, never from memory).

Rates per cell: success (with its Wilson 95 % interval), mean rounds and seconds per episode, and per round the
share of answers that did not parse (``parse_failure_rate``) and of goals the arm could not reach
(``unreachable_rate``).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from rmdata.collect.config import (
    OWN_FLAG_OPTIONS,
    CollectConfig,
    RepresentationName,
    SceneSource,
    TeacherName,
    field_problems,
    opt,
    raise_problems,
    refusal,
)
from rmdata.errors import ConfigError, EpisodeFormatError
from rmdata.format.durable import write_text_atomic
from rmdata.sim.maniskill.tasks import SUITE_TASKS
from rmdata.sim.metaworld.tasks import MW_TASKS
from rmdata.sim.tasks import TASKS, get_task
from rmdata.version import __version__

RESULTS_JSON, RESULTS_CSV, EPISODES_DIR = "results.json", "results.csv", "episodes"
# What --tasks accepts besides names: the paper's two suites (its Tables 1 and 2) and everything.
TASK_GROUPS: dict[str, tuple[str, ...]] = {"simpler": tuple(SUITE_TASKS), "metaworld": tuple(MW_TASKS),
                                           "all": tuple(TASKS)}
Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


@dataclass
class EvalConfig:
    """Options of ``rmdata eval``; each field is one command-line flag."""

    out: Path = opt(Path("eval"), unset=True, help="the run folder, a rerun into it resumes (default %(default)s); "
        "report: where the tables go (default: the first run)")
    policy: TeacherName = opt("scripted", help="who answers: scripted (the geometric oracle), openai (an "
        "OpenAI-compatible server), hf (a local checkpoint)")
    policy_url: str | None = opt(None, help="openai: the server's base URL with its /v1")
    policy_model: str | None = opt(None, help="openai: the served model; hf: the checkpoint folder")
    policy_options: dict[str, Any] = opt(factory=dict, flag="--policy-option", help="repeatable; as collect's "
        "--teacher-option (temperature=0, max_tokens=1024, ...)")
    tasks: str = opt("simpler", help="comma-separated task names, or simpler (the seven of Table 1), metaworld (the "
        "four of Table 2), all (default %(default)s)")
    # The paper: 50 per SIMPLER task, 30 per MetaWorld task.
    episodes: int = opt(50, help="episodes per task and view (default %(default)s)")
    views: tuple[str, ...] = opt((), flag="--view", help="camera views, comma-separated (MetaWorld: 1,2); tasks "
        "without them run their own (default: each task's first)")
    seed: int = opt(0, help="first reset seed of every task (default %(default)s)")
    max_rounds: int = opt(15, help="round budget per episode (default %(default)s)")
    workers: int = opt(1, help="episodes at once, each in its own process")
    representation: RepresentationName = opt("axis", help="how orientations appear in the prompt and the ACTION: axis "
        "(the paper's) or euler (roll, pitch, yaw: its Table-4 ablation; the scripted policy answers in it too)")
    image_size: int = opt(256, help="camera resolution (default %(default)s)")
    scene_source: SceneSource = opt("points", help="points: PCA of the segmented depth cloud; mesh: exact boxes")
    progress: bool = opt(True, help="no progress bar")

    def problems(self) -> list[str]:
        """Every problem of this config, each naming its flag; [] when it can run."""
        found = field_problems(self) + [f"--policy-option cannot set {k!r}: it has its own flag"
                                        for k in self.policy_options if k in OWN_FLAG_OPTIONS]
        names = [n for item in self.tasks.split(",") if (n := item.strip())]
        unknown = [p for n in names if n not in TASK_GROUPS and (p := refusal(get_task, n))]
        if not names:
            unknown.append("--tasks names no task; give task names or one of " + ", ".join(TASK_GROUPS))
        return found + (unknown or [p for p in [refusal(plan_cells, self)] if p])  # views need known tasks


@dataclass(frozen=True)
class CellResult:
    """One task (and view) of a run: its rates over the episodes on disk for the planned seeds."""

    task: str
    view: str
    episodes: int  # episodes on disk for the planned seeds
    planned: int
    successes: int
    success_rate: float
    ci95: tuple[float, float]
    mean_rounds: float
    mean_seconds: float
    rounds: int
    parse_failure_rate: float
    unreachable_rate: float
    seeds: tuple[int, ...]
    missing_seeds: tuple[int, ...] = ()

    @property
    def cell(self) -> str:
        return cell_name(self.task, self.view)


@dataclass(frozen=True)
class EvalResults:
    """What results.json holds: how the run was made and one CellResult per cell."""

    policy: dict
    representation: str
    seed: int
    episodes: int
    max_rounds: int
    rmdata_version: str
    created: str
    cells: tuple[CellResult, ...]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["cells"] = [{**asdict(c), "ci95": list(c.ci95), "seeds": list(c.seeds),
                       "missing_seeds": list(c.missing_seeds)} for c in self.cells]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> EvalResults:
        cells = tuple(CellResult(**{**c, "ci95": tuple(c["ci95"]), "seeds": tuple(c["seeds"]),
                                    "missing_seeds": tuple(c.get("missing_seeds", ()))}) for c in d["cells"])
        return cls(**{**d, "cells": cells})

    def cell(self, task: str, view: str | None = None) -> CellResult | None:
        for c in self.cells:
            if c.task == task and (view is None or c.view == view):
                return c
        return None


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a success share: unlike p ± z·sqrt(p(1-p)/n) it stays inside [0, 1] and is not
    empty at 0 or n successes, which small evaluations hit all the time.

    >>> [round(x, 3) for x in wilson_interval(10, 20)]
    [0.299, 0.701]
    >>> wilson_interval(0, 0)
    (0.0, 1.0)
    """
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # At 0 or n successes one bound is exactly 0 or 1; computed, it would come out a rounding error away.
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def resolve_tasks(spec: str) -> list[str]:
    """Task names from ``--tasks``: names and group names (simpler, metaworld, all), comma-separated, in the order
    given, each once."""
    names: list[str] = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        for name in TASK_GROUPS.get(item, (item,)):
            get_task(name)  # unknown names: a ConfigError listing the known ones
            if name not in names:
                names.append(name)
    if not names:
        raise ConfigError("--tasks names no task; give task names or one of " + ", ".join(TASK_GROUPS))
    return names


def cell_name(task: str, view: str) -> str:
    """The cell's folder name: the task, with its view when the task has several."""
    return task if len(get_task(task).views) == 1 else f"{task}_view{view}"


def plan_cells(cfg: EvalConfig) -> list[tuple[str, str]]:
    """(task, view) of every cell. Requested views apply to the tasks that have them; a task with none of them (a
    SIMPLER task has one camera) runs its own view once."""
    cells = []
    for task in resolve_tasks(cfg.tasks):
        entry = get_task(task)
        views = [v for v in cfg.views if v in entry.views] or [entry.views[0]]
        cells += [(task, v) for v in views]
    unknown = [v for v in cfg.views if not any(v in get_task(t).views for t, _ in cells)]
    if unknown:
        raise ConfigError(f"no chosen task has view {unknown[0]!r}; see `rmdata tasks`")
    return cells


def _collect_config(cfg: EvalConfig, task: str, view: str, folder: Path, missing: int) -> CollectConfig:
    entry = get_task(task)
    return CollectConfig(task=task, episodes=missing, out=folder, teacher=cfg.policy, teacher_url=cfg.policy_url,
                         teacher_model=cfg.policy_model, teacher_options=dict(cfg.policy_options), annotator="none",
                         seed=cfg.seed, max_rounds=cfg.max_rounds, keep_failed=True, scene_source=cfg.scene_source,
                         view=None if len(entry.views) == 1 else view, image_size=cfg.image_size,
                         progress=cfg.progress, workers=cfg.workers, representation=cfg.representation)


def _held_seeds(folder: Path, task: str) -> set[int]:
    from rmdata.format import store

    return {seed for t, seed in store.existing_seeds(folder) if t == task} if folder.exists() else set()


def cell_result(folder: Path, task: str, view: str, seeds: Sequence[int]) -> CellResult:
    """The rates of the episodes in ``folder`` (and its failed/) for ``task`` and ``seeds``, from the files."""
    from rmdata.format import store  # here, not at the top: `rmdata --help` builds its flags from EvalConfig

    wanted, seen = set(seeds), {}
    for f in store.episode_files(folder, include_failed=True) if folder.exists() else []:
        try:
            ep = store.load_episode(f)
        except EpisodeFormatError:
            continue  # `rmdata validate` names it; a rerun collects the seed again only if no good copy exists
        if ep.meta.task == task and ep.meta.seed in wanted and ep.meta.seed not in seen:
            seen[ep.meta.seed] = ep
    eps = [seen[s] for s in sorted(seen)]
    n, rounds = len(eps), sum(len(e.rounds) for e in eps)
    successes = sum(e.meta.success for e in eps)
    parse_failures = sum(r.parse_error is not None for e in eps for r in e.rounds)
    unreachable = sum(r.outcome is not None and r.outcome.status == "unreachable" for e in eps for r in e.rounds)
    return CellResult(
        task=task, view=view, episodes=n, planned=len(wanted), successes=successes,
        success_rate=successes / n if n else 0.0, ci95=wilson_interval(successes, n),
        mean_rounds=rounds / n if n else 0.0,
        mean_seconds=sum(e.meta.timings.get("total", 0.0) for e in eps) / n if n else 0.0, rounds=rounds,
        parse_failure_rate=parse_failures / rounds if rounds else 0.0,
        unreachable_rate=unreachable / rounds if rounds else 0.0,
        seeds=tuple(sorted(seen)), missing_seeds=tuple(sorted(wanted - set(seen))))


def _policy_label(cfg: EvalConfig) -> dict:
    # Options are the sampling settings; API keys never travel in them (they come from the environment).
    return {"name": cfg.policy, "model": cfg.policy_model, "url": cfg.policy_url, "options": dict(cfg.policy_options)}


def _check_resume(out: Path, cfg: EvalConfig) -> None:
    """A rerun continues the same policy's run: episodes of another policy, budget or representation in one folder
    would make one row of two things."""
    if not (out / RESULTS_JSON).exists():
        return
    before = load_results(out)
    now = {"policy": _policy_label(cfg), "max_rounds": cfg.max_rounds, "representation": cfg.representation}
    was = {"policy": before.policy, "max_rounds": before.max_rounds, "representation": before.representation}
    diff = [k for k in now if now[k] != was[k]]
    if diff:
        raise ConfigError(f"{out} holds a run with another {diff[0]} ({was[diff[0]]} there, {now[diff[0]]} now); "
                          "evaluate into a new folder")


def run_eval(cfg: EvalConfig) -> EvalResults:
    """Run every cell's missing seeds, then compute and write the results (results.json, results.csv) from the
    episodes on disk."""
    from rmdata.collect.collector import run_collect

    raise_problems(cfg.problems())
    cells = plan_cells(cfg)
    out = Path(cfg.out)
    _check_resume(out, cfg)
    seeds = list(range(cfg.seed, cfg.seed + cfg.episodes))
    for task, view in cells:
        folder = out / EPISODES_DIR / cell_name(task, view)
        missing = len(set(seeds) - _held_seeds(folder, task))
        if missing:
            # collect runs the lowest seeds from cfg.seed that the folder lacks: exactly the missing planned ones.
            run_collect(_collect_config(cfg, task, view, folder, missing))
    results = EvalResults(
        policy=_policy_label(cfg), representation=cfg.representation, seed=cfg.seed, episodes=cfg.episodes,
        max_rounds=cfg.max_rounds, rmdata_version=__version__,
        created=datetime.now(UTC).isoformat(timespec="seconds"),
        cells=tuple(cell_result(out / EPISODES_DIR / cell_name(t, v), t, v, seeds) for t, v in cells))
    write_results(out, results)
    return results


CSV_FIELDS = ("task", "view", "episodes", "planned", "successes", "success_rate", "ci95_low", "ci95_high",
              "mean_rounds", "mean_seconds", "parse_failure_rate", "unreachable_rate", "seeds")


def results_csv(results: EvalResults) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_FIELDS)
    for c in results.cells:
        w.writerow([c.task, c.view, c.episodes, c.planned, c.successes, f"{c.success_rate:.4f}", f"{c.ci95[0]:.4f}",
                    f"{c.ci95[1]:.4f}", f"{c.mean_rounds:.2f}", f"{c.mean_seconds:.2f}",
                    f"{c.parse_failure_rate:.4f}", f"{c.unreachable_rate:.4f}", " ".join(map(str, c.seeds))])
    return buf.getvalue()


def write_results(out: Path, results: EvalResults) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / RESULTS_JSON, json.dumps(results.to_dict(), indent=2) + "\n")
    write_text_atomic(out / RESULTS_CSV, results_csv(results))


def load_results(run: Path | str) -> EvalResults:
    """A run's results.json, checked; ConfigError for a folder that holds none."""
    path = Path(run) / RESULTS_JSON
    if not path.is_file():
        raise ConfigError(f"{run} holds no {RESULTS_JSON}: not an `rmdata eval` run folder")
    try:
        return EvalResults.from_dict(json.loads(path.read_text(encoding="utf-8")))
    except (ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{path} is not a results file of rmdata eval: {e}") from None


__all__ = ["CellResult", "EvalConfig", "EvalResults", "TASK_GROUPS", "cell_name", "cell_result", "load_results",
           "plan_cells", "resolve_tasks", "run_eval", "wilson_interval", "write_results"]
