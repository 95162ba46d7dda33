"""The scripted oracle teacher: solves table-top tasks geometrically from the prompt's scene information and the
conversation only — never from simulator state — so that its dialogues are valid training data.

It is reactive: every round it reads the *latest* scene table, works out which step of the plan the scene is in
(gripper open/closed, part held or not, part over the target or not) and answers the next goal pose, with its
reasoning written in the paper's style (scene analysis, step plan, axis derivation, collision offsets, the ACTION line,
what to do next under each outcome), and it ends its reasoning with the target line (``rmdata.dialogue.reasoning``): the
numbers it outputs, as the ACTION prints them. It reads the hint and the feedback of the last user turn and answers
them (quoting what they name), and never asks again for a pose just reported unreachable.

A noise option makes it err as real teachers do, *in the reasoning* (``noise.py``: a misread coordinate, a wrong
axis, a close too early), so that the annotator's hints matter; ``last_call["mistake"]`` says which, per answer.
"""

from __future__ import annotations

import hashlib
import random
import re
from dataclasses import dataclass, replace

import numpy as np

from rmdata.collect.teachers import noise, oracle_euler
from rmdata.collect.teachers.geometry import (
    ALIGN_XY,
    DOWN,
    GRASP_PARTS,
    LIFT_CLEAR,
    LIFT_MAX,
    NEAR_GAP,
    NEAR_MAX,
    PLACE_CLEARANCE,
    PREGRASP_CLEARANCE,
    RETRY_OFFSETS,
    TABLE_MARGIN,
    TARGET_PARTS,
    TRANSPORT_CLEARANCE,
    action_line,
    binormal_fit,
    find_part,
    footprint,
    grasp_binormal,
    grasp_height,
    height_of,
    is_round,
    vec_text,
)
from rmdata.collect.teachers.oracle_contact import contact_step
from rmdata.collect.teachers.phrasing import Voice
from rmdata.dialogue.action import parse_action
from rmdata.dialogue.instruction import Plan, plan_from_instruction
from rmdata.dialogue.reasoning import hint_kind, quoted_axis, target_line
from rmdata.dialogue.representation import AXIS, Representation, get_representation
from rmdata.errors import ActionParseError
from rmdata.records import Conversation, GoalPose, Part, SceneInfo
from rmdata.scene.pose import direction_angle_deg

NOISE_KINDS = noise.NOISE_KINDS
UNREACHABLE_FEEDBACK = "The last move did not reach its target"  # how the loop's feedback line starts
_FEEDBACK_WHY_RE = re.compile(re.escape(UNREACHABLE_FEEDBACK) + r": (.+?)\.(?=\s|$)", re.S)
_STOPPED_RE = re.compile(r"stopped (\d+(?:\.\d+)?) cm")
# A move that stopped nearer its goal than this was blocked (a part in the way) or missed, not out of the arm's reach.
REACH_SHORT_M = 0.03

DONE_CLAIM = "is already where the task wants it"  # how an answer says the part needs no more moving
GRASP_ALIGN_XY = 0.015  # m: the gripper counts as over a part to grasp within this (the annotator says 2 cm is off)
REPLACE_CLAIM = "place it closer to the centre"  # how an answer sets out to place a misplaced part again
FIXED_CLAIM = "so its orientation is fixed here"  # how an answer says the gripper cannot turn
# An axis hint quoting a part's axis this far (degrees, sign-free) from this round's table quotes an older table: the
# part turned since (a still part's axes are held by the tracker, so they do not drift; 1 degree already shows in the
# printed vector's second decimal).
AXIS_TURNED_DEG = 1.0
_TASK_RE = re.compile(r"The task:\s*(.+?)\.?\s*$", re.M)


