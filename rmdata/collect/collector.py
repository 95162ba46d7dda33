"""The collection loop: reset → observe → scene → prompt → teacher → parse → execute → annotate, round after round,
until success or the round budget; successful episodes are kept (failed ones apart, when asked), hints folded.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from rmdata import __version__
from rmdata.action import parse_action
from rmdata.collect.annotators import Annotator, RoundContext, make_annotator
from rmdata.collect.cpu_slots import CpuSlot
from rmdata.collect.simulator import Simulator, can_rewind, encode_image
from rmdata.collect.tasks import DEFAULT_TASK, get_task
from rmdata.collect.teachers import Teacher, make_teacher
from rmdata.dialogue import fold_hints
from rmdata.errors import ActionParseError, ConfigError, RmdataError, TeacherError
from rmdata.prompt import first_prompt, round_prompt
from rmdata.records import Conversation, Episode, EpisodeMeta, Message, Round

# cpu_wait: time a parallel worker waited for a CPU slot after the teacher answered (rmdata.collect.cpu_slots)
TIMING_KEYS = ("sim", "render", "scene", "prompt", "teacher", "cpu_wait", "parse", "annotate")


@dataclass
class CollectConfig:
    """Options of ``rmdata collect``; each field maps 1:1 onto a command-line flag."""

    task: str = DEFAULT_TASK  # task name, see `rmdata tasks`
    episodes: int = 1  # episodes to attempt in this run
    out: Path = Path("episodes")  # dataset folder; a rerun into it resumes with new ids
    # who answers: scripted (the geometric oracle) | openai (an OpenAI-compatible server) | hf (a local checkpoint)
    teacher: str = "scripted"
    teacher_url: str | None = None  # openai: the server's base URL with its /v1, e.g. http://127.0.0.1:8000/v1
    teacher_model: str | None = None  # openai: the model the server serves; hf: the local checkpoint folder
    # openai: temperature, top_p, max_tokens, timeout, max_retries, image_max_side, send_seed, api_key_env...;
    # any other key goes into the request body as it is (top_k, repetition_penalty). The key itself comes from
    # $RMDATA_API_KEY (else $OPENAI_API_KEY), never from here. hf: device, dtype, max_new_tokens, do_sample,
    # temperature, top_p, top_k, image_max_side (unknown keys are refused).
    teacher_options: dict = field(default_factory=dict)
    annotator: str = "scripted"  # who hints: scripted | replay (hints from a file) | terminal (a person) | none
    hints: Path | None = None  # replay: the hints file (.txt one per line, or .json per round / per seed)
    seed: int = 0  # first reset seed; episode i uses seed + i, seeds already in `out` for this task are skipped
    max_rounds: int = 15  # rounds per episode before it counts as failed
    keep_failed: bool = False  # also keep failed episodes, under out/failed/
    teacher_noise: float = 0.0  # probability per round that the scripted teacher makes a realistic mistake
    scene_source: str = "points"  # points: PCA of the segmented depth cloud (as a real camera); mesh: exact boxes
    view: str | None = None  # camera view of the task (see `rmdata tasks`); None = the task's first
    variant: str | None = None  # scene variant (procedural, or simpler when its assets are installed)
    image_size: int = 256  # camera resolution in pixels (square)
    image_format: str = "jpeg"  # jpeg | png, for the stored frames and the teacher's images
    progress: bool = True  # show a progress bar
    workers: int = 1  # episodes collected at once, each in its own process with its own simulator
    live_view: int | None = None  # terminal annotator: serve a live Foxglove view on 127.0.0.1:PORT (None = off)


@dataclass
class CollectSummary:
    task: str
    attempted: int = 0
    kept: int = 0
    failed_kept: int = 0
    skipped_seeds: list[int] = field(default_factory=list)
    rounds: int = 0
    timings: dict[str, float] = field(default_factory=lambda: {k: 0.0 for k in TIMING_KEYS + ("write", "reset")})
    seconds: float = 0.0
    paths: list[Path] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return self.kept / self.attempted if self.attempted else 0.0


def check_writable(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        # One probe name per process: collectors writing into one folder at once (workers) must not delete
        # each other's probe.
        probe = out / f".rmdata-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ConfigError(f"cannot write to {out}: {e.strerror or e}") from None


def _validate_config(cfg: CollectConfig) -> None:
    get_task(cfg.task)
    if cfg.episodes < 1:
        raise ConfigError("--episodes must be at least 1")
    if cfg.max_rounds < 1:
        raise ConfigError("--max-rounds must be at least 1")
    if not 0.0 <= cfg.teacher_noise <= 1.0:
        raise ConfigError("--teacher-noise must be between 0 and 1")
    if cfg.image_format not in ("jpeg", "png"):
        raise ConfigError("--image-format must be jpeg or png")
    if cfg.scene_source not in ("points", "mesh"):
        raise ConfigError("--scene-source must be points or mesh")
    if not 1 <= cfg.workers <= 64:
        raise ConfigError("--workers must be between 1 and 64")
    if not 32 <= cfg.image_size <= 2048:
        raise ConfigError("--image-size must be between 32 and 2048")


def _feedback(parse_error: str | None, outcome) -> str | None:
    if parse_error:
        return f"Your last answer could not be executed: {parse_error}"
    if outcome is not None and outcome.status != "reached":
        return f"The last move did not reach its target: {outcome.message}."
    return None


def run_episode(sim: Simulator, teacher: Teacher, annotator: Annotator, *, seed: int, max_rounds: int,
                episode_id: str, image_format: str = "jpeg", main_part: str | None = None,
                cpu_slot: CpuSlot | None = None) -> Episode:
    """Run one episode to success or ``max_rounds`` and return it (kept or not is the caller's choice).

    ``main_part`` names the part the task manipulates, for the annotator; a simulator whose state() carries
    "main_part" (chosen per episode) overrides it.

    An *interactive* annotator (``annotator.interactive``, the terminal one) gets a ``RoundView`` (the round plus the
    frame after the move) and may answer a ``Command`` instead of a hint: redo / undo (the simulator is restored
    from the snapshot taken before the round, and the undone rounds leave the dialogue), success / fail (the person's
    verdict ends the episode, recorded in ``meta.annotator``), skip / quit (``EpisodeDropped`` is raised: nothing of
    this episode is returned). The round budget counts kept rounds only.

    ``cpu_slot`` (parallel workers only): the slot is given up while the teacher is asked, and taken back after.
    """
    t_start = time.perf_counter()
    created = datetime.now(timezone.utc).isoformat(timespec="seconds")
    for party in (teacher, annotator):  # optional hook: per-episode random streams, reproducible by seed
        begin = getattr(party, "begin_episode", None)
        if callable(begin):
            begin(seed)
    obs = sim.reset(seed)
    t_reset = time.perf_counter() - t_start
    state = sim.state()
    main_part = state.get("main_part", main_part)
    instruction = sim.task.instruction
    interactive = bool(getattr(annotator, "interactive", False))
    if interactive:
        from rmdata.collect.annotator_terminal import Command, EpisodeDropped, RoundView
    rewind = interactive and can_rewind(sim)
    messages: list[Message] = []
    images = []
    rounds: list[Round] = []
    # Per kept round, what it takes to run it again: (snapshot, observation, state, hint, feedback, len(messages)).
    checkpoints: list[tuple] = []
    tries: dict[int, int] = {}  # round index -> how often it was run (redo/undo run one again)
    undone = 0
    verdict: str | None = None
    hint = feedback = None
    success = False
    failure = ""
    r = 0
    while r < max_rounds:
        if rewind:
            checkpoints.append((sim.snapshot(), obs, state, hint, feedback, len(messages)))
        tries[r] = tries.get(r, 0) + 1
        tm = dict.fromkeys(TIMING_KEYS, 0.0)
        started = time.time()
        t = time.perf_counter()
        scene = sim.scene(obs)
        tm["scene"] = time.perf_counter() - t
        t = time.perf_counter()
        image = encode_image(obs.rgb, image_format, camera=obs.camera)
        text = first_prompt(scene, instruction) if r == 0 else round_prompt(scene, feedback, hint)
        if r == 0 and hint:  # a hint can only follow a round
            text = f"{text}\n\n{hint}"
        messages.append(Message("user", text, hint=hint))
        images.append(image)
        tm["prompt"] = time.perf_counter() - t
        t = time.perf_counter()
        try:
            with cpu_slot.released() if cpu_slot else contextlib.nullcontext():
                answer = teacher.respond(Conversation(tuple(messages), tuple(images)))
                tm["teacher"] = time.perf_counter() - t
            tm["cpu_wait"] = cpu_slot.last_wait if cpu_slot else 0.0
        except TeacherError as e:
            # The server gave up (retries exhausted): this episode ends as a recorded failure, the run goes on.
            failure = f"round {r + 1}: {e}"
            messages.pop()
            images.pop()
            break
        except RmdataError:
            raise
        except Exception as e:  # a teacher bug must not take earlier episodes down with it
            raise TeacherError(f"teacher {teacher.name!r} failed in round {r + 1}: {e}") from e
        call = getattr(teacher, "last_call", None)  # remote teachers: attempts, faults, retry wait, tokens
        if isinstance(call, dict):
            tm.update({f"teacher_{k}": float(v) for k, v in call.get("metrics", {}).items()})
        messages.append(Message("assistant", answer))
        t = time.perf_counter()
        try:
            action, parse_error = parse_action(answer), None
        except ActionParseError as e:
            action, parse_error = None, str(e)
        tm["parse"] = time.perf_counter() - t
        outcome = None
        if action is not None:
            t = time.perf_counter()
            outcome = sim.execute(action)
            tm["sim"] = time.perf_counter() - t
            obs = sim.observe()
            tm["render"] = obs.timings.get("render", 0.0)
        t = time.perf_counter()
        state_after = sim.state()
        ctx = RoundContext(task=sim.task.name, instruction=instruction, round_index=r, scene=scene,
                           assistant_text=answer, action=action, parse_error=parse_error, outcome=outcome,
                           state_before=state, state_after=state_after, main_part=main_part)
        if interactive:  # a person judges the move by what it did: the frame and the scene after it
            ctx = RoundView(**vars(ctx), frame=encode_image(obs.rgb, image_format, camera=obs.camera),
                            scene_after=sim.scene(obs), episode_id=episode_id, seed=int(seed),
                            max_rounds=max_rounds, attempt=tries[r], can_go_back=rewind)
        next_hint = annotator.hint(ctx)
        tm["annotate"] = time.perf_counter() - t
        if interactive and isinstance(next_hint, Command):
            if next_hint.name in ("redo", "undo"):
                if not rewind:
                    raise RmdataError(f"the annotator asked for /{next_hint.name}, but {type(sim).__name__} "
                                      "cannot restore an earlier state")
                back = r if next_hint.name == "redo" else max(0, r - 1)
                snap, obs, state, hint, feedback, n_messages = checkpoints[back]
                sim.restore(snap)
                undone += r + 1 - back
                del checkpoints[back:], rounds[back:], images[back:], messages[n_messages:]
                r = back
                continue
            if next_hint.name in ("skip", "quit"):
                raise EpisodeDropped(next_hint.name)
            verdict = next_hint.name  # success | fail: the person's word ends the episode
            next_hint = None
        rounds.append(Round(index=r, user_text=text, image=image, scene=scene, hint=hint, assistant_text=answer,
                            action=action, parse_error=parse_error, outcome=outcome, timings=tm, started=started,
                            feedback=feedback if r else None))
        if verdict is not None:
            success = verdict == "success"
            failure = "" if success else f"marked failed by the annotator in round {r + 1}"
            break
        if outcome is not None and outcome.success:
            success = True
            break
        hint, feedback, state = next_hint, _feedback(parse_error, outcome), state_after
        r += 1
    timings = {k: sum(rd.timings.get(k, 0.0) for rd in rounds) for k in TIMING_KEYS}
    timings["reset"] = t_reset
    timings["total"] = time.perf_counter() - t_start
    annotator_id = annotator.identity()
    if interactive:
        # The person's verdict beside the simulator's own flag, so that a dataset can keep or drop the episodes a
        # person called successful against the simulator.
        annotator_id = {**annotator_id, "verdict": verdict or ("success" if success else "fail"),
                        "verdict_by": "annotator" if verdict else "simulator", "sim_success": bool(sim.success()),
                        "rounds_undone": undone}
    meta = EpisodeMeta(
        episode_id=episode_id, task=sim.task.name, instruction=instruction, env_id=sim.task.env_id,
        env_version=sim.task.env_version, seed=int(seed), reset_kwargs=dict(sim.task.reset_kwargs),
        teacher=teacher.identity(), annotator=annotator_id, rmdata_version=__version__, success=success,
        n_rounds=len(rounds), timings=timings, created=created,
        failure=failure or ("" if success else f"no success within {max_rounds} rounds"))
    return Episode(meta=meta, rounds=tuple(rounds), dialogue=tuple(messages), folded=fold_hints(messages))


def _progress(enabled: bool):
    if not enabled:
        return contextlib.nullcontext(None)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), transient=False)


@contextlib.contextmanager
def _interrupts_deferred():
    """Hold Ctrl-C (SIGINT) and a closing terminal (SIGHUP) while a finished episode is written, then act on them:
    a person who presses Ctrl-C right after accepting an episode gets it on disk, not a removed partial file."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread; a thread's caller owns its signals
        return
    caught: list[int] = []
    held = (signal.SIGINT, signal.SIGHUP)
    previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in held}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if caught:
            handler = previous[caught[0]]
            if callable(handler):
                handler(caught[0], None)  # Python's own SIGINT handler raises KeyboardInterrupt here
            elif handler in (signal.SIG_DFL, None):
                signal.raise_signal(caught[0])  # e.g. SIGHUP's default: end the process, now that the file is whole


