"""Command line: thin. Parse arguments, build a config, call the function that tests call directly.

Heavy imports (torch, sapien, mcap) happen inside the subcommands, so `rmdata --help` starts fast.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rmdata.cli.flags import add_flags, from_namespace
from rmdata.cli.help import AUDIT_HELP, EVAL_HELP, EXPORT_HELP
from rmdata.cli.segment import add_scene_parser, add_segment_parsers
from rmdata.cli.train import add_train_parsers
from rmdata.cli.view import add_view_parser
from rmdata.errors import EXIT_FAIL, EXIT_OK, EXIT_USAGE, RmdataError
from rmdata.version import __version__

if TYPE_CHECKING:
    from rmdata.format.audit import AuditReport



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


MAX_LISTED = 50

def _validate(args: argparse.Namespace) -> int:
    from rmdata.format.store import validate_path

    path = Path(args.path)
    if not path.exists():
        print(f"rmdata validate: {path} does not exist", file=sys.stderr)
        return EXIT_USAGE
    from rmdata.format.export_check import check_export, export_kind

    if path.is_dir() and export_kind(path):
        check = check_export(path, args.source)
        for problem in check.problems[:MAX_LISTED]:
            print(f"{path}: {problem}")
        if len(check.problems) > MAX_LISTED:
            print(f"{path}: ... and {len(check.problems) - MAX_LISTED} more")
        print(f"{check.kind} export: {check.items} item(s) checked, {len(check.problems)} problem(s)")
        return EXIT_OK if check.ok else EXIT_FAIL
    report = validate_path(path)
    for f, problem in report.problems:
        print(f"{f}: {problem}")
    for f in report.ignored_partials:
        print(f"{f}: unfinished episode (a collector was stopped while writing it); ignored")
    n_bad = len({f for f, _ in report.problems if f != str(path)})
    print(f"{report.files_checked} file(s) checked, {report.valid} valid, {n_bad} with problems")
    broken = []
    if args.strict:
        from rmdata.format.audit import strict_format_problems

        broken = strict_format_problems(path)
        for v in broken:
            where = f"assistant turn {v.turn}" + (f" (round {v.round_index})" if v.round_index is not None else "")
            print(f"{v.file}: {where} breaks the <think>...</think><answer>...</answer> format: {v.problem}")
        print(f"strict: {len(broken)} folded assistant turn(s) in {len({v.file for v in broken})} file(s) "
              "break the format")
    if report.ok and not broken:
        return EXIT_OK
    if path.is_file() and report.unreadable:
        return EXIT_USAGE  # not an episode file at all
    return EXIT_FAIL


def _dataset_dir(cmd: str, arg: str) -> Path | None:
    """The dataset folder a command was given, or None after saying on stderr why it is not one."""
    path = Path(arg)
    if path.is_dir():
        return path
    what = "does not exist" if not path.exists() else "is a file, not a dataset folder (try `rmdata validate`)"
    print(f"rmdata {cmd}: {path} {what}", file=sys.stderr)
    return None


def _info(args: argparse.Namespace) -> int:
    from rmdata.format.store import summarize

    path = _dataset_dir("info", args.path)
    if path is None:
        return EXIT_USAGE
    s = summarize(path)
    print(f"dataset    {s['directory']}")
    print(f"episodes   {s['episodes']} kept ({s['successes']} successful), {s['failed']} failed kept apart"
          + (f", {s['partial']} unfinished partial file(s)" if s["partial"] else ""))
    print(f"rounds     {s['total_rounds']} in all, {s['mean_rounds']:.1f} per episode")
    for name, t in s["tasks"].items():
        print(f"task       {name}: {t['episodes']} episodes, {t['successes']} successful, {t['failed']} failed")
    for name, n in s["teachers"].items():
        print(f"teacher    {name}: {n}")
    for problem in s["unreadable"]:
        print(f"unreadable {problem}")
    if args.plot:
        from rmdata.view.plots import plot_dataset

        plot_dataset(path, args.plot)
        print(f"plot       {args.plot}")
    return EXIT_FAIL if s["unreadable"] else EXIT_OK


def _audit(args: argparse.Namespace) -> int:
    from rmdata.format.audit import AuditConfig, run_audit

    paths = [_dataset_dir("audit", p) for p in args.path]
    if any(p is None for p in paths):
        return EXIT_USAGE
    cfg = AuditConfig(path=paths[0], also=tuple(paths[1:]), include_failed=args.include_failed, json=args.json,
                      progress=not args.no_progress)
    report = run_audit(cfg)  # a folder without episodes is a ConfigError: exit 2 with its message
    if cfg.json:
        print(report.to_json())
    else:
        _print_audit(report)
    return report.exit_code


def _print_audit(report: AuditReport) -> None:
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text

    styles = {"PASS": "green", "WARN": "bold yellow", "INFO": "cyan", "n/a": "dim"}
    console = Console(width=max(120, Console().width))
    table = Table(title=f"rmdata audit {report.path}: {report.episodes} episodes, {report.rounds} rounds "
                        f"in {report.files} files")
    for col in ("check", "value", "threshold", "verdict", "detail"):
        table.add_column(col, overflow="fold")
    for c in report.checks:
        # Text, not markup: values and details quote data ("[#]", part names) that rich would read as tags.
        table.add_row(Text(f"{c.key}: {c.title}"), Text(c.value), Text(c.threshold),
                      Text(c.verdict, style=styles.get(c.verdict, "")), Text(c.detail))
    console.print(table)
    if report.tasks:
        tasks = Table(title="per task")
        for col in ("task", "episodes", "rounds", "success", "teacher mistakes"):
            tasks.add_column(col, justify="left" if col == "task" else "right")
        for t in report.tasks:
            tasks.add_row(Text(t.task), str(t.episodes), str(t.rounds), f"{100 * t.success_share:.1f} %",
                          str(t.teacher_mistakes))
        console.print(tasks)
    for c in report.checks:
        if c.verdict == "WARN" and c.examples:
            console.print(Text(f"{c.key}:", style="bold"))
            for e in c.examples:
                console.print(Text(f"  {e}"))
    console.print(Text.assemble("verdict: ", (report.verdict, styles[report.verdict])))


def _export(args: argparse.Namespace) -> int:
    from rmdata.format.export import ExportSelection
    from rmdata.format.exporters import ExportRequest, run_export

    path = _dataset_dir("export", args.path)
    if path is None:
        return EXIT_USAGE
    sel = ExportSelection(source=path, tasks=tuple(t.strip() for t in (args.tasks or "").split(",")),
                          success_only=not args.all)
    req = ExportRequest(target=args.to, selection=sel, out=Path(args.out), image_mode=args.image_mode,
                        repo_id=args.repo_id, writers=args.writers, samples=args.samples, max_images=args.max_images,
                        mask_mistakes=args.mask_mistakes, overwrite=args.overwrite,
                        progress=not args.no_progress and sys.stderr.isatty(), representation=args.representation)
    summary = run_export(req)
    print(summary.line())
    for key, value in summary.extra.items():
        if isinstance(value, str) and "\n" in value:
            print(f"{key}:\n{value}")
        else:
            print(f"{key}: {value}")
    return EXIT_OK


def _card(args: argparse.Namespace) -> int:
    from rmdata.format.card import card_json, card_stats, render_card
    from rmdata.format.store import iter_episodes

    path = _dataset_dir("card", args.path)
    if path is None:
        return EXIT_USAGE
    stats = card_stats(iter_episodes(path))
    print(card_json(stats) if args.json else render_card(stats, "mcap", path=str(path)))
    return EXIT_OK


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


def build_parser() -> argparse.ArgumentParser:
    from rmdata.collect.config import CollectConfig
    from rmdata.train.eval import EvalConfig

    p = argparse.ArgumentParser(prog="rmdata", description=(
        "Produce, store and serve ReasonManip multi-round manipulation dialogues. A teacher model answers each round "
        "with the next gripper goal pose; an annotator hints; only successful episodes are kept, as MCAP files."))
    p.add_argument("--version", action="version", version=f"rmdata {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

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

    add_segment_parsers(sub)
    add_scene_parser(sub)
    add_train_parsers(sub)
    add_view_parser(sub)

    v = sub.add_parser("validate", help="check episode files; exit 0 valid, 1 problems (listed), 2 unreadable/usage")
    v.add_argument("path", help="a dataset folder, one .mcap file, or an export (`rmdata export`'s OUT)")
    v.add_argument("--source", default=None,
                   help="for an export: the dataset folder it was made from; its successful episodes must all be "
                        "there, and nothing else")
    v.add_argument("--strict", action="store_true",
                   help="also fail (exit 1) when a folded assistant turn (the hint folded in, as a model trains on "
                        "it) is not the base prompt's <think>...</think> then <answer>...</answer> with nothing "
                        "else outside; lists each such file and turn (the `format` check of `rmdata audit`)")
    v.set_defaults(func=_validate)

    a = sub.add_parser("audit", help="data-quality report: format, target lines, geometry rules, hints, diversity; "
                                     "exit 0 all pass, 1 a warning, 2 not a dataset folder",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description=AUDIT_HELP)
    a.add_argument("path", nargs="+", help="one or more dataset folders, audited together")
    a.add_argument("--include-failed", action="store_true", help="also audit the episodes under failed/")
    a.add_argument("--json", action="store_true", help="print the report as JSON (stable keys) instead of tables")
    a.add_argument("--no-progress", action="store_true", help="no progress bar")
    a.set_defaults(func=_audit)

    e = sub.add_parser("export", help="export episodes to LeRobot v3, ROS 2/ROS 1 bags or SFT datasets",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description=EXPORT_HELP)
    e.add_argument("path", help="the dataset folder to export")
    e.add_argument("--to", required=True, choices=("lerobot", "rosbag2", "rosbag1", "trl", "llamafactory", "qwen-vl"),
                   help="export target (see above)")
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument("--tasks", default="", help="comma-separated tasks to export (default: all)")
    e.add_argument("--all", action="store_true", help="also failed episodes (default: successful ones only)")
    e.add_argument("--image-mode", choices=("video", "images"), default="video",
                   help="lerobot: camera frames as video (default) or PNG images")
    e.add_argument("--repo-id", default="rmdata/episodes", help="lerobot: the dataset's repo id (default %(default)s)")
    e.add_argument("--writers", type=int, default=None, metavar="N",
                   help="lerobot: processes writing a new export (default: one per core, up to 4, each with at "
                        "least 16 episode files; 1: this process alone). Appends to an export use one")
    e.add_argument("--samples", choices=("dialogue", "round"), default="dialogue",
                   help="sft: one sample per episode (loss on every answer) or per round (the history up to it, "
                        "loss on its answer)")
    e.add_argument("--max-images", type=int, default=None, help="sft: keep the last K images of a sample's history")
    e.add_argument("--mask-mistakes", action="store_true",
                   help="sft: answers with a recorded teacher mistake stay in the context but carry no loss")
    e.add_argument("--representation", choices=("axis", "euler"), default="axis",
                   help="sft: orientations in the texts as axes (the paper's, default) or Euler angles (its Table-4 "
                        "ablation: scene tables, target lines and ACTIONs reformatted as the same poses)")
    e.add_argument("--overwrite", action="store_true", help="sft and bags: replace an existing export")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.set_defaults(func=_export)

    cd = sub.add_parser("card", help="print the dataset card (README.md with the hub's YAML header) of a folder")
    cd.add_argument("path", help="a dataset folder")
    cd.add_argument("--json", action="store_true", help="print the card's numbers as JSON")
    cd.set_defaults(func=_card)

    i = sub.add_parser("info", help="counts, success, rounds and tasks of a dataset folder")
    i.add_argument("path", help="a dataset folder")
    i.add_argument("--plot", default=None, metavar="OUT.png",
                   help="also draw success per task, rounds and hints per episode, and seconds per round by stage")
    i.set_defaults(func=_info)

    t = sub.add_parser("tasks", help="list the tasks")
    t.set_defaults(func=_tasks)

    k = sub.add_parser("doctor", help="check that the simulator's renderer works on this machine")
    k.set_defaults(func=_doctor)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return args.func(args)
    except RmdataError as e:
        print(f"rmdata {args.command}: error: {e}", file=sys.stderr)
        return e.exit_code
    except BrokenPipeError:
        # Whoever read our output stopped reading (`| head`): nothing of ours failed, and every episode is on
        # disk. Point stdout at /dev/null so that the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except KeyboardInterrupt:
        print(f"rmdata {args.command}: interrupted; every finished episode is on disk", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
