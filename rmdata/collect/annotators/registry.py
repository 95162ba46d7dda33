"""The annotator registry: each annotator by name, with a lazy factory (the terminal one alone needs rich and
prompt_toolkit, and they load only when it is built)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from rmdata.collect.annotators.base import Annotator, NoAnnotator
from rmdata.collect.registry import build
from rmdata.errors import ConfigError


def _replay(hints: str | Path | None = None, **_: object) -> Annotator:
    if not hints:
        raise ConfigError("the replay annotator needs a hints file: --hints FILE")
    from rmdata.collect.annotators.replay import ReplayAnnotator

    return ReplayAnnotator(hints)


def _scripted(seed: int = 0, **_: object) -> Annotator:
    from rmdata.collect.annotators.scripted import ScriptedAnnotator

    return ScriptedAnnotator(seed=seed)


def _none(**_: object) -> Annotator:
    return NoAnnotator()


def _terminal(out: str | Path = "episodes", live_view: int | None = None, **_: object) -> Annotator:
    # Imported here: the terminal annotator is the only one that needs rich and prompt_toolkit at run time.
    from rmdata.collect.annotators.terminal import make_terminal_annotator

    return make_terminal_annotator(out=out, live_view=live_view)


ANNOTATORS: dict[str, Callable[..., Annotator]] = {"scripted": _scripted, "replay": _replay, "terminal": _terminal,
                                                  "none": _none}


def make_annotator(name: str, **options) -> Annotator:
    return build(ANNOTATORS, "annotator", name, **options)
