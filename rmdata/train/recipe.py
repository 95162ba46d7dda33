"""Training recipes: YAML files of settings, shipped in ``rmdata/train/recipes/`` or written by the user, read into a
typed record and overridden from the command line with ``key=value`` (the value read as YAML: ``epochs=2``,
``lora.r=16``, ``bf16=false``, ``model=/ckpt/qwen``).

A recipe is data: ``yaml.safe_load`` (no Python objects), every key checked against the record's fields, so that a
typo (``learnig_rate``) is an error naming the keys there are rather than a setting silently ignored.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rmdata.errors import ConfigError

RECIPES_DIR = Path(__file__).resolve().parent / "recipes"


def shipped_recipes() -> list[str]:
    """The names of the recipes shipped with rmdata (``sft_qwen2_5_vl_7b``, ...)."""
    return sorted(p.stem for p in RECIPES_DIR.glob("*.yaml"))


def recipe_path(name: str | Path) -> Path:
    """A recipe file: ``name`` itself when it is a file, else the shipped recipe of that name (with or without
    ``.yaml``)."""
    path = Path(name)
    if path.is_file():
        return path
    shipped = RECIPES_DIR / (path.name if path.suffix == ".yaml" else f"{path.name}.yaml")
    if shipped.is_file() and path.parent == Path("."):
        return shipped
    raise ConfigError(f"no recipe {str(name)!r}: not a file, and rmdata ships {', '.join(shipped_recipes())}")


def read_recipe(name: str | Path) -> dict[str, Any]:
    """The recipe's settings as a plain dict (a YAML mapping)."""
    import yaml

    path = recipe_path(name)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(f"cannot read the recipe {path}: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"the recipe {path} is not a mapping of settings")
    return data


def apply_overrides(data: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """``data`` with each ``key=value`` (dotted keys reach into mappings: ``lora.r=16``) applied, values as YAML."""
    import yaml

    out = dict(data)
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r} is not key=value")
        try:
            value = yaml.safe_load(raw) if raw.strip() else None
        except yaml.YAMLError as e:
            raise ConfigError(f"override {item!r}: the value is not YAML ({e})") from None
        *path, last = key.strip().split(".")
        node = out
        for part in path:
            child = node.get(part)
            child = dict(child) if isinstance(child, dict) else {}
            node[part] = child
            node = child
        node[last] = value
    return out


def _check_type(name: str, value: Any, hint: Any) -> None:
    """Refuse ``value`` when it is not of the field's declared type (int for float is fine; bool is never int)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in typing.get_args(hint):
            return
        errors = []
        for arm in typing.get_args(hint):
            if arm is type(None):
                continue
            try:
                _check_type(name, value, arm)
                return
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{name}: {value!r} is not allowed")
    if origin is dict:
        ok = isinstance(value, dict)
    elif origin in (list, tuple):
        ok = isinstance(value, (list, tuple))
    elif hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(hint, type):
        ok = isinstance(value, hint)
    else:
        ok = True
    if not ok:
        want = getattr(hint, "__name__", str(hint))
        raise ConfigError(f"{name}: {value!r} is not a {want}")


def build[T](cls: type[T], data: dict[str, Any], where: str = "recipe") -> T:
    """The dataclass ``cls`` from ``data``: unknown keys and wrongly typed values are ConfigErrors that name the
    fields there are."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown setting(s) {', '.join(unknown)}; the settings are "
                          f"{', '.join(fields)}")
    hints = typing.get_type_hints(cls)
    for key, value in data.items():
        _check_type(f"{where}: {key}", value, hints[key])
    return cls(**{k: (float(v) if hints[k] is float and isinstance(v, int) else v) for k, v in data.items()})


__all__ = ["RECIPES_DIR", "apply_overrides", "build", "read_recipe", "recipe_path", "shipped_recipes"]
