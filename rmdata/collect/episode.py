"""One episode, round after round: reset → observe → scene → prompt → teacher → parse → execute → annotate, until
success or the round budget. What becomes of the episode (kept, kept apart, dropped) is the caller's choice.
"""

from __future__ import annotations

import contextlib
import time
from datetime import UTC, datetime
from typing import Protocol

from rmdata.collect.annotators.base import Annotator, Command, EpisodeDropped, RoundContext, RoundView
from rmdata.collect.cpu_slots import CpuSlot
from rmdata.collect.teachers.base import Teacher
from rmdata.dialogue.folding import fold_hints
from rmdata.dialogue.representation import AXIS, Representation
from rmdata.errors import ActionParseError, RmdataError, TeacherError
from rmdata.records import Conversation, Episode, EpisodeMeta, Hint, Message, Round
from rmdata.sim.simulator import Simulator, can_rewind, encode_image
from rmdata.version import __version__

# cpu_wait: time a parallel worker waited for a CPU slot after the teacher answered (rmdata.collect.cpu_slots)
TIMING_KEYS = ("sim", "render", "scene", "prompt", "teacher", "cpu_wait", "parse", "annotate")


def _feedback(parse_error: str | None, outcome) -> str | None:
    if parse_error:
        return f"Your last answer could not be executed: {parse_error}"
    if outcome is not None and outcome.status != "reached":
        return f"The last move did not reach its target: {outcome.message}."
    return None


class HintRewriter(Protocol):
    """Turns a typed hint into the model's first-person self-talk (``--fold-rewrite``); None when it failed."""

    def rewrite(self, hint: str) -> str | None: ...

    def identity(self) -> dict: ...


def _two_forms(hint: str | Hint | None, rewriter: HintRewriter | None, tally: dict) -> tuple[str | None, str | None]:
    """(what the annotator said, its self-talk form or None): a typed hint is rewritten when a rewriter is given,
    and kept as typed (counted) when the rewrite fails."""
    if isinstance(hint, Hint):
        return hint.text, hint.self_talk
    if not hint or not hint.strip() or rewriter is None:
        return hint, None
    tally["asked"] += 1
    self_talk = rewriter.rewrite(hint)
    tally["failed"] += self_talk is None
    return hint, self_talk


