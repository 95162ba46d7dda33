"""What each channel of an episode file carries: the topics, rmdata's JSON schemas and payloads, and the Foxglove
well-known messages (image, scene boxes with their axes, gripper transform).

The Foxglove channels exist so that an episode opens straight in the Foxglove app; the typed records are read back
from rmdata's own JSON channels only, so the Foxglove builders need not be invertible. ``store.py`` owns the files.
Quaternions are (x, y, z, w) as Foxglove wants them.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from datetime import UTC, datetime
from itertools import pairwise
from typing import Any

import jsonschema
import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CompressedImage,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)
from mcap.records import Channel as McapChannel
from mcap.records import Message as McapMessage
from mcap.records import Schema as McapSchema
from mcap_protobuf.decoder import DecoderFactory

from rmdata.format.schema_check import compile_schema
from rmdata.records import (
    SCHEMA_VERSION,
    Episode,
    GoalPose,
    GripperPose,
    Image,
    Outcome,
    Part,
    Round,
    SceneInfo,
)
from rmdata.scene.pose import cross3

IMAGE_TOPIC, PARTS_TOPIC, TF_TOPIC = "/camera/image", "/scene/parts", "/tf"
FOXGLOVE_SCHEMAS = {IMAGE_TOPIC: "foxglove.CompressedImage", PARTS_TOPIC: "foxglove.SceneUpdate",
                    TF_TOPIC: "foxglove.FrameTransforms"}
USER, ASSISTANT, HINT, ACTION, OUTCOME, SCENE, EPISODE = (
    "/rmdata/user_turn", "/rmdata/assistant_turn", "/rmdata/hint", "/rmdata/action", "/rmdata/outcome",
    "/rmdata/scene", "/rmdata/episode")
ROUND_TOPICS = (USER, ASSISTANT, ACTION, OUTCOME, SCENE)  # one message per round each; HINT only where there is one

WORLD_FRAME = "world"
GRIPPER_FRAME = "gripper"

# One colour per axis, the usual RGB = xyz-ish mapping, so the three arrows read the same in every part.
AXIS_COLOURS = {
    "longitudinal": (0.90, 0.15, 0.15),
    "binormal": (0.15, 0.75, 0.20),
    "normal": (0.20, 0.35, 0.95),
}
# Translucent box colours cycled over the parts, so that the arrows inside stay visible.
PART_COLOURS = ((0.95, 0.75, 0.20), (0.55, 0.35, 0.85), (0.20, 0.75, 0.80), (0.85, 0.45, 0.30))


def timestamp(t_ns: int) -> Timestamp:
    """A Foxglove Timestamp from integer nanoseconds since the epoch."""
    return Timestamp(int(t_ns) // 1_000_000_000, int(t_ns) % 1_000_000_000)


# The scene entities of every round are built in plain float arithmetic: a part takes four rotations and quaternions,
# and numpy's per-call set-up on 3-vectors cost ~1 ms a round (a fifth of writing an episode).

def _floats3(v) -> list[float]:
    if isinstance(v, np.ndarray) and v.shape == (3,) and v.dtype == np.float64:
        return v.tolist()
    if isinstance(v, tuple) and len(v) == 3:
        return [float(c) for c in v]
    return [float(c) for c in np.asarray(v, dtype=np.float64).reshape(3)]


def _unit3(v) -> tuple[float, float, float] | None:
    x, y, z = v
    n = math.sqrt(x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        return None
    return x / n, y / n, z / n


_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _frame_xy(x_axis, y_hint) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """The columns (x, y, z) of ``rotation_xy``, as float triples."""
    x = _unit3(_floats3(x_axis))
    if x is None:
        return _IDENTITY
    h = _floats3(y_hint)
    d = h[0] * x[0] + h[1] * x[1] + h[2] * x[2]
    y = _unit3((h[0] - x[0] * d, h[1] - x[1] * d, h[2] - x[2] * d)) if all(map(math.isfinite, h)) else None
    if y is None:
        # Any perpendicular: cross with the world axis least aligned with x.
        k = min(range(3), key=lambda i: abs(x[i]))
        y = _unit3(cross3(x, [1.0 if i == k else 0.0 for i in range(3)]).tolist())
        assert y is not None
    return x, y, tuple(cross3(x, y).tolist())


def rotation_xy(x_axis: np.ndarray, y_hint: np.ndarray) -> np.ndarray:
    """Right-handed rotation matrix (columns = local x, y, z in the world) with local x along ``x_axis`` and local y
    as close to ``y_hint`` as orthogonality allows; z = x × y. Degenerate input falls back to identity / any
    perpendicular, because a bad axis in a visualisation must never stop an episode from being stored."""
    return np.array(_frame_xy(x_axis, y_hint)).T


def _quat_of_columns(cx, cy, cz) -> Quaternion:
    """Foxglove Quaternion of the rotation with columns ``cx``, ``cy``, ``cz`` (Shepperd's method; orthonormal by
    construction here). m[i][j] is row i, column j."""
    m = ((cx[0], cy[0], cz[0]), (cx[1], cy[1], cz[1]), (cx[2], cy[2], cz[2]))
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2])
        w, x, y, z = (m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s
    elif m[1][1] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2])
        w, x, y, z = (m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1])
        w, x, y, z = (m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s
    return Quaternion(x=x, y=y, z=z, w=w)


def quat_xyzw(R: np.ndarray) -> Quaternion:
    """Foxglove Quaternion of a rotation matrix (Shepperd's method; R is orthonormal by construction here)."""
    m = np.asarray(R, dtype=np.float64).T.tolist()  # columns
    return _quat_of_columns(*m)


def _vec(v: np.ndarray) -> Vector3:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def part_rotation(part: Part) -> np.ndarray:
    """The cube frame of a part: local x = longitudinal, local y = binormal, local z = longitudinal × binormal.

    The stored triple (l, b, n) is left-handed (b = l × n, hence l × b = -n), so it is no rotation matrix; the
    right-handed frame (l, b, l × b) = (l, b, -n) is used instead. A box is symmetric about its centre, so its
    size (l, w, h) still lies along (longitudinal, binormal, ±normal) exactly.
    """
    return rotation_xy(part.longitudinal, part.binormal)


_UP = (0.0, 0.0, 1.0)


def _arrow(origin: Vector3, direction: np.ndarray, length: float, rgb: tuple[float, float, float]) -> ArrowPrimitive:
    # A Foxglove arrow points along its local +x, from its pose position (the tail).
    return ArrowPrimitive(
        pose=Pose(position=origin, orientation=_quat_of_columns(*_frame_xy(direction, _UP))),
        shaft_length=0.8 * length, shaft_diameter=0.06 * length,
        head_length=0.2 * length, head_diameter=0.14 * length,
        color=Color(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0),
    )


def part_entity(part: Part, t_ns: int, colour_index: int = 0) -> SceneEntity:
    """One part as a SceneEntity: its translucent box and arrows for its longitudinal, binormal and normal axes."""
    size = [0.0 if math.isnan(v) else abs(v) for v in map(float, part.size)]
    # Arrows poke out of the box by a little, and stay visible (>= 3 cm) for thin parts.
    length = max(0.03, 0.5 * max(size) + 0.02)
    r, g, b = PART_COLOURS[colour_index % len(PART_COLOURS)]
    centre = _vec(part.center)
    cube = CubePrimitive(
        pose=Pose(position=centre, orientation=_quat_of_columns(*_frame_xy(part.longitudinal, part.binormal))),
        size=_vec(size),
        color=Color(r=r, g=g, b=b, a=0.35),
    )
    arrows = [
        _arrow(centre, getattr(part, axis), length, rgb) for axis, rgb in AXIS_COLOURS.items()
    ]
    return SceneEntity(
        timestamp=timestamp(t_ns), frame_id=WORLD_FRAME, id=part.name, cubes=[cube], arrows=arrows,
    )


def scene_update(scene: SceneInfo, t_ns: int) -> SceneUpdate:
    """The SceneUpdate of a round: one entity per part (id = part name, frame "world")."""
    return SceneUpdate(entities=[part_entity(p, t_ns, i) for i, p in enumerate(scene.parts)])


def gripper_rotation(gripper: GripperPose) -> np.ndarray:
    """The gripper frame: local z = longitudinal (pointing), local y = binormal (finger opening), x = y × z.

    Built as rotation_xy(z, y) and then re-ordered, so that z is kept exactly and y is orthogonalised against it.
    """
    Rzy = rotation_xy(gripper.longitudinal, gripper.binormal)  # columns: l, b', l × b'
    z, y = Rzy[:, 0], Rzy[:, 1]
    return np.stack([cross3(y, z), y, z], axis=1)


def gripper_transforms(gripper: GripperPose, t_ns: int) -> FrameTransforms:
    """world -> "gripper" at the TCP position, with the gripper's axes as the child frame's y and z."""
    tf = FrameTransform(
        timestamp=timestamp(t_ns), parent_frame_id=WORLD_FRAME, child_frame_id=GRIPPER_FRAME,
        translation=_vec(gripper.position), rotation=quat_xyzw(gripper_rotation(gripper)),
    )
    return FrameTransforms(transforms=[tf])


def compressed_image(image: Image, t_ns: int) -> CompressedImage:
    """A round's camera frame; frame_id is the camera name, the bytes are stored as given (no re-encoding)."""
    return CompressedImage(timestamp=timestamp(t_ns), frame_id=image.camera, data=bytes(image.data),
                           format=image.format)


# ------------------------------------------------------------------------------------------------ log times
def created_ns(created: str) -> int | None:
    """EpisodeMeta.created (ISO 8601, or unix seconds) in ns since the epoch; None if unparsable."""
    try:
        return int(float(created) * 1e9)
    except (ValueError, OverflowError):
        pass
    try:
        dt = datetime.fromisoformat(created)
        if dt.tzinfo is None:
            dt = dt.replace(tzinfo=UTC)  # a naive stamp is taken as UTC, so the file is machine-independent
        return int(dt.timestamp() * 1e9)
    except (ValueError, OverflowError, OSError):
        return None


def round_times_ns(episode: Episode) -> list[int]:
    """The log time of each round: its ``started`` time, else creation time + index seconds, made strictly
    increasing (+1 ns where two rounds share a time) so that log time alone orders and identifies the rounds."""
    base = created_ns(episode.meta.created)
    if base is None:
        base = 0
    out: list[int] = []
    for i, r in enumerate(episode.rounds):
        t = int(round(r.started * 1e9)) if r.started > 0 else base + i * 1_000_000_000
        if out and t <= out[-1]:
            t = out[-1] + 1
        out.append(t)
    return out


# ------------------------------------------------------------------------------------------------ rmdata JSON
# topic -> (schema title stem, properties). Titles carry the schema version, so a reader can tell a future layout
# from a broken file by name alone. Every property is required (null where a value is absent), except those added
# within a version (OPTIONAL below): writers always write them, readers take files written before them.
_STR, _INT, _NUM, _OBJ = {"type": "string"}, {"type": "integer"}, {"type": "number"}, {"type": "object"}
_OPT_STR, _OPT_OBJ = {"type": ["string", "null"]}, {"type": ["object", "null"]}
_MSG_LIST = {"type": "array", "items": {"type": "object", "required": ["role", "text", "hint"],
                                        "properties": {"role": _STR, "text": _STR, "hint": _OPT_STR,
                                                       "fold": _OPT_STR}}}
# intrinsic (9 numbers, K row-major) and extrinsic (12, world-to-camera [R | t] row-major): optional, absent in files
# written before they were recorded and for cameras of unknown calibration.
_NUMS = {"type": "array", "items": _NUM}
_IMAGE_DESC = {"type": ["object", "null"], "required": ["format", "width", "height", "camera"],
               "properties": {"format": {"enum": ["jpeg", "png"]}, "width": _INT, "height": _INT, "camera": _STR,
                              "intrinsic": {**_NUMS, "minItems": 9, "maxItems": 9},
                              "extrinsic": {**_NUMS, "minItems": 12, "maxItems": 12}}}
JSON_CHANNELS: dict[str, tuple[str, dict[str, Any]]] = {
    USER: ("UserTurn", {"round": _INT, "text": _STR, "hint": _OPT_STR, "feedback": _OPT_STR, "started": _NUM,
                        "image": _IMAGE_DESC}),
    # mistake: the kind of mistake the teacher made in this turn's reasoning, when it says (the scripted oracle's noise)
    ASSISTANT: ("AssistantTurn", {"round": _INT, "text": _STR, "mistake": _OPT_STR}),
    # self_talk: the hint's form folded into the answer, the model's own voice (rmdata.records.Hint)
    HINT: ("Hint", {"round": _INT, "hint": _STR, "self_talk": _OPT_STR}),
    ACTION: ("Action", {"round": _INT, "action": _OPT_OBJ, "parse_error": _OPT_STR}),
    OUTCOME: ("Outcome", {"round": _INT, "outcome": _OPT_OBJ,
                          "timings": {"type": "object", "additionalProperties": _NUM}}),
    SCENE: ("Scene", {"round": _INT, "scene": {"type": "object", "required": ["parts", "gripper"]}}),
    EPISODE: ("Episode", {"meta": _OBJ, "dialogue": _MSG_LIST, "folded": _MSG_LIST}),
}
OPTIONAL: dict[str, set[str]] = {ASSISTANT: {"mistake"}, HINT: {"self_talk"}}


def schema_name(topic: str) -> str:
    """The JSON schema name of an rmdata channel, e.g. ``rmdata.UserTurn.v1``."""
    return f"rmdata.{JSON_CHANNELS[topic][0]}.v{SCHEMA_VERSION}"


def json_schema(topic: str) -> dict[str, Any]:
    """The JSON schema (draft 2020-12) of an rmdata channel; its title is its schema name."""
    props = JSON_CHANNELS[topic][1]
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": schema_name(topic),
            "type": "object", "properties": props,
            "required": [k for k in props if k not in OPTIONAL.get(topic, ())]}


