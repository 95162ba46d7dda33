"""``rmdata refold``: a thin layer over ``rmdata.collect.refold.refold_dataset`` (the function tests call)."""

from __future__ import annotations

import argparse

from rmdata.cli.help import REFOLD_HELP
from rmdata.errors import EXIT_OK, ConfigError

PROGRESS_MIN_FILES = 5  # fewer files are done before a bar would be worth drawing


def _refold(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rmdata.collect.refold import refold_dataset, refold_targets
    from rmdata.format.export import progress_bar

    if bool(args.rewrite_url) != bool(args.rewrite_model):
        raise ConfigError("a rewriting server needs both --rewrite-url URL and --rewrite-model NAME")
    if args.rewrite_url and not args.rewrite_url.startswith(("http://", "https://")):
        raise ConfigError(f"--rewrite-url must be an http(s) URL, not {args.rewrite_url!r}")
    src, dst = Path(args.src), Path(args.out)
    n_files = len(refold_targets(src, dst))  # its refusals come before a bar is drawn or a server is asked
    rewriter = None
    if args.rewrite_url:
        from rmdata.collect.rewrite import ServerRewriter

        rewriter = ServerRewriter(args.rewrite_url, args.rewrite_model, api_key_env=args.api_key_env)
    try:
        with progress_bar(args.progress and n_files > PROGRESS_MIN_FILES, stderr=True) as bar:
            job = bar.add_task("refold", total=n_files, rate="")
            report = refold_dataset(src, dst, rewriter=rewriter,
                                    on_episode=lambda done, total: bar.update(job, completed=done, total=total))
    finally:
        if rewriter is not None:
            rewriter.close()
    print(report.line())
    return EXIT_OK


def add_refold_parser(sub) -> None:
    r = sub.add_parser("refold", help="fold a dataset's hints again into new episode files (optionally rewriting "
                                      "typed hints into the model's self-talk first)",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description=REFOLD_HELP)
    r.add_argument("src", metavar="SRC", help="the dataset folder to read (never written)")
    r.add_argument("--out", required=True, metavar="DST",
                   help="the folder of the new files; not SRC, not inside it, and holding none of its episodes")
    r.add_argument("--rewrite-url", default=None, metavar="URL",
                   help="an OpenAI-compatible server (base URL with /v1) that rewrites each typed hint without a "
                        "self-talk form into the model's own first-person reasoning")
    r.add_argument("--rewrite-model", default=None, metavar="NAME", help="the model name that server serves")
    r.add_argument("--api-key-env", default="RMDATA_API_KEY", metavar="VAR",
                   help="the environment variable holding that server's API key (default %(default)s, else "
                        "$OPENAI_API_KEY); the key is never written anywhere")
    r.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    r.set_defaults(func=_refold)
