"""The terminal annotator: a person watches each round at a terminal and types a hint for the next one, or a command.

Each round the person sees (rich) the task, the round, the teacher's answer folded to its first lines, the parsed
action (or why it did not parse), what the move did, the parts as a compact table, and where the frame after the
move is: a file under ``OUT/annotate/frames/seed_N/`` (``frames/latest.jpg`` always holds the newest, for an image
viewer that reloads) and, with ``--live-view [PORT]``, a Foxglove WebSocket view (``live_view.py``).
Then a prompt_toolkit
prompt (line editing; history across rounds, episodes and runs in ``OUT/annotate/hint_history``):

    Enter (empty line)  no hint, go on          text      the hint for the next round ("//x" is the hint "/x")
    /redo               redo this round         /undo     undo the previous round too
    /success, /fail     the person's verdict    /skip     drop this episode    /quit   stop the run
    /r                  the whole answer        /help     this list

Commands are typed results (``Command``) that ``run_episode`` carries out; the scripted and replay annotators keep
returning plain hints. Ctrl-C or Ctrl-D at the prompt, and a closed terminal, are /quit: the running episode is
dropped, the finished ones are on disk. Importing this module is cheap: rich and prompt_toolkit load on first use.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import threading
from pathlib import Path

import numpy as np

from rmdata.collect.annotators.base import LOCAL_COMMANDS, LOOP_COMMANDS, Command, RoundContext, RoundView
from rmdata.errors import ConfigError
from rmdata.records import SceneInfo

ANNOTATE_DIR = "annotate"  # under the dataset folder: frames/ and hint_history; no reader takes it for episodes
ALIASES = {"q": "quit", "exit": "quit", "h": "help", "?": "help", "reasoning": "r"}


def parse_line(line: str) -> str | Command | None:
    """What a typed line means: None (empty: accept, no hint), a Command ("/name"), else the hint itself.

    >>> parse_line("  "), parse_line("/undo"), parse_line("Move over the cube first."), parse_line("//x")
    (None, Command(name='undo'), 'Move over the cube first.', '/x')

    Raises ValueError for an unknown command or one followed by text (a hint must never be lost to a typo).
    """
    text = line.strip()
    if not text:
        return None
    if text.startswith("//"):
        return text[1:]
    if not text.startswith("/"):
        return text
    word, _, rest = text[1:].partition(" ")
    name = ALIASES.get(word.lower(), word.lower())
    if name not in LOOP_COMMANDS and name not in LOCAL_COMMANDS:
        raise ValueError(f"unknown command /{word}: /help lists them (a hint that starts with '/' is written '//...')")
    if rest.strip():
        raise ValueError(f"/{name} takes nothing after it; type the hint on its own line")
    return Command(name)


# ------------------------------------------------------------------------------------------------ what is shown
def _num(v, fmt: str = ".3f") -> str:
    digits = int(fmt.rstrip("f").rpartition(".")[2])
    # Rounded first, and + 0.0, so that no "-0.00" shows up.
    return " ".join(f"{x:{fmt}}" for x in np.round(np.asarray(v, dtype=float), digits) + 0.0)


def fold_reasoning(text: str, n: int) -> tuple[list[str], int]:
    """The first ``n`` lines of an answer that say something (not blank, not a bare ``<think>`` tag, not the ACTION
    line, which is shown parsed) and how many such lines remain."""
    lines = [line.strip() for line in text.splitlines()]
    lines = [x for x in lines if x and not re.fullmatch(r"</?\w+>", x) and not x.startswith("ACTION:")]
    return lines[:n], max(0, len(lines) - n)


def parts_table(before: SceneInfo, after: SceneInfo | None):
    """The gripper and the parts after the move, with how far each moved in it."""
    from rich import box
    from rich.table import Table

    after = after or before
    t = Table(box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False)
    for col, justify in (("", "left"), ("center (m)", "right"), ("size l w h (cm)", "right"),
                         ("longitudinal", "right"), ("normal", "right"), ("binormal", "right"), ("moved", "right")):
        t.add_column(col, justify=justify, no_wrap=True)

    def moved(a, b) -> str:
        d = float(np.linalg.norm(np.asarray(b) - np.asarray(a))) * 100
        return f"{d:.1f} cm" if d >= 0.05 else "-"

    g, g0 = after.gripper, before.gripper
    state = f"closed ({g.opening * 100:.1f})" if g.closed else f"open ({g.opening * 100:.1f})"
    t.add_row("gripper", _num(g.position), state, _num(g.longitudinal, "+.2f"), "", _num(g.binormal, "+.2f"),
              moved(g0.position, g.position), style="cyan")
    old = {p.name: p for p in before.parts}
    for p in after.parts:
        t.add_row(p.name, _num(p.center), _num(p.size * 100, ".1f"), _num(p.longitudinal, "+.2f"),
                  _num(p.normal, "+.2f"), _num(p.binormal, "+.2f"),
                  moved(old[p.name].center, p.center) if p.name in old else "new")
    return t


def _last_round(v: RoundView) -> bool:
    return bool(v.max_rounds) and v.round_index + 1 >= v.max_rounds and not (v.outcome and v.outcome.success)


def choices_line(v: RoundView) -> str:
    back = "/redo /undo " if v.can_go_back else ""
    if v.outcome is not None and v.outcome.success:
        return f"task done · Enter keeps the episode · {back}/fail /skip /quit · /r · /help"
    if _last_round(v):
        return f"last round · Enter ends it failed · /success marks it done · {back}/skip /quit · /r · /help"
    return f"Enter: go on, no hint · type a hint · {back}/success /fail /skip /quit · /r whole answer · /help"


def render_round(v: RoundView, *, reasoning_lines: int = 4, frame_path: Path | None = None,
                 live_url: str | None = None):
    """Everything the person sees of one round, as one rich renderable. Model text goes in as Text, never markup."""
    from rich.console import Group
    from rich.rule import Rule
    from rich.text import Text

    n = f"{v.round_index + 1}/{v.max_rounds}" if v.max_rounds else f"{v.round_index + 1}"
    again = f" · try {v.attempt}" if v.attempt > 1 else ""
    out: list = [Rule(Text(f"{v.task} · seed {v.seed} · {v.episode_id} · round {n}{again}", style="bold"))]
    out.append(Text.assemble(("task   ", "bold"), v.instruction))
    shown, more = fold_reasoning(v.assistant_text, reasoning_lines)
    out.append(Text("teacher", style="bold"))
    # One screen line each: the fold is a glance, /r is the reading.
    out.extend(Text(f"  {line}", style="dim", no_wrap=True, overflow="ellipsis") for line in shown)
    if more:
        out.append(Text(f"  … {more} more line{'s' * (more > 1)} · /r shows the whole answer", style="italic"))
    a = v.action
    if a is None:
        out.append(Text.assemble(("action ", "bold"), ("parse error: ", "bold red"), v.parse_error or "none"))
        out.append(Text("       not executed; the teacher is told why in the next round", style="red"))
    else:
        act = Text.assemble(("action ", "bold"), f"position {_num(a.position)} · longitudinal "
                            f"{_num(a.longitudinal, '+.2f')} · binormal {_num(a.binormal, '+.2f')} · gripper ",
                            ("close" if a.gripper else "open", "bold"))
        if a.corrections:
            act.append(f"  (parser: {'; '.join(a.corrections)})", style="yellow")
        out.append(act)
    o = v.outcome
    if o is not None:
        status = Text("result ", style="bold")
        if o.status == "reached":
            status.append(f"reached ({o.position_error * 100:.1f} cm off, {o.steps} steps)", style="green")
        else:
            status.append(f"{o.status}: ", style="bold yellow")
            status.append(o.message or f"stopped {o.position_error * 100:.1f} cm away", style="yellow")
        if o.status == "reached" and o.message:
            status.append(f"; {o.message}", style="yellow")
        status.append("  ·  ")
        status.append("SUCCESS: the task is done" if o.success else "task not done yet",
                      style="bold green" if o.success else "")
        out.append(status)
    out.append(parts_table(v.scene, v.scene_after))
    if frame_path is not None:
        out.append(Text.assemble(("frame  ", "bold"), str(frame_path),
                                 (f"  ({frame_path.parent.parent.name}/latest{frame_path.suffix} is always the newest)",
                                  "dim")))
    if live_url:
        out.append(Text.assemble(("live   ", "bold"), live_url, no_wrap=True, overflow="ellipsis"))
    out.append(Text(choices_line(v), style="dim"))
    return Group(*out)


def help_table(can_go_back: bool):
    from rich.table import Table

    t = Table(show_header=False, box=None, pad_edge=False)
    t.add_column(style="bold")
    t.add_column()
    t.add_row("Enter", "accept the round and go on, no hint")
    t.add_row("text", "the hint for the next round (it opens the next user turn; kept episodes fold it into the "
                      "next answer). '//x' is the hint '/x'")
    for name, what in {**LOOP_COMMANDS, **LOCAL_COMMANDS}.items():
        if name in ("redo", "undo") and not can_go_back:
            what = "off: this simulator cannot go back (no snapshot/restore)"
        t.add_row(f"/{name}", what)
    return t


def _write_atomic(path: Path, data: bytes) -> None:
    # An image viewer watching the file must never read half of it.
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------------------ the annotator
class TerminalAnnotator:
    """A person at this process's terminal. ``folder`` holds frames/ and hint_history; ``live_view`` a port.

    Tests drive it in-process with ``io=(prompt_toolkit input, output)``, a ``console`` writing to a buffer and
    ``require_tty=False``; the CLI runs it on the real terminal.
    """

    name = "terminal"
    interactive = True  # run_episode: RoundView in, Command out, snapshots kept; run_collect: never in parallel

    def __init__(self, folder: Path | str, *, live_view: int | None = None, reasoning_lines: int = 4,
                 console=None, io: tuple | None = None, require_tty: bool = True):
        if require_tty and not (sys.stdin.isatty() and sys.stdout.isatty()):
            raise ConfigError("the terminal annotator needs a person at a terminal (stdin and stdout are not a TTY); "
                              "for scripted hints use --annotator replay --hints FILE")
        self.folder = Path(folder)
        try:
            (self.folder / "frames").mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"cannot write to {self.folder}: {e.strerror or e}") from None
        self.history_path = self.folder / "hint_history"
        self.reasoning_lines = reasoning_lines
        self._io = io
        self._session = None
        self._gone = False  # the terminal was closed: say nothing more
        self._episode_dir = self.folder / "frames"
        if console is None:
            from rich.console import Console

            console = Console(highlight=False)
        self._console = console
        self._live = None
        if live_view is not None:
            from rmdata.collect.annotators.live_view import LiveView

            self._live = LiveView(port=int(live_view))
        self._old_hup = None
        if require_tty and threading.current_thread() is threading.main_thread():
            # A closed terminal sends SIGHUP, whose default kills the process on the spot (leaving the running
            # episode's .partial behind); as an interrupt it takes the /quit path and every file is cleaned up.
            self._old_hup = signal.signal(signal.SIGHUP, self._on_hangup)

    def _on_hangup(self, signum, frame) -> None:
        self._gone = True
        # Once: another hangup must not interrupt the clean-up this one starts (removing the .partial file).
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
        # Nobody reads this terminal any more, and every write to it fails (EIO): send what is still said (the
        # run's summary, prompt_toolkit's last redraw) nowhere, so that the run ends as a /quit, not a traceback.
        try:
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            os.dup2(null, 2)
            os.close(null)
        except OSError:
            pass
        raise KeyboardInterrupt

    # ------------------------------------------------------------------ seam
    def identity(self) -> dict:
        return {"name": "terminal"}

    def begin_episode(self, episode_seed: int) -> None:
        self._episode_dir = self.folder / "frames" / f"seed_{int(episode_seed)}"
        self._episode_dir.mkdir(parents=True, exist_ok=True)
        for old in self._episode_dir.glob("r*.*"):  # a rerun's older, longer attempt must not linger
            old.unlink(missing_ok=True)
        self._say("")

    def note(self, text: str) -> None:
        """A line from the collector (where an episode went, ...)."""
        from rich.text import Text

        self._say(Text(text, style="bold"))

    def hint(self, ctx: RoundContext) -> str | Command | None:
        v = ctx if isinstance(ctx, RoundView) else RoundView(**vars(ctx))
        frame_path = self._save_frame(v)
        if self._live is not None:
            self._publish(v)
        self._say(render_round(v, reasoning_lines=self.reasoning_lines, frame_path=frame_path,
                               live_url=f"{self._live.url} · Foxglove app: {self._live.app_url()}"
                               if self._live else None))
        while True:
            line = self._ask(v)
            try:
                result = Command("quit") if line is None else parse_line(line)  # None: Ctrl-C, Ctrl-D, hung up
            except ValueError as e:
                self._say(str(e), style="yellow")
                continue
            if result == Command("quit"):
                self._say("quit: this episode is dropped; every finished episode is on disk", style="bold")
                return result
            if result == Command("help"):
                self._say(help_table(v.can_go_back))
                continue
            if result == Command("r"):
                from rich.text import Text

                self._say(Text(v.assistant_text))
                continue
            refusal = self._refusal(v, result)
            if refusal:
                self._say(refusal, style="yellow")
                continue
            if result == Command("undo") and v.round_index == 0:
                self._say("round 1 has no round before it: redoing round 1", style="dim")
                return Command("redo")
            if result == Command("skip"):
                self._say(f"skipped seed {v.seed}: not kept", style="bold")
            return result

    @staticmethod
    def _refusal(v: RoundView, result: str | Command | None) -> str | None:
        """Why a typed answer cannot be taken here (None: it can)."""
        if isinstance(result, str) and v.outcome is not None and v.outcome.success:
            return ("the task is done: no round follows for a hint. Enter keeps the episode; /fail rejects it"
                    + ("; /redo or /undo go back" if v.can_go_back else ""))
        if isinstance(result, str) and _last_round(v):
            return (f"that was the last round (--max-rounds {v.max_rounds}): no round follows for a hint. Enter ends "
                    "the episode failed; /success marks it done"
                    + ("; /redo or /undo go back" if v.can_go_back else ""))
        if isinstance(result, Command) and result.name in ("redo", "undo") and not v.can_go_back:
            return "this simulator cannot go back (it has no snapshot/restore): /redo and /undo are off"
        return None

    def close(self) -> None:
        if self._live is not None:
            self._live.close()
            self._live = None
        if self._old_hup is not None and not self._gone and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGHUP, self._old_hup)
        self._old_hup = None

    # ------------------------------------------------------------------ terminal
    def _say(self, *objects, **kwargs) -> None:
        if self._gone:
            return
        try:
            self._console.print(*objects, **kwargs)
        except OSError:  # the terminal went away while we spoke (EIO): go on quietly towards the quit
            self._gone = True

    def _prompt(self):
        if self._session is None:
            from prompt_toolkit import PromptSession
            from prompt_toolkit.auto_suggest import AutoSuggestFromHistory
            from prompt_toolkit.completion import WordCompleter
            from prompt_toolkit.history import FileHistory

            words = [f"/{n}" for n in (*LOOP_COMMANDS, *LOCAL_COMMANDS)]
            io = {} if self._io is None else {"input": self._io[0], "output": self._io[1]}
            self._session = PromptSession(history=FileHistory(str(self.history_path)),
                                          auto_suggest=AutoSuggestFromHistory(),
                                          completer=WordCompleter(words, WORD=True), complete_while_typing=False,
                                          **io)
        return self._session

    def _ask(self, v: RoundView) -> str | None:
        """One line from the person; None for Ctrl-C, Ctrl-D or a terminal that is gone."""
        if self._gone:
            return None
        if self._io is None:
            # Keys pressed while the teacher was thinking would answer a round nobody has seen yet: drop them.
            try:
                import termios

                termios.tcflush(sys.stdin.fileno(), termios.TCIFLUSH)
            except (ImportError, OSError, ValueError):
                pass
        done = v.outcome is not None and v.outcome.success
        try:
            return self._prompt().prompt("keep? › " if done else "hint › ")
        except (KeyboardInterrupt, EOFError):
            return None
        except OSError:  # the terminal was closed under the prompt
            self._gone = True
            return None

    # ------------------------------------------------------------------ frames
    def _save_frame(self, v: RoundView) -> Path | None:
        if v.frame is None:
            return None
        ext = "jpg" if v.frame.format == "jpeg" else v.frame.format
        path = self._episode_dir / f"r{v.round_index + 1:02d}.{ext}"
        try:
            _write_atomic(path, v.frame.data)
            _write_atomic(self.folder / "frames" / f"latest.{ext}", v.frame.data)
        except OSError as e:  # a preview must never stop the collection
            self._say(f"could not save the frame: {e}", style="yellow")
            return None
        return path

    def _publish(self, v: RoundView) -> None:
        from rmdata.collect.annotators.live_view import round_info

        try:
            self._live.show(v.frame, v.scene_after or v.scene, goal=v.action,
                            round_info=round_info(v.episode_id, v.seed, v.round_index, v.action, v.parse_error,
                                                  v.outcome))
        except Exception as e:  # a viewer problem must never cost the person's episode
            self._say(f"live view: {type(e).__name__}: {e}", style="yellow")


def make_terminal_annotator(out: Path | str = Path("episodes"), live_view: int | None = None,
                            **_: object) -> TerminalAnnotator:
    """The registry's factory: frames and history go under ``out/annotate``."""
    return TerminalAnnotator(Path(out) / ANNOTATE_DIR, live_view=live_view)