_VALIDATORS = {t: jsonschema.Draft202012Validator(json_schema(t)) for t in JSON_CHANNELS}
_FAST = {t: compile_schema(json_schema(t)) for t in JSON_CHANNELS}  # yes/no first; see schema_check


def schema_errors(topic: str, obj: Any, limit: int = 5) -> list[str]:
    """Where ``obj`` breaks the schema of ``topic`` ("path: message"), at most ``limit`` of them."""
    if _FAST[topic](obj):
        return []
    errs = sorted(_VALIDATORS[topic].iter_errors(obj), key=lambda e: [str(p) for p in e.path])
    return [f"{'/'.join(str(p) for p in e.path) or '(top)'}: {e.message}" for e in errs[:limit]]


def round_json(r: Round) -> list[tuple[str, dict[str, Any]]]:
    """The JSON messages of one round, in the order they are logged (the image goes after the user turn)."""
    img = r.image
    desc = None if img is None else {"format": img.format, "width": int(img.width), "height": int(img.height),
                                     "camera": img.camera}
    if img is not None:
        desc.update({k: list(v) for k, v in (("intrinsic", img.intrinsic), ("extrinsic", img.extrinsic))
                     if v is not None})
    out: list[tuple[str, dict[str, Any]]] = [
        (USER, {"round": r.index, "text": r.user_text, "hint": r.hint, "feedback": r.feedback,
                "started": float(r.started), "image": desc})]
    if r.hint is not None:
        out.append((HINT, {"round": r.index, "hint": r.hint, "self_talk": r.hint_self_talk}))
    out += [
        (SCENE, {"round": r.index, "scene": r.scene.to_dict()}),
        (ASSISTANT, {"round": r.index, "text": r.assistant_text, "mistake": r.teacher_mistake}),
        (ACTION, {"round": r.index, "action": None if r.action is None else r.action.to_dict(),
                  "parse_error": r.parse_error}),
        (OUTCOME, {"round": r.index, "outcome": None if r.outcome is None else r.outcome.to_dict(),
                   "timings": dict(r.timings)}),
    ]
    return out


