"""The simulator commands: ``collect``, ``eval`` (and ``eval report``), ``replay``, ``tasks``, ``doctor``. Thin:
collect's and eval's flags come from their config dataclasses (``rmdata.cli.flags``); each command calls the function
tests call directly, its heavy imports inside it."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rmdata.cli.flags import add_flags, from_namespace
from rmdata.cli.help import EVAL_HELP
from rmdata.errors import EXIT_FAIL, EXIT_OK, EXIT_USAGE


def _collect(args: argparse.Namespace) -> int:
    from rmdata.collect.collector import run_collect
    from rmdata.collect.config import CollectConfig
    from rmdata.collect.summary import format_summary

    print(format_summary(run_collect(from_namespace(CollectConfig, args))))
    return EXIT_OK


def _eval(args: argparse.Namespace) -> int:
    from rmdata.train.report import write_report

    if args.action == "report":
        if not args.runs:
            print("rmdata eval report: give one or more run folders (RUN ...)", file=sys.stderr)
            return EXIT_USAGE
        files = write_report([Path(r) for r in args.runs], args.out, paper=args.paper)
        print(files.text, end="")
        print(f"written: {files.markdown}, {files.csv}" + (f", {files.png}" if files.png else ""))
        return EXIT_OK
    if args.runs:
        print(f"rmdata eval: unexpected arguments {' '.join(args.runs)} (did you mean `rmdata eval report`?)",
              file=sys.stderr)
        return EXIT_USAGE
    from rmdata.train.eval import EvalConfig, run_eval

    cfg = from_namespace(EvalConfig, args)
    results = run_eval(cfg)
    files = write_report([cfg.out], cfg.out, paper=args.paper)
    print(files.text, end="")
    incomplete = [c.cell for c in results.cells if c.missing_seeds]
    if incomplete:
        print(f"incomplete cells (episodes lost, see the log above): {', '.join(incomplete)}", file=sys.stderr)
    print(f"written: {cfg.out / 'results.json'}, {cfg.out / 'results.csv'}, {files.markdown}"
          + (f", {files.png}" if files.png else ""))
    return EXIT_FAIL if incomplete else EXIT_OK


def _replay(args: argparse.Namespace) -> int:
    import json

    from rmdata.collect.replay import DEFAULT_TOLERANCE_DEG, DEFAULT_TOLERANCE_MM, ReplayConfig, replay_episode

    if not (args.check or args.render):
        print("rmdata replay: say what to do: --check (compare every round) and/or --render (new frames)",
              file=sys.stderr)
        return EXIT_USAGE
    if args.render and not args.out:
        print("rmdata replay: --render needs --out DIR (the new episode file goes there)", file=sys.stderr)
        return EXIT_USAGE
    cfg = ReplayConfig(episode=Path(args.episode), check=args.check, render=args.render, image_size=args.image_size,
                       view=args.view, out=Path(args.out) if args.out else None,
                       tolerance_mm=DEFAULT_TOLERANCE_MM if args.tolerance_mm is None else args.tolerance_mm,
                       tolerance_deg=DEFAULT_TOLERANCE_DEG if args.tolerance_deg is None else args.tolerance_deg)
    report = replay_episode(cfg)
    print(json.dumps(report.to_dict(), indent=2) if args.json else report.format())
    return EXIT_OK if report.ok else EXIT_FAIL


def _tasks(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from rmdata.sim.tasks import TASKS

    table = Table(title="rmdata tasks", show_lines=False)
    for col in ("task", "simulator", "instruction", "parts", "views", "variants"):
        table.add_column(col, overflow="fold")
    for t in TASKS.values():
        table.add_row(t.name, t.simulator, t.instruction, ", ".join(t.parts), ", ".join(t.views), ", ".join(t.variants))
    Console(width=max(120, Console().width)).print(table)
    return EXIT_OK


def _doctor(args: argparse.Namespace) -> int:
    from rmdata.sim.doctor import check_renderer

    print(check_renderer())
    return EXIT_OK


def add_collect_parsers(sub) -> None:
    from rmdata.collect.config import CollectConfig
    from rmdata.train.eval import EvalConfig

    c = sub.add_parser("collect", help="run teacher + annotator in the simulator and keep successful episodes",
                       description="Collect episodes. Successful ones go to OUT/<id>.mcap; a rerun into the same OUT "
                                   "resumes with new ids and skips seeds already collected for the task.")
    add_flags(c, CollectConfig)
    c.set_defaults(func=_collect)

    ev = sub.add_parser("eval", help="evaluate a policy on the paper's tasks (success with 95 %% intervals, Table "
                                     "1/2/4 layouts); `rmdata eval report RUN ...` tabulates runs",
                        formatter_class=argparse.RawDescriptionHelpFormatter, description=EVAL_HELP)
    ev.add_argument("action", nargs="?", choices=("report",), help="report: tabulate the run folders given")
    ev.add_argument("runs", nargs="*", metavar="RUN", help="report: run folders, one row each")
    add_flags(ev, EvalConfig)  # --out unset: `eval report` writes beside the first run
    ev.add_argument("--paper", action="store_true", help="also show the paper's own rows, labelled as quoted")
    ev.set_defaults(func=_eval)

    rp = sub.add_parser("replay", help="run a recorded episode's goals again: --check that every round's scene and "
                                       "the success reproduce, --render new frames into a new file")
    rp.add_argument("episode", help="the episode file (.mcap); it is only read")
    rp.add_argument("--check", action="store_true",
                    help="compare each round's scene table and gripper with the recorded ones and the final success; "
                         "exit 1 when a round diverges (the first one is named) or the success differs")
    rp.add_argument("--render", action="store_true",
                    help="re-render the frames (another --image-size or --view) into OUT/<episode id>.mcap: new "
                         "images, the same dialogue")
    rp.add_argument("--image-size", type=int, default=None, help="render: resolution (default: the recorded one)")
    rp.add_argument("--view", default=None, help="render: camera view (default: the recorded one)")
    rp.add_argument("--out", default=None, help="render: the folder of the new file (not the source's)")
    rp.add_argument("--tolerance-mm", type=float, default=None,
                    help="check: a position or size difference above this diverges (default 1 mm, the table's "
                         "printed precision)")
    rp.add_argument("--tolerance-deg", type=float, default=None,
                    help="check: an axis difference above this diverges (default 1 degree)")
    rp.add_argument("--json", action="store_true", help="print the report as JSON")
    rp.set_defaults(func=_replay)


def add_machine_parsers(sub) -> None:
    t = sub.add_parser("tasks", help="list the tasks")
    t.set_defaults(func=_tasks)

    k = sub.add_parser("doctor", help="check that the simulator's renderer works on this machine")
    k.set_defaults(func=_doctor)
