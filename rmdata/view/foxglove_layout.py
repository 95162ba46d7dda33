"""The Foxglove layout for rmdata's MCAP episodes (``rmdata foxglove-layout > layout.json``, then Layouts ->
Import from file in Foxglove, then open an episode file).

Left: the round's camera frame (``/camera/image``) above a 3-D panel following the ``world`` frame, with the parts
(``/scene/parts``: each part's box and its longitudinal / binormal / normal arrows) and the gripper's transform
(``/tf``: world -> gripper). Right: the dialogue, one
raw-messages panel per rmdata channel (the user turn, the hint, the assistant turn, the parsed ACTION, what the move
did), each showing the message of the round at the playhead (one round = one second of log time), and the episode's
closing record. The topic names come from the store's own constants, so the layout names what files hold.
"""

from __future__ import annotations

import json
from typing import Any

from rmdata.format.foxglove_msgs import (
    ACTION,
    ASSISTANT,
    EPISODE,
    GRIPPER_FRAME,
    HINT,
    IMAGE_TOPIC,
    OUTCOME,
    PARTS_TOPIC,
    TF_TOPIC,
    USER,
    WORLD_FRAME,
)

DIALOGUE = ((USER, "user turn"), (HINT, "hint"), (ASSISTANT, "assistant turn"), (ACTION, "ACTION"),
            (OUTCOME, "what the move did"))


def _raw(topic: str, title: str) -> dict[str, Any]:
    return {"topicPath": f"{topic}", "diffEnabled": False, "diffMethod": "custom", "diffTopicPath": "",
            "showFullMessageForDiff": False, "title": title, "expansion": "all"}


def layout() -> dict[str, Any]:
    """The layout as a dict (Foxglove's exported-layout shape: configById + a split tree of panel ids)."""
    config: dict[str, Any] = {
        "Image!rmdata": {"title": "camera", "imageMode": {"imageTopic": IMAGE_TOPIC, "calibrationTopic": None},
                         "cameraState": {}, "followTf": None, "scene": {}, "transforms": {}, "topics": {},
                         "layers": {}, "publish": {}},
        "3D!rmdata": {"title": "scene: parts and gripper", "followTf": WORLD_FRAME, "followMode": "follow-pose",
                      "scene": {"enableStats": False, "transforms": {"showLabel": True, "axisScale": 1.0}},
                      "cameraState": {"distance": 1.2, "perspective": True, "phi": 55, "thetaOffset": 45,
                                      "targetOffset": [0.1, 0, 0], "target": [0, 0, 0], "fovy": 45},
                      "transforms": {f"frame:{f}": {"visible": True} for f in (WORLD_FRAME, GRIPPER_FRAME)},
                      "topics": {PARTS_TOPIC: {"visible": True}, TF_TOPIC: {"visible": True}},
                      "layers": {"grid": {"visible": True, "layerId": "foxglove.Grid", "frameId": WORLD_FRAME,
                                          "size": 1, "divisions": 10, "lineWidth": 1, "color": "#248eff40",
                                          "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1}},
                      "publish": {}, "imageMode": {}},
    }
    for i, (topic, title) in enumerate(DIALOGUE):
        config[f"RawMessages!rmdata{i}"] = _raw(topic, title)
    config["RawMessages!rmdata_episode"] = _raw(EPISODE, "episode (at its end)")

    def column(ids: list[str]) -> Any:
        """Panels stacked top to bottom in equal shares."""
        if len(ids) == 1:
            return ids[0]
        return {"first": ids[0], "second": column(ids[1:]), "direction": "column",
                "splitPercentage": 100.0 / len(ids)}

    left = {"first": "Image!rmdata", "second": "3D!rmdata", "direction": "column", "splitPercentage": 50}
    right = column([f"RawMessages!rmdata{i}" for i in range(len(DIALOGUE))] + ["RawMessages!rmdata_episode"])
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1.0, "messageOrder": "receiveTime"},
            "layout": {"first": left, "second": right, "direction": "row", "splitPercentage": 55}}


def layout_json() -> str:
    return json.dumps(layout(), indent=2) + "\n"


__all__ = ["DIALOGUE", "layout", "layout_json"]
