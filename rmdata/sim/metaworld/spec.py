"""What a MetaWorld task is, for the adapter and the task list alike: which env, which named parts are which geoms,
and how success is judged. Imports neither mujoco nor metaworld."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

VIEWS = {"1": "corner", "2": "corner3"}  # view "1" is the paper's camera_idx 1


@dataclass(frozen=True)
class PartSpec:
    """Which geoms make up a named part: the visible geoms of ``body`` (only those named in ``geoms`` if given,
    none named in ``exclude``). ``round`` parts (balls) get world-aligned boxes: their own frame spins as they roll."""

    body: str
    geoms: tuple[str, ...] = ()
    exclude: tuple[str, ...] = ()
    round: bool = False


class SuccessView(Protocol):
    """What a success check may read of the running adapter (``MetaWorldSim`` is one)."""

    info: dict
    spec: MetaWorldTask
    initial_height: float

    def grasped(self) -> bool: ...

    def part_position(self, name: str) -> np.ndarray: ...


@dataclass(frozen=True)
class MetaWorldTask:
    name: str
    env_id: str
    instruction: str
    parts: dict[str, PartSpec]  # parts[main_part] is the manipulated one
    main_part: str
    success: Callable[[SuccessView], bool]
    description: str = ""