class ScriptedTeacher:
    """Deterministic given its seed; ``noise`` is the probability per round of one realistic mistake.
    ``representation`` (axis, the paper's; euler, its ablation) is how it reads the scene and writes its answer; the
    mistakes are the axis representation's only (they are read back from axis sentences)."""

    name = "scripted"

    def __init__(self, noise: float = 0.0, seed: int = 0, representation: str | Representation = "axis"):
        if not 0.0 <= noise <= 1.0:
            raise ValueError("noise must be between 0 and 1")
        self.rep = get_representation(representation) if isinstance(representation, str) else representation
        if noise and self.rep is not AXIS:
            raise ValueError(f"teacher noise is made for the axis representation only, not {self.rep.name}")
        self.noise = noise
        self.seed = seed
        self._rng = random.Random(seed)
        self._episode_seed: int | None = None
        self._stream: str | None = None  # the first prompt the stream was seeded with
        self._erred_last = False
        self._made: set[str] = set()  # mistake kinds made in this episode
        self.last_call: dict | None = None

    def begin_episode(self, episode_seed: int) -> None:
        self._episode_seed, self._stream = episode_seed, None
        self._erred_last = False
        self._made = set()

    def _mistake_stream(self, first_prompt: str) -> random.Random:
        """One stream per episode, so an episode's mistakes do not depend on which episodes ran before it (resume),
        seeded with its first prompt too (the task's instruction and scene): at one seed each task draws its own
        schedule of mistakes, not the same rounds and kinds as every other task."""
        digest = hashlib.sha256(first_prompt.encode()).hexdigest()[:16]
        if self._stream != digest:
            self._stream = digest
            self._rng = random.Random(f"teacher-{self.seed}-{self._episode_seed}-{digest}")
        return self._rng

    def identity(self) -> dict:
        out = {"name": "scripted", "kind": "oracle", "noise": self.noise}
        return out if self.rep is AXIS else {**out, "representation": self.rep.name}

    def respond(self, conversation: Conversation) -> str:
        users = [m for m in conversation.messages if m.role == "user"]
        if not users:
            raise ValueError("the conversation has no user turn")
        m = _TASK_RE.search(users[0].text)
        if not m:
            raise ValueError("the first user turn holds no 'The task:' line")
        instruction = m.group(1).strip()
        scene = self.rep.parse_scene_text(users[-1].text)
        if scene is None:
            raise ValueError("the last user turn holds no scene information")
        plan = plan_from_instruction(instruction)
        answers = [m.text for m in conversation.messages if m.role == "assistant"]
        parse = self.rep.parse_action
        refused = list(_unreachable_actions(conversation, parse))
        turn = Turn(hint=users[-1].hint, last_action=_last_action(conversation, parse),
                    claimed_done=any(DONE_CLAIM in a for a in answers),
                    replacing=any(REPLACE_CLAIM in a for a in answers),
                    told_off=any(hint_kind(m.hint) == "off_xy" for m in users),
                    orientation_fixed=any(FIXED_CLAIM in a for a in answers),
                    unreachable=tuple(a for a, _ in refused), unreachable_why=tuple(w for _, w in refused),
                    first=len(users) == 1)
        # The phrasing follows from the episode's first prompt (its scene, so its seed) and nothing else: an episode
        # speaks alike in every turn, on a resume, and through a server that knows no episode seeds.
        voice = Voice(f"{self.seed}-{hashlib.sha256(users[0].text.encode()).hexdigest()[:16]}")
        # What the last image shows beyond the table, when the loop says it (the oracle reads no pixels).
        seen = conversation.seen[-1] if len(conversation.seen) == len(conversation.images) and conversation.seen else ()
        scene = replace(scene, seen=tuple(seen))
        answer = _Solver(plan, instruction, scene, turn, voice=voice, rep=self.rep).answer()
        mistake = None
        rng = self._mistake_stream(users[0].text)
        # Never right after a hint (the hint is answered) nor twice in a row (the annotator gets to name each one).
        if self.noise and not turn.hint and not self._erred_last and rng.random() < self.noise:
            kind = noise.choose(rng, plan, scene, frozenset(self._made))
            if kind is not None:
                wrong = _Solver(plan, instruction, noise.misread(kind, plan, scene, rng), turn,
                                misjudge_height=kind == "early_close", voice=voice).answer()
                if _action_of(wrong) != _action_of(answer):  # a misreading that changes nothing is no mistake
                    answer, mistake = wrong, kind
                    self._made.add(kind)
        self._erred_last = mistake is not None
        self.last_call = {"mistake": mistake}
        return answer


