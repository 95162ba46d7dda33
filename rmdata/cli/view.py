"""``rmdata view``: the local episode viewer on the CLI (thin: the work is in ``rmdata.view``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from rmdata.errors import EXIT_OK, ConfigError

VIEW_EPILOG = """\
Serves a page on 127.0.0.1 (never on other interfaces): the episode list with filters (task, success, teacher or
policy, rounds, hints, verdict, text) and sorting (click a column), counts at the top, unreadable files as error
rows; an episode page per file with, round by round, the frame with each part's box and axes drawn through the
recorded camera calibration (the gripper and the goal pose too), the user turn, the hint, the reasoning (click to
unfold), the parsed ACTION or why it did not parse, and what the move did; the dialogue unfolded or folded (the
training text). Keys: left / right rounds, j / k episodes, f folded / unfolded. Works offline; only files under DIR
are served. Eval runs (rmdata eval's OUT) list every cell's episodes.
"""


def _view(args: argparse.Namespace) -> int:
    from rmdata.view.server import serve

    if not 0 <= args.port <= 65535:
        raise ConfigError(f"--port {args.port}: a port is between 0 and 65535")
    try:
        serve(Path(args.path), port=args.port, open_browser=args.open)
    except OSError as e:  # the port is taken, or not ours to bind
        raise ConfigError(f"cannot serve on 127.0.0.1:{args.port}: {e.strerror or e}; try another --port") from None
    return EXIT_OK


def _foxglove_layout(args: argparse.Namespace) -> int:
    from rmdata.view.foxglove_layout import layout_json

    print(layout_json(), end="")
    return EXIT_OK


def add_view_parser(sub) -> None:
    v = sub.add_parser("view", help="browse episodes in a local web page (frames with the scene drawn on them)",
                       epilog=VIEW_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    v.add_argument("path", help="a dataset folder, an eval run, or any folder of episode files")
    v.add_argument("--port", type=int, default=8000, help="the port on 127.0.0.1 (default 8000; 0 picks a free one)")
    v.add_argument("--open", action="store_true", help="open the page in the default browser")
    v.set_defaults(func=_view)
    fl = sub.add_parser("foxglove-layout", help="print the Foxglove layout for rmdata's MCAP files (image, 3-D "
                                                "scene, dialogue panels): rmdata foxglove-layout > layout.json")
    fl.set_defaults(func=_foxglove_layout)


__all__ = ["add_view_parser"]
