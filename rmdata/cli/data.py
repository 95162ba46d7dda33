"""The dataset commands: ``validate``, ``audit``, ``export``, ``card``, ``info``: thin layers over rmdata.format and
rmdata.view, each reading episodes only through the store."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rmdata.cli.help import AUDIT_HELP, EXPORT_HELP, MAX_LISTED
from rmdata.errors import EXIT_FAIL, EXIT_OK, EXIT_USAGE

if TYPE_CHECKING:
    from rmdata.format.audit import AuditReport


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
    if args.json:
        print(card_json(stats))
        return EXIT_OK
    from rmdata.format.audit import AuditConfig, run_audit

    print(render_card(stats, "mcap", path=str(path), audit=run_audit(AuditConfig(path=path))))
    return EXIT_OK


def add_data_parsers(sub) -> None:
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
