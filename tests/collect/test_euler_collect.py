"""Collecting in the Euler representation (the paper's Table-4 ablation): the prompts show roll, pitch and yaw, the
scripted oracle reasons and answers in them, its target line and ACTION agree, and the episode succeeds."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from rmdata.collect.collector import run_collect
from rmdata.collect.config import CollectConfig
from rmdata.collect.replay import ReplayConfig, replay_episode
from rmdata.collect.teachers.oracle_euler import AXIS_WORDS, orientation_line
from rmdata.dialogue.representation import (
    BASE_PROMPT_EULER,
    EULER,
    gripper_matrix,
    matrix_to_rpy,
    parse_scene_text_euler,
)
from rmdata.errors import ConfigError
from rmdata.format.store import episode_files, load_episode
from rmdata.records import GoalPose, GripperPose, Part

_TARGET_RE = re.compile(r"Target: position \[([^\]]+)\]; orientation \(roll, pitch, yaw\) \[([^\]]+)\] deg; "
                        r"gripper (open|closed)\.")


@pytest.mark.sim
@pytest.mark.parametrize("task", ["lift_can", "close_drawer"])
def test_an_euler_episode_reads_answers_and_succeeds_in_angles(tmp_path: Path, task: str):
    out = tmp_path / task
    summary = run_collect(CollectConfig(task=task, episodes=1, out=out, representation="euler", progress=False))
    assert summary.kept == 1
    ep = load_episode(episode_files(out)[0])
    assert ep.meta.representation == "euler" and ep.meta.teacher["representation"] == "euler"
    assert ep.rounds[0].user_text.startswith(BASE_PROMPT_EULER.split("{}")[0])
    for r in ep.rounds:
        scene = parse_scene_text_euler(r.user_text)
        assert scene is not None and len(scene.parts) == len(r.scene.parts)
        assert "longitudinal axis" not in r.user_text
        think = r.assistant_text.split("</think>")[0]
        assert not AXIS_WORDS.search(think), think  # the reasoning speaks in angles only
        goal = EULER.parse_action(r.assistant_text)
        assert r.action is not None and np.allclose(goal.position, r.action.position)
        pos, rpy, grip = _TARGET_RE.search(think).groups()
        action = r.assistant_text.split("np.array([")[1].split("])")[0].split(", ")
        assert [f"{float(x):.3f}" for x in pos.split(", ")] == action[:3]  # the target line is the ACTION
        assert rpy.split(", ") == action[3:6] and int(action[6]) == (grip == "closed")
    # and it replays exactly, its ACTION lines read as angles
    report = replay_episode(ReplayConfig(episode_files(out)[0], check=True))
    assert report.ok and report.max_mm == 0.0 and not report.warnings, report.format()


def test_noise_is_refused_with_euler(tmp_path: Path):
    with pytest.raises(ConfigError, match="axis representation"):
        run_collect(CollectConfig(task="lift_can", out=tmp_path, representation="euler", teacher_noise=0.3,
                                  progress=False))


def test_the_orientation_sentence_names_the_part_yaw_when_the_fingers_close_across_it():
    # A bar lying along y (yaw 90) and a gripper pointing down whose fingers open along x: across the bar.
    bar = Part("bar", [0.1, 0.0, 0.01], [0.1, 0.02, 0.02], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    now = GripperPose([0.0, 0.0, 0.3], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0], closed=False)
    goal = GoalPose([0.1, 0.0, 0.05], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], 0)
    yaw = matrix_to_rpy(gripper_matrix(goal.longitudinal, goal.binormal))[2]
    line = orientation_line(goal, now, bar)
    assert "bar's own yaw 90.0 deg" in line and f"yaw {yaw:.1f} deg" in line
    kept = orientation_line(GoalPose([0.1, 0.0, 0.2], now.longitudinal, now.binormal, 0), now, bar)
    assert kept.startswith("Orientation: the gripper keeps its orientation")