def run_episode(sim: Simulator, teacher: Teacher, annotator: Annotator, *, seed: int, max_rounds: int,
                episode_id: str, image_format: str = "jpeg", main_part: str | None = None,
                cpu_slot: CpuSlot | None = None, representation: Representation = AXIS,
                end_on_parse_error: bool = False, rewriter: HintRewriter | None = None) -> Episode:
    """Run one episode to success or ``max_rounds`` and return it (kept or not is the caller's choice).

    ``main_part`` names the part the task manipulates, for the annotator; a simulator whose state() carries
    "main_part" (chosen per episode) overrides it.

    An *interactive* annotator (``annotator.interactive``, the terminal one) gets a ``RoundView`` (the round plus the
    frame after the move) and may answer a ``Command`` instead of a hint: redo / undo (the simulator is restored
    from the snapshot taken before the round, and the undone rounds leave the dialogue), success / fail (the person's
    verdict ends the episode, recorded in ``meta.annotator``), skip / quit (``EpisodeDropped`` is raised: nothing of
    this episode is returned). The round budget counts kept rounds only.

    ``cpu_slot`` (parallel workers only): the slot is given up while the teacher is asked, and taken back after.
    ``representation``: how the prompts show orientations and how the answers' ACTIONs are read (the paper's axis
    representation, or its Euler ablation).
    ``end_on_parse_error``: an answer whose ACTION does not parse ends the episode as failed (GRPO's rollouts: such a
    trajectory gets reward 0) instead of a next round that tells the teacher why.
    ``rewriter``: typed hints (a person's) get a self-talk form from it, folded in their place; an annotator's
    ``Hint`` that brings its own is left as it is. The counts go into ``meta.annotator["rewrite"]``.

    The scene after each move is computed once: the annotator judges the move on it, and the next round's prompt
    shows it, so that a hint's numbers are those of the table it is read with.
    """
    t_start = time.perf_counter()
    created = datetime.now(UTC).isoformat(timespec="seconds")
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
    rewind = interactive and can_rewind(sim)
    messages: list[Message] = []
    images = []
    seen: list[tuple[str, ...]] = []  # per image, what it shows beyond the table (for teachers that read no pixels)
    rounds: list[Round] = []
    # Per kept round, what it takes to run it again: (snapshot, observation, state, hint, its self-talk, feedback,
    # len(messages)).
    checkpoints: list[tuple] = []
    rewrites = {"asked": 0, "failed": 0}
    scene_next = None  # the scene after the last move, computed for its annotator: this round's scene
    self_talk = None
    tries: dict[int, int] = {}  # round index -> how often it was run (redo/undo run one again)
    undone = 0
    verdict: str | None = None
    hint = feedback = None
    success = False
    failure = ""
    r = 0
    while r < max_rounds:
        if rewind:
            checkpoints.append((sim.snapshot(), obs, state, hint, self_talk, feedback, len(messages)))
        tries[r] = tries.get(r, 0) + 1
        tm = dict.fromkeys(TIMING_KEYS, 0.0)
        started = time.time()
        t = time.perf_counter()
        scene, t_scene = scene_next if scene_next is not None else (sim.scene(obs), None)
        tm["scene"] = t_scene if t_scene is not None else time.perf_counter() - t
        t = time.perf_counter()
        image = encode_image(obs.rgb, image_format, camera=obs.camera, intrinsic=obs.intrinsic,
                             extrinsic=obs.extrinsic)
        text = (representation.first_prompt(scene, instruction) if r == 0
                else representation.round_prompt(scene, feedback, hint))
        if r == 0 and hint:  # a hint can only follow a round
            text = f"{text}\n\n{hint}"
        messages.append(Message("user", text, hint=hint, fold=self_talk if hint else None))
        images.append(image)
        seen.append(scene.seen)
        tm["prompt"] = time.perf_counter() - t
        t = time.perf_counter()
        try:
            with cpu_slot.released() if cpu_slot else contextlib.nullcontext():
                answer = teacher.respond(Conversation(tuple(messages), tuple(images), tuple(seen)))
                tm["teacher"] = time.perf_counter() - t
            tm["cpu_wait"] = cpu_slot.last_wait if cpu_slot else 0.0
        except TeacherError as e:
            # The server gave up (retries exhausted): this episode ends as a recorded failure, the run goes on.
            failure = f"round {r + 1}: {e}"
            messages.pop()
            images.pop()
            seen.pop()
            break
        except RmdataError:
            raise
        except Exception as e:  # a teacher bug must not take earlier episodes down with it
            raise TeacherError(f"teacher {teacher.name!r} failed in round {r + 1}: {e}") from e
        # What the teacher says of its last answer: remote ones attempts, faults, retry wait, tokens; the scripted
        # oracle the mistake it made on purpose, if any.
        call = getattr(teacher, "last_call", None)
        mistake = None
        if isinstance(call, dict):
            tm.update({f"teacher_{k}": float(v) for k, v in call.get("metrics", {}).items()})
            mistake = call.get("mistake")
        messages.append(Message("assistant", answer))
        t = time.perf_counter()
        try:
            action, parse_error = representation.parse_action(answer), None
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
        after = sim.scene(obs)
        scene_next = (after, time.perf_counter() - t)
        t = time.perf_counter()
        state_after = sim.state()
        ctx = RoundContext(task=sim.task.name, instruction=instruction, round_index=r, scene=scene,
                           assistant_text=answer, action=action, parse_error=parse_error, outcome=outcome,
                           state_before=state, state_after=state_after, main_part=main_part, scene_after=after)
        if interactive:  # a person judges the move by what it did: the frame and the scene after it
            ctx = RoundView(**vars(ctx), frame=encode_image(obs.rgb, image_format, camera=obs.camera),
                            episode_id=episode_id, seed=int(seed),
                            max_rounds=max_rounds, attempt=tries[r], can_go_back=rewind)
        next_hint = annotator.hint(ctx)
        tm["annotate"] = time.perf_counter() - t
        if interactive and isinstance(next_hint, Command):
            if next_hint.name in ("redo", "undo"):
                if not rewind:
                    raise RmdataError(f"the annotator asked for /{next_hint.name}, but {type(sim).__name__} "
                                      "cannot restore an earlier state")
                back = r if next_hint.name == "redo" else max(0, r - 1)
                snap, obs, state, hint, self_talk, feedback, n_messages = checkpoints[back]
                sim.restore(snap)
                scene_next = None  # the restored observation's scene is computed afresh
                undone += r + 1 - back
                del checkpoints[back:], rounds[back:], images[back:], seen[back:], messages[n_messages:]
                r = back
                continue
            if next_hint.name in ("skip", "quit"):
                raise EpisodeDropped(next_hint.name)
            verdict = next_hint.name  # success | fail: the person's word ends the episode
            next_hint = None
        rounds.append(Round(index=r, user_text=text, image=image, scene=scene, hint=hint, assistant_text=answer,
                            action=action, parse_error=parse_error, outcome=outcome, timings=tm, started=started,
                            feedback=feedback if r else None,
                            teacher_mistake=str(mistake) if mistake else None,
                            hint_self_talk=self_talk if hint else None))
        if verdict is not None:
            success = verdict == "success"
            failure = "" if success else f"marked failed by the annotator in round {r + 1}"
            break
        if outcome is not None and outcome.success:
            success = True
            break
        if parse_error and end_on_parse_error:
            failure = f"round {r + 1}: the ACTION did not parse ({parse_error})"
            break
        # A rewrite waits on a server, as the teacher does: a parallel worker gives its CPU slot up meanwhile.
        with cpu_slot.released() if cpu_slot and rewriter else contextlib.nullcontext():
            hint, self_talk = _two_forms(next_hint, rewriter, rewrites)
        feedback, state = _feedback(parse_error, outcome), state_after
        r += 1
    timings = {k: sum(rd.timings.get(k, 0.0) for rd in rounds) for k in TIMING_KEYS}
    timings["reset"] = t_reset
    timings["total"] = time.perf_counter() - t_start
    annotator_id = annotator.identity()
    if rewriter is not None:
        annotator_id = {**annotator_id, "rewrite": {**rewriter.identity(), **rewrites}}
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
        failure=failure or ("" if success else f"no success within {max_rounds} rounds"),
        representation=representation.name)
    return Episode(meta=meta, rounds=tuple(rounds), dialogue=tuple(messages), folded=fold_hints(messages))