def episode_json(episode: Episode) -> dict[str, Any]:
    """The closing ``/rmdata/episode`` message: meta plus both message lists."""
    return {"meta": episode.meta.to_dict(), "dialogue": [m.to_dict() for m in episode.dialogue],
            "folded": [m.to_dict() for m in episode.folded]}


def round_from_json(msgs: dict[str, dict[str, Any]], image: Image | None) -> Round:
    """Inverse of ``round_json`` (``msgs`` maps each of ROUND_TOPICS to that round's, already schema-checked,
    message, and HINT where the round has one); raises KeyError/ValueError/TypeError on malformed content."""
    u, a, act, out = msgs[USER], msgs[ASSISTANT], msgs[ACTION], msgs[OUTCOME]
    self_talk = msgs[HINT].get("self_talk") if HINT in msgs else None
    return Round(
        index=int(u["round"]), user_text=u["text"], image=image, scene=SceneInfo.from_dict(msgs[SCENE]["scene"]),
        hint=u["hint"], assistant_text=a["text"],
        action=None if act["action"] is None else GoalPose.from_dict(act["action"]), parse_error=act["parse_error"],
        outcome=None if out["outcome"] is None else Outcome.from_dict(out["outcome"]),
        timings={k: float(v) for k, v in out["timings"].items()}, started=float(u["started"]),
        feedback=u["feedback"], teacher_mistake=a.get("mistake"), hint_self_talk=self_talk,
    )