@dataclass(frozen=True)
class Turn:
    """What the conversation says besides the scene: the last user turn's hint, the last ACTION, and the ACTIONs
    reported unreachable (none of them is asked for again)."""

    hint: str | None = None
    last_action: GoalPose | None = None
    unreachable: tuple[GoalPose, ...] = ()  # every earlier ACTION the loop reported it could not reach
    unreachable_why: tuple[str, ...] = ()  # what the loop said of each (the simulator's outcome message), in order
    first: bool = True  # the conversation's first answer: the plan is set out in full
    claimed_done: bool = False  # an earlier answer said the part already lay where the task wants it
    replacing: bool = False  # an earlier answer set out to pick the part up again and place it more precisely
    told_off: bool = False  # a hint of this episode said the gripper was off in x or y
    orientation_fixed: bool = False  # an earlier answer found the gripper cannot turn (MetaWorld's fixed hand)


def _last_action(conversation: Conversation, parse=parse_action) -> GoalPose | None:
    answers = [m for m in conversation.messages if m.role == "assistant"]
    if not answers:
        return None
    try:
        return parse(answers[-1].text)
    except ActionParseError:
        return None


def _unreachable_actions(conversation: Conversation, parse=parse_action):
    """The ACTIONs whose next user turn says the move did not reach its target, each with what it says of why."""
    msgs = conversation.messages
    for prev, nxt in zip(msgs, msgs[1:], strict=False):
        if prev.role == "assistant" and nxt.role == "user" and UNREACHABLE_FEEDBACK in nxt.text:
            why = _FEEDBACK_WHY_RE.search(nxt.text)
            try:
                yield parse(prev.text), why.group(1).strip() if why else ""
            except ActionParseError:
                continue


def out_of_reach(why: str) -> bool:
    """Does the loop's message say the arm could not reach the pose (the goal lay outside what the arm can reach,
    or it stopped far short), rather than that something stopped it a little short (a part in the way, a miss)?"""
    if why.startswith("the target is out of reach"):
        return True
    stopped = _STOPPED_RE.search(why)
    return stopped is not None and float(stopped.group(1)) / 100 >= REACH_SHORT_M


def _same_pose(a: GoalPose, q: np.ndarray, l: np.ndarray, b: np.ndarray, grip: int) -> bool:
    return (int(a.gripper) == grip
            and float(np.abs(np.round(q, 3) - np.round(a.position, 3)).max()) < 0.0015
            and float(np.abs(np.round(l, 3) - np.round(a.longitudinal, 3)).max()) < 0.035
            and float(np.abs(np.round(b, 3) - np.round(a.binormal, 3)).max()) < 0.035)


def _action_of(answer: str) -> str:
    return answer[answer.index("ACTION:"):]


@dataclass(frozen=True)
class Release:
    """Where a carried part goes: the point above which it is released and the support surface height there."""

    what: str  # how the reasoning names the place ("the green cube", "a spot next to the apple")
    xy: np.ndarray
    top: float


PLAN_TEXT = {
    "place": "1) move above the {src}; 2) lower the gripper to grasp height; 3) close the gripper; 4) lift it; "
             "5) move above the {dst}; 6) lower it onto the {dst}; 7) open the gripper to release it.",
    "near": "1) move above the {src}; 2) lower the gripper to grasp height; 3) close the gripper; 4) lift it; "
            "5) move it above a free spot next to the {dst}; 6) lower it to the table; 7) open the gripper.",
    "lift": "1) move above the {src}; 2) lower the gripper to grasp height; 3) close the gripper; 4) lift it up.",
}