# The seams as cfg describes them: run_collect builds them once per run, each parallel worker once per process.
def build_teacher(cfg: CollectConfig) -> Teacher:
    # Remote teachers get the frames in the stored format unless their options say otherwise.
    return make_teacher(cfg.teacher, noise=cfg.teacher_noise, seed=cfg.seed, base_url=cfg.teacher_url,
                        model=cfg.teacher_model, **{"image_format": cfg.image_format, **cfg.teacher_options})


def build_annotator(cfg: CollectConfig) -> Annotator:
    return make_annotator(cfg.annotator, seed=cfg.seed, hints=cfg.hints, out=Path(cfg.out), live_view=cfg.live_view)


def build_simulator(cfg: CollectConfig) -> Simulator:
    return get_task(cfg.task).make(image_size=cfg.image_size, scene_source=cfg.scene_source, view=cfg.view,
                                   variant=cfg.variant)


def run_collect(cfg: CollectConfig, *, sim: Simulator | None = None, teacher: Teacher | None = None,
                annotator: Annotator | None = None, cpu_slot: CpuSlot | None = None) -> CollectSummary:
    """Collect ``cfg.episodes`` episodes into ``cfg.out``. The seams can be passed in (tests); else built from cfg.
    ``cpu_slot``: a parallel worker's share of the cores, handed to run_episode.

    With an interactive annotator (the terminal one) no progress bar is drawn (the person's screen is the round),
    an episode the person skips is not counted as attempted, and /quit ends the run after the episodes finished.
    """
    from rmdata.format import store

    _validate_config(cfg)
    if cfg.live_view is not None and not (cfg.annotator == "terminal" or getattr(annotator, "interactive", False)):
        raise ConfigError("--live-view shows the rounds to a person: it needs --annotator terminal")
    if cfg.live_view is not None and not 0 <= cfg.live_view <= 65535:
        raise ConfigError(f"--live-view {cfg.live_view}: a port is between 0 and 65535")
    if cfg.workers > 1 and (cfg.annotator == "terminal" or getattr(annotator, "interactive", False)):
        raise ConfigError("the terminal annotator is one person answering one round at a time: it cannot run with "
                          f"--workers {cfg.workers}; use --workers 1")
    if cfg.workers > 1 and sim is None:
        # Parallel episodes: one simulator per process (CPU simulators allow one env per process), the teacher's
        # latency overlapped across them.
        from rmdata.collect.workers import run_parallel

        return run_parallel(cfg)
    out = Path(cfg.out)
    check_writable(out)
    entry = get_task(cfg.task)
    summary = CollectSummary(task=entry.name)
    t0 = time.perf_counter()
    own_teacher, own_sim, own_annotator = teacher is None, sim is None, annotator is None
    try:
        if teacher is None:
            # Before the simulator: a wrong teacher option fails in a second, not after a renderer start.
            teacher = build_teacher(cfg)
        if annotator is None:  # also before the simulator: the terminal annotator checks for a terminal
            annotator = build_annotator(cfg)
        if sim is None:
            sim = build_simulator(cfg)
        interactive = bool(getattr(annotator, "interactive", False))
        note = getattr(annotator, "note", None) if interactive else None
        dropped: tuple[type[BaseException], ...] = ()  # `except ()` catches nothing
        if interactive:
            from rmdata.collect.annotator_terminal import EpisodeDropped

            dropped = (EpisodeDropped,)
        done_seeds = {ep_seed for (ep_task, ep_seed) in store.existing_seeds(out) if ep_task == sim.task.name}
        seed = cfg.seed
        with _progress(cfg.progress and not interactive) as bar:
            job = bar.add_task(entry.name, total=cfg.episodes, rate="") if bar else None
            while summary.attempted < cfg.episodes:
                if seed in done_seeds:
                    summary.skipped_seeds.append(seed)
                    seed += 1
                    continue
                episode_id, partial = store.reserve_episode_id(out)
                try:
                    try:
                        ep = run_episode(sim, teacher, annotator, seed=seed, max_rounds=cfg.max_rounds,
                                         episode_id=episode_id, image_format=cfg.image_format,
                                         main_part=entry.parts[0], cpu_slot=cpu_slot)
                    except dropped as e:  # the person's /skip (next seed, not counted) or /quit
                        if e.command == "quit":
                            break
                        seed += 1
                        continue
                    summary.attempted += 1
                    summary.rounds += ep.meta.n_rounds
                    if ep.meta.failure and not ep.meta.failure.startswith("no success"):
                        summary.errors.append(f"seed {seed}: {ep.meta.failure}")
                    for k in TIMING_KEYS + ("reset",):
                        summary.timings[k] += ep.meta.timings.get(k, 0.0)
                    t = time.perf_counter()
                    path = None
                    with _interrupts_deferred():
                        if ep.meta.success:
                            path = store.write_episode(out, ep, partial)
                            summary.kept += 1
                        elif cfg.keep_failed:
                            path = store.write_episode(out / "failed", ep, partial)
                            summary.failed_kept += 1
                    if path is not None:
                        summary.paths.append(path)
                    summary.timings["write"] += time.perf_counter() - t
                    if callable(note):
                        note(f"kept: {path} ({ep.meta.n_rounds} rounds)" if path and ep.meta.success else
                             f"kept apart: {path} ({ep.meta.failure})" if path else
                             f"not kept: {ep.meta.failure} (--keep-failed keeps failed episodes under failed/)")
                finally:
                    partial.unlink(missing_ok=True)  # gone already when the episode was written
                seed += 1
                if bar:
                    bar.update(job, advance=1, rate=f"kept {summary.kept}/{summary.attempted} "
                                                    f"({100 * summary.success_rate:.0f} %)")
    finally:
        summary.seconds = time.perf_counter() - t0
        if own_sim and sim is not None:
            sim.close()
        if own_annotator and callable(getattr(annotator, "close", None)):
            annotator.close()  # the terminal annotator's live-view server and signal handlers
        if own_teacher and callable(getattr(teacher, "close", None)):
            teacher.close()  # the HTTP connection pool of a remote teacher
    return summary


def format_summary(s: CollectSummary) -> str:
    lines = [f"{s.task}: kept {s.kept} of {s.attempted} episodes ({100 * s.success_rate:.0f} % success)"
             + (f", {s.failed_kept} failed kept apart" if s.failed_kept else "")
             + f" in {s.seconds:.1f} s"]
    if s.skipped_seeds:
        lines.append(f"resumed: seeds {s.skipped_seeds[0]}..{s.skipped_seeds[-1]} were already in the dataset")
    if s.rounds:
        # cpu_wait is only ever spent by parallel workers with more workers than cores: not shown when it is nil.
        per = {k: v / s.rounds for k, v in s.timings.items() if k != "reset" and (k != "cpu_wait" or v > 0)}
        lines.append(f"rounds: {s.rounds} ({s.rounds / max(1, s.attempted):.1f} per episode); seconds per round: "
                     + ", ".join(f"{k} {v:.3f}" for k, v in per.items()))
    for err in s.errors:
        lines.append(f"failed: {err}")
    if s.paths:
        lines.append(f"written to {s.paths[0].parent}")
    return "\n".join(lines)
