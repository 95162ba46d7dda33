"""How a LeRobot export lays out one rmdata round as a LeRobot frame: the features (the camera image, the 10-d
``observation.state`` and ``action`` with per-dimension names, the round's texts as string columns, two flags), and
the frames of an episode (``episode_frames``). The export itself (``lerobot_export``) writes them through LeRobot.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import numpy as np

from rmdata.errors import ConfigError, EpisodeFormatError
from rmdata.records import Episode, GripperPose, Image, Round

IMAGE_MODES = ("video", "images")
POSE_NAMES = ("x", "y", "z", "lx", "ly", "lz", "bx", "by", "bz", "gripper")
IMAGE_PREFIX = "observation.images."
STATE, ACTION = "observation.state", "action"
USER, ASSISTANT, HINT = "rmdata.user", "rmdata.assistant", "rmdata.hint"
OUTCOME, MISTAKE = "rmdata.outcome", "rmdata.teacher_mistake"
# Not "image_missing": LeRobot's stats check takes any key containing "image" for an image and rejects its shape.
ACTION_PARSED, CAMERA_MISSING = "rmdata.action_parsed", "rmdata.camera_missing"
STRING_COLUMNS = (USER, ASSISTANT, HINT, OUTCOME, MISTAKE)
MIN_VIDEO_SIZE = (32, 8)  # width, height: measured limits 25 x 4, with a margin


def camera_key(image: Image) -> str:
    # LeRobot refuses "/" in feature names; keep the rest of the camera's name readable.
    return IMAGE_PREFIX + re.sub(r"[^A-Za-z0-9_.-]", "_", image.camera or "camera")


def first_image(episode: Episode) -> Image | None:
    return next((r.image for r in episode.rounds if r.image is not None), None)


def lerobot_features(episode: Episode, image_mode: str) -> dict[str, dict]:
    """The LeRobot feature spec of ``episode``'s frames (the camera and image size of its first image)."""
    image = first_image(episode)
    if image is None:
        raise ConfigError(f"episode {episode.meta.episode_id} has no image; a LeRobot frame needs its camera's")
    pose = {"dtype": "float32", "shape": (len(POSE_NAMES),), "names": list(POSE_NAMES)}
    features: dict[str, dict] = {
        camera_key(image): {"dtype": "video" if image_mode == "video" else "image",
                            "shape": (image.height, image.width, 3), "names": ["height", "width", "channels"]},
        STATE: dict(pose), ACTION: dict(pose)}
    features.update({c: {"dtype": "string", "shape": (1,), "names": None} for c in STRING_COLUMNS})
    features.update({c: {"dtype": "bool", "shape": (1,), "names": None} for c in (ACTION_PARSED, CAMERA_MISSING)})
    return features


def _state(g: GripperPose) -> np.ndarray:
    return np.concatenate([g.position, g.longitudinal, g.binormal, [1.0 if g.closed else 0.0]]).astype(np.float32)


def _outcome_text(r: Round) -> str:
    if r.parse_error is not None:
        return f"parse_error: {r.parse_error}"
    if r.outcome is None:
        return ""
    return f"{r.outcome.status}: {r.outcome.message}" if r.outcome.message else r.outcome.status


def _folded_turns(episode: Episode) -> list[tuple[str, str]]:
    """(user, assistant) of each round, from the folded dialogue: one user and one assistant message per round."""
    users = [m.text for m in episode.folded if m.role == "user"]
    answers = [m.text for m in episode.folded if m.role == "assistant"]
    if len(users) != len(episode.rounds) or len(answers) != len(episode.rounds):
        raise EpisodeFormatError(f"episode {episode.meta.episode_id}: its folded dialogue has {len(users)} user and "
                                 f"{len(answers)} assistant turns for {len(episode.rounds)} rounds")
    return list(zip(users, answers, strict=True))


def _pixels(image: Image) -> np.ndarray:
    import cv2

    # Decoded straight to RGB: the same pixels as BGR reversed, without a copy under the GIL (the export decodes in
    # a thread beside LeRobot's writer).
    rgb = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR_RGB)
    if rgb is None:
        raise EpisodeFormatError(f"an image of camera {image.camera} does not decode as {image.format}")
    return rgb


def episode_frames(episode: Episode, features: dict[str, dict]) -> Iterator[dict[str, Any]]:
    """The LeRobot frames (``add_frame`` dicts, ``task`` included) of ``episode``'s rounds, for ``features``."""
    key = next(k for k in features if k.startswith(IMAGE_PREFIX))
    shape = tuple(features[key]["shape"])
    for r, (user, answer) in zip(episode.rounds, _folded_turns(episode), strict=True):
        if r.image is None:
            pixels = np.zeros(shape, np.uint8)
        elif camera_key(r.image) != key or (r.image.height, r.image.width, 3) != shape:
            raise ConfigError(f"episode {episode.meta.episode_id} round {r.index}: a {r.image.width}x{r.image.height} "
                              f"image of {camera_key(r.image)}, but the export holds {shape[1]}x{shape[0]} of {key}")
        else:
            pixels = _pixels(r.image)
        state = _state(r.scene.gripper)
        yield {key: pixels, STATE: state,
               ACTION: state.copy() if r.action is None else r.action.as_array().astype(np.float32),
               USER: user, ASSISTANT: answer, HINT: r.hint or "", OUTCOME: _outcome_text(r),
               MISTAKE: r.teacher_mistake or "", ACTION_PARSED: np.array([r.action is not None]),
               CAMERA_MISSING: np.array([r.image is None]), "task": episode.meta.instruction}
