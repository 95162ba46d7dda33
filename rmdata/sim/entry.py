"""What the task registry knows of a task before any simulator is imported: ``TaskEntry``, and ``check_choice``
for its views and variants. The simulators' task lists build their entries from this module."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from rmdata.errors import ConfigError


@dataclass(frozen=True)
class TaskEntry:
    """A collectable task.

    ``make(image_size=256, scene_source="points", view=None, variant=None)`` builds its Simulator; ``view`` picks one
    of ``views`` (None = the first), ``variant`` one of ``variants`` (None = the first). ``instruction`` may hold
    ``{placeholders}`` that the simulator fills per episode (its ``task.instruction`` after ``reset`` is the
    episode's own). Part names follow one convention the scripted oracle relies on: "<object>" or
    "<object> <part>" ("can body", "spoon handle", "drawer handle"); ``parts[0]`` is the manipulated object's.
    ``variant_parts`` holds the names of a variant whose scene has other parts (SIMPLER's spoon is one mesh, so it
    has no handle of its own); ``parts_for(variant)`` is what a simulator of that variant reports.
    """

    name: str
    simulator: str  # "maniskill3" | "metaworld"
    instruction: str
    parts: tuple[str, ...]
    make: Callable[..., object]
    views: tuple[str, ...] = ("default",)
    variants: tuple[str, ...] = ("procedural",)
    description: str = ""
    variant_parts: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def parts_for(self, variant: str | None) -> tuple[str, ...]:
        return self.variant_parts.get(variant or self.variants[0], self.parts)


def check_choice(value: str | None, choices: tuple[str, ...], what: str, task: str) -> str:
    if value is None:
        return choices[0]
    if value not in choices:
        raise ConfigError(f"task {task!r} has no {what} {value!r}; its {what}s: {', '.join(choices)}")
    return value
