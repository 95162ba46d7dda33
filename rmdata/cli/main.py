"""Command line: the parser, assembled from one module per command family (``collect``: the simulator commands;
``data``: validate, audit, export, card, info; ``refold``; ``segment``, ``train``, ``view``), and ``main``, which
turns an RmdataError into a one-line message and its exit code.

Heavy imports (torch, sapien, mcap) happen inside the subcommands, so `rmdata --help` starts fast.
"""

from __future__ import annotations

import argparse
import os
import sys

from rmdata.cli.collect import add_collect_parsers, add_machine_parsers
from rmdata.cli.data import add_data_parsers
from rmdata.cli.refold import add_refold_parser
from rmdata.cli.segment import add_scene_parser, add_segment_parsers
from rmdata.cli.train import add_train_parsers
from rmdata.cli.view import add_view_parser
from rmdata.errors import EXIT_OK, EXIT_USAGE, RmdataError
from rmdata.version import __version__


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rmdata", description=(
        "Produce, store and serve ReasonManip multi-round manipulation dialogues. A teacher model answers each round "
        "with the next gripper goal pose; an annotator hints; only successful episodes are kept, as MCAP files."))
    p.add_argument("--version", action="version", version=f"rmdata {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    add_collect_parsers(sub)
    add_segment_parsers(sub)
    add_scene_parser(sub)
    add_train_parsers(sub)
    add_view_parser(sub)
    add_data_parsers(sub)
    add_refold_parser(sub)
    add_machine_parsers(sub)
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
