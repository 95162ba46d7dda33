"""A command's flags from its config dataclass (``add_flags``), and the parsed namespace back into one
(``from_namespace``): ``CollectConfig`` is ``rmdata collect``'s one source of flags, ``EvalConfig`` ``rmdata eval``'s.

A field is ``--field-name`` (or its metadata's ``flag``) with the field's name as destination and its default; its
annotation gives the type: ``int | float | str | Path``, ``X | None`` as X, ``Literal[...]`` as choices, ``bool`` a
switch (``--no-progress`` for a field that defaults to True), ``tuple[str, ...]`` a comma list (``--view 1,2``), a
dict a repeatable ``KEY=VALUE`` (values JSON, else text). Metadata (``rmdata.collect.config.opt``): ``help``,
``metavar``, ``const`` (the value may be left out: ``--live-view``), ``unset`` (the flag defaults to None, and the
field's default applies). argparse, not tyro: no new pin, and the same parser, help formatter and lazy imports
(a fast ``rmdata --help``) as every other command.
"""

from __future__ import annotations

import argparse
import json
import types
from dataclasses import MISSING, Field, fields
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from rmdata.errors import ConfigError


def _unwrap(tp: Any) -> tuple[Any, bool]:
    """(the type inside ``X | None``, whether None is allowed)."""
    inner = [a for a in get_args(tp) if a is not type(None)]
    if get_origin(tp) in (Union, types.UnionType) and len(inner) == 1:
        return inner[0], True
    return tp, False


def _default(f: Field) -> Any:
    return f.default_factory() if f.default is MISSING and f.default_factory is not MISSING else f.default


def flag_name(f: Field, tp: Any) -> str:
    off = _unwrap(tp)[0] is bool and _default(f) is True
    return f.metadata.get("flag") or ("--no-" if off else "--") + f.name.replace("_", "-")


def _help(text: str, default: Any) -> str:
    """The help with the field's default where it says %(default)s, else appended (a literal % is written %%)."""
    shown = str(default).replace("%", "%%")
    if "%(default)s" in text:
        return text.replace("%(default)s", shown)
    hidden = default is None or isinstance(default, bool) or default in ((), [], {}, "")
    return text if hidden else f"{text} (default {shown})"


def _comma_list(text: str) -> tuple[str, ...]:
    return tuple(v for v in text.split(",") if v)


def argument(f: Field, tp: Any) -> tuple[str, dict[str, Any]]:
    """The flag of one field and its ``add_argument`` keywords."""
    meta, default, (inner, _) = f.metadata, _default(f), _unwrap(tp)
    if "help" not in meta:
        raise TypeError(f"field {f.name} has no help text: declare it with opt(..., help=...)")
    name = flag_name(f, tp)
    kw: dict[str, Any] = {"dest": f.name, "help": _help(meta["help"], default)}
    if inner is bool:
        return name, {**kw, "action": "store_false" if default else "store_true"}
    if get_origin(inner) is dict:
        return name, {**kw, "action": "append", "default": [], "metavar": meta.get("metavar", "KEY=VALUE")}
    if get_origin(inner) is Literal:  # no metavar: the help shows the choices, {a,b,c}
        kw.update(type=type(get_args(inner)[0]), choices=get_args(inner))
    elif get_origin(inner) is tuple or inner in (int, float, str, Path):
        kw.update(type=_comma_list if get_origin(inner) is tuple else inner,
                  metavar=meta.get("metavar") or name.removeprefix("--").replace("-", "_").upper())
    else:
        raise TypeError(f"field {f.name}: no flag for a {inner!r}")
    if "const" in meta:
        kw.update(nargs="?", const=meta["const"])
    return name, {**kw, "default": None if meta.get("unset") else default}


def add_flags(parser: argparse.ArgumentParser, cls: type) -> None:
    """One flag per field of the dataclass ``cls``, in field order."""
    hints = get_type_hints(cls)
    for f in fields(cls):
        name, kw = argument(f, hints[f.name])
        parser.add_argument(name, **kw)


def parse_key_values(items: list[str], flag: str) -> dict[str, Any]:
    """``["temperature=0.2", "stop=[\\"</answer>\\"]", "name=qwen"]`` -> dict; values are JSON, else text."""
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{flag} takes KEY=VALUE, not {item!r}")
        try:
            out[key.strip()] = json.loads(value)
        except ValueError:
            out[key.strip()] = value
    return out


def from_namespace[T](cls: type[T], args: argparse.Namespace) -> T:
    """``cls`` from ``add_flags``' namespace: a ``KEY=VALUE`` list as a dict, an unset flag as the field's default."""
    hints, values = get_type_hints(cls), {}
    for f in fields(cls):
        value, (inner, optional) = getattr(args, f.name), _unwrap(hints[f.name])
        if get_origin(inner) is dict:
            value = parse_key_values(value, flag_name(f, hints[f.name]))
        elif value is None and not optional:
            continue
        values[f.name] = value
    return cls(**values)
