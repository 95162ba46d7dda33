"""The Euler reformat of an axis dataset (the paper's Table-4 ablation: "reformat all the orientations in the training
data"): every scene table, target line and ACTION of the exported dialogue is in roll/pitch/yaw and reads back as
the same pose; what prose quotes axes is counted, not rewritten."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rmdata.dialogue.action import parse_action
from rmdata.dialogue.folding import fold_hints
from rmdata.dialogue.reasoning import target_line
from rmdata.dialogue.representation import AXIS, EULER, parse_scene_text_euler, stated_target_in
from rmdata.errors import ConfigError
from rmdata.format.export import ExportSelection
from rmdata.format.exporters import ExportRequest, run_export
from rmdata.format.store import write_episode
from rmdata.records import Message
from rmdata.scene.pose import direction_angle_deg
from rmdata.testing.episodes import make_scene, make_test_episode

S = float(np.sqrt(0.5))
POSES = [([0.1, 0.0, 0.2], [0.0, 0.0, -1.0], [S, S, 0.0], 0), ([0.1, 0.0, 0.05], [0.0, 0.0, -1.0], [S, S, 0.0], 1),
         ([-0.05, 0.12, 0.16], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 1)]


def _answer(p, l, b, g) -> str:
    act = "ACTION: np.array([" + ", ".join(f"{x:.3f}" for x in [*p, *l, *b]) + f", {g}])"
    return (f"<think>\nThe handle's longitudinal axis is [0.707, -0.707, 0.000].\n{target_line(p, l, b, g)}\n"
            f"</think>\n<answer>\n{act}\n</answer>")


@pytest.fixture
def axis_dataset(tmp_path: Path) -> Path:
    base = make_test_episode(len(POSES))
    scene = make_scene(0.0)
    rounds, dialogue = [], []
    for r, pose in zip(base.rounds, POSES, strict=True):
        user = AXIS.first_prompt(scene, "pick up the mug") if r.index == 0 else AXIS.round_prompt(scene)
        answer = _answer(*pose)
        rounds.append(replace(r, user_text=user, scene=scene, assistant_text=answer, action=parse_action(answer),
                              parse_error=None))
        dialogue += [Message("user", user), Message("assistant", answer)]
    ep = replace(base, rounds=tuple(rounds), dialogue=tuple(dialogue), folded=fold_hints(dialogue))
    write_episode(tmp_path / "axis", ep)
    return tmp_path / "axis"


def test_the_euler_export_reads_back_as_the_same_poses(axis_dataset: Path, tmp_path: Path):
    out = tmp_path / "lf"
    summary = run_export(ExportRequest("llamafactory", ExportSelection(axis_dataset), out, representation="euler"))
    assert summary.extra["representation"] == "euler" and summary.extra["unparsed_actions"] == 0
    assert summary.extra["axis_prose_turns"] == len(POSES)  # the quoted handle axis, counted, left as written
    sample = json.loads((out / "data.json").read_text())[0]
    msgs = sample["messages"]
    answers = [m["content"] for m in msgs if m["role"] == "assistant"]
    users = [m["content"] for m in msgs if m["role"] == "user"]
    assert "gripper roll, gripper pitch, gripper yaw" in users[0] and "longitudinal axis [" not in users[0]
    for user in users:
        scene = parse_scene_text_euler(user)
        assert scene is not None and [p.name for p in scene.parts] == [p.name for p in make_scene(0.0).parts]
    for text, (p, l, b, g) in zip(answers, POSES, strict=True):
        goal = EULER.parse_action(text)
        np.testing.assert_array_equal(goal.position, p)  # written as it was
        assert goal.gripper == g
        assert direction_angle_deg(goal.longitudinal, l) < 0.15 and direction_angle_deg(goal.binormal, b) < 0.15
        stated = stated_target_in(text, EULER)  # the target line says what the ACTION does
        assert stated is not None and np.allclose(stated.position, goal.position)
        assert direction_angle_deg(stated.binormal, goal.binormal) < 1e-6


def test_euler_is_refused_for_the_exports_that_keep_the_episodes_own(axis_dataset: Path, tmp_path: Path):
    with pytest.raises(ConfigError, match="SFT exports"):
        run_export(ExportRequest("rosbag2", ExportSelection(axis_dataset), tmp_path / "bag", representation="euler"))
