"""Small, deterministic episodes for tests (the store's own and anyone else's); no simulator needed.

Lives in the package rather than in tests/ so that a subprocess (the store's kill test) can import it too.
"""

from __future__ import annotations

import zlib
from dataclasses import fields
from typing import Any

import numpy as np

from rmdata.dialogue.folding import fold_hints
from rmdata.records import (
    IMAGE_MARKER,
    Episode,
    EpisodeMeta,
    GoalPose,
    GripperPose,
    Image,
    Message,
    Outcome,
    Part,
    Round,
    SceneInfo,
)


def make_camera(width: int, height: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(intrinsic K, world-to-camera extrinsic), row-major, of a camera 0.5 m from ``make_scene``'s parts, in front
    of and above them, looking at them: a calibration under which the test parts project into the frame."""
    eye, target = np.array([0.45, 0.05, 0.45]), np.array([0.02, 0.06, 0.04])
    z = (target - eye) / np.linalg.norm(target - eye)  # OpenCV: z forward, x right, y down
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    t = -R @ eye
    f = 1.1 * width
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    return tuple(K.reshape(-1)), tuple(np.hstack([R, t[:, None]]).reshape(-1))


def make_image(fmt: str = "png", width: int = 8, height: int = 6, seed: int = 0, noise: bool = False,
               camera: str = "base_camera", calibrated: bool = True) -> Image:
    """A real encoded image (cv2): a flat colour from ``seed``, or random noise (large, incompressible files);
    ``calibrated``: with ``make_camera``'s calibration."""
    import cv2

    rng = np.random.default_rng(seed)
    if noise:
        px = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    else:
        px = np.empty((height, width, 3), dtype=np.uint8)
        px[:] = rng.integers(0, 256, size=3, dtype=np.uint8)
    ok, buf = cv2.imencode(".png" if fmt == "png" else ".jpg", px)
    assert ok
    return Image(buf.tobytes(), fmt, width, height, camera, *(make_camera(width, height) if calibrated else ()))


def make_scene(shift: float = 0.0) -> SceneInfo:
    """Two parts (a cube lying flat, a tilted handle) and a gripper pointing down."""
    s = np.sqrt(0.5)
    cube = Part("cube", [0.1 + shift, 0.0, 0.02], [0.04, 0.04, 0.04], [1, 0, 0], [0, 0, 1], [0, -1, 0],
                n_points=120, source="points")
    # A handle along (x+y)/sqrt2, normal up: binormal = l x n.
    l, n = np.array([s, s, 0.0]), np.array([0.0, 0.0, 1.0])
    handle = Part("mug/handle", [-0.05, 0.12 + shift, 0.06], [0.09, 0.015, 0.03], l, n, np.cross(l, n),
                  n_points=0, source="mesh")
    gripper = GripperPose([0.0, 0.0, 0.3 + shift], [0, 0, -1], [0, 1, 0], closed=False, opening=0.08)
    return SceneInfo((cube, handle), gripper)


def make_test_episode(n_rounds: int = 3, *, image_format: str = "png", with_hints: bool = True,
                      episode_id: str = "ep_000001", tag: str = "", started: float | None = 1_700_000_000.0,
                      image_size: tuple[int, int] = (8, 6), noise_images: bool = False,
                      missing_image_round: int | None = None, task: str = "pick_cube") -> Episode:
    """An episode of ``n_rounds`` rounds exercising every optional field.

    Round 1 (if present) has a parse error, so no action and no outcome; every other round has an action and an
    outcome, the last one a success. With ``with_hints`` every even round opens with a hint (round 2's with a
    self-talk form too). ``tag`` is put in every
    text, so that episodes written side by side can be told apart. ``started=None`` leaves ``Round.started`` 0
    (the store then derives times from the creation time).
    """
    rounds: list[Round] = []
    dialogue: list[Message] = []
    for i in range(n_rounds):
        hint = f"Move above the cube first {tag}#{i}." if with_hints and i % 2 == 0 else None
        self_talk = f"I should be above the cube first {tag}#{i}." if hint and i == 2 else None
        user = f"{IMAGE_MARKER} Round {i} of {tag or 'the test'}: where next?"
        if hint:
            user = f"{user} {hint}"
        bad = i == 1
        last = i == n_rounds - 1
        action = None if bad else GoalPose([0.1, 0.0, 0.05 + 0.01 * i], [0, 0, -1], [0, 1, 0], int(last),
                                           ("re-normalised longitudinal",) if i == 2 else ())
        outcome = None if bad else Outcome("reached", 0.001 * (i + 1), 0.5 * i, 40 + i, last, last,
                                           "" if i else "first move")
        answer = f"Reasoning {tag}#{i}. " + ("ACTION: nonsense" if bad else "ACTION: [0.1, 0.0, 0.05, ...]")
        image = None if i == missing_image_round else make_image(
            image_format, *image_size, seed=zlib.crc32(f"{tag}#{i}".encode()), noise=noise_images)
        rounds.append(Round(
            index=i, user_text=user, image=image, scene=make_scene(0.01 * i), hint=hint, assistant_text=answer,
            action=action, parse_error="no ACTION line found" if bad else None, outcome=outcome,
            timings={"teacher_s": 1.25 + i, "sim_s": 0.5} if not bad else {"teacher_s": 0.75},
            started=0.0 if started is None else started + 2.5 * i,
            feedback="Your last answer had no ACTION line." if i == 2 else None, hint_self_talk=self_talk,
        ))
        dialogue += [Message("user", user, hint, self_talk), Message("assistant", answer)]
    meta = EpisodeMeta(
        episode_id=episode_id, task=task, instruction=f"Pick up the cube {tag}".strip(), env_id="PickCube-v1",
        env_version="3.0.1", seed=42, reset_kwargs={"options": {"reconfigure": True}},
        teacher={"name": "scripted", "temperature": 0.0}, annotator={"kind": "none"}, rmdata_version="0.1.0",
        success=n_rounds > 0, n_rounds=n_rounds, timings={"total_s": 12.5}, created="2024-05-01T12:00:00+00:00",
    )
    return Episode(meta, tuple(rounds), tuple(dialogue), fold_hints(dialogue))


def as_plain(obj: Any) -> Any:
    """Records -> plain dicts/lists (numpy arrays as lists, bytes kept), so that two episodes compare with ``==``
    (dataclass equality on numpy fields would raise)."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [as_plain(x) for x in obj]
    if isinstance(obj, dict):
        return {k: as_plain(v) for k, v in obj.items()}
    if hasattr(obj, "__dataclass_fields__"):
        return {"__type__": type(obj).__name__, **{f.name: as_plain(getattr(obj, f.name)) for f in fields(obj)}}
    return obj
