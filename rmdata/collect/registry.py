"""One lookup for every registry of named parts (teachers, annotators): a clear error naming the choices."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TypeVar

from rmdata.errors import ConfigError

T = TypeVar("T")


def build[T](registry: Mapping[str, Callable[..., T]], kind: str, name: str, **options) -> T:
    try:
        factory = registry[name]
    except KeyError:
        raise ConfigError(f"unknown {kind} {name!r}; known {kind}s: {', '.join(sorted(registry))}") from None
    return factory(**options)
