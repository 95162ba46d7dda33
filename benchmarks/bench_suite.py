"""Success table of the task suite in the layout of the paper's Tables 1 and 2: tasks as columns, one row per
teacher (the scripted oracle, with and without noise), plus mean rounds and seconds per episode per task.

The oracle is the data ceiling: the upper bound the paper's 72B teacher approaches with an annotator's hints.

    .venv/bin/python benchmarks/bench_suite.py --episodes 20
    .venv/bin/python benchmarks/bench_suite.py --episodes 5 --tasks stack_cube,mw_stack
    .venv/bin/python benchmarks/bench_suite.py --episodes 20 --seed 0,1000   # seeds 0-19 beside 1000-1019

``--seed`` takes one or more first seeds: each gives its own rows, side by side, so that the success on the seeds
used while developing the oracle can be read against seeds it never saw.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

LABEL = 40  # width of the row labels


@dataclass
class Cell:
    kept: int = 0
    episodes: int = 0
    rounds: int = 0
    seconds: float = 0.0


def run_cell(task: str, view: str | None, noise: float, episodes: int, max_rounds: int, first_seed: int = 0) -> Cell:
    from rmdata.collect.annotators.scripted import ScriptedAnnotator
    from rmdata.collect.episode import run_episode
    from rmdata.collect.teachers.oracle import ScriptedTeacher
    from rmdata.sim.tasks import get_task

    entry = get_task(task)
    sim = entry.make(view=view)
    cell = Cell()
    try:
        teacher, annotator = ScriptedTeacher(noise=noise), ScriptedAnnotator()
        for seed in range(first_seed, first_seed + episodes):
            t = time.perf_counter()
            ep = run_episode(sim, teacher, annotator, seed=seed, max_rounds=max_rounds, episode_id="bench",
                             main_part=entry.parts[0])
            cell.seconds += time.perf_counter() - t
            cell.episodes += 1
            cell.kept += ep.meta.success
            cell.rounds += ep.meta.n_rounds
    finally:
        sim.close()
    return cell


def print_table(title: str, columns: list[str], rows: dict[str, dict[str, Cell]]) -> None:
    width = max(10, *(len(c) for c in columns))
    print(f"\n{title}")
    print(f"{'':{LABEL}}" + "".join(f"{c:>{width + 2}}" for c in columns) + f"{'Average':>{width + 2}}")
    for teacher, cells in rows.items():
        rates = [100.0 * cells[c].kept / cells[c].episodes for c in columns]
        print(f"{teacher:{LABEL}}" + "".join(f"{r:>{width + 2}.1f}" for r in rates)
              + f"{sum(rates) / len(rates):>{width + 2}.1f}")
    for teacher, cells in rows.items():
        print(f"{'  rounds/ep, ' + teacher:{LABEL}}" + "".join(
            f"{cells[c].rounds / cells[c].episodes:>{width + 2}.1f}" for c in columns))
        print(f"{'  s/ep, ' + teacher:{LABEL}}" + "".join(
            f"{cells[c].seconds / cells[c].episodes:>{width + 2}.1f}" for c in columns))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--noise", type=float, default=0.3, help="teacher noise of the second row")
    ap.add_argument("--max-rounds", type=int, default=15)
    ap.add_argument("--tasks", default="", help="comma-separated subset (default: all)")
    ap.add_argument("--seed", default="0", help="first seed of each seed range, comma-separated (default 0)")
    args = ap.parse_args()
    firsts = [int(x) for x in args.seed.split(",") if x.strip()]

    from rmdata.sim.tasks import TASKS

    chosen = [t for t in args.tasks.split(",") if t] or list(TASKS)
    teachers = {}
    for first in firsts:
        span = f"seeds {first}-{first + args.episodes - 1}"
        teachers[f"oracle, {span}"] = (0.0, first)
        teachers[f"oracle+noise{args.noise:g}, {span}"] = (args.noise, first)
    tables: dict[str, tuple[list[str], dict[str, dict[str, Cell]]]] = {}
    for name in chosen:
        entry = TASKS[name]
        title = ("Table 1 layout: SIMPLER-style tasks (ManiSkill3, success %)" if entry.simulator == "maniskill3"
                 else "Table 2 layout: MetaWorld tasks (success %)")
        views = entry.views if entry.simulator == "metaworld" else entry.views[:1]
        for view in views:
            short = name.removeprefix("mw_")
            column = short if len(views) == 1 else f"{short}/v{view}"
            cols, rows = tables.setdefault(title, ([], {t: {} for t in teachers}))
            cols.append(column)
            for teacher, (noise, first) in teachers.items():
                cell = run_cell(name, view, noise, args.episodes, args.max_rounds, first)
                rows[teacher][column] = cell
                print(f"{column:32} {teacher:28} kept {cell.kept}/{cell.episodes}", flush=True)
    for title, (cols, rows) in tables.items():
        print_table(title, cols, rows)


if __name__ == "__main__":
    main()
