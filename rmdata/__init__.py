"""rmdata: produce, store and serve the multi-round reasoning-manipulation dialogues behind ReasonManip.

The package root is the public facade: it re-exports the names users import (``rmdata.parse_action``,
``rmdata.iter_episodes``...). The code map is in the README; each package's ``__init__`` says what it holds and
what it may import. Nothing inside rmdata imports this root.
"""

from __future__ import annotations

from rmdata.dialogue.action import parse_action
from rmdata.dialogue.folding import fold_hints
from rmdata.errors import ActionParseError, EpisodeFormatError, RmdataError
from rmdata.scene.fit import part_from_points
from rmdata.scene.pose import rotation_from_axes
from rmdata.version import __version__

__all__ = [
    "RmdataError", "ActionParseError", "EpisodeFormatError", "parse_action", "rotation_from_axes",
    "part_from_points", "fold_hints", "load_episode", "iter_episodes", "__version__",
]


def __getattr__(name: str):
    # The store pulls in mcap and protobuf; import it only when a reader is asked for.
    if name in ("load_episode", "iter_episodes"):
        from rmdata.format import store

        return getattr(store, name)
    raise AttributeError(name)