# ------------------------------------------------------------------------------------------------ reading back
@dataclass
class McapContent:
    """The records of one MCAP file, in file order."""

    schemas: dict[int, McapSchema] = field(default_factory=dict)
    channels: dict[int, McapChannel] = field(default_factory=dict)
    messages: list[McapMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    def topic(self, m: McapMessage) -> str:
        ch = self.channels.get(m.channel_id)
        return ch.topic if ch else ""


def check_channels(scan: McapContent, problems: list[str]) -> None:
    """Known topics carry exactly their schema name and encodings (other topics are left alone)."""
    for ch in scan.channels.values():
        schema = scan.schemas.get(ch.schema_id)
        name, enc = (schema.name, schema.encoding) if schema else ("", "")
        if ch.topic in JSON_CHANNELS:
            if (name, enc, ch.message_encoding) != (schema_name(ch.topic), "jsonschema", "json"):
                problems.append(f"{ch.topic}: schema {name!r} ({enc}/{ch.message_encoding}), "
                                f"expected {schema_name(ch.topic)!r} (jsonschema/json)")
        elif ch.topic in FOXGLOVE_SCHEMAS and (name, ch.message_encoding) != (FOXGLOVE_SCHEMAS[ch.topic], "protobuf"):
            problems.append(f"{ch.topic}: schema {name!r}/{ch.message_encoding}, "
                            f"expected {FOXGLOVE_SCHEMAS[ch.topic]!r}/protobuf")


def decode_json(scan: McapContent, problems: list[str]) -> dict[str, dict[int, tuple[int, dict[str, Any]]]]:
    """topic -> round index -> (log time, message) for the per-round channels (the episode message under -1)."""
    out: dict[str, dict[int, tuple[int, dict[str, Any]]]] = {t: {} for t in JSON_CHANNELS}
    counts: Counter[str] = Counter()
    dups: dict[str, set[int]] = {}
    for m in scan.messages:
        topic = scan.topic(m)
        if topic not in JSON_CHANNELS:
            continue
        k = counts[topic]
        counts[topic] += 1
        try:
            obj = json.loads(m.data)  # json only: never anything that could execute code
        except (ValueError, UnicodeDecodeError) as e:
            problems.append(f"{topic} message {k}: not JSON ({e})")
            continue
        errs = schema_errors(topic, obj)
        problems.extend(f"{topic} message {k}: {e}" for e in errs)
        if errs:
            continue
        key = -1 if topic == EPISODE else obj["round"]
        if key in out[topic]:
            dups.setdefault(topic, set()).add(key)
        out[topic][key] = (m.log_time, obj)
    problems.extend(f"{t}: duplicate round indices {sorted(d)}" for t, d in dups.items() if t != EPISODE)
    n_ep = counts[EPISODE]
    if n_ep == 0:
        problems.append(f"no {EPISODE} message: the episode is incomplete (its writer did not finish)")
    elif n_ep > 1:
        problems.append(f"{n_ep} {EPISODE} messages, expected exactly one")
    elif scan.topic(scan.messages[-1]) != EPISODE:
        problems.append(f"{EPISODE} is not the last message of the file")
    return out


def check_rounds(scan: McapContent, js: dict[str, dict[int, tuple[int, dict[str, Any]]]],
                 problems: list[str]) -> None:
    """Every per-round channel names the same rounds, in strictly increasing log time; hints agree."""
    users = js[USER]
    for topic in ROUND_TOPICS[1:]:
        missing, extra = sorted(set(users) - set(js[topic])), sorted(set(js[topic]) - set(users))
        if missing or extra:
            problems.append(f"inconsistent round indices: {topic} lacks rounds {missing} and has extra rounds "
                            f"{extra} compared with {USER}")
    times = [users[i][0] for i in sorted(users)]
    if any(b <= a for a, b in pairwise(times)):
        problems.append(f"inconsistent round indices: {USER} messages are not in strictly increasing log time")
    for i, (_, h) in js[HINT].items():
        if i not in users or users[i][1]["hint"] != h["hint"]:
            problems.append(f"{HINT} of round {i} does not match its user turn")
    for i, (_, u) in users.items():
        if u["hint"] is not None and i not in js[HINT]:
            problems.append(f"round {i} has a hint but no {HINT} message")
    for topic in (PARTS_TOPIC, TF_TOPIC):
        n = sum(1 for m in scan.messages if scan.topic(m) == topic)
        if n != len(users):
            problems.append(f"{topic}: {n} messages for {len(users)} rounds")


_DECODERS: dict[tuple[str, str, str, bytes], Any] = {}


def _image_decoder(message_encoding: str, schema: McapSchema | None) -> Any:
    """mcap_protobuf's decoder for a channel, kept across files by the schema's content: a DecoderFactory builds
    the protobuf message classes from the schema's descriptors, ~0.1 ms a file, and every episode file carries the
    same CompressedImage schema. A schema of other content gets its own entry (at most a few per process)."""
    if schema is None:
        return None
    key = (message_encoding, schema.name, schema.encoding, bytes(schema.data))
    if key not in _DECODERS:
        if len(_DECODERS) >= 16:
            _DECODERS.clear()
        _DECODERS[key] = DecoderFactory().decoder_for(message_encoding, schema)
    return _DECODERS[key]


def decode_images(scan: McapContent, users: dict[int, tuple[int, dict[str, Any]]],
                  problems: list[str]) -> dict[int, Image]:
    """Decode the protobuf CompressedImages and give each to the round that has its log time."""
    round_at = {t: i for i, (t, _) in users.items()}
    images: dict[int, Image] = {}
    bad: set[int] = set()  # rounds whose image was found but is wrong: reported once, not again as missing
    for k, m in enumerate(m for m in scan.messages if scan.topic(m) == IMAGE_TOPIC):
        i = round_at.get(m.log_time)
        desc = None if i is None else users[i][1]["image"]
        if i is None or desc is None or i in images or i in bad:
            problems.append(f"{IMAGE_TOPIC} message {k} (log time {m.log_time}) is not the one image of any round")
            continue
        bad.add(i)
        ch = scan.channels[m.channel_id]
        try:
            decode = _image_decoder(ch.message_encoding, scan.schemas.get(ch.schema_id))
            if decode is None:
                raise ValueError("not a protobuf channel")
            msg = decode(m.data)
        except Exception as e:
            problems.append(f"{IMAGE_TOPIC} message {k}: cannot decode: {type(e).__name__}: {e}")
            continue
        if (msg.format, msg.frame_id) != (desc["format"], desc["camera"]):
            problems.append(f"round {i}: the image is {msg.format} from {msg.frame_id!r}, its user turn says "
                            f"{desc['format']} from {desc['camera']!r}")
            continue
        bad.discard(i)
        images[i] = Image(bytes(msg.data), msg.format, desc["width"], desc["height"], msg.frame_id,
                          desc.get("intrinsic"), desc.get("extrinsic"))
    problems.extend(f"round {i}: its image is missing from {IMAGE_TOPIC}" for i, (_, u) in users.items()
                    if u["image"] is not None and i not in images and i not in bad)
    return images
