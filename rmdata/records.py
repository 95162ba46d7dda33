"""Typed records shared by every package.

Units and frames, once for all: positions and sizes are metres, axes are unit vectors, all in the *world frame of the
task* (for ManiSkill3 tasks the table top is z = 0, +x points away from the robot base, +z up). Arrays are float64.
Records are frozen; build new ones with ``dataclasses.replace``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

SCHEMA_VERSION = 1


def vec3(v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Part:
    """One object part: the 12 numbers of the paper plus its name.

    ``size`` is (l, w, h): extents along the longitudinal, binormal and normal axes.
    """

    name: str
    center: np.ndarray
    size: np.ndarray
    longitudinal: np.ndarray
    normal: np.ndarray
    binormal: np.ndarray
    n_points: int = 0
    # "points" (segmented depth cloud), "points-occluded" (the same, but the part is partly hidden by the robot or
    # another part, or cut by the image border: a rougher estimate), or "mesh" (exact collision mesh)
    source: str = "points"

    def __post_init__(self) -> None:
        for f in ("center", "size", "longitudinal", "normal", "binormal"):
            object.__setattr__(self, f, vec3(getattr(self, f)))

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "center": self.center.tolist(),
            "size": self.size.tolist(),
            "longitudinal": self.longitudinal.tolist(),
            "normal": self.normal.tolist(),
            "binormal": self.binormal.tolist(),
            "n_points": int(self.n_points),
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Part:
        return cls(
            name=str(d["name"]), center=d["center"], size=d["size"], longitudinal=d["longitudinal"],
            normal=d["normal"], binormal=d["binormal"], n_points=int(d.get("n_points", 0)),
            source=str(d.get("source", "points")),
        )


@dataclass(frozen=True)
class GripperPose:
    """Where the gripper is: TCP position, its longitudinal (pointing) and binormal (finger-opening) axes, and state."""

    position: np.ndarray
    longitudinal: np.ndarray
    binormal: np.ndarray
    closed: bool = False
    opening: float = 0.0  # finger gap in metres, as measured

    def __post_init__(self) -> None:
        for f in ("position", "longitudinal", "binormal"):
            object.__setattr__(self, f, vec3(getattr(self, f)))

    def to_dict(self) -> dict:
        return {
            "position": self.position.tolist(),
            "longitudinal": self.longitudinal.tolist(),
            "binormal": self.binormal.tolist(),
            "closed": bool(self.closed),
            "opening": float(self.opening),
        }

    @classmethod
    def from_dict(cls, d: dict) -> GripperPose:
        return cls(d["position"], d["longitudinal"], d["binormal"], bool(d["closed"]), float(d.get("opening", 0.0)))


@dataclass(frozen=True)
class SceneInfo:
    """The quantitative scene information of one round: the parts and the gripper; ``seen``, what the round's image
    shows beyond the table (clauses such as "the gripper hides part of the carrot", from the simulator's camera;
    never part of the prompt text)."""

    parts: tuple[Part, ...]
    gripper: GripperPose
    seen: tuple[str, ...] = ()

    def part(self, name: str) -> Part:
        for p in self.parts:
            if p.name == name:
                return p
        raise KeyError(name)

    def to_dict(self) -> dict:
        out = {"parts": [p.to_dict() for p in self.parts], "gripper": self.gripper.to_dict()}
        if self.seen:
            out["seen"] = list(self.seen)
        return out

    @classmethod
    def from_dict(cls, d: dict) -> SceneInfo:
        return cls(tuple(Part.from_dict(p) for p in d["parts"]), GripperPose.from_dict(d["gripper"]),
                   tuple(str(s) for s in d.get("seen", ())))


@dataclass(frozen=True)
class GoalPose:
    """A parsed ACTION: gripper target position, longitudinal and binormal axes, and 0 = open / 1 = close.

    ``corrections`` records what the parser changed (re-normalised or orthogonalised axes), empty when nothing.
    """

    position: np.ndarray
    longitudinal: np.ndarray
    binormal: np.ndarray
    gripper: int
    corrections: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for f in ("position", "longitudinal", "binormal"):
            object.__setattr__(self, f, vec3(getattr(self, f)))
        object.__setattr__(self, "corrections", tuple(self.corrections))

    def as_array(self) -> np.ndarray:
        return np.concatenate([self.position, self.longitudinal, self.binormal, [float(self.gripper)]])

    def to_dict(self) -> dict:
        return {
            "position": self.position.tolist(),
            "longitudinal": self.longitudinal.tolist(),
            "binormal": self.binormal.tolist(),
            "gripper": int(self.gripper),
            "corrections": list(self.corrections),
        }

    @classmethod
    def from_dict(cls, d: dict) -> GoalPose:
        return cls(d["position"], d["longitudinal"], d["binormal"], int(d["gripper"]), tuple(d.get("corrections", ())))


@dataclass(frozen=True)
class Outcome:
    """What executing a GoalPose did.

    status: "reached" (within tolerance), "unreachable" (the arm could not get there: IK failed or it stopped short),
    "error" (the simulator failed). Errors are the distance/angle still left at the end.
    """

    status: str
    position_error: float
    angle_error_deg: float
    steps: int
    gripper_closed: bool
    success: bool
    message: str = ""

    def to_dict(self) -> dict:
        return {
            "status": self.status, "position_error": float(self.position_error),
            "angle_error_deg": float(self.angle_error_deg), "steps": int(self.steps),
            "gripper_closed": bool(self.gripper_closed), "success": bool(self.success), "message": self.message,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Outcome:
        return cls(str(d["status"]), float(d["position_error"]), float(d["angle_error_deg"]), int(d["steps"]),
                   bool(d["gripper_closed"]), bool(d["success"]), str(d.get("message", "")))


@dataclass(frozen=True)
class Image:
    """An encoded camera frame (JPEG or PNG bytes) with its size and, when the camera is known, its calibration:
    ``intrinsic`` K (3x3, row-major, 9 numbers) and ``extrinsic`` world-to-camera [R | t] (3x4, row-major, 12 numbers,
    OpenCV's convention: x right, y down, z forward), so that a pixel of world point X is K (R X + t). Episodes
    written before they were recorded have None."""

    data: bytes
    format: str  # "jpeg" | "png"
    width: int
    height: int
    camera: str = "base_camera"
    intrinsic: tuple[float, ...] | None = None
    extrinsic: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name, n in (("intrinsic", 9), ("extrinsic", 12)):
            v = getattr(self, name)
            if v is not None:
                v = tuple(float(x) for x in np.asarray(v, dtype=float).reshape(-1))
                if len(v) != n:
                    raise ValueError(f"Image.{name} needs {n} numbers, not {len(v)}")
                object.__setattr__(self, name, v)


@dataclass(frozen=True)
class Round:
    """One round: the user turn, the image, the scene, the hint that opened it, the answer and what it did."""

    index: int
    user_text: str
    image: Image | None
    scene: SceneInfo
    hint: str | None
    assistant_text: str
    action: GoalPose | None
    parse_error: str | None
    outcome: Outcome | None
    timings: dict[str, float] = field(default_factory=dict)
    started: float = 0.0  # unix time at which the round began
    feedback: str | None = None  # what the user turn told the teacher about the last move (parse error, unreachable)
    # The kind of mistake the teacher made in this turn's reasoning, when it knows (the scripted oracle's noise:
    # see NOISE_KINDS in rmdata.collect.teachers.oracle); None: none made, or none the teacher can tell. Exports can
    # mask such turns from the loss, audits count them.
    teacher_mistake: str | None = None
    # The hint's second form: the model's own self-talk (first person, what it now sees it got wrong and what the
    # table says), folded into the answer in place of ``hint``; None: the hint folds as typed.
    hint_self_talk: str | None = None


@dataclass(frozen=True)
class Hint:
    """A hint in its two forms: ``text``, what the annotator says (the teacher reads it in the unfolded dialogue),
    and ``self_talk``, the same content as the model's own reasoning, which folding puts at the top of the answer
    (None: fold ``text`` as typed, the paper's [u_t, a_{t+1}])."""

    text: str
    self_talk: str | None = None


IMAGE_MARKER = "<image>"


@dataclass(frozen=True)
class Message:
    """One chat message. Each ``<image>`` marker in ``text`` stands for one image, in order.

    ``hint`` is set on a user message whose text ends with an annotator's hint (exactly that text), so that
    ``fold_hints`` can move it into the next assistant turn; ``fold``, when set, is what goes there instead: the
    hint's self-talk form (``Hint.self_talk``).
    """

    role: str  # "user" | "assistant"
    text: str
    hint: str | None = None
    fold: str | None = None

    @property
    def n_images(self) -> int:
        return self.text.count(IMAGE_MARKER)

    def to_dict(self) -> dict:
        # "fold" only where there is one, so that files without self-talk read and write as before.
        d = {"role": self.role, "text": self.text, "hint": self.hint}
        return d if self.fold is None else {**d, "fold": self.fold}

    @classmethod
    def from_dict(cls, d: dict) -> Message:
        hint, fold = d.get("hint"), d.get("fold")
        return cls(str(d["role"]), str(d["text"]), None if hint is None else str(hint),
                   None if fold is None else str(fold))


@dataclass(frozen=True)
class Conversation:
    """What a teacher sees: the messages so far (ending with a user turn) and the images of their markers, in order.

    ``seen`` (one entry per image, when the loop has them) says what each image shows beyond the table, for a
    teacher that reads no pixels (the scripted oracle); a VLM reads the image itself."""

    messages: tuple[Message, ...]
    images: tuple[Image, ...] = ()
    seen: tuple[tuple[str, ...], ...] = ()


@dataclass(frozen=True)
class EpisodeMeta:
    """Everything needed to know where an episode came from and to reproduce it."""

    episode_id: str
    task: str
    instruction: str
    env_id: str
    env_version: str
    seed: int
    reset_kwargs: dict
    teacher: dict
    annotator: dict
    rmdata_version: str
    success: bool
    n_rounds: int
    timings: dict[str, float]
    created: str
    schema_version: int = SCHEMA_VERSION
    failure: str = ""  # why a failed episode ended early (e.g. the teacher's server gave up); empty otherwise
    representation: str = "axis"  # how orientations appear in its prompts and ACTIONs (rmdata.dialogue.representation)

    def to_dict(self) -> dict:
        return {
            "episode_id": self.episode_id, "task": self.task, "instruction": self.instruction, "env_id": self.env_id,
            "env_version": self.env_version, "seed": int(self.seed), "reset_kwargs": dict(self.reset_kwargs),
            "teacher": dict(self.teacher), "annotator": dict(self.annotator), "rmdata_version": self.rmdata_version,
            "success": bool(self.success), "n_rounds": int(self.n_rounds), "timings": dict(self.timings),
            "created": self.created, "schema_version": int(self.schema_version), "failure": self.failure,
            "representation": self.representation,
        }

    @classmethod
    def from_dict(cls, d: dict) -> EpisodeMeta:
        return cls(
            episode_id=str(d["episode_id"]), task=str(d["task"]), instruction=str(d["instruction"]),
            env_id=str(d["env_id"]), env_version=str(d["env_version"]), seed=int(d["seed"]),
            reset_kwargs=dict(d["reset_kwargs"]), teacher=dict(d["teacher"]), annotator=dict(d["annotator"]),
            rmdata_version=str(d["rmdata_version"]), success=bool(d["success"]), n_rounds=int(d["n_rounds"]),
            timings={k: float(v) for k, v in d["timings"].items()}, created=str(d["created"]),
            schema_version=int(d["schema_version"]), failure=str(d.get("failure", "")),
            representation=str(d.get("representation", "axis")),  # files written before Euler existed: axis
        )


@dataclass(frozen=True)
class Episode:
    """A whole episode: metadata, rounds, the dialogue as collected (``dialogue``)
    and with hints folded (``folded``)."""

    meta: EpisodeMeta
    rounds: tuple[Round, ...]
    dialogue: tuple[Message, ...]
    folded: tuple[Message, ...]