class _Solver:
    """One round's reasoning. Keeps the text in the order the paper's examples use."""

    def __init__(self, plan: Plan, instruction: str, scene: SceneInfo, turn: Turn, misjudge_height: bool = False,
                 voice: Voice | None = None, rep: Representation = AXIS):
        self.plan, self.instruction, self.scene, self.turn = plan, instruction, scene, turn
        self.euler = rep is not AXIS
        self.voice = voice or Voice()
        self.misjudge_height = misjudge_height  # the early_close mistake: above the part counts as at grasp height
        self.lines: list[str] = []

    def say(self, s: str) -> None:
        self.lines.append(s)

    def plan_once(self, steps: str) -> None:
        """The plan in full in the first answer; later answers refer to it by its steps ("Current step 4: ...")."""
        if self.turn.first:
            self.say("Plan: " + steps)
        else:
            self.say(self.voice.phrase("keep_plan"))

    def answer(self) -> str:
        g = self.scene.gripper
        v = self.voice
        self.say(v.phrase("task", instruction=self.instruction))
        for p in self.scene.parts:
            self.say(oracle_euler.part_line(p) if self.euler else v.phrase(
                "part", name=p.name, center=vec_text(p.center), size=vec_text(p.size),
                longitudinal=vec_text(p.longitudinal), normal=vec_text(p.normal)))
        self.say(oracle_euler.gripper_line(g) if self.euler else v.phrase(
            "gripper", position=vec_text(g.position), longitudinal=vec_text(g.longitudinal),
            state="closed" if g.closed else "open"))
        for clause in self.scene.seen:
            self.say(v.phrase("seen", clause=clause))
        n_scene = len(self.lines)
        if self.turn.hint:
            self.say(self.reaction(self.turn.hint))
        if self.plan.kind in ("open", "close", "push"):
            p, l, b, grip, nxt = contact_step(self)
        else:
            self.plan_once(PLAN_TEXT[self.plan.kind].format(src=self.plan.source, dst=self.plan.target))
            p, l, b, grip, nxt = self.step()
        p = np.array(p, dtype=float)
        if p[2] < TABLE_MARGIN:
            self.say(f"That would put the fingertips at z = {p[2]:.3f}, into the table; I keep them "
                     f"{TABLE_MARGIN:.3f} m above it: z = {TABLE_MARGIN:.3f}.")
            p[2] = TABLE_MARGIN
        if self.refuses(p, l, b, grip):
            asked = p.copy()
            for dx, dz in RETRY_OFFSETS:
                p = asked + [dx, 0.0, dz]
                if not self.refuses(p, l, b, grip):
                    break
            shift = f"{dz:.2f} m higher" + (f" and {-dx:.2f} m nearer the robot" if dx else "")
            why = self.refused_why(asked, l, b, grip)
            if out_of_reach(why):
                self.say(f"An earlier move asked for {vec_text(asked)} and did not reach it, so I do not ask for it "
                         f"again: I aim {shift}, at {vec_text(p)}, where the arm has more room.")
            else:
                # Stopped a little short: something was in the way (the part itself, pressed on), not the arm's reach.
                self.say(f"An earlier move asked for {vec_text(asked)} and stopped short of it "
                         f"({why or 'no reason given'}); asking for it again would end the same way, so I aim "
                         f"{shift}, at {vec_text(p)}.")
        if self.euler:
            return oracle_euler.answer(self.lines[:n_scene], self.lines[n_scene:], GoalPose(p, l, b, grip), g,
                                       self._source_part(), nxt)
        think = "\n".join(self.lines + [target_line(p, l, b, grip), f"Next: {nxt}"])
        return f"<think>\n{think}\n</think>\n<answer>\n{action_line(p, l, b, grip)}\n</answer>"

    def _source_part(self) -> Part | None:
        try:
            return find_part(self.scene, self.plan.source, ("handle",) + GRASP_PARTS)
        except ValueError:
            return None

    def refused_why(self, q: np.ndarray, l: np.ndarray, b: np.ndarray, grip: int) -> str:
        """What the loop said of the earlier unreachable ACTION that is this very pose ("" if none)."""
        return next((w for a, w in zip(self.turn.unreachable, self.turn.unreachable_why, strict=False)
                     if _same_pose(a, q, l, b, grip)), "")

    def refuses(self, q: np.ndarray, l: np.ndarray, b: np.ndarray, grip: int) -> bool:
        """Is this the very pose of an earlier unreachable ACTION: same position, axes and gripper? (A pose asked
        before with other axes may have failed for its axes alone.)"""
        return any(_same_pose(a, q, l, b, grip) for a in self.turn.unreachable)

    def reaction(self, hint: str) -> str:
        """The hint, quoted, and what it changes: the quantity it names, re-read from the table."""
        quoted = f'The hint says: "{hint.strip()}"'
        kind = hint_kind(hint)
        try:
            src = find_part(self.scene, self.plan.source, ("handle",) + GRASP_PARTS)
        except ValueError:
            src = None
        if kind == "confirm":
            return f"{quoted} The correction worked, so I go on with the plan from the step the scene is at."
        if kind == "praise":
            return f"{quoted} The last move did what I meant, so I go on with the plan."
        if src is None:
            return f"{quoted} I re-check where the gripper and the parts are now."
        if kind == "off_xy":
            return (f"{quoted} I re-read the {src.name}'s centre from the table: it is at {vec_text(src.center)}, "
                    f"x = {src.center[0]:.3f} and y = {src.center[1]:.3f}, and I aim at that.")
        if kind == "too_low":
            top = float(src.center[2] + height_of(src) / 2)
            return (f"{quoted} I re-read the heights: the {src.name}'s centre is at z = {src.center[2]:.3f} and its "
                    f"top at about z = {top:.3f}; the table is z = 0, and every goal stays above it.")
        if kind == "wrong_axis":
            said = quoted_axis(hint, src.name)
            if said is not None and direction_angle_deg(said, src.longitudinal, signed=False) > AXIS_TURNED_DEG:
                # The axis was read off the table of the round that erred; the part may have turned since (open
                # fingers turning at its height push it): this round's table is the one to go by, and the
                # reasoning says so rather than quote one axis and use another. Self-contained (no "that axis"):
                # folding moves the quoted hint to the top of the turn.
                return (f"{quoted} The {src.name}'s longitudinal axis {vec_text(said)} is from before the last move: "
                        f"this round's table gives {vec_text(src.longitudinal)}, so the {src.name} has turned since. "
                        "The lateral (binormal) axis must be perpendicular to the axis in this round's table, so "
                        "that the fingers close across the part.")
            return (f"{quoted} The {src.name}'s longitudinal axis is {vec_text(src.longitudinal)}: the lateral "
                    "(binormal) axis must be perpendicular to it, so that the fingers close across the part.")
        if kind == "early_close":
            return (f"{quoted} The gripper is at z = {self.scene.gripper.position[2]:.3f}; it closes only once the "
                    f"fingertips are at the grasp height around the {src.name}.")
        if kind == "unreachable":
            return f"{quoted} I choose a pose the arm can reach, not the one it could not."
        return (f"{quoted} I re-check the {src.name} in the table: it is centred at {vec_text(src.center)}, its "
                f"longitudinal axis {vec_text(src.longitudinal)}.")

    # ------------------------------------------------------------------ pick-and-place plans
    def release_for(self, src: Part, h_src: float) -> tuple[Release, bool]:
        """Where the carried part goes, and whether it already rests there (the task then is done)."""
        dst = find_part(self.scene, self.plan.target, TARGET_PARTS)
        h_dst = height_of(dst)
        if self.plan.kind == "place":
            top = float(dst.center[2] + h_dst / 2)
            inside = max(0.025, 0.35 * float(min(dst.size[0], dst.size[1])))
            done = (np.linalg.norm(src.center[:2] - dst.center[:2]) < inside
                    and src.center[2] - h_src / 2 > top - 0.02)
            return Release(f"the {dst.name}", dst.center[:2].copy(), top), done
        # near: a free spot beside the target. The fingers must open sideways there, not toward the target (they
        # would push it): the spot lies across the finger-opening axis, on the side the object comes from.
        g = self.scene.gripper
        across = np.array([-g.binormal[1], g.binormal[0]])
        across = across / np.linalg.norm(across) if np.linalg.norm(across) > 1e-6 else np.array([0.0, -1.0])
        away = src.center[:2] - dst.center[:2]
        u = across if float(across @ away) >= 0 else -across
        gap = min(NEAR_MAX, NEAR_GAP + 0.5 * (footprint(src) + footprint(dst)))
        d = float(np.linalg.norm(away))
        done = d < gap + 0.02 and src.center[2] < h_src / 2 + 0.02
        return Release(f"a spot {gap:.3f} m from the {dst.name}'s centre, across the fingers' opening direction "
                       f"so that they do not push the {dst.name}", dst.center[:2] + gap * u, 0.0), done

    def step(self):
        src = find_part(self.scene, self.plan.source, GRASP_PARTS)
        g = self.scene.gripper
        gp = g.position
        h_src = height_of(src)
        holding = (g.closed and np.linalg.norm(src.center[:2] - gp[:2]) < 0.04
                   and abs(src.center[2] - gp[2]) < max(0.05, h_src / 2 + 0.02))
        if self.plan.kind in ("place", "near"):
            release, done = self.release_for(src, h_src)
            if done and not holding:
                off = float(np.linalg.norm(src.center[:2] - release.xy))
                if not (self.turn.claimed_done or hint_kind(self.turn.hint) in ("misplaced", "off_xy")):
                    self.say(f"The {src.name} {DONE_CLAIM} ({off * 100:.1f} cm from the centre of {release.what}); "
                             "the task should be complete. I move the gripper straight up, away from it.")
                    return (gp + [0, 0, 0.08], g.longitudinal, g.binormal, 0,
                            "the task is done once the gripper is clear.")
                # Asked again after saying so, or told it is misplaced: the task disagrees, so it is not placed
                # well enough. Picking it up again and placing it more precisely is the way on.
                why = ("I said the task was complete and it is not" if self.turn.claimed_done
                       else "it is not where it should be")
                self.say(f"The {src.name} lies {off * 100:.1f} cm from the centre of {release.what}, and {why}: I "
                         f"pick the {src.name} up again and {REPLACE_CLAIM}.")
            if holding:
                return self.carry(src, h_src, release)
        elif holding:
            return self.lift(src)
        if g.closed:
            self.say("The gripper is closed but holds nothing, so the grasp failed. "
                     "Opening the gripper is a standalone "
                     "step; I open it where it is.")
            return gp, g.longitudinal, g.binormal, 0, f"move above the {src.name} again and retry the grasp."
        return self.approach(src, h_src)

    def approach(self, src: Part, h: float):
        g = self.scene.gripper
        gp = g.position
        top = (h if is_round(src) else src.center[2] + h / 2)
        grasp_z, grasp_why = grasp_height(src)
        b, why = grasp_binormal(src, g.binormal)
        self.say(self.voice.phrase("rests", part=src.name, top=top, why=grasp_why))
        self.say(self.voice.phrase("down_axes", part=src.name, why=why))
        dxy = float(np.linalg.norm(gp[:2] - src.center[:2]))
        pre_z = top + PREGRASP_CLEARANCE
        kept, angle, kept_why = binormal_fit(src, g.binormal, b)
        last = self.turn.last_action
        if not kept and last is not None and binormal_fit(src, last.binormal, b)[0]:
            # The last move asked for this grasp axis and the gripper still has its old one: it cannot turn (an arm
            # whose gripper orientation is fixed). Asking again would never end; grasp with the orientation it has.
            kept, kept_why = True, (f"the last move asked for the binormal {vec_text(last.binormal)} and the gripper "
                                    f"kept {vec_text(g.binormal)}, {FIXED_CLAIM}; I grasp with it")
        elif not kept and self.turn.orientation_fixed:
            # Found out earlier in the episode: asking for the turn again would only cost a round.
            kept, kept_why = True, (f"an earlier move showed that the gripper keeps its binormal "
                                    f"{vec_text(g.binormal)}, {FIXED_CLAIM}; I grasp with it")
        # Once told it is off in x or y, it centres within half the usual tolerance for the rest of the episode:
        # "I aim at that" is then what it does, and the next round does not undo it.
        align = 0.5 * ALIGN_XY if self.turn.told_off else GRASP_ALIGN_XY
        if dxy <= align and (abs(gp[2] - grasp_z) < 0.012 or (self.misjudge_height and kept)):
            if not kept:  # turning while closing would be two steps in one: turn first, in place
                self.say(f"Current step 3: the gripper is around the {src.name} at grasp height, but its binormal "
                         f"{vec_text(g.binormal)} is {angle:.0f} degrees off the grasp axis {vec_text(b)}. Before "
                         "closing I turn it there without moving, the gripper still open.")
                return gp, DOWN, b, 0, "then close the gripper."
            self.say(f"Current step 3: the gripper is around the {src.name} at grasp height "
                     f"({dxy * 100:.1f} cm off centre), so I close it without moving, keeping the orientation: "
                     f"{kept_why}.")
            return gp, g.longitudinal, g.binormal, 1, (
                f"if the {src.name} is held, lift it; if the grasp missed, open the gripper and approach again.")
        if dxy <= align and gp[2] > grasp_z and not kept and gp[2] < top + 0.04:
            # Low beside the part with the fingers to turn: turning here would sweep them through it.
            self.say(f"Current step 2: the gripper is above the {src.name} but low (z = {gp[2]:.3f}), and its "
                     f"binormal {vec_text(g.binormal)} is {angle:.0f} degrees off the grasp axis {vec_text(b)}: "
                     f"turning the fingers this close would sweep them through the {src.name}. I first move "
                     f"straight up to z = {pre_z:.3f}, keeping the orientation.")
            return (np.array([gp[0], gp[1], pre_z]), g.longitudinal, g.binormal, 0,
                    "then turn the fingers and lower them onto the part.")
        if dxy <= align and gp[2] > grasp_z:
            turn = (f"keeping the orientation ({kept_why})" if kept else
                    f"turning the binormal from {vec_text(g.binormal)} to {vec_text(b)} ({angle:.0f} degrees off)")
            # Said only when the image shows it: the gripper then hides part of the part, and the table's centre
            # of it comes from what stays visible.
            hidden = ("; the gripper hides part of it, so its centre estimate is rough now"
                      if f"the gripper hides part of the {src.name}" in self.scene.seen else "")
            self.say(f"Current step 2: the gripper is above the {src.name} ({dxy * 100:.1f} cm off centre{hidden}), "
                     f"so I lower it straight down to the grasp height z = {grasp_z:.3f}, {turn}, and keep the "
                     "gripper open.")
            return (np.array([gp[0], gp[1], grasp_z]), g.longitudinal if kept else DOWN, g.binormal if kept else b,
                    0, f"if the fingers surround the {src.name}, close the gripper; if it was pushed, move above it "
                       "again.")
        if gp[2] < top + 0.04:
            self.say(f"The gripper is low ({gp[2]:.3f} m) and not above the {src.name}: moving sideways now could "
                     f"knock it over. I first move straight up to z = {pre_z:.3f}.")
            return np.array([gp[0], gp[1], pre_z]), DOWN, b, 0, f"then move above the {src.name}."
        self.say(self.voice.phrase("above", part=src.name, clear=PREGRASP_CLEARANCE, top=top, z=pre_z))
        return np.array([src.center[0], src.center[1], pre_z]), DOWN, b, 0, (
            f"if the gripper is right above the {src.name}, lower it to z = {grasp_z:.3f}; "
            "if it is off, correct the position first.")

    def lift(self, src: Part):
        g = self.scene.gripper
        bottom = float(src.center[2] - height_of(src) / 2)
        rise = max(0.0, LIFT_CLEAR - bottom)
        if rise < 0.03:  # already up there and still asked: the part must have slipped a little; go higher
            rise = 0.05
        z = min(LIFT_MAX, float(g.position[2]) + rise)
        self.say(f"The {src.name} is held in the gripper; its bottom is at about {bottom:.3f} m. Current step 4: lift "
                 f"it straight up until its bottom is {LIFT_CLEAR:.2f} m above the table: z = {z:.3f}, keeping the "
                 "gripper closed and the orientation unchanged.")
        return (np.array([g.position[0], g.position[1], z]), g.longitudinal, g.binormal, 1,
                f"if the {src.name} comes up with the gripper the task is done; if it slipped, open and retry.")

    def carry(self, src: Part, h_src: float, rel: Release):
        g = self.scene.gripper
        gp = g.position
        # The part hangs below the TCP by the height at which it was grasped: the gripper's z less the part's bottom,
        # as the table gives them. Not clipped to the part's height: the reasoning says the number a reader derives
        # from the table (a TCP a little above a thin part's top hangs it a little more than its height below).
        below = max(0.0, float(gp[2] - (src.center[2] - h_src / 2)))
        place_z = rel.top + below + PLACE_CLEARANCE
        carry_z = max(rel.top, 0.05) + below + TRANSPORT_CLEARANCE
        goal_xy = rel.xy
        dxy = float(np.linalg.norm(gp[:2] - goal_xy))
        # Once lowered over the target, the gripper and the held part hide the target from the camera and its centre
        # estimate drifts: trust the position already reached rather than lifting again.
        align = ALIGN_XY if gp[2] >= carry_z - 0.02 else 2 * ALIGN_XY
        held_off = gp[:2] - src.center[:2]
        if self.turn.replacing and float(np.linalg.norm(held_off)) > 0.005:
            # Placing again a part that came to rest too far from the centre: the part itself, not the fingers, must
            # come over the centre, within half the usual tolerance; the fingers hold it off their own centre.
            goal_xy = rel.xy + held_off
            align, dxy = 0.5 * ALIGN_XY, float(np.linalg.norm(gp[:2] - goal_xy))
            self.say(f"The fingers hold the {src.name} {np.linalg.norm(held_off) * 100:.1f} cm off its centre, so "
                     f"the gripper goes to [{goal_xy[0]:.3f}, {goal_xy[1]:.3f}] to bring the {src.name}'s centre over "
                     f"[{rel.xy[0]:.3f}, {rel.xy[1]:.3f}].")
        self.say(self.voice.phrase("held", part=src.name, below=below, where=rel.what, top=rel.top))
        if dxy > align and gp[2] < carry_z - 0.02:
            self.say(f"Current step 4: lift the {src.name} to z = {carry_z:.3f} ({TRANSPORT_CLEARANCE:.2f} m of "
                     f"clearance) before moving sideways, keeping the gripper closed.")
            return np.array([gp[0], gp[1], carry_z]), g.longitudinal, g.binormal, 1, (
                f"if the {src.name} comes up with the gripper, move it above {rel.what}; "
                f"if it slipped, retry the grasp.")
        if dxy > align:
            self.say(f"Current step 5: move above {rel.what}, at [{goal_xy[0]:.3f}, {goal_xy[1]:.3f}] and z = "
                     f"{carry_z:.3f}, keeping the rotation (the grasped {src.name} rotates with the gripper) and the "
                     "gripper closed.")
            return np.array([goal_xy[0], goal_xy[1], carry_z]), g.longitudinal, g.binormal, 1, (
                f"if the {src.name} is right above {rel.what}, lower it to z = {place_z:.3f}.")
        if gp[2] > place_z + 0.012:
            self.say(f"Current step 6: the {src.name} is above {rel.what}. I lower it straight down until its bottom "
                     f"is {PLACE_CLEARANCE:.2f} m above that surface: z = {rel.top:.3f} + {below:.3f} + "
                     f"{PLACE_CLEARANCE:.2f} = {place_z:.3f}.")
            return np.array([gp[0], gp[1], place_z]), g.longitudinal, g.binormal, 1, (
                "then open the gripper to release it.")
        self.say(f"Current step 7: the {src.name} sits just above {rel.what}; opening the gripper is a "
                 "standalone step, so I open it without moving.")
        return gp, g.longitudinal, g.binormal, 0, (
            f"if the {src.name} rests at {rel.what}, the task is complete; otherwise pick it up again.")
