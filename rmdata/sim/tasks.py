"""The task registry: every task rmdata can run, by name. An explicit mapping, not import side effects.

Each simulator package lists its own tasks (``rmdata.sim.maniskill.tasks``, ``rmdata.sim.metaworld.tasks``); those
lists are cheap to import (no simulator is imported until a task is made), so this module is too.
"""

from __future__ import annotations

from rmdata.errors import ConfigError
from rmdata.sim.entry import TaskEntry
from rmdata.sim.maniskill.tasks import BUILTIN_TASKS, SUITE_TASKS
from rmdata.sim.metaworld.tasks import MW_TASKS

# The paper's order: the seven SIMPLER-style tasks, the four MetaWorld tasks, then ManiSkill's own two.
TASKS: dict[str, TaskEntry] = {**SUITE_TASKS, **MW_TASKS, **BUILTIN_TASKS}

DEFAULT_TASK = "stack_cube"


def get_task(name: str) -> TaskEntry:
    try:
        return TASKS[name]
    except KeyError:
        raise ConfigError(f"unknown task {name!r}; known tasks: {', '.join(sorted(TASKS))}") from None
