"""The Annotator seam: after each round an annotator may give a short hint for the next one.

What an annotator sees of a round (``RoundContext``), and, for an *interactive* annotator (a person at the terminal),
what it sees more (``RoundView``) and may answer instead of a hint (``Command``), which ``run_episode`` carries out.
``registry.py`` names the annotators.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from rmdata.records import GoalPose, Hint, Image, Outcome, SceneInfo

LOOP_COMMANDS = {  # what run_episode does with each
    "redo": "redo this round: the simulator goes back to before it, the teacher answers again",
    "undo": "undo the previous round too: back to before it, the teacher answers that one again",
    "success": "mark the episode successful and end it (the simulator's own flag is recorded beside)",
    "fail": "mark the episode failed and end it (kept under failed/ only with --keep-failed)",
    "skip": "drop this episode, not kept, and go on with the next seed",
    "quit": "stop the run: this episode is dropped, the finished ones are on disk (also Ctrl-C, Ctrl-D)",
}
# answered by the annotator itself, never returned
LOCAL_COMMANDS = {"r": "show the teacher's whole answer", "help": "this list"}


@dataclass(frozen=True)
class RoundContext:
    """What an annotator sees of one finished round."""

    task: str
    instruction: str
    round_index: int
    scene: SceneInfo  # the scene the teacher answered to
    assistant_text: str
    action: GoalPose | None
    parse_error: str | None
    outcome: Outcome | None
    state_before: dict
    state_after: dict
    main_part: str | None = None  # the part the task manipulates
    # The scene after the move, as the next round's table will show it (None: not computed): a hint's numbers are
    # read off it, so that they are true of the table they are read with.
    scene_after: SceneInfo | None = None


class Annotator(Protocol):
    name: str

    # A hint (a string, folded as typed, or a ``Hint`` with its self-talk form), or None. An interactive annotator
    # (``interactive = True``: the terminal one) may also return a ``Command``: redo, undo, success, fail, skip,
    # quit, which run_episode carries out.
    def hint(self, ctx: RoundContext) -> str | Hint | None: ...

    def identity(self) -> dict: ...


class NoAnnotator:
    name = "none"

    def hint(self, ctx: RoundContext) -> str | None:
        return None

    def identity(self) -> dict:
        return {"name": "none"}


@dataclass(frozen=True)
class Command:
    """A person's instruction, returned by ``hint`` instead of a hint; ``name`` is one of LOOP_COMMANDS (or one of
    LOCAL_COMMANDS, which the annotator answers itself and never returns)."""

    name: str

    def __post_init__(self) -> None:
        if self.name not in LOOP_COMMANDS and self.name not in LOCAL_COMMANDS:
            raise ValueError(f"unknown command {self.name!r}")


class EpisodeDropped(Exception):
    """Raised by ``run_episode`` when the annotator drops the running episode: ``command`` is "skip" (the run goes
    on with the next seed) or "quit" (the run stops). Nothing of the episode is returned or written."""

    def __init__(self, command: str):
        super().__init__(f"episode dropped by the annotator (/{command})")
        self.command = command


@dataclass(frozen=True)
class RoundView(RoundContext):
    """A RoundContext plus what a person needs to judge the move: what it did, and where the episode stands."""

    frame: Image | None = None  # the camera after the move: what the teacher will see next
    episode_id: str = ""
    seed: int = 0
    max_rounds: int = 0  # 0: unknown
    attempt: int = 1  # 2 once this round has been redone...
    can_go_back: bool = False  # the simulator has snapshot()/restore(): /redo and /undo work
