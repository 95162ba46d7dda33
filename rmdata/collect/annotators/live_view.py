"""A live Foxglove view of the round an annotator is looking at: a WebSocket server on 127.0.0.1 (foxglove-sdk).

Topics, the same as in an episode file so that one Foxglove layout serves both: ``/camera/image``
(CompressedImage), ``/scene/parts`` (SceneUpdate: a translucent cube per part with arrows for its axes), ``/tf``
(FrameTransforms: world -> gripper, and world -> goal for the pose the teacher asked for) and ``/rmdata/round`` (JSON:
round, action, outcome) for a Raw Messages panel.

The server logs to its own ``foxglove.Context``: the SDK otherwise logs to one process-wide context, and an episode
file written meanwhile (``store.py`` gives each file its own context too) must never receive live messages, nor the
live view an episode's. A client that connects between rounds would see nothing until the next round, so the latest
messages are sent again whenever a client subscribes.
"""

from __future__ import annotations

import json
import threading
import time

import foxglove
from foxglove.channels import CompressedImageChannel, FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import (
    FrameTransform,
    FrameTransforms,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    Vector3,
)
from foxglove.websocket import ServerListener

from rmdata.errors import ConfigError
from rmdata.format import foxglove_msgs as fm
from rmdata.records import GoalPose, GripperPose, Image, Outcome, SceneInfo

ROUND_TOPIC = "/rmdata/round"
GOAL_FRAME = "goal"
DEFAULT_PORT = 8765  # Foxglove's own default, what its "Open connection" dialog proposes
_ROUND_SCHEMA = {"type": "object", "title": "rmdata.LiveRound", "properties": {
    "episode": {"type": "string"}, "seed": {"type": "integer"}, "round": {"type": "integer"},
    "action": {"type": ["object", "null"]}, "parse_error": {"type": ["string", "null"]},
    "outcome": {"type": ["object", "null"]}}}


class _Resend(ServerListener):
    """Sends the latest message of a channel again to whoever subscribes to it (it runs on the server's thread)."""

    def __init__(self, view: LiveView):
        self.view = view

    def on_subscribe(self, client, channel) -> None:
        self.view._resend(channel.topic)


class LiveView:
    """The server and its channels; ``show`` publishes one round. ``port=0`` picks a free port (tests)."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", name: str = "rmdata annotator"):
        self._ctx = foxglove.Context()
        self._image = CompressedImageChannel(fm.IMAGE_TOPIC, context=self._ctx)
        self._parts = SceneUpdateChannel(fm.PARTS_TOPIC, context=self._ctx)
        self._tf = FrameTransformsChannel(fm.TF_TOPIC, context=self._ctx)
        self._round = foxglove.Channel(ROUND_TOPIC, schema=_ROUND_SCHEMA, message_encoding="json", context=self._ctx)
        self._latest: dict[str, object] = {}
        self._lock = threading.Lock()  # show() runs on the main thread, _resend on the server's
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._ctx,
                                                 server_listener=_Resend(self))
        except Exception as e:  # foxglove raises its own error type for a taken port; all mean "cannot serve here"
            self._close_channels()
            raise ConfigError(f"cannot start the live view on {host}:{port}: {e} (--live-view PORT picks another "
                              "port)") from None
        self.host = host

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def app_url(self) -> str:
        """A link that opens this server in the Foxglove app."""
        return str(self._server.app_url())

    def show(self, image: Image | None, scene: SceneInfo, *, goal: GoalPose | None = None,
             round_info: dict | None = None) -> None:
        t = time.time_ns()
        # Parts can change from one episode to the next (move_near picks its objects per seed): drop every entity
        # older than this update, keep this update's own (same timestamp).
        update = SceneUpdate(
            deletions=[SceneEntityDeletion(timestamp=fm.timestamp(t), type=SceneEntityDeletionType.All)],
            entities=[fm.part_entity(p, t, i) for i, p in enumerate(scene.parts)])
        # The gripper as in episode files (fm.gripper_transforms), and the goal the teacher asked for beside it.
        transforms = [_transform(fm.GRIPPER_FRAME, scene.gripper, t)]
        if goal is not None:
            transforms.append(_transform(GOAL_FRAME, GripperPose(goal.position, goal.longitudinal, goal.binormal), t))
        messages: dict[str, object] = {fm.PARTS_TOPIC: update, fm.TF_TOPIC: FrameTransforms(transforms=transforms)}
        if image is not None:
            messages[fm.IMAGE_TOPIC] = fm.compressed_image(image, t)
        if round_info is not None:
            messages[ROUND_TOPIC] = json.dumps(round_info).encode("utf-8")
        with self._lock:
            self._latest.update(messages)
        for topic, msg in messages.items():
            self._channel(topic).log(msg, log_time=t)

    def _channel(self, topic: str):
        return {fm.IMAGE_TOPIC: self._image, fm.PARTS_TOPIC: self._parts, fm.TF_TOPIC: self._tf,
                ROUND_TOPIC: self._round}[topic]

    def _resend(self, topic: str) -> None:
        with self._lock:
            msg = self._latest.get(topic)
        if msg is not None:
            self._channel(topic).log(msg)

    def _close_channels(self) -> None:
        # As in store.py: foxglove keeps every Channel in a module-global registry; these are private to our context.
        registry = getattr(getattr(foxglove, "channel", None), "_channels_by_id", None)
        for ch in (self._image, self._parts, self._tf, self._round):
            ch.close()
            if isinstance(registry, dict) and isinstance(ch, foxglove.Channel):
                registry.pop(ch.id(), None)

    def close(self) -> None:
        server, self._server = getattr(self, "_server", None), None
        if server is not None:
            server.stop()
            self._close_channels()


def _transform(child: str, pose: GripperPose, t_ns: int) -> FrameTransform:
    return FrameTransform(timestamp=fm.timestamp(t_ns), parent_frame_id=fm.WORLD_FRAME, child_frame_id=child,
                          translation=Vector3(x=float(pose.position[0]), y=float(pose.position[1]),
                                              z=float(pose.position[2])),
                          rotation=fm.quat_xyzw(fm.gripper_rotation(pose)))


def round_info(episode_id: str, seed: int, round_index: int, action: GoalPose | None, parse_error: str | None,
               outcome: Outcome | None) -> dict:
    """The ``/rmdata/round`` message: what the terminal shows of a round, for a Raw Messages panel."""
    return {"episode": episode_id, "seed": int(seed), "round": int(round_index) + 1,
            "action": None if action is None else action.to_dict(), "parse_error": parse_error,
            "outcome": None if outcome is None else outcome.to_dict()}
